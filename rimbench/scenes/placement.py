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

import numpy as np
from scipy import ndimage

from rimbench.errors import RimbenchError
from rimbench.scenes.assets import make_asset, num_variants
from rimbench.scenes.floorplan import FloorPlan, Room
from rimbench.scenes.priors import GROUPS, PRIORS, kinds_for_room, prior

__all__ = [
    "PlacementConfig",
    "PlacedObject",
    "place_furniture",
    "draw_placement",
    "asset_summary",
    "surface_height",
    "object_box",
    "unreachable_objects",
]

_SALT = 0x5EED_F00D  # mixed with the seed so placement draws differ from the floor plan's


@dataclass(frozen=True)
class PlacementConfig:
    """Parameters of :func:`place_furniture` (lengths in metres).

    ``density``: scales the chance of optional kinds, extra copies and clutter.
    ``clutter_per_room``: inclusive range of clutter objects drawn per room (before density).
    ``wall_gap``: gap between a wall face and furniture backed onto it (also the side gap in
    corners).  ``max_tries``: rejection-sampling tries per object.
    ``middle_margin``: free-standing objects keep their footprint this far from walls.
    ``member_margin``: the same for group members placed relative to their anchor (chairs).
    ``robot_radius`` / ``front_reach`` / ``cell``: the raster reachability check (a robot
    centre must get within ``robot_radius + front_reach`` of every floor object's front).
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
    robot_radius: float = 0.27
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
    return pts @ np.array([[c, s], [-s, c]]) + np.array([x, y])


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
            pa = a @ ax
            pb = b @ ax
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
        dirs.append(e / np.linalg.norm(e))
    for i in range(n):
        p0 = poly[i]
        d = dirs[i]
        ln = float(np.linalg.norm(poly[(i + 1) % n] - p0))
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
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nrm = np.array([-d[1], d[0]])
        ln = float(np.linalg.norm(p1 - p0))
        horiz = abs(d[1]) < 1e-9
        for o in plan.openings:
            if room.room_id not in o.rooms or (o.axis == "x") != horiz:
                continue
            c = np.array(o.center, float)
            if abs(float(np.dot(c - p0, nrm)) + h) > 1e-4:  # its centre line is h behind this face
                continue
            s0 = float(np.dot(c - p0, d)) - o.width / 2
            if s0 + o.width < 0 or s0 > ln:
                continue
            cuts[i].append((s0 - margin, s0 + o.width + margin))
        if leaves:
            for o in plan.openings:
                if o.leaf_center is None or o.leaf_room != room.room_id:
                    continue
                (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
                lq = _rect_quad((lx - hx, ly - hy, lx + hx, ly + hy))
                dist = (lq - p0) @ nrm
                if dist.min() > 0.15 or dist.max() < -1e-6:
                    continue
                along = (lq - p0) @ d
                if along.max() < 0 or along.min() > ln:
                    continue
                cuts[i].append((float(along.min()) - margin, float(along.max()) + margin))
    return cuts


def _fill(mask: np.ndarray, quad: np.ndarray, origin: np.ndarray, cell: float, val: int = 1) -> None:
    import cv2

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
    def __init__(self, plan: FloorPlan, seed: int, cfg: PlacementConfig):
        self.plan = plan
        self.cfg = cfg
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SALT]))
        self.objs: list[_Obj] = []
        self.gcount = 0
        self._slot_key = None
        self._slots = None
        zones = plan.door_clearance_zones()
        self.rooms = [_room_state(plan, r, zones, cfg) for r in plan.rooms]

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
        pn = q @ seg.n
        pd = q @ seg.d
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
        pd = q @ seg.d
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
            w = float(np.ptp(q0 @ s.d)) + extra
            if s.length < w + 1e-6:
                continue
            free = [(w / 2, s.length - w / 2)]
            if obs:
                depth = float(np.ptp(q0 @ s.n))
                rel = obs_q - s.p0
                pn = rel @ s.n
                pd = rel @ s.d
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
            plus_y_at_start = float(np.dot(ydir, s.d)) < 0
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

    def _targets(self, rs: _RoomState, o: _Obj) -> np.ndarray:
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
        cand.targets = self._targets(rs, cand)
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
            pd = (near.quad - s.p0) @ s.d
            pn = (near.quad - s.p0) @ s.n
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

    # -- groups ----------------------------------------------------------------------------
    def group_bedside(self, rs: _RoomState, n_stands: int) -> bool:
        first = int(self.rng.integers(num_variants("bed")))
        order = [first] + [v for v in (1, 0, 2) if v != first]
        for bv in order:
            if self._bedside(rs, bv, n_stands, tries=self.cfg.max_tries if bv == first else self.cfg.max_tries // 2):
                return True
        return False

    def _bedside(self, rs: _RoomState, bv: int, n_stands: int, tries: int) -> bool:
        bseed = self.new_seed()
        binfo = asset_summary("bed", bv, bseed)
        nseed = self.new_seed()
        ninfo = asset_summary("chest_of_drawers", 2, nseed)
        nw = float(ninfo.hi[1] - ninfo.lo[1])
        self.gcount += 1
        gk = self.gcount
        rid = rs.room.room_id
        bed = None
        for k in range(tries):
            extra = (nw + 0.05) * min(2, n_stands) if k < tries // 2 else 0.0
            p = self.wall_pose(rs, binfo, extra=extra, kind="bed", gkey=gk)
            if p is None:
                p = self.wall_pose(rs, binfo, kind="bed", gkey=gk)
                if p is None:
                    return False
            x, y, yaw = p[:3]
            cand = self.make("bed", bv, bseed, rid, x, y, 0.0, yaw, "wall", "bedside" if n_stands else None, gk)
            if self.floor_ok(rs, cand):
                bed = self.commit(rs, cand)
                break
        if bed is None:
            return False
        sides = [1.0, -1.0]
        if self.rng.random() < 0.5:
            sides = sides[::-1]
        placed = 0
        for sgn in sides:
            if placed >= n_stands:
                break
            lx = float(binfo.lo[0] - ninfo.lo[0])
            ly = sgn * (float(binfo.hi[1] if sgn > 0 else -binfo.lo[1]) + 0.05 + (
                float(-ninfo.lo[1]) if sgn > 0 else float(ninfo.hi[1])))
            cs, sn = math.cos(yaw), math.sin(yaw)
            wx, wy = bed.x + cs * lx - sn * ly, bed.y + sn * lx + cs * ly
            cand = self.make("chest_of_drawers", 2, nseed, rid, wx, wy, 0.0, yaw, "wall", "bedside", gk)
            if self.floor_ok(rs, cand):
                self.commit(rs, cand)
                placed += 1
        return True

    def _ray(self, rs: _RoomState, q: np.ndarray, n: np.ndarray) -> float:
        best = math.inf
        P = rs.poly
        for i in range(len(P)):
            a, b = P[i], P[(i + 1) % len(P)]
            e = b - a
            if abs(float(np.dot(e, n))) > 1e-9:
                continue  # parallel to the ray
            t = float(np.dot(a - q, n))
            if t <= 1e-6:
                continue
            lat = np.array([-n[1], n[0]])
            la, lb, lq = float(np.dot(a, lat)), float(np.dot(b, lat)), float(np.dot(q, lat))
            if min(la, lb) - 1e-9 <= lq <= max(la, lb) + 1e-9:
                best = min(best, t)
        return best

    def group_tv_lounge(self, rs: _RoomState, coffee: bool, armchair: bool) -> tuple[bool, bool, bool]:
        """Sofa facing a tv. Returns (placed, coffee table placed, armchair placed)."""
        first = int(self.rng.integers(num_variants("sofa")))
        for sv in dict.fromkeys((first, 1)):
            res = self._tv_lounge(rs, sv, coffee, armchair)
            if res[0]:
                return res
        return res

    def _tv_lounge(self, rs: _RoomState, sv: int, coffee: bool, armchair: bool):
        cfg = self.cfg
        rid = rs.room.room_id
        sseed = self.new_seed()
        sinfo = asset_summary("sofa", sv, sseed)
        wall_tv = self.rng.random() < 0.5
        tseed = self.new_seed()
        if wall_tv:
            tv_info = asset_summary("tv_monitor", 1, tseed)
            stand = None
        else:
            stand = ("cabinet", 1) if self.rng.random() < 0.6 else ("chest_of_drawers", 0)
            stand_seed = self.new_seed()
            stand_info = asset_summary(stand[0], stand[1], stand_seed)
            tv_info = asset_summary("tv_monitor", 0, tseed)
            if stand_info.hi[1] - stand_info.lo[1] < tv_info.hi[1] - tv_info.lo[1] + 0.04:
                stand = ("cabinet", 1)
                stand_info = asset_summary(stand[0], stand[1], stand_seed)
        unit_info = tv_info if wall_tv else stand_info
        self.gcount += 1
        gk = self.gcount
        sdepth = float(sinfo.hi[0] - sinfo.lo[0])
        for _ in range(cfg.max_tries):
            p = self.wall_pose(rs, unit_info, segs=rs.wall_segs if wall_tv else rs.floor_segs,
                               gap=0.0 if wall_tv else cfg.wall_gap, kind=None if wall_tv else stand[0], gkey=gk)
            if p is None:
                return (False, False, False)
            ux, uy, uyaw, seg, u = p
            n = seg.n
            face_q = seg.p0 + seg.d * u
            screen = (float(unit_info.hi[0] - unit_info.lo[0]) + (0.0 if wall_tv else cfg.wall_gap))
            L = self._ray(rs, face_q + n * 1e-3, n)
            if not math.isfinite(L):
                continue
            dsnap = L - cfg.wall_gap - sdepth - screen
            if 2.0 <= dsnap <= 3.5:
                D, s_anchor = dsnap, "wall"
            elif dsnap > 3.5:
                top = min(3.5, dsnap - cfg.middle_margin - cfg.wall_gap)
                if top < 2.0:
                    continue
                D, s_anchor = float(self.rng.uniform(2.0, top)), "middle"
            else:
                continue
            lat = float(self.rng.uniform(-0.15, 0.15))
            syaw = uyaw + math.pi
            # sofa origin: its front (hi x) at distance screen + D from the wall face
            dist = screen + D + float(sinfo.hi[0])
            sp = face_q + n * dist + seg.d * lat
            sofa = self.make("sofa", sv, sseed, rid, float(sp[0]), float(sp[1]), 0.0, syaw, s_anchor, "tv_lounge", gk)
            # the unit, centred on the sofa's axis
            if wall_tv:
                unit = None
                ok_sofa = self.floor_ok(rs, sofa, cfg.middle_margin if s_anchor == "middle" else 0.0)
                if not ok_sofa:
                    continue
                sofa = self.commit(rs, sofa)
                tv = self.place_on_wall(rs, "tv_monitor", 1, seed=tseed, group="tv_lounge", gkey=gk,
                                        seg_u=(seg, u + lat), tries=10)
                if tv is None:
                    tv = self.place_on_wall(rs, "tv_monitor", 1, seed=tseed, group="tv_lounge", gkey=gk,
                                            seg_u=(seg, u), tries=10)
                if tv is None:
                    self._uncommit(rs, sofa)
                    continue
            else:
                ucand = self.make(stand[0], stand[1], stand_seed, rid, ux, uy, 0.0, uyaw, "wall", "tv_lounge", gk)
                if not self.floor_ok(rs, ucand):
                    continue
                unit = self.commit(rs, ucand)
                if not self.floor_ok(rs, sofa, cfg.middle_margin if s_anchor == "middle" else 0.0):
                    self._uncommit(rs, unit)
                    continue
                # the anchor goes first in placement order
                self._uncommit(rs, unit)
                sofa = self.commit(rs, sofa)
                unit.targets = self._targets(rs, unit)
                unit = self.commit(rs, unit)
                tv = self.place_on_top(rs, "tv_monitor", 0, support_id=unit.id, seed=tseed, tries=20)
                if tv is not None:
                    tv.group, tv.gkey = "tv_lounge", gk
            got_coffee = False
            if coffee:
                cseed = self.new_seed()
                cinfo = asset_summary("table", 2, cseed)
                dx = float(sinfo.hi[0]) + 0.4 + float(-cinfo.lo[0])
                cs, sn = math.cos(syaw), math.sin(syaw)
                cand = self.make("table", 2, cseed, rid, sofa.x + cs * dx, sofa.y + sn * dx, 0.0, syaw, "middle",
                                 "tv_lounge", gk)
                if self.floor_ok(rs, cand, cfg.member_margin):
                    self.commit(rs, cand)
                    got_coffee = True
            got_arm = False
            if armchair:
                aseed = self.new_seed()
                ainfo = asset_summary("seating", 0, aseed)
                area_c = np.array([sofa.x, sofa.y]) + np.array([math.cos(syaw), math.sin(syaw)]) * (
                    float(sinfo.hi[0]) + D / 2)
                ar = float(np.hypot(*(ainfo.hi[:2] - ainfo.lo[:2]))) / 2
                sides = [1.0, -1.0] if self.rng.random() < 0.5 else [-1.0, 1.0]
                for sgn in sides:
                    for fwd in (0.6, 0.9, 0.3, 1.2):
                        ly = sgn * (float(sinfo.hi[1]) + 0.3 + ar)
                        lx = float(sinfo.hi[0]) * 0.0 + fwd
                        cs, sn = math.cos(syaw), math.sin(syaw)
                        ax_, ay_ = sofa.x + cs * lx - sn * ly, sofa.y + sn * lx + cs * ly
                        ayaw = math.atan2(area_c[1] - ay_, area_c[0] - ax_)
                        cand = self.make("seating", 0, aseed, rid, ax_, ay_, 0.0, ayaw, "middle", "tv_lounge", gk)
                        if self.floor_ok(rs, cand, cfg.member_margin):
                            self.commit(rs, cand)
                            got_arm = True
                            break
                    if got_arm:
                        break
            return (True, got_coffee, got_arm)
        return (False, False, False)

    def _uncommit(self, rs: _RoomState, o: _Obj) -> None:
        assert self.objs[-1] is o and rs.objs[-1] is o
        self.objs.pop()
        rs.objs.pop()
        rs.occ[:] = 0
        for p in rs.objs:
            if p.anchor not in ("on_wall", "on_top"):
                _fill(rs.occ, p.quad, rs.origin, self.cfg.cell)
        o.id = -1

    def group_dining(self, rs: _RoomState, n_chairs: int) -> bool:
        cfg = self.cfg
        rid = rs.room.room_id
        tv_ = int(_pick(self.rng, (0, 1)))
        tseed = self.new_seed()
        tinfo = asset_summary("table", tv_, tseed)
        cv = int(_pick(self.rng, (0, 2)))
        cseed = self.new_seed()  # identical chairs
        cinfo = asset_summary("chair", cv, cseed)
        cdepth = float(cinfo.hi[0] - cinfo.lo[0])
        cwidth = float(cinfo.hi[1] - cinfo.lo[1])
        self.gcount += 1
        gk = self.gcount
        table = None
        for k in range(cfg.max_tries):
            margin = cdepth + 0.05 + 0.35 if k < (2 * cfg.max_tries) // 3 else cfg.middle_margin
            p = self.middle_pose(rs, tinfo, "axis", margin)
            if p is None:
                continue
            x, y, yaw = p
            cand = self.make("table", tv_, tseed, rid, x, y, 0.0, yaw, "middle", "dining", gk)
            if self.floor_ok(rs, cand, margin):
                table = self.commit(rs, cand)
                break
        if table is None:
            return False
        g = 0.05
        slots = []  # (local x, local y, local yaw of the chair)
        tlo, thi = tinfo.lo, tinfo.hi
        if tv_ == 1:  # round
            R = float(thi[0]) + g + float(cinfo.hi[0])
            nmax = max(2, int((2 * math.pi * (float(thi[0]) + 0.1)) // (cwidth + 0.12)))
            m = min(n_chairs, nmax, 6)
            a0 = float(self.rng.uniform(0, 2 * math.pi)) if self.rng.random() < 0.3 else 0.0
            for j in range(m):
                a = a0 + 2 * math.pi * j / m
                slots.append((R * math.cos(a), R * math.sin(a), a + math.pi))
        else:
            long_len = float(thi[1] - tlo[1])
            k = max(1, int((long_len + 0.05) // (cwidth + 0.15)))
            sp = long_len / k
            side = []
            for j in range(k):
                yy = float(tlo[1]) + sp * (j + 0.5)
                side.append((float(thi[0]) + g + float(cinfo.hi[0]), yy, math.pi))
                side.append((float(tlo[0]) - g - float(cinfo.hi[0]), yy, 0.0))
            ends = [(0.0, float(thi[1]) + g + float(cinfo.hi[0]), -math.pi / 2),
                    (0.0, float(tlo[1]) - g - float(cinfo.hi[0]), math.pi / 2)]
            # a centred pair on the long sides first, then the ends, then the rest
            order = []
            mid = [i for i in range(k)]
            mid.sort(key=lambda j: abs(j - (k - 1) / 2))
            order += [side[2 * mid[0]], side[2 * mid[0] + 1]]
            order += ends
            for j in mid[1:]:
                order += [side[2 * j], side[2 * j + 1]]
            slots = order[:n_chairs]
        cs, sn = math.cos(table.yaw), math.sin(table.yaw)
        for lx, ly, lyaw in slots:
            wx, wy = table.x + cs * lx - sn * ly, table.y + sn * lx + cs * ly
            cand = self.make("chair", cv, cseed, rid, wx, wy, 0.0, table.yaw + lyaw, "middle", "dining", gk)
            if self.floor_ok(rs, cand, cfg.member_margin):
                self.commit(rs, cand)
        return True

    def group_desk(self, rs: _RoomState, monitor: bool, lamp: bool) -> bool:
        cfg = self.cfg
        rid = rs.room.room_id
        dseed = self.new_seed()
        dinfo = asset_summary("table", 3, dseed)
        cseed = self.new_seed()
        cinfo = asset_summary("chair", 1, cseed)
        self.gcount += 1
        gk = self.gcount
        for _ in range(cfg.max_tries):
            p = self.wall_pose(rs, dinfo, kind="table", gkey=gk)
            if p is None:
                return False
            x, y, yaw = p[:3]
            cand = self.make("table", 3, dseed, rid, x, y, 0.0, yaw, "wall", "desk", gk)
            # keep room for the chair in front
            if self.floor_ok(rs, cand):
                desk = self.commit(rs, cand)
                break
        else:
            return False
        for lat in (float(self.rng.uniform(-0.12, 0.12)), 0.0):
            dx = float(dinfo.hi[0]) + 0.05 + float(cinfo.hi[0])
            cs, sn = math.cos(yaw), math.sin(yaw)
            wx, wy = desk.x + cs * dx - sn * lat, desk.y + sn * dx + cs * lat
            cand = self.make("chair", 1, cseed, rid, wx, wy, 0.0, yaw + math.pi, "middle", "desk", gk)
            if self.floor_ok(rs, cand, cfg.member_margin):
                self.commit(rs, cand)
                break
        if monitor:
            o = self.place_on_top(rs, "tv_monitor", 2, support_id=desk.id, tries=20)
            if o is not None:
                o.group, o.gkey = "desk", gk
        if lamp:
            self.place_on_top(rs, "table_lamp", int(self.rng.integers(2)), support_id=desk.id, tries=20)
        return True

    # -- room programme ----------------------------------------------------------------------
    def furnish(self, rs: _RoomState) -> None:
        cfg, rng = self.cfg, self.rng
        rt = rs.room.room_type
        area = rs.room.area
        dens = max(0.0, float(cfg.density))
        weights = dict(kinds_for_room(rt))
        ess = set()
        for opts in _ESSENTIALS.get(rt, ()):
            if len(opts) == 1:
                ess.add(opts[0])
            else:
                first = opts[int(rng.integers(len(opts)))]
                ess.add(first)
                if rng.random() < 0.3 * dens:
                    ess.add(opts[1] if first == opts[0] else opts[0])
        counts: dict[str, int] = {}
        for kind, w in weights.items():
            p = PRIORS[kind]
            r1, r2 = rng.random(), rng.random()
            if p.category is None:
                continue
            if kind in ess:
                n = max(1, p.min_count)
            else:
                prob = min(1.0, (0.7 if w == 2 else 0.22) * dens)
                if r1 >= prob:
                    continue
                n = max(1, p.min_count if w == 2 else 1)
            extra_p = min(1.0, 0.3 * dens * min(1.0, area / 16.0))
            extra = sum(1 for _ in range(max(0, p.max_count - n)) if rng.random() < extra_p)
            del r2
            counts[kind] = n + extra
        if rt == "bedroom" and "clothes" in counts:
            counts["clothes"] = min(counts["clothes"], 2)

        # --- groups
        if counts.get("bed"):
            # without the group: the same search with no nightstands (a bed that fits nowhere
            # is not tried again as a single object)
            n_st = (2 if rng.random() < 0.6 else 1) if rng.random() < _group("bedside").probability else 0
            self.group_bedside(rs, n_st)
            counts["bed"] -= 1
        if counts.get("sofa"):
            gw = dict(_group("tv_lounge").rooms).get(rt, 0)
            if gw and rng.random() < (_group("tv_lounge").probability if gw == 2 else 0.4):
                coffee = bool(counts.get("table")) or rng.random() < 0.3
                arm = bool(counts.get("seating")) and rng.random() < 0.7
                ok, got_c, got_a = self.group_tv_lounge(rs, coffee, arm)
                if ok:
                    counts["sofa"] -= 1
                    counts["tv_monitor"] = 0
                    if got_c and counts.get("table"):
                        counts["table"] -= 1
                    if got_a and counts.get("seating"):
                        counts["seating"] -= 1
        if counts.get("table"):
            order = ("desk", "dining") if rt in ("office", "bedroom") else ("dining", "desk")
            for gname in order:
                if not counts.get("table"):
                    break
                gw = dict(_group(gname).rooms).get(rt, 0)
                if not gw:
                    continue
                pr = _group(gname).probability if gw == 2 else 0.4
                if rng.random() >= pr:
                    continue
                if gname == "dining":
                    n_ch = int(rng.integers(2, 8))
                    if self.group_dining(rs, n_ch):
                        counts["table"] -= 1
                        if rt == "dining_room":
                            counts["chair"] = 0
                else:
                    r_mon = rng.random()
                    mon = (bool(counts.get("tv_monitor")) and rt == "office") or r_mon < 0.3
                    lamp = rng.random() < 0.3
                    if self.group_desk(rs, mon, lamp):
                        counts["table"] -= 1
                        if counts.get("chair"):
                            counts["chair"] -= 1
                        if mon and counts.get("tv_monitor"):
                            counts["tv_monitor"] -= 1

        # --- wishes by stage
        floor, walls, tops = [], [], []
        for kind, n in counts.items():
            for _ in range(n):
                vs = _SINGLE_VARIANTS.get(kind, {})
                choices = vs.get(rt, vs.get("*", tuple(range(num_variants(kind)))))
                if kind == "counter" and any(wh.kind == "counter" for wh in floor) and area > 14:
                    choices = (1, 0)
                if kind == "bathtub" and area < 6.0:
                    choices = (0,)
                v = int(_pick(rng, choices))
                a = _anchor(kind, v)
                w = _Wish(kind, v, kind in ess)
                if a == "on_wall":
                    walls.append(w)
                elif a == "on_top":
                    w.support_kinds = _ON.get(kind, PRIORS[kind].on)
                    tops.append(w)
                else:
                    floor.append(w)
        # essentials first, then big things first
        ess_order = [k for opts in _ESSENTIALS.get(rt, ()) for k in opts]

        def key(w):  # essentials in their listed order, then big things first
            if w.essential:
                return (0, ess_order.index(w.kind) if w.kind in ess_order else 99, 0.0)
            return (1, 0, -_NOMINAL_AREA.get(w.kind, 0.5))
        floor.sort(key=key)

        for w in floor:
            near = None
            if w.kind == "sink" and rt == "kitchen":
                near = next((o for o in rs.objs if o.kind == "counter" and o.anchor == "wall"), None)
            o = self.place_floor(rs, w.kind, w.variant, near=near)
            if o is None and w.essential:
                # other variants (another asset each) before giving up
                vs = _SINGLE_VARIANTS.get(w.kind, {})
                choices = vs.get(rt, vs.get("*", tuple(range(num_variants(w.kind)))))
                alts = [v for v in dict.fromkeys(choices) if v != w.variant
                        and _anchor(w.kind, v) not in ("on_wall", "on_top")]
                alts = [alts[i] for i in rng.permutation(len(alts))] + [w.variant]
                for v in alts[:2]:
                    o = self.place_floor(rs, w.kind, v, tries=max(10, cfg.max_tries // 2))
                    if o is not None:
                        break
                if o is None and w.kind == "bathtub" and "shower" not in ess:
                    self.place_floor(rs, "shower", int(rng.integers(num_variants("shower"))))

        for w in walls:
            o = self.place_on_wall(rs, w.kind, w.variant)
            if o is None and w.kind == "towel":
                self.place_on_top(rs, "towel", 2, support_kinds=_ON["towel"])

        for w in tops:
            o = self.place_on_top(rs, w.kind, w.variant, support_kinds=w.support_kinds)
            if o is None:
                fb = _FALLBACK.get(w.kind)
                if fb is None:
                    continue
                a = _anchor(w.kind, fb)
                if a == "on_wall":
                    self.place_on_wall(rs, w.kind, fb)
                elif a != "on_top":
                    self.place_floor(rs, w.kind, fb)

        # --- clutter
        lo, hi = cfg.clutter_per_room
        nclut = int(round(int(rng.integers(lo, hi + 1)) * dens)) if hi >= lo else 0
        ck = [(k, w) for k, w in weights.items() if PRIORS[k].category is None]
        if ck and nclut > 0:
            wts = np.array([w for _, w in ck], float)
            for _ in range(nclut):
                kind = ck[int(rng.choice(len(ck), p=wts / wts.sum()))][0]
                v = int(rng.integers(num_variants(kind)))
                a = PRIORS[kind].anchor
                if kind in ("vase", "box") and rng.random() < 0.5:
                    if self.place_on_top(rs, kind, v, support_kinds=_ON[kind]) is not None:
                        continue
                if a == "on_top":
                    self.place_on_top(rs, kind, v, support_kinds=PRIORS[kind].on)
                else:
                    self.place_floor(rs, kind, v)

    def run(self) -> tuple[PlacedObject, ...]:
        # big public rooms first does not matter: rooms are independent; keep plan order
        for rs in self.rooms:
            self.furnish(rs)
        out = []
        for o in self.objs:
            out.append(PlacedObject(
                instance_id=o.id, kind=o.kind, category=o.category, variant=o.variant, asset_seed=o.seed,
                room_id=o.room, position=(_r(o.x), _r(o.y), _r(o.z)), yaw=_r(math.remainder(o.yaw, 2 * math.pi)),
                support=o.support, group=o.group,
                footprint=tuple((_r(p[0]), _r(p[1])) for p in o.quad)))
        return tuple(out)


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
    return _Placer(plan, int(seed), config).run()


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


# ---------------------------------------------------------------------------------------------
# debug drawing

def _kind_color(kind: str) -> tuple[int, int, int]:
    import hashlib

    h = hashlib.sha256(kind.encode()).digest()
    return (40 + h[0] % 170, 40 + h[1] % 170, 40 + h[2] % 170)


def draw_placement(plan: FloorPlan, objects, path, px_per_m: int = 60) -> None:
    """Write a PNG: rooms (light tint by type), walls black, doors orange with brown leaves,
    open connections green, door clearance zones hatched grey, floor footprints filled with a
    colour per kind (darker outline, a line from the centre to the front), on-wall objects as
    thick bars, on-top objects outlined, labels with kind and instance id."""
    import cv2

    from rimbench.scenes.floorplan import ROOM_TYPE_COLORS, draw_structure, plan_canvas

    img, px = plan_canvas(plan, px_per_m)

    def poly(pts):
        return np.array([px(float(a), float(b)) for a, b in pts], np.int32)

    for r in plan.rooms:
        c = ROOM_TYPE_COLORS.get(r.room_type, (200, 200, 200))
        c = tuple(int(255 - (255 - v) * 0.45) for v in c)
        cv2.fillPoly(img, [poly(r.polygon)], c)
    for (zx0, zy0), (zx1, zy1) in plan.door_clearance_zones():
        cv2.rectangle(img, px(zx0, zy1), px(zx1, zy0), (215, 215, 215), 1)
    draw_structure(img, plan, px)
    objs = list(objects)
    order = sorted(objs, key=lambda o: (0 if (o.support is None and o.position[2] == 0.0) else 1))
    scale = px_per_m / 160.0
    for o in order:
        q = poly(o.footprint)
        col = _kind_color(o.kind)
        anchor = None if o.support is not None else ("on_wall" if o.position[2] > 0 else "floor")
        if o.support is not None:
            cv2.polylines(img, [q], True, (0, 0, 200), 2, cv2.LINE_AA)
        elif anchor == "on_wall":
            cv2.fillPoly(img, [q], (0, 0, 0))
            cv2.polylines(img, [q], True, col, 4, cv2.LINE_AA)
        else:
            cv2.fillPoly(img, [q], col)
            cv2.polylines(img, [q], True, tuple(int(v * 0.5) for v in col), 1, cv2.LINE_AA)
            c = np.mean(np.array(o.footprint), axis=0)
            f = c + 0.25 * np.array([math.cos(o.yaw), math.sin(o.yaw)])
            cv2.line(img, px(*c), px(*f), (255, 255, 255), 2, cv2.LINE_AA)
    for o in order:
        c = np.mean(np.array(o.footprint), axis=0)
        label = f"{o.kind.replace('_', ' ')[:10]}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        p = px(*c)
        cv2.putText(img, label, (p[0] - tw // 2, p[1] + th // 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 1,
                    cv2.LINE_AA)
    for r in plan.rooms:
        rect = max(r.rects, key=lambda q: (q[2] - q[0]) * (q[3] - q[1]))
        label = f"{r.room_id}:{r.room_type.replace('_room', '')}"
        p = px(rect[0] + 0.15, rect[3] - 0.3)
        cv2.putText(img, label, p, cv2.FONT_HERSHEY_SIMPLEX, px_per_m / 110.0, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
