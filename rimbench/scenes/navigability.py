"""Navigability per embodiment: occupancy grids from a MuJoCo model's collision geometry.

Pipeline (what habitat-sim's navmesh gives its users, on a 2D grid):

1. `occupancy_from_model` rasterises every static collision geom that reaches into a
   height band (e.g. floor + 0.05 m .. robot height) onto a grid of square cells. Each geom
   solid is sliced with the band and the slice's projection onto the floor plane is filled
   conservatively: a cell is occupied when the projection overlaps the cell's square with
   positive area (exactly: the cell centre lies inside projection (+) cell square). A thin
   wall therefore never leaks, at any angle.
2. `OccupancyGrid.inflate(r)` / `navigation_mesh(grid, r)` grow the obstacles by the robot
   radius with an exact Euclidean distance transform. The navigable cells are those whose
   centre is a valid position for the robot's centre.
3. `GeodesicField` gives geodesic distances inside the navigable cells to the nearest of a
   set of target points (fast marching, second order, via scikit-fmm; a 16-connected
   Dijkstra fallback when scikit-fmm is not installed), and shortest paths by steepest
   descent on that field followed by line-of-sight string pulling.
4. The top-down map of a navigation mesh is drawn by `rimbench.sim.views.draw_topdown`.

Grid conventions: ``occupied[row, col]``, row = y index, col = x index; cell [0, 0] has its
lower-left corner at ``origin``; cell centres are at ``origin + (col + 0.5, row + 0.5) * res``.
All positions are world (x, y) in metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import mujoco
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import ConvexHull, QhullError

from rimbench.errors import RimbenchError

try:  # optional: fast marching; the Dijkstra fallback is slower and ~1-3% less accurate
    import skfmm  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the environment
    skfmm = None

__all__ = [
    "OccupancyGrid",
    "NavigationMesh",
    "GeodesicField",
    "occupancy_from_model",
    "navigation_mesh",
    "geodesic_distance",
    "segment_is_navigable",
    "path_length",
]

DEFAULT_RESOLUTION = 0.05
DEFAULT_BOUNDS_MARGIN = 0.5  # metres added around the static geometry's extent

_EPS = 1e-7  # metres of penetration below which a touching geom does not occupy a cell


# ======================================================================================
# Occupancy grid
# ======================================================================================


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2D occupancy grid on the floor plane.

    origin: world (x, y) of the lower-left corner of cell [0, 0].
    resolution: metres per cell.
    occupied: bool array (ny, nx), row = y index, col = x index.
    """

    origin: tuple[float, float]
    resolution: float
    occupied: np.ndarray

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied, dtype=bool)
        if occ.ndim != 2:
            raise RimbenchError(f"OccupancyGrid.occupied must be 2D (ny, nx), got shape {occ.shape}")
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise RimbenchError(f"OccupancyGrid.resolution must be > 0, got {self.resolution}")
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in world metres."""
        ny, nx = self.shape
        ox, oy = self.origin
        return (ox, oy, ox + nx * self.resolution, oy + ny * self.resolution)

    def world_to_cell(self, xy: Any) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer arrays of the cells containing the points (not clipped)."""
        p = np.asarray(xy, dtype=float)
        col = np.floor((p[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((p[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return row, col

    def cell_to_world(self, rc: Any) -> np.ndarray:
        """World (x, y) of cell centres; rc is (..., 2) [row, col] or a (rows, cols) tuple."""
        if isinstance(rc, tuple) and len(rc) == 2:
            rows, cols = np.asarray(rc[0], dtype=float), np.asarray(rc[1], dtype=float)
        else:
            a = np.asarray(rc, dtype=float)
            rows, cols = a[..., 0], a[..., 1]
        x = self.origin[0] + (cols + 0.5) * self.resolution
        y = self.origin[1] + (rows + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def in_bounds(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        ny, nx = self.shape
        return (row >= 0) & (row < ny) & (col >= 0) & (col < nx)

    def inflate(self, radius: float) -> "OccupancyGrid":
        """Occupied where a cell centre is within `radius` of an occupied cell.

        Distances come from scipy's exact Euclidean distance transform between cell centres;
        an occupied cell counts as its square, approximated as its centre's distance minus
        half a cell (exact for the axis-aligned case). So with walls on cell boundaries a
        cell stays free exactly when its centre is at least `radius` from the wall.
        radius 0 returns a copy.
        """
        if not (radius >= 0 and math.isfinite(radius)):
            raise RimbenchError(f"inflation radius must be >= 0 metres, got {radius}")
        occ = self.occupied
        if radius == 0 or not occ.any():
            return OccupancyGrid(self.origin, self.resolution, occ.copy())
        d_cells = ndimage.distance_transform_edt(~occ)
        inflated = d_cells * self.resolution < radius + 0.5 * self.resolution - 1e-9
        return OccupancyGrid(self.origin, self.resolution, inflated | occ)


# ======================================================================================
# Rasterisation of MuJoCo collision geometry
# ======================================================================================

_SPHERE_LON, _SPHERE_LAT = 48, 24
_CYL_SIDES = 64


def _sphere_template() -> np.ndarray:
    """Vertices of a UV polytope that contains the unit sphere (circumscribed)."""
    dth, dph = math.pi / _SPHERE_LAT, 2 * math.pi / _SPHERE_LON
    # angular circumradius of a UV face, with margin -> the hull contains the unit ball
    alpha = 1.2 * math.hypot(dth / 2, dph / 2)
    scale = 1.0 / math.cos(alpha)
    th = np.linspace(0.0, math.pi, _SPHERE_LAT + 1)[1:-1]
    ph = np.arange(_SPHERE_LON) * dph
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    poles = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    return np.concatenate([ring, poles]) * scale


def _cylinder_template() -> np.ndarray:
    """Prism vertices containing the unit-radius cylinder of half-height 1."""
    a = np.arange(_CYL_SIDES) * 2 * math.pi / _CYL_SIDES
    r = 1.0 / math.cos(math.pi / _CYL_SIDES)
    c = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    return np.concatenate([np.c_[c, np.ones(len(c))], np.c_[c, -np.ones(len(c))]])


_UNIT_SPHERE = _sphere_template()
_UNIT_CYL = _cylinder_template()
_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_BOX_EDGES = np.array(
    [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1], dtype=np.int64
)


def _hull_edges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, edges) of the 3D convex hull; edges index into the returned vertices.

    Any segment between two points of a convex set lies inside it, so extra edges are
    harmless; degenerate (flat) point sets fall back to joggled hulls or all pairs.
    """
    pts = np.asarray(points, dtype=float)
    if len(pts) <= 40:
        i, j = np.triu_indices(len(pts), 1)
        return pts, np.stack([i, j], 1)
    hull = None
    for opts in (None, "QJ"):
        try:
            hull = ConvexHull(pts, qhull_options=opts)
            break
        except (QhullError, ValueError):
            continue
    if hull is None:  # pragma: no cover - hopelessly degenerate input
        sub = pts[np.linspace(0, len(pts) - 1, 200).astype(int)]
        i, j = np.triu_indices(len(sub), 1)
        return sub, np.stack([i, j], 1)
    s = hull.simplices
    e = np.concatenate([s[:, [0, 1]], s[:, [1, 2]], s[:, [0, 2]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    keep = np.unique(e)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    return pts[keep], remap[e]


def _capsule_template(radius: float, half_len: float) -> np.ndarray:
    s = _UNIT_SPHERE * radius
    up = s[s[:, 2] >= -1e-9] + [0.0, 0.0, half_len]
    dn = s[s[:, 2] <= 1e-9] - [0.0, 0.0, half_len]
    # equator rings (z == 0) appear in both halves: that is the cylinder part
    return np.concatenate([up, dn])


def _slab_projection(P: np.ndarray, edges: np.ndarray, z0: float, z1: float) -> np.ndarray | None:
    """2D points whose convex hull is the floor projection of hull(P) cut by z0 <= z <= z1."""
    z = P[:, 2]
    if z.max() <= z0 + _EPS or z.min() >= z1 - _EPS:
        return None
    if z.min() >= z0 and z.max() <= z1:
        return P[:, :2]
    out = [P[(z >= z0) & (z <= z1), :2]]
    a, b = P[edges[:, 0]], P[edges[:, 1]]
    for zp in (z0, z1):
        za, zb = a[:, 2] - zp, b[:, 2] - zp
        m = (za * zb) < 0
        if m.any():
            t = za[m] / (za[m] - zb[m])
            out.append(a[m, :2] + t[:, None] * (b[m, :2] - a[m, :2]))
    pts = np.concatenate(out)
    return pts if len(pts) else None


def _hull_2d(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull vertices; degenerate sets give their extreme points."""
    p = np.asarray(pts, dtype=float)
    if len(p) >= 3:
        try:
            return p[ConvexHull(p).vertices]  # scipy: 2D hull vertices are counter-clockwise
        except QhullError:
            pass
    # a point or collinear points: keep the two extremes along the main direction
    c = p.mean(axis=0)
    d = p - c
    if len(p) == 1 or not np.any(d):
        return p[:1]
    u = np.linalg.svd(d, full_matrices=False)[2][0]
    s = d @ u
    return p[[int(s.argmin()), int(s.argmax())]]


def _fill_convex(occ: np.ndarray, origin: tuple[float, float], res: float, pts2d: np.ndarray) -> None:
    """Mark every cell whose square overlaps conv(pts2d) with positive area.

    Exactly: cells whose centre lies strictly inside conv(pts2d) (+) (cell square), filled by
    scanlines through the cell centres.
    """
    h = 0.5 * res
    sq = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    hv = _hull_2d(pts2d)
    V = _hull_2d((hv[:, None, :] + sq[None]).reshape(-1, 2))  # full-dimensional now
    ny, nx = occ.shape
    ox, oy = origin
    ymin, ymax = V[:, 1].min(), V[:, 1].max()
    r0 = max(int(math.floor((ymin + _EPS - oy) / res - 0.5)) + 1, 0)
    r1 = min(int(math.ceil((ymax - _EPS - oy) / res - 0.5)) - 1, ny - 1)
    if r1 < r0:
        return
    ys = oy + (np.arange(r0, r1 + 1) + 0.5) * res
    A, B = V, np.roll(V, -1, axis=0)
    dy = B[:, 1] - A[:, 1]
    ok = np.abs(dy) > 1e-15
    A, B, dy = A[ok], B[ok], dy[ok]
    Y = ys[:, None]
    t = (Y - A[:, 1]) / dy
    m = (t >= 0) & (t <= 1)
    X = A[:, 0] + t * (B[:, 0] - A[:, 0])
    xl = np.where(m, X, np.inf).min(axis=1)
    xr = np.where(m, X, -np.inf).max(axis=1)
    good = np.isfinite(xl) & np.isfinite(xr)
    c_lo = np.full(len(ys), nx, dtype=np.int64)
    c_hi = np.full(len(ys), -1, dtype=np.int64)
    c_lo[good] = np.floor((xl[good] + _EPS - ox) / res - 0.5).astype(np.int64) + 1
    c_hi[good] = np.ceil((xr[good] - _EPS - ox) / res - 0.5).astype(np.int64) - 1
    c0, c1 = max(int(c_lo.min()), 0), min(int(c_hi.max()), nx - 1)
    if c1 < c0:
        return
    cols = np.arange(c0, c1 + 1)
    inside = (cols[None, :] >= c_lo[:, None]) & (cols[None, :] <= c_hi[:, None])
    occ[r0 : r1 + 1, c0 : c1 + 1] |= inside


def _is_static_collision(model: mujoco.MjModel, g: int) -> bool:
    if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
        return False
    return int(model.body_weldid[model.geom_bodyid[g]]) == 0


def _geom_local_points(model: mujoco.MjModel, g: int, cache: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices in the geom frame, hull edges) of a convex polytope containing the geom."""
    t = int(model.geom_type[g])
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_BOX:
        return _BOX_CORNERS * size, _BOX_EDGES
    if t in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID):
        if "sphere" not in cache:
            cache["sphere"] = _hull_edges(_UNIT_SPHERE)
        v, e = cache["sphere"]
        radii = np.full(3, size[0]) if t == G.mjGEOM_SPHERE else size[:3]
        return v * radii, e
    if t == G.mjGEOM_CYLINDER:
        if "cyl" not in cache:
            cache["cyl"] = _hull_edges(_UNIT_CYL)
        v, e = cache["cyl"]
        return v * [size[0], size[0], size[1]], e
    if t == G.mjGEOM_CAPSULE:
        key = ("capsule", float(size[0]), float(size[1]))
        if key not in cache:
            cache[key] = _hull_edges(_capsule_template(float(size[0]), float(size[1])))
        return cache[key]
    if t == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        if mid < 0:
            return None
        key = ("mesh", mid)
        if key not in cache:
            adr, num = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
            cache[key] = _hull_edges(np.asarray(model.mesh_vert[adr : adr + num], dtype=float))
        return cache[key]
    if t == G.mjGEOM_SDF:  # no convex description: use the geom's bounding box
        c, hs = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        return c + _BOX_CORNERS * hs, _BOX_EDGES
    return None  # plane (the floor), hfield (terrain): ignored


def _parse_bounds(bounds: Any) -> tuple[float, float, float, float]:
    b = np.asarray(bounds, dtype=float).reshape(-1)
    if b.size != 4 or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
        raise RimbenchError(
            f"bounds must be (xmin, ymin, xmax, ymax) or ((xmin, ymin), (xmax, ymax)) with "
            f"max > min, got {bounds!r}"
        )
    return float(b[0]), float(b[1]), float(b[2]), float(b[3])


def occupancy_from_model(
    model: mujoco.MjModel,
    z_range: tuple[float, float],
    resolution: float = DEFAULT_RESOLUTION,
    bounds: Any = None,
    include: Callable[[int], bool] = lambda geom_id: True,
    data: mujoco.MjData | None = None,
) -> OccupancyGrid:
    """Rasterise the static collision geometry that reaches into the band z_range.

    A geom is used when it collides (contype or conaffinity nonzero), is static
    (``model.body_weldid[body] == 0``: the world body or welded to it through bodies without
    joints), ``include(geom_id)`` is true and its solid overlaps the band with positive
    height. Its solid is cut by the band and the cut's floor projection filled
    conservatively. Meshes are taken as the convex hull of their vertices (what MuJoCo
    collides with); spheres, ellipsoids, capsules and cylinders as circumscribed polytopes
    (at most 0.5% larger in radius); planes and height fields are ignored.

    bounds: (xmin, ymin, xmax, ymax) of the grid; default the static collision geoms'
    extent (planes excluded) plus 0.5 m. The origin is snapped down to a multiple of the
    resolution, so geometry at round coordinates falls on cell boundaries.
    data: optional MjData whose poses to use (default: a fresh one after mj_forward).
    """
    z0, z1 = float(z_range[0]), float(z_range[1])
    if not (z1 > z0):
        raise RimbenchError(f"z_range must be (low, high) with high > low, got {z_range!r}")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise RimbenchError(f"resolution must be > 0 metres, got {resolution}")
    if data is None:
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)

    G = mujoco.mjtGeom
    cands = [
        g
        for g in range(model.ngeom)
        if int(model.geom_type[g]) != G.mjGEOM_PLANE and _is_static_collision(model, g) and include(g)
    ]

    if bounds is None:
        if not cands:
            raise RimbenchError("occupancy_from_model: the model has no static collision geoms; pass bounds")
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        for g in cands:
            R = data.geom_xmat[g].reshape(3, 3)
            c = data.geom_xpos[g] + R @ model.geom_aabb[g, :3]
            hs = np.abs(R) @ model.geom_aabb[g, 3:]
            lo = np.minimum(lo, (c - hs)[:2])
            hi = np.maximum(hi, (c + hs)[:2])
        m = DEFAULT_BOUNDS_MARGIN
        xmin, ymin, xmax, ymax = lo[0] - m, lo[1] - m, hi[0] + m, hi[1] + m
    else:
        xmin, ymin, xmax, ymax = _parse_bounds(bounds)

    ox = math.floor(xmin / resolution + 1e-9) * resolution
    oy = math.floor(ymin / resolution + 1e-9) * resolution
    nx = max(int(math.ceil((xmax - ox) / resolution - 1e-9)), 1)
    ny = max(int(math.ceil((ymax - oy) / resolution - 1e-9)), 1)
    occ = np.zeros((ny, nx), dtype=bool)
    origin = (ox, oy)

    cache: dict = {}
    for g in cands:
        # cheap reject on the bounding sphere's height
        zc, rb = float(data.geom_xpos[g, 2]), float(model.geom_rbound[g])
        if rb > 0 and (zc - rb * 1.01 >= z1 or zc + rb * 1.01 <= z0):
            continue
        loc = _geom_local_points(model, g, cache)
        if loc is None:
            continue
        v, e = loc
        R = data.geom_xmat[g].reshape(3, 3)
        P = data.geom_xpos[g] + v @ R.T
        pts = _slab_projection(P, e, z0, z1)
        if pts is not None:
            _fill_convex(occ, origin, resolution, pts)
    return OccupancyGrid(origin, resolution, occ)


# ======================================================================================
# Navigable region
# ======================================================================================

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True, eq=False)
class NavigationMesh:
    """Not a mesh: a grid of cells where the robot's centre may be (habitat's name).

    grid: the raw (un-inflated) occupancy; radius: the robot radius used for inflation;
    navigable: bool (ny, nx), free after inflation (possibly restricted to one component).
    """

    grid: OccupancyGrid
    radius: float
    navigable: np.ndarray

    def __post_init__(self) -> None:
        nav = np.asarray(self.navigable, dtype=bool)
        if nav.shape != self.grid.shape:
            raise RimbenchError(f"navigable shape {nav.shape} != grid shape {self.grid.shape}")
        object.__setattr__(self, "navigable", nav)

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def area(self) -> float:
        """Navigable area in square metres."""
        return float(self.navigable.sum()) * self.grid.resolution**2

    def _cells(self, xy: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r, c = self.grid.world_to_cell(xy)
        inb = self.grid.in_bounds(r, c)
        return np.clip(r, 0, self.grid.shape[0] - 1), np.clip(c, 0, self.grid.shape[1] - 1), inb

    def is_navigable(self, xy: Any) -> bool | np.ndarray:
        """True where the point's cell is navigable (False outside the grid)."""
        r, c, inb = self._cells(xy)
        out = inb & self.navigable[r, c]
        return bool(out) if out.ndim == 0 else out

    @cached_property
    def _nearest_navigable(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.navigable.any():
            raise RimbenchError("the navigation mesh has no navigable cell")
        _, idx = ndimage.distance_transform_edt(~self.navigable, return_indices=True)
        return idx[0], idx[1]

    def snap(self, xy: Any) -> np.ndarray:
        """Centre of the nearest navigable cell (the point's own cell when navigable)."""
        p = np.asarray(xy, dtype=float)
        r, c, _ = self._cells(p)
        ir, ic = self._nearest_navigable
        return self.grid.cell_to_world((ir[r, c], ic[r, c]))

    def snap_cell(self, xy: Any) -> tuple[np.ndarray, np.ndarray]:
        r, c, _ = self._cells(xy)
        ir, ic = self._nearest_navigable
        return ir[r, c], ic[r, c]

    @cached_property
    def labels(self) -> np.ndarray:
        """8-connected component labels of the navigable cells (0 = not navigable)."""
        lab, _ = ndimage.label(self.navigable, structure=_EIGHT)
        return lab

    def component(self, xy: Any) -> "NavigationMesh":
        """Restrict to the 8-connected navigable region containing (the snap of) xy."""
        r, c = self.snap_cell(np.asarray(xy, dtype=float).reshape(2))
        lab = self.labels[int(r), int(c)]
        return NavigationMesh(self.grid, self.radius, self.labels == lab)

    def largest_component(self) -> "NavigationMesh":
        lab = self.labels
        if lab.max() == 0:
            raise RimbenchError("the navigation mesh has no navigable cell")
        counts = np.bincount(lab.ravel())
        counts[0] = 0
        return NavigationMesh(self.grid, self.radius, lab == int(counts.argmax()))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points uniform over the navigable area: a random cell, then uniform in it."""
        rows, cols = np.nonzero(self.navigable)
        if len(rows) == 0:
            raise RimbenchError("cannot sample: the navigation mesh has no navigable cell")
        k = rng.integers(0, len(rows), size=int(n))
        jitter = rng.uniform(-0.5, 0.5, size=(int(n), 2)) * self.grid.resolution
        return self.grid.cell_to_world((rows[k], cols[k])) + jitter


def navigation_mesh(grid: OccupancyGrid, radius: float) -> NavigationMesh:
    """Cells where a disc of `radius` centred on the cell centre overlaps no occupied cell."""
    return NavigationMesh(grid, float(radius), ~grid.inflate(radius).occupied)


# ======================================================================================
# Line of sight and path utilities
# ======================================================================================


def segment_is_navigable(nav: NavigationMesh, a: Any, b: Any) -> bool:
    """True when every cell the segment a-b passes through is navigable.

    Conservative: passing exactly through a cell corner needs all four cells around it.
    A scalar grid traversal (Amanatides & Woo): this runs for every move the env makes and
    every state the shortest-path follower expands, so it avoids numpy's per-call overhead.
    """
    g = nav.grid
    navigable = nav.navigable
    ny, nx = navigable.shape
    res = g.resolution
    ax, ay = (float(a[0]) - g.origin[0]) / res, (float(a[1]) - g.origin[1]) / res
    bx, by = (float(b[0]) - g.origin[0]) / res, (float(b[1]) - g.origin[1]) / res
    col, row = math.floor(ax), math.floor(ay)
    end_col, end_row = math.floor(bx), math.floor(by)

    def free(r: int, c: int) -> bool:
        return 0 <= r < ny and 0 <= c < nx and bool(navigable[r, c])

    if not free(row, col) or not free(end_row, end_col):
        return False
    dx, dy = bx - ax, by - ay
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    inf = float("inf")
    t_dx = abs(1.0 / dx) if dx else inf
    t_dy = abs(1.0 / dy) if dy else inf
    t_x = ((col + 1 - ax) if dx > 0 else (ax - col)) * t_dx if dx else inf
    t_y = ((row + 1 - ay) if dy > 0 else (ay - row)) * t_dy if dy else inf
    eps = 1e-9
    while (row, col) != (end_row, end_col):
        if min(t_x, t_y) > 1.0 + eps:
            break
        if abs(t_x - t_y) <= eps:   # through a corner: both side cells and the diagonal one
            if not (free(row, col + step_c) and free(row + step_r, col)):
                return False
            col += step_c
            row += step_r
            t_x += t_dx
            t_y += t_dy
        elif t_x < t_y:
            col += step_c
            t_x += t_dx
        else:
            row += step_r
            t_y += t_dy
        if not free(row, col):
            return False
    return True


def path_length(points: Any) -> float:
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _string_pull(nav: NavigationMesh, pts: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a polyline that runs through navigable cells."""
    if len(pts) <= 2:
        return pts
    out = [pts[0]]
    i = 0
    n = len(pts)
    while i < n - 1:
        # farthest j visible from i, found by galloping then bisection
        j = i + 1
        step = 1
        while j + step < n and segment_is_navigable(nav, pts[i], pts[j + step]):
            j += step
            step *= 2
        lo, hi = j, min(j + step, n)  # visible lo, first tested-invisible (or n)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if segment_is_navigable(nav, pts[i], pts[mid]):
                lo = mid
            else:
                hi = mid
        out.append(pts[lo])
        i = lo
    return np.array(out)


def _tighten(nav: NavigationMesh, pts: np.ndarray, passes: int = 6) -> np.ndarray:
    """Pull a string-pulled polyline taut around rounded (inflated) corners.

    Each corner vertex gets two helpers on its segments (so an arc can be followed by
    several short chords), then every interior vertex slides toward the chord between its
    neighbours as far as line of sight allows (bisection), a few passes; a last greedy pass
    drops vertices that became collinear.
    """
    if len(pts) <= 2:
        return pts
    step = 4.0 * nav.grid.resolution
    dense = [pts[0]]
    for i in range(1, len(pts)):
        a, b = pts[i - 1], pts[i]
        L = float(np.linalg.norm(b - a))
        u = (b - a) / L if L > 0 else np.zeros(2)
        if i > 1 and L > 2 * step:  # helper after the corner at a
            dense.append(a + u * min(step * 2, L / 3))
        if i < len(pts) - 1 and L > 2 * step:  # helper before the corner at b
            dense.append(b - u * min(step * 2, L / 3))
        dense.append(b)
    P = np.array(dense)
    for _ in range(passes):
        moved = 0.0
        for i in range(1, len(P) - 1):
            a, v, b = P[i - 1], P[i], P[i + 1]
            ab = b - a
            n2 = float(ab @ ab)
            t = 0.0 if n2 == 0 else float(np.clip((v - a) @ ab / n2, 0.0, 1.0))
            goal = a + t * ab  # nearest point of the chord
            if np.linalg.norm(goal - v) < 1e-4:
                continue
            lo, hi = 0.0, 1.0
            if segment_is_navigable(nav, a, goal) and segment_is_navigable(nav, goal, b):
                lo = 1.0
            else:
                for _ in range(7):
                    mid = 0.5 * (lo + hi)
                    q = v + mid * (goal - v)
                    if segment_is_navigable(nav, a, q) and segment_is_navigable(nav, q, b):
                        lo = mid
                    else:
                        hi = mid
            if lo > 0:
                q = v + lo * (goal - v)
                moved = max(moved, float(np.linalg.norm(q - v)))
                P[i] = q
        if moved < 0.002:
            break
    return _string_pull(nav, P)


# ======================================================================================
# Geodesic distances
# ======================================================================================

_SEED_RADIUS_CELLS = 2.0  # FMM zero contour: a circle of 2 cells around each target
_EXACT_RADIUS_CELLS = 3.0  # cells this close to a target get the exact Euclidean distance


def _seed(shape, origin, res, targets) -> tuple[np.ndarray, np.ndarray]:
    """phi (signed distance to the union of seed circles, windowed) and exact near distances."""
    ny, nx = shape
    big = 1e6
    phi = np.full(shape, big)
    near = np.full(shape, np.inf)
    r0 = _SEED_RADIUS_CELLS * res
    w = int(math.ceil(_EXACT_RADIUS_CELLS + 2))
    for tx, ty in targets:
        c = int(math.floor((tx - origin[0]) / res))
        r = int(math.floor((ty - origin[1]) / res))
        ra, rb = max(r - w, 0), min(r + w + 1, ny)
        ca, cb = max(c - w, 0), min(c + w + 1, nx)
        if ra >= rb or ca >= cb:
            continue
        ys = origin[1] + (np.arange(ra, rb) + 0.5) * res
        xs = origin[0] + (np.arange(ca, cb) + 0.5) * res
        E = np.hypot(xs[None, :] - tx, ys[:, None] - ty)
        phi[ra:rb, ca:cb] = np.minimum(phi[ra:rb, ca:cb], E - r0)
        near[ra:rb, ca:cb] = np.minimum(near[ra:rb, ca:cb], np.where(E <= _EXACT_RADIUS_CELLS * res, E, np.inf))
    return phi, near


def _field_fmm(nav: np.ndarray, origin, res, targets) -> np.ndarray:
    phi, near = _seed(nav.shape, origin, res, targets)
    r0 = _SEED_RADIUS_CELLS * res
    masked = np.ma.MaskedArray(phi, ~nav)
    try:
        d = skfmm.distance(masked, dx=res, order=2)
    except ValueError:  # no zero contour inside the mask (a region smaller than the seeds)
        return _field_dijkstra(nav, origin, res, targets)
    D = np.ma.filled(d, np.inf).astype(float) + r0
    D[~nav] = np.inf
    return _apply_near(D, near, res)


def _apply_near(D: np.ndarray, near: np.ndarray, res: float) -> np.ndarray:
    # exact Euclidean values next to the targets, where the field agrees they are close
    # (cells behind a thin obstacle keep their longer marched value)
    m = np.isfinite(near) & np.isfinite(D) & (D < near + 2 * res)
    D[m] = near[m]
    return D


# 16-connected stencil (half of it; the graph is undirected) with the cells each move passes
_STENCIL = [
    ((0, 1), []),
    ((1, 0), []),
    ((1, 1), [(0, 1), (1, 0)]),
    ((1, -1), [(0, -1), (1, 0)]),
    ((1, 2), [(0, 1), (1, 1)]),
    ((2, 1), [(1, 0), (1, 1)]),
    ((1, -2), [(0, -1), (1, -1)]),
    ((2, -1), [(1, 0), (1, -1)]),
]


def _field_dijkstra(nav: np.ndarray, origin, res, targets) -> np.ndarray:
    """Fallback without scikit-fmm: 16-connected Dijkstra (worst-direction error ~2.7%)."""
    ny, nx = nav.shape
    N = ny * nx
    idx = np.arange(N).reshape(ny, nx)
    pad = 2
    P = np.zeros((ny + 2 * pad, nx + 2 * pad), dtype=bool)
    P[pad:-pad, pad:-pad] = nav

    def sh(dr, dc):
        return P[pad + dr : pad + dr + ny, pad + dc : pad + dc + nx]

    rows, cols, wts = [], [], []
    for (dr, dc), via in _STENCIL:
        ok = nav & sh(dr, dc)
        for vr, vc in via:
            ok = ok & sh(vr, vc)
        r, c = np.nonzero(ok)
        rows.append(idx[r, c])
        cols.append(idx[r + dr, c + dc])
        wts.append(np.full(len(r), math.hypot(dr, dc) * res))
    phi, near = _seed(nav.shape, origin, res, targets)
    src = np.nonzero((np.isfinite(near) & nav).ravel())[0]
    rows.append(np.full(len(src), N))
    cols.append(src)
    wts.append(near.ravel()[src] + 1e-12)
    A = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(N + 1, N + 1))
    dist = dijkstra(A.tocsr(), directed=False, indices=N)
    D = dist[:N].reshape(ny, nx)
    D[~nav] = np.inf
    return _apply_near(D, near, res)


_NEIGH8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


class GeodesicField:
    """Geodesic distance (m) from every navigable cell to the nearest of a set of target
    points, inside navigable space.

    Targets outside navigable cells are replaced by the nearest navigable cell centre
    (`targets` holds what was used). `distance` is (ny, nx), inf where unreachable or not
    navigable. method: "auto" (fast marching when scikit-fmm is installed), "fmm" or
    "dijkstra".
    """

    def __init__(self, nav: NavigationMesh, targets_xy: Any, method: str = "auto") -> None:
        t = np.asarray(targets_xy, dtype=float).reshape(-1, 2)
        if len(t) == 0:
            raise RimbenchError("GeodesicField needs at least one target point")
        if not np.all(np.isfinite(t)):
            raise RimbenchError(f"GeodesicField targets must be finite, got {targets_xy!r}")
        ok = np.atleast_1d(nav.is_navigable(t))
        if not ok.all():
            t = t.copy()
            t[~ok] = nav.snap(t[~ok])
        if method == "auto":
            method = "fmm" if skfmm is not None else "dijkstra"
        if method == "fmm" and skfmm is None:
            raise RimbenchError("method='fmm' needs scikit-fmm (pip install scikit-fmm)")
        if method not in ("fmm", "dijkstra"):
            raise RimbenchError(f"GeodesicField method must be 'auto', 'fmm' or 'dijkstra', got {method!r}")
        self.nav = nav
        self.targets = t
        self.method = method
        g = nav.grid
        fn = _field_fmm if method == "fmm" else _field_dijkstra
        self.distance: np.ndarray = fn(nav.navigable, g.origin, g.resolution, t)

    # ---------------------------------------------------------------------------------
    def _min_euclid(self, p: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(p[:, None, :] - self.targets[None, :, :], axis=-1)
        return d.min(axis=1)

    def distance_at(self, xy: Any) -> float | np.ndarray:
        """Geodesic distance from the exact point(s), metres (inf when unreachable).

        Read from the point's cell with a first-order correction along the field's
        gradient (exact on straight corridors), never below the Euclidean distance to the
        nearest target; the exact Euclidean distance right next to a target. A point in an
        inflated (non-navigable) cell reads its nearest navigable cell plus the offset to
        it; a point whose (nearest) navigable cell is unreachable gets inf.
        """
        p = np.asarray(xy, dtype=float)
        scalar = p.ndim == 1
        p = p.reshape(-1, 2)
        g = self.nav.grid
        D = self.distance
        ny, nx = D.shape
        r, c = g.world_to_cell(p)
        inb = g.in_bounds(r, c)
        r = np.clip(r, 0, ny - 1)
        c = np.clip(c, 0, nx - 1)
        out = np.full(len(p), np.inf)
        d0 = D[r, c]
        own = inb & np.isfinite(d0)
        if own.any():
            rr, cc = r[own], c[own]
            ctr = g.cell_to_world((rr, cc))
            off = p[own] - ctr
            grad = np.zeros((own.sum(), 2))
            for k, (dr, dc) in enumerate(((0, 1), (1, 0))):  # x from columns, y from rows
                rp, cp = np.clip(rr + dr, 0, ny - 1), np.clip(cc + dc, 0, nx - 1)
                rm, cm = np.clip(rr - dr, 0, ny - 1), np.clip(cc - dc, 0, nx - 1)
                fp = D[rp, cp]
                fm = D[rm, cm]
                fp = np.where((rp == rr) & (cp == cc), np.inf, fp)
                fm = np.where((rm == rr) & (cm == cc), np.inf, fm)
                both = np.isfinite(fp) & np.isfinite(fm)
                onlyp = np.isfinite(fp) & ~np.isfinite(fm)
                onlym = np.isfinite(fm) & ~np.isfinite(fp)
                gk = np.zeros(len(rr))
                gk[both] = (fp[both] - fm[both]) / (2 * g.resolution)
                gk[onlyp] = (fp[onlyp] - d0[own][onlyp]) / g.resolution
                gk[onlym] = (d0[own][onlym] - fm[onlym]) / g.resolution
                grad[:, k] = gk
            out[own] = d0[own] + (grad * off).sum(axis=1)
        # points in inflated cells (or outside the grid) belong to the region of their
        # nearest navigable cell: its distance plus the offset (inf if it is unreachable)
        other = ~own & ~(inb & self.nav.navigable[r, c])
        if other.any():
            ir, ic = self.nav._nearest_navigable
            rr, cc = ir[r[other], c[other]], ic[r[other], c[other]]
            ctr = g.cell_to_world((rr, cc))
            out[other] = D[rr, cc] + np.linalg.norm(p[other] - ctr, axis=1)
        fin = np.isfinite(out)
        if fin.any():
            e = self._min_euclid(p[fin])
            v = np.maximum(out[fin], e)
            close = e <= (_EXACT_RADIUS_CELLS - 1.0) * g.resolution
            v[close] = e[close]
            out[fin] = v
        return float(out[0]) if scalar else out

    # ---------------------------------------------------------------------------------
    def shortest_path(self, start_xy: Any) -> np.ndarray:
        """World points (k, 2) from start to the nearest target along navigable cells.

        8-connected steepest descent on the field (no corner cutting), then greedy
        line-of-sight string pulling. Starts at start_xy (at its snapped cell centre when
        start_xy is not navigable) and ends exactly at the target point.
        """
        s = np.asarray(start_xy, dtype=float).reshape(2)
        nav = self.nav
        g = nav.grid
        D = self.distance
        ny, nx = D.shape
        if nav.is_navigable(s):
            r, c = (int(v) for v in g.world_to_cell(s))
            first = s
        else:
            rr, cc = nav.snap_cell(s)
            r, c = int(rr), int(cc)
            first = g.cell_to_world((r, c))
        if not np.isfinite(D[r, c]):
            raise RimbenchError(f"no navigable path from {tuple(s)} to the targets (unreachable)")
        navm = nav.navigable
        cells = [(r, c)]
        for _ in range(ny * nx):
            best, bd = None, D[r, c]
            for dr, dc in _NEIGH8:
                r2, c2 = r + dr, c + dc
                if not (0 <= r2 < ny and 0 <= c2 < nx) or not navm[r2, c2]:
                    continue
                if dr and dc and not (navm[r, c2] and navm[r2, c]):
                    continue  # no cutting corners
                v = D[r2, c2]
                if v < bd:
                    best, bd = (r2, c2), v
            if best is None:
                break
            r, c = best
            cells.append(best)
        end_ctr = g.cell_to_world((r, c))
        ti = int(np.argmin(np.linalg.norm(self.targets - end_ctr, axis=1)))
        target = self.targets[ti]
        # finish in the target's own cell so the last segment stays in navigable cells
        tr, tc = (int(v) for v in g.world_to_cell(target))
        dr, dc = tr - r, tc - c
        if (dr, dc) != (0, 0) and max(abs(dr), abs(dc)) == 1 and navm[tr, tc]:
            if not (dr and dc) or (navm[r, tc] and navm[tr, c]):
                cells.append((tr, tc))
        pts = [first]
        if len(cells) > 1:
            pts.extend(g.cell_to_world(np.array(cells[1:])))
        pts.append(target)
        pts = np.array(pts)
        # drop consecutive duplicates
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12]
        pts = pts[keep]
        if len(pts) == 1:
            return np.array([first, target])
        return _tighten(nav, _string_pull(nav, pts))


def geodesic_distance(nav: NavigationMesh, a_xy: Any, b_xy: Any) -> float:
    """Geodesic distance (m) from point a to point b inside nav (inf when unreachable)."""
    return float(GeodesicField(nav, np.asarray(b_xy, dtype=float).reshape(1, 2)).distance_at(np.asarray(a_xy, float).reshape(2)))
