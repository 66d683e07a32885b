"""Furniture placement in a procedural floor plan (ProcTHOR-style, reference.md section 4).

``place_furniture(plan, seed)`` turns a :class:`~rimbench.scenes.floorplan.FloorPlan` into a
tuple of :class:`PlacedObject` (asset kind / variant / seed + world pose), deterministically.

Per room, in this order:

1. **Wish list** from the priors (``rimbench.scenes.priors``): every kind allowed in the room
   type is drawn with probability ~0.7 (weight 2, "typical") or ~0.22 (weight 1,
   "sometimes"), scaled by ``PlacementConfig.density``; a few per-room essentials are always
   wished for (bathroom: toilet, sink, bathtub or shower, towel; kitchen: counter, sink,
   cabinet or stool; bedroom: bed, chest of drawers; living room: sofa, tv, seating or
   fireplace; dining room: table; gym: gym equipment; office: desk, chair, cabinet).
   ``min_count`` is honoured for typical kinds and essentials, extra copies up to
   ``max_count`` are drawn with a probability that grows with the room's area and density.
2. **Asset groups** (``GROUPS``): bed + 1-2 nightstands flanking its head on the same wall;
   sofa facing a tv (wall tv, or tv on a low sideboard/chest) at 2-3.5 m, snapped to the
   opposite wall when that wall is at the right distance and free-standing otherwise, with a
   coffee table 0.4 m in front and an armchair beside it turned towards the tv/sofa area;
   dining table (free-standing) with 2-7 identical chairs around it facing it; desk (table
   variant 3, on a wall) with an office chair in front facing it (and often a monitor on it).
3. **Single floor objects** by their anchor: ``wall`` (back, the asset's -x side,
   ``wall_gap`` from a wall face, facing the room), ``corner`` (back on one wall, a side
   ``wall_gap`` from the perpendicular wall at a convex corner), ``middle`` (footprint grown
   by ``middle_margin`` inside the room).  Walls are the room's interior outline edges minus
   the openings.  A kitchen sink is first tried right next to a counter.
4. **On-wall objects**: pictures (centre 1.2-1.8 m), wall tvs, towels in bathrooms, on wall
   pieces without openings or door leaves, back touching the wall face.
5. **On-top objects**: cushions on sofas/beds/seating, plants / tvs / monitors / folded
   towels / clothes on tables, counters, cabinets, chests (and beds/chairs for clothes).
   The support's top is a height map made of its parts' bounding boxes: the child's whole
   footprint must lie on covered cells whose heights differ by at most ``flat_tolerance``;
   ``z`` is the highest of them.
6. **Clutter** (category ``None``): ``clutter_per_room`` boxes, lamps, table lamps, bins,
   bookshelves, vases by their priors.

Every candidate is rejection-sampled (``max_tries``) against: the room's interior
(oriented-rectangle containment), ``plan.door_clearance_zones()`` (door gaps both sides and
door leaves), deeper keep-free zones in front of every opening for tall (> ``tall_height``)
furniture, the 3D boxes of all earlier objects of the room (separating-axis test on the
footprints + height intervals; on-wall objects are padded so nothing tall stands in front of
a picture), the ``front_clearance`` zones of wall/corner objects (members of the same group
excepted: the desk chair stands in front of its desk), and finally a raster reachability
check (``cell`` grid, obstacles = outside of the room + door leaves + floor footprints,
inflated by ``robot_radius`` + one cell): every opening of the room must stay connected and
every floor object must keep a robot position within ``front_reach`` of its front side
(any side for free-standing objects); a floor object that breaks this is dropped.

Footprints come from the real asset bounds (``make_asset(kind, variant, seed).bounds``).
Assets are summarised (bounds + part boxes) in a module-level cache keyed by
(kind, variant, seed).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from rimbench.errors import RimbenchError
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.assets import make_asset, num_variants
from rimbench.scenes.exact import dot, norm
from rimbench.scenes.floorplan import FloorPlan, Room
from rimbench.scenes.priors import GROUPS, PRIORS, kinds_for_room, prior

__all__ = [
    "PlacementConfig",
    "PlacedObject",
    "place_furniture",
    "asset_summary",
    "surface_height",
    "object_box",
    "unreachable_objects",
]

_SALT = 0x5EED_F00D  # mixed with the seed so placement draws differ from the floor plan's
PLACEMENT_ROBOT = "tiago_dual"  # the widest shipped embodiment: its radius sizes the reachability check


@dataclass(frozen=True)
class PlacementConfig:
    """Parameters of :func:`place_furniture` (lengths in metres).

    ``density``: scales the chance of optional kinds, extra copies and clutter.
    ``clutter_per_room``: inclusive range of clutter objects drawn per room (before density).
    ``wall_gap``: gap between a wall face and furniture backed onto it (also the side gap in
    corners).  ``max_tries``: rejection-sampling tries per object.
    ``middle_margin``: free-standing objects keep their footprint this far from walls.
    ``member_margin``: the same for group members placed relative to their anchor (chairs).
    ``robot_radius`` (PLACEMENT_ROBOT's embodiment radius) / ``front_reach`` / ``cell``: the
    raster reachability check (a robot centre must get within ``robot_radius + front_reach``
    of every floor object's front).
    ``tall_height`` / ``tall_opening_depth``: furniture taller than ``tall_height`` keeps out
    of a zone ``tall_opening_depth`` deep (0.1 m wider each side) in front of every opening.
    ``wall_object_margin``: on-wall objects keep this far from openings and door leaves.
    ``max_support_height``: nothing is put on top of supports higher than this.
    ``flat_tolerance``: on-top objects need a support surface this flat under them.
    ``picture_center_height``: range of a picture's centre height.
    ``asset_seed_pool``: asset seeds are drawn from ``range(asset_seed_pool)`` (0 = the full
    31-bit range), i.e. every (kind, variant) has a library of that many jittered assets
    (ProcTHOR's library is ~1,600 assets); a small pool lets asset caches (here and in the
    scene builder) hit across houses.
    """

    density: float = 1.0
    clutter_per_room: tuple[int, int] = (0, 2)
    wall_gap: float = 0.05
    max_tries: int = 60
    middle_margin: float = 0.6
    member_margin: float = 0.1
    robot_radius: float = field(default_factory=lambda: get_embodiment(PLACEMENT_ROBOT).radius)
    front_reach: float = 0.5
    cell: float = 0.05
    tall_height: float = 1.0
    tall_opening_depth: float = 1.0
    wall_object_margin: float = 0.1
    max_support_height: float = 1.3
    flat_tolerance: float = 0.025
    picture_center_height: tuple[float, float] = (1.2, 1.8)
    asset_seed_pool: int = 16


@dataclass(frozen=True)
class PlacedObject:
    instance_id: int  # 0..n-1 in placement order
    kind: str  # asset kind (category name or clutter kind)
    category: str | None  # MP3D category or None for clutter
    variant: int
    asset_seed: int  # seed passed to make_asset
    room_id: int
    position: tuple[float, float, float]  # asset frame origin; z = 0 floor, support top, or bottom height (on_wall)
    yaw: float  # asset +x (front) points along (cos yaw, sin yaw)
    support: int | None  # instance_id of the object it stands on (on_top), else None
    group: str | None  # AssetGroup name if placed as part of a group
    footprint: tuple[tuple[float, float], ...]  # 4 world corners of the oriented footprint (CCW)


# ---------------------------------------------------------------------------------------------
# asset summaries


@dataclass(frozen=True, eq=False)
class _Info:
    lo: np.ndarray  # (3,) asset bounds min
    hi: np.ndarray  # (3,) asset bounds max
    boxes: np.ndarray  # (B, 6) part boxes xmin, ymin, zmin, xmax, ymax, zmax

    @property
    def height(self) -> float:
        return float(self.hi[2] - self.lo[2])


_CACHE: OrderedDict = OrderedDict()
_CACHE_MAX = 8192


def asset_summary(kind: str, variant: int, seed: int) -> _Info:
    """Bounds and part boxes of ``make_asset(kind, variant, seed)`` (cached)."""
    key = (kind, int(variant), int(seed))
    info = _CACHE.get(key)
    if info is not None:
        _CACHE.move_to_end(key)
        return info
    a = make_asset(kind, int(variant), int(seed))
    boxes = np.array([np.concatenate([p.mesh.bounds[0], p.mesh.bounds[1]]) for p in a.parts], float)
    b = a.bounds
    info = _Info(lo=np.array(b[0], float), hi=np.array(b[1], float), boxes=boxes)
    _CACHE[key] = info
    if len(_CACHE) > _CACHE_MAX:
        _CACHE.popitem(last=False)
    return info


def surface_height(asset_or_info, points) -> np.ndarray:
    """Height of the top surface of an asset above its floor at asset-frame (x, y) points:
    the highest top of the part bounding boxes covering each point (0 where none does)."""
    if isinstance(asset_or_info, _Info):
        boxes = asset_or_info.boxes
    else:
        boxes = np.array([np.concatenate([p.mesh.bounds[0], p.mesh.bounds[1]]) for p in asset_or_info.parts])
    p = np.asarray(points, float).reshape(-1, 2)
    cov = ((p[:, None, 0] >= boxes[None, :, 0] - 1e-9) & (p[:, None, 0] <= boxes[None, :, 3] + 1e-9)
           & (p[:, None, 1] >= boxes[None, :, 1] - 1e-9) & (p[:, None, 1] <= boxes[None, :, 4] + 1e-9))
    return np.where(cov, boxes[None, :, 5], 0.0).max(axis=1)


def _surface_samples(quad_local: np.ndarray, n: int = 5) -> np.ndarray:
    """n x n points spread over a (support-frame) quad, corners inset by 1 mm."""
    a, b, c, d = quad_local
    u = np.linspace(0.0, 1.0, n)
    uu, vv = np.meshgrid(u, u)
    uu, vv = uu.ravel()[:, None], vv.ravel()[:, None]
    pts = (1 - uu) * (1 - vv) * a + uu * (1 - vv) * b + uu * vv * c + (1 - uu) * vv * d
    centre = quad_local.mean(axis=0)
    return centre + (pts - centre) * (1.0 - 1e-3 / max(1e-3, float(np.abs(pts - centre).max())))


# ---------------------------------------------------------------------------------------------
# 2D geometry


def _quad(lo, hi, x, y, yaw) -> np.ndarray:
    """CCW world corners of the local rectangle [lo, hi] (x, y) posed at (x, y, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    pts = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], float)
    # x c - y s, x s + y c written out: a BLAS product would round differently on other CPUs
    return np.stack([pts[:, 0] * c - pts[:, 1] * s + x, pts[:, 0] * s + pts[:, 1] * c + y], axis=1)


def _aabb(q: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q[:, 0].min()), float(q[:, 1].min()), float(q[:, 0].max()), float(q[:, 1].max()))


def _aabb_overlap(a, b, tol=1e-6) -> bool:
    return a[0] < b[2] - tol and b[0] < a[2] - tol and a[1] < b[3] - tol and b[1] < a[3] - tol


def _sat(a: np.ndarray, b: np.ndarray, tol: float = 1e-6) -> bool:
    """True if convex polygons a and b overlap by more than tol (touching is no overlap)."""
    for poly in (a, b):
        n = len(poly)
        for i in range(n):
            e = poly[(i + 1) % n] - poly[i]
            ln = math.hypot(e[0], e[1])
            if ln < 1e-12:
                continue
            ax = np.array([-e[1], e[0]]) / ln
            pa = dot(a, ax)
            pb = dot(b, ax)
            if pa.max() <= pb.min() + tol or pb.max() <= pa.min() + tol:
                return False
    return True


def _rect_quad(r) -> np.ndarray:
    x0, y0, x1, y1 = r
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _clip_area(poly: np.ndarray, r) -> float:
    """Area of convex polygon poly clipped to the axis-aligned rectangle r."""
    pts = [tuple(p) for p in poly]
    x0, y0, x1, y1 = r
    for axis, bound, keep_ge in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if not pts:
            return 0.0
        out = []
        n = len(pts)
        for i in range(n):
            p, q = pts[i], pts[(i + 1) % n]
            pin = p[axis] >= bound if keep_ge else p[axis] <= bound
            qin = q[axis] >= bound if keep_ge else q[axis] <= bound
            if pin:
                out.append(p)
            if pin != qin:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        pts = out
    if len(pts) < 3:
        return 0.0
    a = 0.0
    for i in range(len(pts)):
        (xa, ya), (xb, yb) = pts[i], pts[(i + 1) % len(pts)]
        a += xa * yb - xb * ya
    return abs(a) / 2


def _inside_rects(q: np.ndarray, rects) -> bool:
    """Convex quad q lies inside the union of disjoint axis-aligned rects."""
    area = _clip_area(q, (-1e9, -1e9, 1e9, 1e9))
    got = 0.0
    qa = _aabb(q)
    for r in rects:
        if _aabb_overlap(qa, r, 0.0):
            got += _clip_area(q, r)
    return got >= area - 1e-7


def _points_in_quad(pts: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Mask of points inside the CCW convex quad q."""
    m = np.ones(len(pts), bool)
    for i in range(4):
        a, b = q[i], q[(i + 1) % 4]
        m &= (b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0]) >= -1e-9
    return m


# ---------------------------------------------------------------------------------------------
# rooms: wall pieces, zones, raster


@dataclass
class _Seg:
    p0: np.ndarray  # start point on the wall face
    d: np.ndarray  # unit direction along the face
    n: np.ndarray  # unit inward normal
    length: float
    c0: bool  # a convex corner (perpendicular wall) at the start
    c1: bool  # ... at the end
    wall: int  # index of the interior outline edge


@dataclass
class _Obj:
    kind: str
    category: str | None
    variant: int
    seed: int
    room: int
    x: float
    y: float
    z: float
    yaw: float
    anchor: str
    info: _Info
    quad: np.ndarray
    col: np.ndarray  # collision quad (padded for on_wall)
    aabb: tuple
    z0: float
    z1: float
    support: int | None = None
    group: str | None = None
    gkey: int | None = None
    front: np.ndarray | None = None
    targets: np.ndarray | None = None
    wall: int | None = None
    id: int = -1


@dataclass
class _RoomState:
    room: Room
    rects: tuple
    poly: np.ndarray
    floor_segs: list
    wall_segs: list
    zones: list  # (quad, aabb)
    tall_zones: list
    origin: np.ndarray
    shape: tuple
    base_free: np.ndarray
    occ: np.ndarray
    seeds: list  # flat index arrays, one per opening that is open in the empty room
    notches: list = field(default_factory=list)  # quads of the bounding box outside the room
    objs: list = field(default_factory=list)
    supports_used: dict = field(default_factory=dict)


def _ccw(poly):
    a = 0.0
    for i in range(len(poly)):
        (xa, ya), (xb, yb) = poly[i], poly[(i + 1) % len(poly)]
        a += xa * yb - xb * ya
    return poly if a > 0 else poly[::-1]


def _subtract(intervals, cuts):
    out = list(intervals)
    for lo, hi in cuts:
        nxt = []
        for a, b in out:
            if hi <= a or lo >= b:
                nxt.append((a, b))
                continue
            if lo > a:
                nxt.append((a, lo))
            if hi < b:
                nxt.append((hi, b))
        out = nxt
    return out


def _cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _room_segments(poly: np.ndarray, cuts_per_edge, min_len: float = 0.2):
    segs = []
    n = len(poly)
    dirs = []
    for i in range(n):
        e = poly[(i + 1) % n] - poly[i]
        dirs.append(e / norm(e))
    for i in range(n):
        p0 = poly[i]
        d = dirs[i]
        ln = float(norm(poly[(i + 1) % n] - p0))
        nrm = np.array([-d[1], d[0]])
        conv0 = _cross2(dirs[i - 1], d) > 0
        conv1 = _cross2(d, dirs[(i + 1) % n]) > 0
        pieces = _subtract([(0.0, ln)], sorted(cuts_per_edge[i]))
        for a, b in pieces:
            if b - a < min_len:
                continue
            segs.append(_Seg(p0=p0 + d * a, d=d, n=nrm, length=b - a, c0=conv0 and a < 1e-9,
                             c1=conv1 and b > ln - 1e-9, wall=i))
    return segs


def _edge_cuts(plan: FloorPlan, room: Room, poly: np.ndarray, margin: float, leaves: bool):
    """Along-edge intervals of the openings (grown by margin) on each interior edge."""
    h = plan.wall_thickness / 2
    n = len(poly)
    cuts = [[] for _ in range(n)]
    for i in range(n):
        p0, p1 = poly[i], poly[(i + 1) % n]
        d = (p1 - p0) / norm(p1 - p0)
        nrm = np.array([-d[1], d[0]])
        ln = float(norm(p1 - p0))
        horiz = abs(d[1]) < 1e-9
        for o in plan.openings:
            if room.room_id not in o.rooms or (o.axis == "x") != horiz:
                continue
            c = np.array(o.center, float)
            if abs(float(dot(c - p0, nrm)) + h) > 1e-4:  # its centre line is h behind this face
                continue
            s0 = float(dot(c - p0, d)) - o.width / 2
            if s0 + o.width < 0 or s0 > ln:
                continue
            cuts[i].append((s0 - margin, s0 + o.width + margin))
        if leaves:
            for o in plan.openings:
                if o.leaf_center is None or o.leaf_room != room.room_id:
                    continue
                (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
                lq = _rect_quad((lx - hx, ly - hy, lx + hx, ly + hy))
                dist = dot(lq - p0, nrm)
                if dist.min() > 0.15 or dist.max() < -1e-6:
                    continue
                along = dot(lq - p0, d)
                if along.max() < 0 or along.min() > ln:
                    continue
                cuts[i].append((float(along.min()) - margin, float(along.max()) + margin))
    return cuts


def _fill(mask: np.ndarray, quad: np.ndarray, origin: np.ndarray, cell: float, val: int = 1) -> None:
    pts = ((quad - origin) / cell - 0.5) * 16.0
    cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), int(val), lineType=cv2.LINE_8, shift=4)


def _cells_in(quad: np.ndarray, rs: _RoomState, cell: float) -> np.ndarray:
    """Flat indices of grid cells whose centres lie inside quad."""
    ny, nx = rs.shape
    x0, y0, x1, y1 = _aabb(quad)
    c0 = max(0, int(math.floor((x0 - rs.origin[0]) / cell)))
    c1 = min(nx - 1, int(math.ceil((x1 - rs.origin[0]) / cell)))
    r0 = max(0, int(math.floor((y0 - rs.origin[1]) / cell)))
    r1 = min(ny - 1, int(math.ceil((y1 - rs.origin[1]) / cell)))
    if c1 < c0 or r1 < r0:
        return np.zeros(0, np.int64)
    cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
    cc, rr = cc.ravel(), rr.ravel()
    pts = np.stack([rs.origin[0] + (cc + 0.5) * cell, rs.origin[1] + (rr + 0.5) * cell], axis=1)
    m = _points_in_quad(pts, quad)
    return (rr[m] * nx + cc[m]).astype(np.int64)


def _room_state(plan: FloorPlan, room: Room, zones_all, cfg: PlacementConfig) -> _RoomState:
    t = plan.wall_thickness
    poly = np.array(_ccw(list(room.interior_polygon(t))), float)
    rects = room.interior_rects(t)
    floor_cuts = _edge_cuts(plan, room, poly, 0.0, leaves=False)
    wall_cuts = _edge_cuts(plan, room, poly, cfg.wall_object_margin, leaves=True)
    floor_segs = _room_segments(poly, floor_cuts)
    wall_segs = _room_segments(poly, wall_cuts)
    (bx0, by0), (bx1, by1) = room.bounds
    zones = []
    for (zx0, zy0), (zx1, zy1) in zones_all:
        r = (zx0, zy0, zx1, zy1)
        if _aabb_overlap(r, (bx0, by0, bx1, by1), 0.0):
            zones.append((_rect_quad(r), r))
    tall = []
    h = t / 2
    for o in plan.openings:
        if room.room_id not in o.rooms:
            continue
        a, b = o.interval
        c = o.center[1] if o.axis == "x" else o.center[0]
        dd = cfg.tall_opening_depth
        for lo, hi in ((c - h - dd, c - h), (c + h, c + h + dd)):
            r = (a - 0.1, lo, b + 0.1, hi) if o.axis == "x" else (lo, a - 0.1, hi, b + 0.1)
            tall.append((_rect_quad(r), r))
    cell = cfg.cell
    pad = 0.8
    origin = np.array([bx0 - pad, by0 - pad])
    nx = int(math.ceil((bx1 - bx0 + 2 * pad) / cell))
    ny = int(math.ceil((by1 - by0 + 2 * pad) / cell))
    free = np.zeros((ny, nx), np.uint8)
    for r in rects:
        _fill(free, _rect_quad(r), origin, cell)
    seeds_quads = []
    for o in plan.openings:
        if room.room_id not in o.rooms:
            continue
        a, b = o.interval
        c = o.center[1] if o.axis == "x" else o.center[0]
        # which side of the centre line is this room?
        mid = np.array(o.center, float)
        side = 1.0
        probe = mid + (np.array([0.0, 1.0]) if o.axis == "x" else np.array([1.0, 0.0])) * (h + 0.05)
        if not room.contains(float(probe[0]), float(probe[1])):
            side = -1.0
        # free passage through the gap and a little into the next room; seeds in the wall band
        far = c - side * (h + 0.3)
        band = (c - side * h, c + side * h)
        inner = c + side * h
        if o.axis == "x":
            gq = _rect_quad((a, min(far, inner), b, max(far, inner)))
            sq = _rect_quad((a, min(band), b, max(band)))
        else:
            gq = _rect_quad((min(far, inner), a, max(far, inner), b))
            sq = _rect_quad((min(band), a, max(band), b))
        _fill(free, gq, origin, cell)
        seeds_quads.append(sq)
    for o in plan.openings:
        if o.leaf_center is not None and o.leaf_room == room.room_id:
            (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
            _fill(free, _rect_quad((lx - hx, ly - hy, lx + hx, ly + hy)), origin, cell, 0)
    rs = _RoomState(room=room, rects=rects, poly=poly, floor_segs=floor_segs, wall_segs=wall_segs,
                    zones=zones, tall_zones=tall, origin=origin, shape=(ny, nx), base_free=free.astype(bool),
                    occ=np.zeros((ny, nx), np.uint8), seeds=[])
    seeds = [_cells_in(q, rs, cell) for q in seeds_quads]
    ix0, iy0 = min(r[0] for r in rects), min(r[1] for r in rects)
    ix1, iy1 = max(r[2] for r in rects), max(r[3] for r in rects)
    for r in rects:  # x-slabs: what of [iy0, iy1] a slab does not cover is outside the room
        for a, b in _subtract([(iy0, iy1)], [(r[1], r[3])]):
            if b - a > 1e-6:
                rs.notches.append(_rect_quad((r[0], a, r[2], b)))
    big = 100.0
    rs.notches += [_rect_quad((ix0 - big, iy0 - big, ix0, iy1 + big)), _rect_quad((ix1, iy0 - big, ix1 + big, iy1 + big)),
                   _rect_quad((ix0, iy0 - big, ix1, iy0)), _rect_quad((ix0, iy1, ix1, iy1 + big))]
    labels, ok = _labels(rs, rs.occ, cfg)
    # keep the openings that are reachable from each other in the empty room
    ref = _ref_label(labels, seeds)
    rs.seeds = [s for s in seeds if ref and np.any(labels.flat[s] == ref)]
    return rs


def _labels(rs: _RoomState, occ: np.ndarray, cfg: PlacementConfig):
    free = rs.base_free & (occ == 0)
    dist = ndimage.distance_transform_edt(free) * cfg.cell
    ok = dist > cfg.robot_radius + cfg.cell
    labels, _ = ndimage.label(ok)
    return labels, ok


def _ref_label(labels: np.ndarray, seeds) -> int:
    for s in seeds:
        v = labels.flat[s]
        v = v[v > 0]
        if len(v):
            return int(np.bincount(v).argmax())
    if not seeds:
        cnt = np.bincount(labels.ravel())
        if len(cnt) > 1:
            cnt[0] = 0
            return int(cnt.argmax())
    return 0


# ---------------------------------------------------------------------------------------------
# room programmes (what to place)

_ESSENTIALS = {
    "bathroom": (("toilet",), ("sink",), ("bathtub", "shower"), ("towel",)),
    "kitchen": (("counter",), ("sink",), ("cabinet", "stool")),
    "bedroom": (("bed",), ("chest_of_drawers",)),
    "living_room": (("sofa",), ("tv_monitor",), ("seating", "fireplace")),
    "dining_room": (("table",),),
    "gym": (("gym_equipment",),),
    "office": (("table",), ("chair",), ("cabinet",)),
    "corridor": (),
}

# variants of single (non-group) objects per room type ("*" = any room); repeated = weighted
_SINGLE_VARIANTS = {
    "table": {"*": (0, 1, 2)},
    "chest_of_drawers": {"bedroom": (0, 1), "*": (0, 1, 2)},
    "seating": {"corridor": (1,), "living_room": (0, 0, 2, 3), "bedroom": (0, 2, 3, 1), "*": (0, 1, 2, 3)},
    "tv_monitor": {"office": (2,), "gym": (1,), "*": (1, 1, 0)},
    "sink": {"kitchen": (1,), "*": (0, 1, 2)},
    "counter": {"dining_room": (0,), "*": (0, 0, 2)},
    "towel": {"kitchen": (2, 0), "gym": (0, 1), "*": (0, 1, 0, 1, 2)},
    "cushion": {"*": (0, 1, 2, 0, 1, 2, 3)},
    "clothes": {"corridor": (1,), "bedroom": (0, 2, 1), "*": (0, 2)},
    "plant": {"*": (0, 1, 2, 3)},
}

# on-top supports actually used (bathtub tops are hollow, so no towels on them)
_ON = {
    "towel": ("counter", "cabinet"),
    "tv_monitor": ("table", "cabinet", "chest_of_drawers"),
    "clothes": ("bed", "chair", "seating", "sofa", "chest_of_drawers"),
    "vase": ("table", "counter", "cabinet", "chest_of_drawers"),
    "box": ("table", "cabinet", "chest_of_drawers"),
}
# an on-top variant without a support falls back to this floor/on_wall variant (None = drop)
_FALLBACK = {"tv_monitor": 1, "towel": 0, "plant": 0, "cushion": None, "clothes": None}


@dataclass
class _Wish:
    kind: str
    variant: int
    essential: bool = False
    support: int | None = None  # forced support object id (e.g. monitor on its desk)
    support_kinds: tuple = ()


def _group(name):
    return next(g for g in GROUPS if g.name == name)


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


def _anchor(kind, variant):
    return prior(kind).anchor_for(variant)


def _any_side(kind: str, variant: int, group: str | None) -> bool:
    """Whether reaching any side of a floor object counts (free-standing things: tables,
    chairs, stools, the lounge's armchair and coffee table), else its front (+x) side."""
    if kind == "sofa":
        return False
    return _anchor(kind, variant) == "middle" or kind in ("chair", "table") or (group == "tv_lounge" and kind == "seating")


def _target_quads(kind, variant, group, info: "_Info", x, y, yaw, cfg: "PlacementConfig"):
    lo, hi = info.lo, info.hi
    reach = cfg.robot_radius + cfg.front_reach
    quads = [_quad((hi[0], lo[1]), (hi[0] + reach, hi[1]), x, y, yaw)]
    if _any_side(kind, variant, group):
        quads += [_quad((lo[0] - reach, lo[1]), (lo[0], hi[1]), x, y, yaw),
                  _quad((lo[0], hi[1]), (hi[0], hi[1] + reach), x, y, yaw),
                  _quad((lo[0], lo[1] - reach), (hi[0], lo[1]), x, y, yaw)]
    return quads


# ---------------------------------------------------------------------------------------------
# the placer


class _Placer:
    """Places one object at a time: poses (against a wall, in a corner, free-standing, on top
    of a support), the checks a candidate must pass, and the commit into its room."""

    def __init__(self, plan: FloorPlan, seed: int, cfg: PlacementConfig):
        self.plan = plan
        self.cfg = cfg
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SALT]))
        self.objs: list[_Obj] = []
        self._slot_key = None
        self._slots = None

    # -- assets and poses ------------------------------------------------------------------
    def new_seed(self) -> int:
        pool = int(self.cfg.asset_seed_pool)
        return int(self.rng.integers(0, pool if pool > 0 else 2**31 - 1))

    def make(self, kind, variant, seed, room, x, y, z, yaw, anchor, group=None, gkey=None, support=None):
        info = asset_summary(kind, variant, seed)
        lo, hi = info.lo, info.hi
        quad = _quad(lo, hi, x, y, yaw)
        if anchor == "on_wall":
            col = _quad((lo[0], lo[1] - 0.05), (hi[0] + 0.15, hi[1] + 0.05), x, y, yaw)
            z0, z1 = z - 0.05, z + info.height + 0.05
        else:
            col = quad
            z0, z1 = z, z + info.height
        fc = prior(kind).front_clearance
        front = None
        if anchor in ("wall", "corner") and fc > 0:
            front = _quad((hi[0], lo[1]), (hi[0] + fc, hi[1]), x, y, yaw)
        return _Obj(kind=kind, category=prior(kind).category, variant=int(variant), seed=int(seed), room=room,
                    x=float(x), y=float(y), z=float(z), yaw=float(yaw), anchor=anchor, info=info, quad=quad,
                    col=col, aabb=_aabb(col), z0=z0, z1=z1, support=support, group=group, gkey=gkey,
                    front=front)

    @staticmethod
    def _yaw_of(v):
        return math.atan2(v[1], v[0])

    def _against(self, seg: _Seg, info: _Info, yaw: float, gap: float, mode: str, value: float):
        """Origin putting the rotated footprint's back gap off the face, positioned along."""
        q = _quad(info.lo, info.hi, 0.0, 0.0, yaw)
        pn = dot(q, seg.n)
        pd = dot(q, seg.d)
        base = seg.p0 + seg.n * (gap - pn.min())
        if mode == "centre":
            s = value - (pd.min() + pd.max()) / 2
        elif mode == "start":
            s = value - pd.min()
        else:
            s = value - pd.max()
        p = base + seg.d * s
        return float(p[0]), float(p[1])

    def _width_along(self, info, yaw, seg):
        q = _quad(info.lo, info.hi, 0.0, 0.0, yaw)
        pd = dot(q, seg.d)
        return float(pd.max() - pd.min())

    def _tall(self, kind: str, info: _Info) -> bool:
        """Tall furniture keeps out of the zones in front of openings (chairs' thin backs and
        beds' headboards, which stand against a wall, don't count)."""
        return info.height > self.cfg.tall_height and kind not in ("chair", "bed")

    def _obstacles(self, rs: _RoomState, tall: bool, gkey=None):
        """(quad, keeps the candidate's front zone free too) of everything a wall object's
        footprint must avoid."""
        obs = [(q, False) for q, _ in rs.zones] + [(q, False) for q in rs.notches]
        if tall:
            obs += [(q, False) for q, _ in rs.tall_zones]
        for o in rs.objs:
            if o.anchor in ("on_wall", "on_top"):
                continue
            same = gkey is not None and o.gkey == gkey
            obs.append((o.quad, not same))
            if o.front is not None and not same:
                obs.append((o.front, False))
        return obs

    def wall_pose(self, rs: _RoomState, info: _Info, extra: float = 0.0, segs=None, gap=None,
                  kind: str | None = None, gkey=None):
        """Random pose with the back on a wall piece, sampled among the positions along the
        pieces that no door zone / earlier footprint / front zone blocks (for ``kind``;
        None = don't look at obstacles).  None if there is no such position."""
        gap = self.cfg.wall_gap if gap is None else gap
        segs = rs.floor_segs if segs is None else segs
        key = (info.lo.tobytes(), info.hi.tobytes(), extra, id(segs), gap, kind, gkey, len(rs.objs), id(rs))
        if self._slot_key != key:
            self._slot_key = key
            self._slots = self._wall_slots(rs, info, extra, segs, gap, kind, gkey)
        cands = self._slots
        if not cands:
            return None
        wts = np.array([c[2][1] - c[2][0] + 0.02 for c in cands])
        s, yaw, iv = cands[int(self.rng.choice(len(cands), p=wts / wts.sum()))]
        u = float(self.rng.uniform(iv[0], iv[1]))
        x, y = self._against(s, info, yaw, gap, "centre", u)
        return x, y, yaw, s, u

    def _wall_slots(self, rs, info, extra, segs, gap, kind, gkey):
        obs = None
        if kind is not None:
            obs = self._obstacles(rs, self._tall(kind, info), gkey)
            fc = prior(kind).front_clearance
            obs_q = np.array([q for q, _ in obs], float).reshape(-1, 4, 2)
            obs_f = np.array([f for _, f in obs], bool)
        cands = []
        for s in segs:
            yaw = self._yaw_of(s.n)
            q0 = _quad(info.lo, info.hi, 0.0, 0.0, yaw)
            w = float(np.ptp(dot(q0, s.d))) + extra
            if s.length < w + 1e-6:
                continue
            free = [(w / 2, s.length - w / 2)]
            if obs:
                depth = float(np.ptp(dot(q0, s.n)))
                rel = obs_q - s.p0
                pn = dot(rel, s.n)
                pd = dot(rel, s.d)
                reach = gap + depth + np.where(obs_f, fc, 0.0)
                hit = (pn.max(axis=1) > 1e-6) & (pn.min(axis=1) < reach - 1e-6)
                cuts = [(float(a) - w / 2, float(b) + w / 2) for a, b in zip(pd.min(axis=1)[hit], pd.max(axis=1)[hit])]
                free = [iv for iv in _subtract(free, sorted(cuts)) if iv[1] - iv[0] > 1e-6]
            for iv in free:
                cands.append((s, yaw, iv))
        return cands

    def corner_poses(self, rs: _RoomState, info: _Info, side: str | None = None):
        """Pose with the back on a wall and a side wall_gap from the perpendicular wall.
        side: "+y" forces the asset's +y side against the perpendicular wall."""
        g = self.cfg.wall_gap
        cands = []
        for s in rs.floor_segs:
            yaw = self._yaw_of(s.n)
            w = self._width_along(info, yaw, s)
            if s.length < w + g:
                continue
            ydir = np.array([-math.sin(yaw), math.cos(yaw)])
            plus_y_at_start = float(dot(ydir, s.d)) < 0
            for end, ok in (("start", s.c0), ("end", s.c1)):
                if not ok:
                    continue
                if side == "+y" and plus_y_at_start != (end == "start"):
                    continue
                cands.append((s, yaw, end))
        out = []
        for s, yaw, end in cands:
            value = g if end == "start" else s.length - g
            x, y = self._against(s, info, yaw, g, end, value)
            out.append((x, y, yaw))
        return [out[i] for i in self.rng.permutation(len(out))]

    def middle_pose(self, rs: _RoomState, info: _Info, yaw_mode: str = "axis", margin: float = 0.0):
        """Random free-standing pose whose footprint (grown by margin) fits one interior rect."""
        if yaw_mode == "any":
            yaw = float(self.rng.uniform(-math.pi, math.pi))
        else:
            yaw = (math.pi / 2) * float(self.rng.integers(4))
        q = _quad(info.lo - margin, info.hi + margin, 0.0, 0.0, yaw)
        bx0, by0, bx1, by1 = _aabb(q)
        fits = [(r, (r[0] - bx0, r[1] - by0, r[2] - bx1, r[3] - by1)) for r in rs.rects]
        fits = [f for f in fits if f[1][2] >= f[1][0] and f[1][3] >= f[1][1]]
        if not fits:
            # the other axis-aligned orientation may fit
            yaw += math.pi / 2
            q = _quad(info.lo - margin, info.hi + margin, 0.0, 0.0, yaw)
            bx0, by0, bx1, by1 = _aabb(q)
            fits = [(r, (r[0] - bx0, r[1] - by0, r[2] - bx1, r[3] - by1)) for r in rs.rects]
            fits = [f for f in fits if f[1][2] >= f[1][0] and f[1][3] >= f[1][1]]
            if not fits:
                return None
        wts = np.array([(f[1][2] - f[1][0] + 0.05) * (f[1][3] - f[1][1] + 0.05) for f in fits])
        _, (x0, y0, x1, y1) = fits[int(self.rng.choice(len(fits), p=wts / wts.sum()))]
        return float(self.rng.uniform(x0, x1)), float(self.rng.uniform(y0, y1)), yaw

    # -- checks --------------------------------------------------------------------------
    def _hits(self, rs: _RoomState, cand: _Obj, skip=()) -> bool:
        for o in rs.objs:
            if o.id in skip:
                continue
            if not _aabb_overlap(o.aabb, cand.aabb):
                continue
            if o.z1 <= cand.z0 + 1e-6 or cand.z1 <= o.z0 + 1e-6:
                continue
            if _sat(o.col, cand.col):
                return True
        return False

    def targets(self, rs: _RoomState, o: _Obj) -> np.ndarray:
        quads = _target_quads(o.kind, o.variant, o.group, o.info, o.x, o.y, o.yaw, self.cfg)
        return np.unique(np.concatenate([_cells_in(q, rs, self.cfg.cell) for q in quads]))

    def _reach_ok(self, rs: _RoomState, cand: _Obj) -> bool:
        occ = rs.occ.copy()
        _fill(occ, cand.quad, rs.origin, self.cfg.cell)
        labels, _ = _labels(rs, occ, self.cfg)
        ref = _ref_label(labels, rs.seeds)
        if ref == 0:
            return False
        for s in rs.seeds:
            if not np.any(labels.flat[s] == ref):
                return False
        for o in rs.objs + [cand]:
            if o.targets is None:
                continue
            if not np.any(labels.flat[o.targets] == ref):
                return False
        return True

    def floor_ok(self, rs: _RoomState, cand: _Obj, margin: float = 0.0) -> bool:
        if margin > 0:
            lo, hi = cand.info.lo, cand.info.hi
            grown = _quad((lo[0] - margin, lo[1] - margin), (hi[0] + margin, hi[1] + margin), cand.x, cand.y, cand.yaw)
            if not _inside_rects(grown, rs.rects):
                return False
        if not _inside_rects(cand.quad, rs.rects):
            return False
        for q, r in rs.zones:
            if _aabb_overlap(cand.aabb, r) and _sat(cand.quad, q):
                return False
        if self._tall(cand.kind, cand.info):
            for q, r in rs.tall_zones:
                if _aabb_overlap(cand.aabb, r) and _sat(cand.quad, q):
                    return False
        if self._hits(rs, cand):
            return False
        for o in rs.objs:
            if o.anchor in ("on_wall", "on_top"):
                continue
            same = cand.gkey is not None and o.gkey == cand.gkey
            if same:
                continue
            if o.front is not None and _sat(o.front, cand.quad):
                return False
            if cand.front is not None and _sat(cand.front, o.quad):
                return False
        cand.targets = self.targets(rs, cand)
        if not self._reach_ok(rs, cand):
            cand.targets = None
            return False
        return True

    def commit(self, rs: _RoomState, o: _Obj) -> _Obj:
        o.id = len(self.objs)
        self.objs.append(o)
        rs.objs.append(o)
        if o.anchor not in ("on_wall", "on_top"):
            _fill(rs.occ, o.quad, rs.origin, self.cfg.cell)
        return o

    # -- generic single placement -----------------------------------------------------------
    def place_floor(self, rs: _RoomState, kind: str, variant: int, seed: int | None = None, anchor=None,
                    group=None, gkey=None, tries=None, near=None) -> _Obj | None:
        seed = self.new_seed() if seed is None else seed
        anchor = anchor or _anchor(kind, variant)
        info = asset_summary(kind, variant, seed)
        tries = self.cfg.max_tries if tries is None else tries
        rid = rs.room.room_id
        if near is not None:  # try right next to an object standing on a wall (sink by the counter)
            for pose in self._beside_poses(rs, info, near):
                x, y, yaw = pose
                cand = self.make(kind, variant, seed, rid, x, y, 0.0, yaw, "wall", group, gkey)
                if self.floor_ok(rs, cand):
                    return self.commit(rs, cand)
        if anchor == "corner":
            side = "+y" if (kind == "counter" and variant == 2) else None
            for x, y, yaw in self.corner_poses(rs, info, side)[:tries]:
                cand = self.make(kind, variant, seed, rid, x, y, 0.0, yaw, anchor, group, gkey)
                if self.floor_ok(rs, cand):
                    return self.commit(rs, cand)
            return None
        for _ in range(tries):
            if anchor == "wall":
                p = self.wall_pose(rs, info, kind=kind, gkey=gkey)
                if p is None:
                    return None
                x, y, yaw = p[:3]
                margin = 0.0
            else:
                yaw_mode = "any" if kind in ("stool", "cushion", "plant", "vase", "box", "lamp", "seating") else "axis"
                margin = self.cfg.middle_margin
                p = self.middle_pose(rs, info, yaw_mode, margin)
                if p is None:
                    return None
                x, y, yaw = p
            cand = self.make(kind, variant, seed, rid, x, y, 0.0, yaw, anchor, group, gkey)
            if self.floor_ok(rs, cand, margin):
                return self.commit(rs, cand)
        return None

    def _beside_poses(self, rs, info, near: _Obj):
        out = []
        for s in rs.floor_segs:
            yaw = self._yaw_of(s.n)
            if abs(math.remainder(yaw - near.yaw, 2 * math.pi)) > 1e-6:
                continue
            pd = dot(near.quad - s.p0, s.d)
            pn = dot(near.quad - s.p0, s.n)
            if pn.min() > self.cfg.wall_gap + 0.01 or pd.max() < 0 or pd.min() > s.length:
                continue
            w = self._width_along(info, yaw, s)
            for value, mode in ((pd.max() + 0.02, "start"), (pd.min() - 0.02, "end")):
                lo_ = value if mode == "start" else value - w
                if lo_ < -1e-9 or lo_ + w > s.length + 1e-9:
                    continue
                x, y = self._against(s, info, yaw, self.cfg.wall_gap, mode, value)
                out.append((x, y, yaw))
        order = self.rng.permutation(len(out))
        return [out[i] for i in order]

    def place_on_wall(self, rs: _RoomState, kind: str, variant: int, zrange=None, seed=None,
                      group=None, gkey=None, tries=None, seg_u=None) -> _Obj | None:
        seed = self.new_seed() if seed is None else seed
        info = asset_summary(kind, variant, seed)
        H = info.height
        pr = prior(kind)
        if zrange is None:
            if kind == "picture":
                lo_c, hi_c = self.cfg.picture_center_height
                wl, wh = pr.wall_height or (1.1, 1.6)
                zlo, zhi = max(lo_c - H / 2, wl), min(hi_c - H / 2, wh + 0.2)
                if zhi < zlo:
                    zlo = zhi = lo_c - H / 2
            else:
                zlo, zhi = pr.wall_height or (1.0, 1.5)
        else:
            zlo, zhi = zrange
        zhi = min(zhi, self.plan.wall_height - 0.1 - H)
        if zhi < zlo:
            return None
        rid = rs.room.room_id
        tries = self.cfg.max_tries if tries is None else tries
        for _ in range(tries):
            z = float(self.rng.uniform(zlo, zhi))
            if seg_u is not None:
                s, u = seg_u
                yaw = self._yaw_of(s.n)
                w = self._width_along(info, yaw, s)
                if u - w / 2 < -1e-9 or u + w / 2 > s.length + 1e-9:
                    return None
                x, y = self._against(s, info, yaw, 0.0, "centre", u)
            else:
                p = self.wall_pose(rs, info, segs=rs.wall_segs, gap=0.0)
                if p is None:
                    return None
                x, y, yaw, s, _ = p
            cand = self.make(kind, variant, seed, rid, x, y, z, yaw, "on_wall", group, gkey)
            cand.wall = s.wall
            if not self._hits(rs, cand):
                return self.commit(rs, cand)
            if seg_u is not None and _ > 8:
                return None
        return None

    def place_on_top(self, rs: _RoomState, kind: str, variant: int, support_kinds=(), support_id=None,
                     seed=None, tries=None) -> _Obj | None:
        seed = self.new_seed() if seed is None else seed
        info = asset_summary(kind, variant, seed)
        if support_id is not None:
            sups = [o for o in rs.objs if o.id == support_id]
        else:
            sups = [o for o in rs.objs if o.kind in support_kinds and o.anchor != "on_top" and o.anchor != "on_wall"
                    and o.info.height <= self.cfg.max_support_height]
        if not sups:
            return None
        size = info.hi - info.lo
        ctr = (info.lo[:2] + info.hi[:2]) / 2
        tries = self.cfg.max_tries if tries is None else tries
        for _ in range(tries):
            sup = sups[int(self.rng.integers(len(sups)))]
            slo, shi = sup.info.lo, sup.info.hi
            if kind in ("cushion", "tv_monitor"):
                rel = 0.0  # cushions lean at the back, screens face where the support faces
            else:
                rel = float(self.rng.integers(4)) * math.pi / 2
            if kind != "tv_monitor":
                rel += float(self.rng.uniform(-0.25, 0.25))
            half = np.array([0.5 * (abs(math.cos(rel)) * size[0] + abs(math.sin(rel)) * size[1]),
                             0.5 * (abs(math.sin(rel)) * size[0] + abs(math.cos(rel)) * size[1])])
            lx0, lx1 = slo[0] + half[0], shi[0] - half[0]
            ly0, ly1 = slo[1] + half[1], shi[1] - half[1]
            if lx1 < lx0 or ly1 < ly0:
                continue
            lx = float(self.rng.uniform(lx0, lx1))
            ly = float(self.rng.uniform(ly0, ly1))
            if kind == "cushion" and sup.kind in ("sofa", "seating"):
                lx = float(self.rng.uniform(lx0, lx0 + 0.35 * (lx1 - lx0)))
            if kind == "tv_monitor":
                lx = float(self.rng.uniform(lx0, lx0 + 0.3 * (lx1 - lx0)))
            # child footprint in the support frame, centred at (lx, ly)
            ql = _quad(info.lo, info.hi, 0.0, 0.0, rel)
            ql = ql - ql.mean(axis=0) + np.array([lx, ly])
            hts = surface_height(sup.info, _surface_samples(ql))
            if hts.min() < 0.05 or hts.max() - hts.min() > self.cfg.flat_tolerance:
                continue
            zl = float(hts.max())
            # origin of the child in the support frame
            c, s_ = math.cos(rel), math.sin(rel)
            off = np.array([c * ctr[0] - s_ * ctr[1], s_ * ctr[0] + c * ctr[1]])
            o_l = np.array([lx, ly]) - off
            cs, sn = math.cos(sup.yaw), math.sin(sup.yaw)
            wx = sup.x + cs * o_l[0] - sn * o_l[1]
            wy = sup.y + sn * o_l[0] + cs * o_l[1]
            cand = self.make(kind, variant, seed, rs.room.room_id, wx, wy, sup.z + zl, sup.yaw + rel, "on_top",
                             support=sup.id)
            if cand.z1 > self.plan.wall_height - 0.05:
                continue
            if not _inside_rects_quad(cand.quad, sup.quad):
                continue
            if self._hits(rs, cand, skip=(sup.id,)):
                continue
            return self.commit(rs, cand)
        return None


    def uncommit(self, rs: _RoomState, o: _Obj) -> None:
        """Take back the last committed object (its floor cells too)."""
        assert self.objs[-1] is o and rs.objs[-1] is o
        self.objs.pop()
        rs.objs.pop()
        rs.occ[:] = 0
        for p in rs.objs:
            if p.anchor not in ("on_wall", "on_top"):
                _fill(rs.occ, p.quad, rs.origin, self.cfg.cell)
        o.id = -1


def _distance_to_wall(poly: np.ndarray, q: np.ndarray, n: np.ndarray) -> float:
    """Distance from q along the axis-aligned direction n to the room outline (inf if none)."""
    best = math.inf
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        if abs(float(dot(b - a, n))) > 1e-9:
            continue  # parallel to the ray
        t = float(dot(a - q, n))
        if t <= 1e-6:
            continue
        lat = np.array([-n[1], n[0]])
        la, lb, lq = float(dot(a, lat)), float(dot(b, lat)), float(dot(q, lat))
        if min(la, lb) - 1e-9 <= lq <= max(la, lb) + 1e-9:
            best = min(best, t)
    return best


def _to_world(anchor: _Obj, yaw: float, local_x: float, local_y: float) -> tuple[float, float]:
    """A point given in a frame at the anchor object's origin turned by yaw, in world x, y."""
    cs, sn = math.cos(yaw), math.sin(yaw)
    return anchor.x + cs * local_x - sn * local_y, anchor.y + sn * local_x + cs * local_y


@dataclass
class _Lounge:
    """The assets of one tv lounge: a sofa facing a wall tv, or a tv on a stand."""
    group_key: int
    sofa_variant: int
    sofa_seed: int
    sofa_info: _Info
    wall_tv: bool
    tv_seed: int
    tv_info: _Info
    stand: tuple[str, int] | None = None    # (kind, variant) of the furniture under the tv
    stand_seed: int | None = None
    stand_info: _Info | None = None

    @property
    def unit_info(self) -> _Info:
        """What stands against the wall the sofa faces."""
        return self.tv_info if self.wall_tv else self.stand_info


def _variant_choices(kind: str, room_type: str) -> tuple[int, ...]:
    """The variants a single object of this kind is drawn from in this room type."""
    by_room = _SINGLE_VARIANTS.get(kind, {})
    return by_room.get(room_type, by_room.get("*", tuple(range(num_variants(kind)))))


# ---------------------------------------------------------------------------------------------
# room recipes: what goes into a room, as groups and single objects


class _Furnisher:
    """Furnishes every room of a plan with a `_Placer`, recipe by recipe.

    All random draws come from the placer's one stream, in a fixed order: any change to the
    order of draws (even one whose value goes unused) changes every house after it."""

    def __init__(self, plan: FloorPlan, seed: int, cfg: PlacementConfig):
        self.placer = _Placer(plan, seed, cfg)
        self.cfg, self.rng = cfg, self.placer.rng
        self.group_count = 0
        zones = plan.door_clearance_zones()
        self.rooms = [_room_state(plan, r, zones, cfg) for r in plan.rooms]

    def new_group_key(self) -> int:
        self.group_count += 1
        return self.group_count

    def run(self) -> tuple[PlacedObject, ...]:
        for rs in self.rooms:   # rooms are independent; plan order
            self.furnish(rs)
        return tuple(PlacedObject(
            instance_id=o.id, kind=o.kind, category=o.category, variant=o.variant, asset_seed=o.seed,
            room_id=o.room, position=(_r(o.x), _r(o.y), _r(o.z)), yaw=_r(math.remainder(o.yaw, 2 * math.pi)),
            support=o.support, group=o.group,
            footprint=tuple((_r(p[0]), _r(p[1])) for p in o.quad)) for o in self.placer.objs)

    # -- room recipe ------------------------------------------------------------------------
    def furnish(self, rs: _RoomState) -> None:
        room_type = rs.room.room_type
        density = max(0.0, float(self.cfg.density))
        kind_weights = dict(kinds_for_room(room_type))
        essentials = self._essential_kinds(room_type, density)
        counts = self._wish_counts(kind_weights, essentials, rs.room.area, density)
        if room_type == "bedroom" and "clothes" in counts:
            counts["clothes"] = min(counts["clothes"], 2)
        self._furnish_groups(rs, counts)
        floor, walls, tops = self._single_wishes(counts, essentials, room_type, rs.room.area)
        self._place_floor_wishes(rs, floor, essentials)
        for wish in walls:
            placed = self.placer.place_on_wall(rs, wish.kind, wish.variant)
            if placed is None and wish.kind == "towel":
                self.placer.place_on_top(rs, "towel", 2, support_kinds=_ON["towel"])
        self._place_top_wishes(rs, tops)
        self._place_clutter(rs, kind_weights, density)

    def _essential_kinds(self, room_type: str, density: float) -> set[str]:
        """One kind of each essential alternative of the room type (now and then both)."""
        essentials = set()
        for options in _ESSENTIALS.get(room_type, ()):
            if len(options) == 1:
                essentials.add(options[0])
            else:
                first = options[int(self.rng.integers(len(options)))]
                essentials.add(first)
                if self.rng.random() < 0.3 * density:
                    essentials.add(options[1] if first == options[0] else options[0])
        return essentials

    def _wish_counts(self, kind_weights: dict[str, int], essentials: set[str], area: float,
                     density: float) -> dict[str, int]:
        """How many of each labelled kind the room wishes for (weight 2: typical, 1: sometimes)."""
        rng = self.rng
        counts: dict[str, int] = {}
        for kind, weight in kind_weights.items():
            kind_prior = PRIORS[kind]
            # Two draws per kind, clutter kinds included; only the first decides. The second
            # (retired) draw stays because it advances the stream: dropping it changes houses.
            wish_draw, _retired_draw = rng.random(), rng.random()
            if kind_prior.category is None:
                continue
            if kind in essentials:
                n = max(1, kind_prior.min_count)
            else:
                chance = min(1.0, (0.7 if weight == 2 else 0.22) * density)
                if wish_draw >= chance:
                    continue
                n = max(1, kind_prior.min_count if weight == 2 else 1)
            extra_chance = min(1.0, 0.3 * density * min(1.0, area / 16.0))
            extra = sum(1 for _ in range(max(0, kind_prior.max_count - n)) if rng.random() < extra_chance)
            counts[kind] = n + extra
        return counts

    # -- groups -----------------------------------------------------------------------------
    def _furnish_groups(self, rs: _RoomState, counts: dict[str, int]) -> None:
        """Bed with nightstands, tv lounge, dining table or desk; what a group placed is taken
        off the counts."""
        rng, room_type = self.rng, rs.room.room_type
        if counts.get("bed"):
            # without the group: the same search with no nightstands (a bed that fits nowhere
            # is not tried again as a single object)
            n_stands = (2 if rng.random() < 0.6 else 1) if rng.random() < _group("bedside").probability else 0
            self.group_bedside(rs, n_stands)
            counts["bed"] -= 1
        if counts.get("sofa"):
            lounge_weight = dict(_group("tv_lounge").rooms).get(room_type, 0)
            if lounge_weight and rng.random() < (_group("tv_lounge").probability if lounge_weight == 2 else 0.4):
                coffee = bool(counts.get("table")) or rng.random() < 0.3
                armchair = bool(counts.get("seating")) and rng.random() < 0.7
                placed, got_coffee, got_armchair = self.group_tv_lounge(rs, coffee, armchair)
                if placed:
                    counts["sofa"] -= 1
                    counts["tv_monitor"] = 0
                    if got_coffee and counts.get("table"):
                        counts["table"] -= 1
                    if got_armchair and counts.get("seating"):
                        counts["seating"] -= 1
        if counts.get("table"):
            self._table_groups(rs, counts)

    def _table_groups(self, rs: _RoomState, counts: dict[str, int]) -> None:
        rng, room_type = self.rng, rs.room.room_type
        order = ("desk", "dining") if room_type in ("office", "bedroom") else ("dining", "desk")
        for group_name in order:
            if not counts.get("table"):
                break
            group_weight = dict(_group(group_name).rooms).get(room_type, 0)
            if not group_weight:
                continue
            chance = _group(group_name).probability if group_weight == 2 else 0.4
            if rng.random() >= chance:
                continue
            if group_name == "dining":
                n_chairs = int(rng.integers(2, 8))
                if self.group_dining(rs, n_chairs):
                    counts["table"] -= 1
                    if room_type == "dining_room":
                        counts["chair"] = 0
            else:
                monitor_draw = rng.random()   # drawn even when an office's monitor is certain
                monitor = (bool(counts.get("tv_monitor")) and room_type == "office") or monitor_draw < 0.3
                lamp = rng.random() < 0.3
                if self.group_desk(rs, monitor, lamp):
                    counts["table"] -= 1
                    if counts.get("chair"):
                        counts["chair"] -= 1
                    if monitor and counts.get("tv_monitor"):
                        counts["tv_monitor"] -= 1

    def group_bedside(self, rs: _RoomState, n_stands: int) -> bool:
        first = int(self.rng.integers(num_variants("bed")))
        order = [first] + [v for v in (1, 0, 2) if v != first]
        for bed_variant in order:
            tries = self.cfg.max_tries if bed_variant == first else self.cfg.max_tries // 2
            if self._bedside(rs, bed_variant, n_stands, tries):
                return True
        return False

    def _bedside(self, rs: _RoomState, bed_variant: int, n_stands: int, tries: int) -> bool:
        placer = self.placer
        bed_seed = placer.new_seed()
        bed_info = asset_summary("bed", bed_variant, bed_seed)
        stand_seed = placer.new_seed()
        stand_info = asset_summary("chest_of_drawers", 2, stand_seed)
        stand_width = float(stand_info.hi[1] - stand_info.lo[1])
        group_key = self.new_group_key()
        room_id = rs.room.room_id
        bed = None
        for k in range(tries):
            extra = (stand_width + 0.05) * min(2, n_stands) if k < tries // 2 else 0.0
            pose = placer.wall_pose(rs, bed_info, extra=extra, kind="bed", gkey=group_key)
            if pose is None:
                pose = placer.wall_pose(rs, bed_info, kind="bed", gkey=group_key)
                if pose is None:
                    return False
            x, y, yaw = pose[:3]
            cand = placer.make("bed", bed_variant, bed_seed, room_id, x, y, 0.0, yaw, "wall",
                               "bedside" if n_stands else None, group_key)
            if placer.floor_ok(rs, cand):
                bed = placer.commit(rs, cand)
                break
        if bed is None:
            return False
        sides = [1.0, -1.0]
        if self.rng.random() < 0.5:
            sides = sides[::-1]
        placed = 0
        for sign in sides:
            if placed >= n_stands:
                break
            local_x = float(bed_info.lo[0] - stand_info.lo[0])
            local_y = sign * (float(bed_info.hi[1] if sign > 0 else -bed_info.lo[1]) + 0.05 + (
                float(-stand_info.lo[1]) if sign > 0 else float(stand_info.hi[1])))
            x, y = _to_world(bed, yaw, local_x, local_y)
            cand = placer.make("chest_of_drawers", 2, stand_seed, room_id, x, y, 0.0, yaw, "wall", "bedside",
                               group_key)
            if placer.floor_ok(rs, cand):
                placer.commit(rs, cand)
                placed += 1
        return True

    def group_tv_lounge(self, rs: _RoomState, coffee: bool, armchair: bool) -> tuple[bool, bool, bool]:
        """Sofa facing a tv. Returns (placed, coffee table placed, armchair placed)."""
        first = int(self.rng.integers(num_variants("sofa")))
        for sofa_variant in dict.fromkeys((first, 1)):
            result = self._tv_lounge(rs, sofa_variant, coffee, armchair)
            if result[0]:
                return result
        return result

    def _lounge_assets(self, sofa_variant: int) -> _Lounge:
        placer = self.placer
        sofa_seed = placer.new_seed()
        sofa_info = asset_summary("sofa", sofa_variant, sofa_seed)
        wall_tv = self.rng.random() < 0.5
        tv_seed = placer.new_seed()
        if wall_tv:
            return _Lounge(0, sofa_variant, sofa_seed, sofa_info, True, tv_seed,
                           asset_summary("tv_monitor", 1, tv_seed))
        stand = ("cabinet", 1) if self.rng.random() < 0.6 else ("chest_of_drawers", 0)
        stand_seed = placer.new_seed()
        stand_info = asset_summary(stand[0], stand[1], stand_seed)
        tv_info = asset_summary("tv_monitor", 0, tv_seed)
        if stand_info.hi[1] - stand_info.lo[1] < tv_info.hi[1] - tv_info.lo[1] + 0.04:
            stand = ("cabinet", 1)   # the chest is too narrow for the screen
            stand_info = asset_summary(stand[0], stand[1], stand_seed)
        return _Lounge(0, sofa_variant, sofa_seed, sofa_info, False, tv_seed, tv_info, stand, stand_seed,
                       stand_info)

    def _tv_lounge(self, rs: _RoomState, sofa_variant: int, coffee: bool, armchair: bool):
        cfg, placer = self.cfg, self.placer
        lounge = self._lounge_assets(sofa_variant)
        lounge.group_key = self.new_group_key()
        for _ in range(cfg.max_tries):
            unit_pose = placer.wall_pose(
                rs, lounge.unit_info, segs=rs.wall_segs if lounge.wall_tv else rs.floor_segs,
                gap=0.0 if lounge.wall_tv else cfg.wall_gap,
                kind=None if lounge.wall_tv else lounge.stand[0], gkey=lounge.group_key)
            if unit_pose is None:
                return (False, False, False)
            sofa_pose = self._lounge_sofa(rs, lounge, unit_pose)
            if sofa_pose is None:
                continue
            sofa, tv_distance, lateral = sofa_pose
            if lounge.wall_tv:
                sofa = self._commit_sofa_and_wall_tv(rs, lounge, sofa, unit_pose, lateral)
            else:
                sofa = self._commit_sofa_and_tv_stand(rs, lounge, sofa, unit_pose)
            if sofa is None:
                continue
            got_coffee = coffee and self._lounge_coffee_table(rs, lounge, sofa)
            got_armchair = armchair and self._lounge_armchair(rs, lounge, sofa, tv_distance)
            return (True, got_coffee, got_armchair)
        return (False, False, False)

    def _lounge_sofa(self, rs: _RoomState, lounge: _Lounge, unit_pose):
        """The sofa candidate facing the tv unit at 2-3.5 m: snapped to the opposite wall when
        that wall is at such a distance, free-standing when it is farther; None when closer.
        Returns (sofa, tv to sofa distance, sideways shift off the unit's axis)."""
        cfg = self.cfg
        _, _, unit_yaw, seg, u = unit_pose
        normal = seg.n
        face_point = seg.p0 + seg.d * u
        unit_depth = float(lounge.unit_info.hi[0] - lounge.unit_info.lo[0]) + (0.0 if lounge.wall_tv
                                                                                else cfg.wall_gap)
        to_wall = _distance_to_wall(rs.poly, face_point + normal * 1e-3, normal)
        if not math.isfinite(to_wall):
            return None
        sofa_depth = float(lounge.sofa_info.hi[0] - lounge.sofa_info.lo[0])
        snapped = to_wall - cfg.wall_gap - sofa_depth - unit_depth
        if 2.0 <= snapped <= 3.5:
            tv_distance, sofa_anchor = snapped, "wall"
        elif snapped > 3.5:
            farthest = min(3.5, snapped - cfg.middle_margin - cfg.wall_gap)
            if farthest < 2.0:
                return None
            tv_distance, sofa_anchor = float(self.rng.uniform(2.0, farthest)), "middle"
        else:
            return None
        lateral = float(self.rng.uniform(-0.15, 0.15))
        # sofa origin: its front (hi x) at distance unit depth + tv distance from the wall face
        along_normal = unit_depth + tv_distance + float(lounge.sofa_info.hi[0])
        origin = face_point + normal * along_normal + seg.d * lateral
        sofa = self.placer.make("sofa", lounge.sofa_variant, lounge.sofa_seed, rs.room.room_id,
                                float(origin[0]), float(origin[1]), 0.0, unit_yaw + math.pi, sofa_anchor,
                                "tv_lounge", lounge.group_key)
        return sofa, tv_distance, lateral

    def _sofa_margin(self, sofa: _Obj) -> float:
        return self.cfg.middle_margin if sofa.anchor == "middle" else 0.0

    def _commit_sofa_and_wall_tv(self, rs: _RoomState, lounge: _Lounge, sofa: _Obj, unit_pose,
                                 lateral: float) -> _Obj | None:
        """The sofa, then the tv on the wall opposite it (on the sofa's axis, else on the
        unit's); None, with nothing committed, if either does not fit."""
        placer = self.placer
        seg, u = unit_pose[3], unit_pose[4]
        if not placer.floor_ok(rs, sofa, self._sofa_margin(sofa)):
            return None
        sofa = placer.commit(rs, sofa)
        for along in (u + lateral, u):
            tv = placer.place_on_wall(rs, "tv_monitor", 1, seed=lounge.tv_seed, group="tv_lounge",
                                      gkey=lounge.group_key, seg_u=(seg, along), tries=10)
            if tv is not None:
                return sofa
        placer.uncommit(rs, sofa)
        return None

    def _commit_sofa_and_tv_stand(self, rs: _RoomState, lounge: _Lounge, sofa: _Obj,
                                  unit_pose) -> _Obj | None:
        """The stand against the wall, the sofa facing it, then the tv on the stand; None,
        with nothing committed, if the stand or the sofa does not fit."""
        placer = self.placer
        x, y, yaw = unit_pose[:3]
        kind, variant = lounge.stand
        stand = placer.make(kind, variant, lounge.stand_seed, rs.room.room_id, x, y, 0.0, yaw, "wall",
                            "tv_lounge", lounge.group_key)
        if not placer.floor_ok(rs, stand):
            return None
        stand = placer.commit(rs, stand)
        if not placer.floor_ok(rs, sofa, self._sofa_margin(sofa)):
            placer.uncommit(rs, stand)
            return None
        # the anchor goes first in placement order
        placer.uncommit(rs, stand)
        sofa = placer.commit(rs, sofa)
        stand.targets = placer.targets(rs, stand)
        stand = placer.commit(rs, stand)
        tv = placer.place_on_top(rs, "tv_monitor", 0, support_id=stand.id, seed=lounge.tv_seed, tries=20)
        if tv is not None:
            tv.group, tv.gkey = "tv_lounge", lounge.group_key
        return sofa

    def _lounge_coffee_table(self, rs: _RoomState, lounge: _Lounge, sofa: _Obj) -> bool:
        """A coffee table 0.4 m in front of the sofa."""
        placer = self.placer
        seed = placer.new_seed()
        info = asset_summary("table", 2, seed)
        ahead = float(lounge.sofa_info.hi[0]) + 0.4 + float(-info.lo[0])
        x, y = _to_world(sofa, sofa.yaw, ahead, 0.0)
        cand = placer.make("table", 2, seed, rs.room.room_id, x, y, 0.0, sofa.yaw, "middle", "tv_lounge",
                           lounge.group_key)
        if placer.floor_ok(rs, cand, self.cfg.member_margin):
            placer.commit(rs, cand)
            return True
        return False

    def _lounge_armchair(self, rs: _RoomState, lounge: _Lounge, sofa: _Obj, tv_distance: float) -> bool:
        """An armchair beside the sofa, turned towards the middle of the sofa-tv area."""
        placer = self.placer
        seed = placer.new_seed()
        info = asset_summary("seating", 0, seed)
        sofa_info = lounge.sofa_info
        area_centre = np.array([sofa.x, sofa.y]) + np.array([math.cos(sofa.yaw), math.sin(sofa.yaw)]) * (
            float(sofa_info.hi[0]) + tv_distance / 2)
        half_diagonal = math.hypot(*(info.hi[:2] - info.lo[:2])) / 2
        sides = [1.0, -1.0] if self.rng.random() < 0.5 else [-1.0, 1.0]
        for sign in sides:
            for forward in (0.6, 0.9, 0.3, 1.2):
                beside = sign * (float(sofa_info.hi[1]) + 0.3 + half_diagonal)
                x, y = _to_world(sofa, sofa.yaw, forward, beside)
                yaw = math.atan2(area_centre[1] - y, area_centre[0] - x)
                cand = placer.make("seating", 0, seed, rs.room.room_id, x, y, 0.0, yaw, "middle", "tv_lounge",
                                   lounge.group_key)
                if placer.floor_ok(rs, cand, self.cfg.member_margin):
                    placer.commit(rs, cand)
                    return True
        return False

    def group_dining(self, rs: _RoomState, n_chairs: int) -> bool:
        """A free-standing dining table with up to n_chairs identical chairs facing it."""
        cfg, placer = self.cfg, self.placer
        room_id = rs.room.room_id
        table_variant = int(_pick(self.rng, (0, 1)))
        table_seed = placer.new_seed()
        table_info = asset_summary("table", table_variant, table_seed)
        chair_variant = int(_pick(self.rng, (0, 2)))
        chair_seed = placer.new_seed()  # identical chairs
        chair_info = asset_summary("chair", chair_variant, chair_seed)
        chair_depth = float(chair_info.hi[0] - chair_info.lo[0])
        group_key = self.new_group_key()
        table = None
        for k in range(cfg.max_tries):
            margin = chair_depth + 0.05 + 0.35 if k < (2 * cfg.max_tries) // 3 else cfg.middle_margin
            pose = placer.middle_pose(rs, table_info, "axis", margin)
            if pose is None:
                continue
            x, y, yaw = pose
            cand = placer.make("table", table_variant, table_seed, room_id, x, y, 0.0, yaw, "middle", "dining",
                               group_key)
            if placer.floor_ok(rs, cand, margin):
                table = placer.commit(rs, cand)
                break
        if table is None:
            return False
        if table_variant == 1:
            slots = self._round_table_slots(table_info, chair_info, n_chairs)
        else:
            slots = _long_table_slots(table_info, chair_info, n_chairs)
        for local_x, local_y, local_yaw in slots:
            x, y = _to_world(table, table.yaw, local_x, local_y)
            cand = placer.make("chair", chair_variant, chair_seed, room_id, x, y, 0.0, table.yaw + local_yaw,
                               "middle", "dining", group_key)
            if placer.floor_ok(rs, cand, cfg.member_margin):
                placer.commit(rs, cand)
        return True

    def _round_table_slots(self, table_info: _Info, chair_info: _Info, n_chairs: int):
        """(local x, local y, local yaw) of the chairs evenly around a round table."""
        chair_width = float(chair_info.hi[1] - chair_info.lo[1])
        radius = float(table_info.hi[0]) + _CHAIR_GAP + float(chair_info.hi[0])
        most = max(2, int((2 * math.pi * (float(table_info.hi[0]) + 0.1)) // (chair_width + 0.12)))
        n = min(n_chairs, most, 6)
        start = float(self.rng.uniform(0, 2 * math.pi)) if self.rng.random() < 0.3 else 0.0
        slots = []
        for j in range(n):
            angle = start + 2 * math.pi * j / n
            slots.append((radius * math.cos(angle), radius * math.sin(angle), angle + math.pi))
        return slots

    def group_desk(self, rs: _RoomState, monitor: bool, lamp: bool) -> bool:
        """A desk (table variant 3) on a wall, an office chair in front, a monitor and a lamp."""
        cfg, placer = self.cfg, self.placer
        room_id = rs.room.room_id
        desk_seed = placer.new_seed()
        desk_info = asset_summary("table", 3, desk_seed)
        chair_seed = placer.new_seed()
        chair_info = asset_summary("chair", 1, chair_seed)
        group_key = self.new_group_key()
        for _ in range(cfg.max_tries):
            pose = placer.wall_pose(rs, desk_info, kind="table", gkey=group_key)
            if pose is None:
                return False
            x, y, yaw = pose[:3]
            cand = placer.make("table", 3, desk_seed, room_id, x, y, 0.0, yaw, "wall", "desk", group_key)
            if placer.floor_ok(rs, cand):   # its front zone keeps room for the chair
                desk = placer.commit(rs, cand)
                break
        else:
            return False
        for lateral in (float(self.rng.uniform(-0.12, 0.12)), 0.0):
            ahead = float(desk_info.hi[0]) + 0.05 + float(chair_info.hi[0])
            x, y = _to_world(desk, yaw, ahead, lateral)
            cand = placer.make("chair", 1, chair_seed, room_id, x, y, 0.0, yaw + math.pi, "middle", "desk",
                               group_key)
            if placer.floor_ok(rs, cand, cfg.member_margin):
                placer.commit(rs, cand)
                break
        if monitor:
            screen = placer.place_on_top(rs, "tv_monitor", 2, support_id=desk.id, tries=20)
            if screen is not None:
                screen.group, screen.gkey = "desk", group_key
        if lamp:
            placer.place_on_top(rs, "table_lamp", int(self.rng.integers(2)), support_id=desk.id, tries=20)
        return True

    # -- single objects ---------------------------------------------------------------------
    def _single_wishes(self, counts: dict[str, int], essentials: set[str], room_type: str, area: float):
        """The objects left to place one by one, as (floor, on-wall, on-top) wish lists."""
        floor, walls, tops = [], [], []
        for kind, n in counts.items():
            for _ in range(n):
                choices = _variant_choices(kind, room_type)
                if kind == "counter" and any(wish.kind == "counter" for wish in floor) and area > 14:
                    choices = (1, 0)
                if kind == "bathtub" and area < 6.0:
                    choices = (0,)
                variant = int(_pick(self.rng, choices))
                anchor = _anchor(kind, variant)
                wish = _Wish(kind, variant, kind in essentials)
                if anchor == "on_wall":
                    walls.append(wish)
                elif anchor == "on_top":
                    wish.support_kinds = _ON.get(kind, PRIORS[kind].on)
                    tops.append(wish)
                else:
                    floor.append(wish)
        essential_order = [k for options in _ESSENTIALS.get(room_type, ()) for k in options]

        def placing_order(wish):  # essentials in their listed order, then big things first
            if wish.essential:
                return (0, essential_order.index(wish.kind) if wish.kind in essential_order else 99, 0.0)
            return (1, 0, -_NOMINAL_AREA.get(wish.kind, 0.5))
        floor.sort(key=placing_order)
        return floor, walls, tops

    def _place_floor_wishes(self, rs: _RoomState, floor: list[_Wish], essentials: set[str]) -> None:
        placer, room_type = self.placer, rs.room.room_type
        for wish in floor:
            near = None
            if wish.kind == "sink" and room_type == "kitchen":
                near = next((o for o in rs.objs if o.kind == "counter" and o.anchor == "wall"), None)
            placed = placer.place_floor(rs, wish.kind, wish.variant, near=near)
            if placed is None and wish.essential:
                # other variants (another asset each) before giving up
                alternatives = [v for v in dict.fromkeys(_variant_choices(wish.kind, room_type))
                                if v != wish.variant and _anchor(wish.kind, v) not in ("on_wall", "on_top")]
                alternatives = [alternatives[i] for i in self.rng.permutation(len(alternatives))] + [wish.variant]
                for variant in alternatives[:2]:
                    placed = placer.place_floor(rs, wish.kind, variant, tries=max(10, self.cfg.max_tries // 2))
                    if placed is not None:
                        break
                if placed is None and wish.kind == "bathtub" and "shower" not in essentials:
                    placer.place_floor(rs, "shower", int(self.rng.integers(num_variants("shower"))))

    def _place_top_wishes(self, rs: _RoomState, tops: list[_Wish]) -> None:
        """On-top objects; one without a support falls back to its floor or on-wall variant."""
        placer = self.placer
        for wish in tops:
            if placer.place_on_top(rs, wish.kind, wish.variant, support_kinds=wish.support_kinds) is not None:
                continue
            fallback = _FALLBACK.get(wish.kind)
            if fallback is None:
                continue
            anchor = _anchor(wish.kind, fallback)
            if anchor == "on_wall":
                placer.place_on_wall(rs, wish.kind, fallback)
            elif anchor != "on_top":
                placer.place_floor(rs, wish.kind, fallback)

    def _place_clutter(self, rs: _RoomState, kind_weights: dict[str, int], density: float) -> None:
        """Unlabelled clutter, drawn by the clutter kinds' weights in the room type."""
        rng, placer = self.rng, self.placer
        lo, hi = self.cfg.clutter_per_room
        n_clutter = int(round(int(rng.integers(lo, hi + 1)) * density)) if hi >= lo else 0
        clutter_kinds = [(k, w) for k, w in kind_weights.items() if PRIORS[k].category is None]
        if not clutter_kinds or n_clutter <= 0:
            return
        weights = np.array([w for _, w in clutter_kinds], float)
        for _ in range(n_clutter):
            kind = clutter_kinds[int(rng.choice(len(clutter_kinds), p=weights / weights.sum()))][0]
            variant = int(rng.integers(num_variants(kind)))
            if kind in ("vase", "box") and rng.random() < 0.5:
                if placer.place_on_top(rs, kind, variant, support_kinds=_ON[kind]) is not None:
                    continue
            if PRIORS[kind].anchor == "on_top":
                placer.place_on_top(rs, kind, variant, support_kinds=PRIORS[kind].on)
            else:
                placer.place_floor(rs, kind, variant)


_CHAIR_GAP = 0.05   # m between a dining table's edge and its chairs


def _long_table_slots(table_info: _Info, chair_info: _Info, n_chairs: int):
    """(local x, local y, local yaw) of up to n_chairs chairs at a rectangular table: a centred
    pair on the long sides first, then the two ends, then the rest of the long sides."""
    lo, hi = table_info.lo, table_info.hi
    chair_width = float(chair_info.hi[1] - chair_info.lo[1])
    chair_reach = float(chair_info.hi[0])
    long_len = float(hi[1] - lo[1])
    k = max(1, int((long_len + 0.05) // (chair_width + 0.15)))
    spacing = long_len / k
    sides = []   # (pair j's chair on the +x side, its chair on the -x side)
    for j in range(k):
        y = float(lo[1]) + spacing * (j + 0.5)
        sides.append(((float(hi[0]) + _CHAIR_GAP + chair_reach, y, math.pi),
                      (float(lo[0]) - _CHAIR_GAP - chair_reach, y, 0.0)))
    ends = [(0.0, float(hi[1]) + _CHAIR_GAP + chair_reach, -math.pi / 2),
            (0.0, float(lo[1]) - _CHAIR_GAP - chair_reach, math.pi / 2)]
    by_centre = sorted(range(k), key=lambda j: abs(j - (k - 1) / 2))
    order = [*sides[by_centre[0]], *ends]
    for j in by_centre[1:]:
        order += sides[j]
    return order[:n_chairs]


def _inside_rects_quad(q: np.ndarray, sup: np.ndarray) -> bool:
    """All corners of q inside the (convex) support quad sup (1 mm tolerance)."""
    for i in range(4):
        a, b = sup[i], sup[(i + 1) % 4]
        e = b - a
        ln = math.hypot(e[0], e[1])
        if np.any(((e[0] * (q[:, 1] - a[1]) - e[1] * (q[:, 0] - a[0])) / ln) < -1e-3):
            return False
    return True


_NOMINAL_AREA = {  # rough footprint areas to place big things first
    "bed": 3.5, "counter": 2.0, "sofa": 2.0, "gym_equipment": 1.5, "bathtub": 1.3, "table": 1.2,
    "fireplace": 1.0, "shower": 0.9, "cabinet": 0.7, "chest_of_drawers": 0.6, "seating": 0.6,
    "toilet": 0.5, "sink": 0.4, "clothes": 0.5, "chair": 0.25, "stool": 0.2, "plant": 0.2,
    "cushion": 0.2, "tv_monitor": 0.2,
}


def _r(v: float) -> float:
    return round(float(v), 6) + 0.0


# ---------------------------------------------------------------------------------------------
# public entry points


def place_furniture(plan: FloorPlan, seed: int, config: PlacementConfig = PlacementConfig()) -> tuple[PlacedObject, ...]:
    """Furnish ``plan`` deterministically (same plan + seed + config -> same objects)."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise RimbenchError(f"place_furniture seed={seed!r}: must be a non-negative integer")
    lo, hi = config.clutter_per_room
    if lo < 0 or hi < lo:
        raise RimbenchError(f"clutter_per_room={config.clutter_per_room!r}: need 0 <= lo <= hi")
    if config.max_tries < 1 or config.density < 0 or config.cell <= 0:
        raise RimbenchError(f"bad PlacementConfig {config!r}: max_tries >= 1, density >= 0, cell > 0")
    return _Furnisher(plan, int(seed), config).run()


def object_box(obj: PlacedObject) -> tuple[np.ndarray, float, float]:
    """(footprint (4, 2), z bottom, z top) of a placed object."""
    info = asset_summary(obj.kind, obj.variant, obj.asset_seed)
    q = np.array(obj.footprint, float)
    return q, float(obj.position[2]), float(obj.position[2] + info.height)


def unreachable_objects(plan: FloorPlan, objects, config: PlacementConfig = PlacementConfig()) -> dict[int, list[int]]:
    """Raster reachability re-check: per room, the floor objects whose front (any side for
    free-standing ones) no robot position connected to the room's openings can reach; an
    entry -1 means an opening of the room got cut off."""
    zones = plan.door_clearance_zones()
    out: dict[int, list[int]] = {}
    for room in plan.rooms:
        rs = _room_state(plan, room, zones, config)
        objs = []
        for o in objects:
            if o.room_id != room.room_id or o.support is not None or o.position[2] > 1e-9:
                continue  # on-top and on-wall objects
            _fill(rs.occ, np.array(o.footprint, float), rs.origin, config.cell)
            objs.append(o)
        labels, _ = _labels(rs, rs.occ, config)
        ref = _ref_label(labels, rs.seeds)
        bad = []
        if not ref or any(not np.any(labels.flat[s] == ref) for s in rs.seeds):
            bad.append(-1)
        for o in objs:
            info = asset_summary(o.kind, o.variant, o.asset_seed)
            x, y, _ = o.position
            quads = _target_quads(o.kind, o.variant, o.group, info, x, y, o.yaw, config)
            cells = np.concatenate([_cells_in(q, rs, config.cell) for q in quads])
            if not ref or not np.any(labels.flat[cells] == ref):
                bad.append(o.instance_id)
        if bad:
            out[room.room_id] = bad
    return out
