"""Procedural multi-room floor plans (ProcTHOR-style constrained growth on a grid).

Pure geometry and data: no MuJoCo here; the scene builder turns a :class:`FloorPlan` into MJCF.

Conventions
-----------
* World frame: metres, x east, y north, z up; the house footprint's lower-left corner is at
  (0, 0) (before any void strip is trimmed off, so ``bounds()`` may start a little above 0).
* ``Room.polygon`` is the CCW outline on the **wall centre lines**: the rooms' polygons tile
  the house footprint exactly with no gaps or overlaps.  The walkable floor is that outline
  inset by ``wall_thickness / 2`` (``Room.interior_polygon``).
* Every wall is a pair of half-thickness boxes, one on each side of the centre line, so each
  room's side can carry its own paint (``WallBox.room_id``); the outside half of exterior walls
  has ``room_id=None`` and material ``"exterior_plaster"``.  Boxes never overlap each other.
* Doors are gaps in the wall (clear width ``Opening.width``) with a lintel from
  ``door_height`` to the ceiling; their leaf is a thin box swung fully open and lying flat
  against the wall next to the gap (or, where there is no room for that, opened 90 degrees at
  the jamb), never inside the gap.  Open connections are gaps over the full wall height.

Algorithm (see reference.md section 4)
--------------------------------------
1. Pick a weighted room spec (a multiset of room types) with ``min_rooms <= n <= max_rooms``.
2. Sample a target area for each room from ``room_area_ranges``; size a (possibly L-shaped,
   "notched") footprint with a sampled aspect ratio to hold them.  A corridor, when the spec
   has one, is laid first as a straight 1.5 m strip along the long axis.
3. Seed each room as a ``min_room_width`` square (public rooms apart, bathrooms near bedrooms
   or the corridor, kitchens/dining near the living room), grow them as rectangles in
   proportion to their area deficit, then let rooms still short of target grow an L arm, then
   grow everything to fill the remaining cells; pockets no room can absorb become void if they
   touch the outside.  Attempts that leave a room thinner than ``min_room_width``, of
   implausible area, or not rectangle/L shaped are rejected and re-drawn from the same rng.
4. Connect rooms: maximum spanning tree over the adjacency graph with type-pair preferences
   (bathrooms are leaves reached by one door), plus extra loops; kitchen/dining-living pairs
   become wide open connections with ``open_connection_prob``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from rimbench.errors import RimbenchError
from rimbench.scenes.exact import exp, norm

ROOM_TYPES = ("living_room", "kitchen", "dining_room", "bedroom", "bathroom", "office", "gym", "corridor")

# Target areas (m^2) sampled uniformly per room; the corridor's area follows from its length.
DEFAULT_AREA_RANGES = (
    ("living_room", 24.0, 48.0),
    ("kitchen", 10.0, 20.0),
    ("dining_room", 12.0, 22.0),
    ("bedroom", 11.0, 24.0),
    ("bathroom", 4.5, 10.0),
    ("office", 9.0, 15.0),
    ("gym", 14.0, 26.0),
    ("corridor", 8.0, 45.0),
)

# Final areas outside these bounds make an attempt fail (growth overshoots its targets a bit).
AREA_LIMITS = {
    "living_room": (16.0, 70.0),
    "kitchen": (7.0, 30.0),
    "dining_room": (8.0, 33.0),
    "bedroom": (8.0, 36.0),
    "bathroom": (3.0, 15.0),
    "office": (6.0, 23.0),
    "gym": (9.0, 38.0),
    "corridor": (3.0, 68.0),
}

_L, _K, _D, _B, _T, _O, _G, _C = ROOM_TYPES

# (weight, room types) like ProcTHOR's room specs.  Room ids follow the listed order.
DEFAULT_ROOM_SPECS = (
    # 1 room (studios)
    (0.7, (_L,)),
    (0.4, (_B,)),
    (0.3, (_K,)),
    # 2 rooms
    (1.5, (_B, _T)),
    (1.5, (_L, _K)),
    (0.8, (_L, _T)),
    # 3 rooms
    (2.5, (_L, _K, _T)),
    (2.5, (_L, _B, _T)),
    (1.0, (_L, _K, _D)),
    # 4 rooms
    (5.0, (_L, _K, _B, _T)),
    (1.2, (_L, _K, _D, _T)),
    (1.0, (_L, _K, _O, _T)),
    # 5 rooms
    (3.0, (_L, _K, _B, _B, _T)),
    (2.0, (_L, _K, _D, _B, _T)),
    (1.0, (_L, _K, _B, _O, _T)),
    (0.8, (_L, _K, _B, _G, _T)),
    # 6 rooms
    (3.0, (_L, _K, _D, _B, _B, _T)),
    (3.0, (_L, _K, _B, _B, _T, _C)),
    (1.5, (_L, _K, _B, _O, _T, _C)),
    # 7 rooms
    (3.0, (_L, _K, _D, _B, _B, _T, _C)),
    (1.5, (_L, _K, _B, _B, _B, _T, _C)),
    (1.2, (_L, _K, _D, _B, _O, _T, _G)),
    # 8 rooms
    (3.0, (_L, _K, _D, _B, _B, _T, _T, _C)),
    (1.5, (_L, _K, _D, _B, _B, _B, _T, _C)),
    (1.5, (_L, _K, _B, _B, _O, _G, _T, _C)),
)


def _tex(builtin, rgb1, rgb2=None, mark="none", markrgb=None, random=0.0, size=512):
    t = {"builtin": builtin, "rgb1": list(rgb1), "rgb2": list(rgb2 if rgb2 is not None else rgb1),
         "mark": mark, "width": size, "height": size}
    if markrgb is not None:
        t["markrgb"] = list(markrgb)
    if random:
        t["random"] = random
    return t


# Named materials: "rgba" multiplies the texture; "texture" holds the attributes of a MuJoCo
# <texture type="2d" builtin=.../>; "texrepeat" (with texuniform=True: repeats per metre).
MATERIALS: dict[str, dict] = {
    # floors
    "oak_floor": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.62, 0.45, 0.28], [0.56, 0.40, 0.24],
                  mark="edge", markrgb=[0.45, 0.32, 0.19]), "texrepeat": [0.5, 2.0], "texuniform": True,
                  "reflectance": 0.05},
    "walnut_floor": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.40, 0.27, 0.17], [0.36, 0.24, 0.15],
                     mark="edge", markrgb=[0.28, 0.18, 0.11]), "texrepeat": [0.5, 2.0], "texuniform": True,
                     "reflectance": 0.05},
    "tile_floor": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.86, 0.86, 0.84], [0.80, 0.80, 0.78],
                   mark="edge", markrgb=[0.55, 0.55, 0.55]), "texrepeat": [1.67, 1.67], "texuniform": True,
                   "reflectance": 0.1},
    "tile_floor_slate": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.35, 0.37, 0.40],
                         [0.31, 0.33, 0.36], mark="edge", markrgb=[0.2, 0.2, 0.2]),
                         "texrepeat": [1.25, 1.25], "texuniform": True, "reflectance": 0.1},
    "carpet_grey": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.50, 0.50, 0.52], mark="random",
                    markrgb=[0.42, 0.42, 0.44], random=0.3), "texrepeat": [2.0, 2.0], "texuniform": True,
                    "reflectance": 0.0},
    "carpet_beige": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.76, 0.69, 0.58], mark="random",
                     markrgb=[0.68, 0.61, 0.50], random=0.3), "texrepeat": [2.0, 2.0], "texuniform": True,
                     "reflectance": 0.0},
    "concrete_floor": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.60, 0.60, 0.58], mark="random",
                       markrgb=[0.52, 0.52, 0.50], random=0.15), "texrepeat": [1.0, 1.0], "texuniform": True,
                       "reflectance": 0.05},
    "rubber_floor": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.16, 0.16, 0.17], [0.20, 0.20, 0.21],
                     mark="edge", markrgb=[0.1, 0.1, 0.1]), "texrepeat": [1.0, 1.0], "texuniform": True,
                     "reflectance": 0.0},
    # walls
    "paint_white": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.92, 0.92, 0.90]),
                    "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "paint_cream": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.93, 0.88, 0.76]),
                    "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "paint_sage": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.66, 0.74, 0.62]),
                   "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "paint_blue": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.62, 0.72, 0.84]),
                   "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "paint_grey": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.70, 0.70, 0.72]),
                   "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "paint_terracotta": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.80, 0.58, 0.46]),
                         "texrepeat": [1.0, 1.0], "texuniform": True, "reflectance": 0.0},
    "tile_wall": {"rgba": [1, 1, 1, 1], "texture": _tex("checker", [0.92, 0.94, 0.95], [0.90, 0.92, 0.93],
                  mark="edge", markrgb=[0.65, 0.67, 0.68]), "texrepeat": [4.0, 4.0], "texuniform": True,
                  "reflectance": 0.15},
    "exterior_plaster": {"rgba": [1, 1, 1, 1], "texture": _tex("flat", [0.78, 0.75, 0.70], mark="random",
                         markrgb=[0.72, 0.69, 0.64], random=0.1), "texrepeat": [1.0, 1.0],
                         "texuniform": True, "reflectance": 0.0},
}

FLOOR_CHOICES = {
    "living_room": ("oak_floor", "walnut_floor", "carpet_beige"),
    "kitchen": ("tile_floor", "tile_floor_slate", "oak_floor"),
    "dining_room": ("oak_floor", "walnut_floor", "tile_floor"),
    "bedroom": ("carpet_grey", "carpet_beige", "oak_floor"),
    "bathroom": ("tile_floor", "tile_floor_slate"),
    "office": ("carpet_grey", "oak_floor", "walnut_floor"),
    "gym": ("rubber_floor", "concrete_floor"),
    "corridor": ("oak_floor", "walnut_floor", "tile_floor"),
}
WALL_CHOICES = {
    "living_room": ("paint_white", "paint_cream", "paint_sage", "paint_terracotta"),
    "kitchen": ("tile_wall", "paint_white", "paint_cream"),
    "dining_room": ("paint_white", "paint_cream", "paint_terracotta", "paint_sage"),
    "bedroom": ("paint_white", "paint_blue", "paint_sage", "paint_cream"),
    "bathroom": ("tile_wall",),
    "office": ("paint_white", "paint_grey", "paint_sage"),
    "gym": ("paint_white", "paint_grey"),
    "corridor": ("paint_white", "paint_cream"),
}
EXTERIOR_MATERIAL = "exterior_plaster"

# Pairs that become open connections with probability open_connection_prob.
_OPEN_PAIRS = {frozenset((_K, _L)), frozenset((_D, _L)), frozenset((_K, _D))}
# Preference of an opening between two (non-bathroom) room types for the spanning tree.
_PAIR_PREF = {
    frozenset((_L, _K)): 5.0, frozenset((_L, _D)): 5.0, frozenset((_K, _D)): 4.0,
    frozenset((_C, _L)): 5.0, frozenset((_C, _B)): 4.5, frozenset((_C, _O)): 4.0, frozenset((_C, _G)): 4.0,
    frozenset((_C, _K)): 3.0, frozenset((_C, _D)): 3.0,
    frozenset((_L, _B)): 2.0, frozenset((_L, _O)): 2.5, frozenset((_L, _G)): 2.0,
    frozenset((_B,)): 0.3, frozenset((_K, _B)): 0.5, frozenset((_D, _B)): 0.8,
}
_BATH_PREF = {_B: 4.0, _C: 5.0, _L: 2.0, _O: 1.0, _G: 2.0, _D: 0.5, _K: 0.3}
# Probability that a non-tree adjacency also gets an opening (extra loops).
_LOOP_PROB_PUBLIC = 0.6   # among living/kitchen/dining
_LOOP_PROB_CORRIDOR = 0.7
_LOOP_PROB_OTHER = 0.12


@dataclass(frozen=True)
class FloorPlanConfig:
    """Parameters of :func:`generate_floorplan` (lengths in metres, areas in m^2).

    ``room_specs``: tuple of ``(weight, (room_type, ...))``; only specs with
    ``min_rooms <= len(types) <= max_rooms`` (and fitting ``max_extent``) are drawn.
    ``room_area_ranges``: tuple of ``(room_type, min_m2, max_m2)`` target areas.
    ``door_margin``: minimum wall left between an opening and the end of the shared wall
    segment (so a door needs a shared segment of ``width + 2 * door_margin``).
    ``open_min_width``: narrowest open connection.  ``door_height``: lintel bottom.
    ``door_clearance``: depth of the keep-free zones each side of an opening.
    ``min_room_width``: no part of a room (but the corridor) is narrower than this.
    ``corridor_width``: corridor width, rounded to the grid and kept within 1.2-1.6 m.
    ``notch_prob``: chance that a house of 3+ rooms has an L-shaped (notched) footprint.
    ``max_attempts``: growth attempts before the generator gives up (internal failure).
    """

    min_rooms: int = 1
    max_rooms: int = 8
    cell: float = 0.5
    wall_thickness: float = 0.12
    wall_height_range: tuple[float, float] = (2.5, 3.0)
    door_width_range: tuple[float, float] = (1.0, 1.2)
    open_connection_prob: float = 0.6
    max_extent: float = 30.0
    room_specs: tuple = DEFAULT_ROOM_SPECS
    room_area_ranges: tuple = DEFAULT_AREA_RANGES
    door_margin: float = 0.15
    open_min_width: float = 1.5
    door_height: float = 2.1
    door_clearance: float = 0.6
    min_room_width: float = 1.5
    corridor_width: float = 1.5
    notch_prob: float = 0.35
    max_attempts: int = 400


@dataclass(frozen=True)
class Room:
    room_id: int
    room_type: str
    polygon: tuple[tuple[float, float], ...]  # CCW, on wall centre lines, rectangle or L
    floor_material: str
    wall_material: str

    @property
    def rects(self) -> tuple[tuple[float, float, float, float], ...]:
        """The polygon as 1-2 disjoint rectangles (xmin, ymin, xmax, ymax)."""
        return _polygon_rects(self.polygon)

    @property
    def area(self) -> float:
        return float(sum((r[2] - r[0]) * (r[3] - r[1]) for r in self.rects))

    @property
    def centroid(self) -> tuple[float, float]:
        """Area centroid (for an L-shape it can lie outside the room; see ``rects``)."""
        a = cx = cy = 0.0
        for x0, y0, x1, y1 in self.rects:
            ra = (x1 - x0) * (y1 - y0)
            a += ra
            cx += ra * (x0 + x1) / 2
            cy += ra * (y0 + y1) / 2
        return (cx / a, cy / a)

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        xs = [p[0] for p in self.polygon]
        ys = [p[1] for p in self.polygon]
        return ((min(xs), min(ys)), (max(xs), max(ys)))

    def interior_polygon(self, wall_thickness: float = 0.12) -> tuple[tuple[float, float], ...]:
        """The walkable floor outline: ``polygon`` inset by half the wall thickness."""
        return _inset_polygon(self.polygon, wall_thickness / 2)

    def interior_rects(self, wall_thickness: float = 0.12) -> tuple[tuple[float, float, float, float], ...]:
        return _polygon_rects(self.interior_polygon(wall_thickness))

    def contains(self, x: float, y: float) -> bool:
        return any(x0 <= x < x1 and y0 <= y < y1 for x0, y0, x1, y1 in self.rects)


@dataclass(frozen=True)
class Opening:
    """A door or open connection through the wall between ``rooms``.

    ``center`` is on the wall centre line; ``axis`` is the direction the wall runs; the clear
    gap spans ``center -/+ width / 2`` along ``axis`` through the whole wall thickness.
    ``leaf_center``/``leaf_half_size`` give the open door leaf as a box (doors only)."""

    rooms: tuple[int, int]
    center: tuple[float, float]
    width: float
    axis: str
    kind: str
    height: float
    leaf_center: tuple[float, float, float] | None = None
    leaf_half_size: tuple[float, float, float] | None = None
    leaf_room: int | None = None

    @property
    def interval(self) -> tuple[float, float]:
        c = self.center[0] if self.axis == "x" else self.center[1]
        return (c - self.width / 2, c + self.width / 2)

    def clear_rect(self, width: float, depth: float) -> tuple[tuple[float, float], tuple[float, float]]:
        """Rectangle ``width`` along the wall and ``depth`` across it, centred on the gap."""
        cx, cy = self.center
        if self.axis == "x":
            return ((cx - width / 2, cy - depth / 2), (cx + width / 2, cy + depth / 2))
        return ((cx - depth / 2, cy - width / 2), (cx + depth / 2, cy + width / 2))


@dataclass(frozen=True)
class WallBox:
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    material: str
    room_id: int | None


@dataclass(frozen=True)
class Light:
    position: tuple[float, float, float]
    room_id: int


@dataclass(frozen=True)
class FloorPlan:
    seed: int
    rooms: tuple[Room, ...]
    openings: tuple[Opening, ...]
    walls: tuple[WallBox, ...]
    lights: tuple[Light, ...]
    wall_height: float
    wall_thickness: float = 0.12
    door_clearance: float = 0.6
    spec: tuple[str, ...] = field(default=())

    def room_at(self, x: float, y: float) -> Room | None:
        """The room whose centre-line outline contains (x, y) (half-open), else None."""
        for r in self.rooms:
            if r.contains(x, y):
                return r
        return None

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Bounding box of everything solid (outer faces of the exterior walls)."""
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for w in self.walls:
            c = np.array(w.center[:2])
            h = np.array(w.half_size[:2])
            lo = np.minimum(lo, c - h)
            hi = np.maximum(hi, c + h)
        if not self.walls:
            (x0, y0), (x1, y1) = self.rooms[0].bounds
            return ((x0, y0), (x1, y1))
        return ((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))

    def door_clearance_zones(self, depth: float | None = None) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Rectangles ((xmin, ymin), (xmax, ymax)) furniture must avoid: for every opening one
        zone each side, as wide as the gap and ``depth`` (default ``door_clearance``, 0.6 m)
        deep from the wall face, plus each door leaf's footprint grown by 0.05 m."""
        d = self.door_clearance if depth is None else depth
        h = self.wall_thickness / 2
        zones = []
        for o in self.openings:
            a, b = o.interval
            c = o.center[1] if o.axis == "x" else o.center[0]
            for lo, hi in ((c - h - d, c - h), (c + h, c + h + d)):
                if o.axis == "x":
                    zones.append(((a, lo), (b, hi)))
                else:
                    zones.append(((lo, a), (hi, b)))
            if o.leaf_center is not None:
                (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
                zones.append(((lx - hx - 0.05, ly - hy - 0.05), (lx + hx + 0.05, ly + hy + 0.05)))
        return [((_r(z[0][0]), _r(z[0][1])), (_r(z[1][0]), _r(z[1][1]))) for z in zones]

    def to_dict(self) -> dict:
        used = sorted({r.floor_material for r in self.rooms} | {r.wall_material for r in self.rooms}
                      | {w.material for w in self.walls})
        return {
            "seed": int(self.seed),
            "spec": list(self.spec),
            "wall_height": _r(self.wall_height),
            "wall_thickness": _r(self.wall_thickness),
            "rooms": [{"room_id": r.room_id, "room_type": r.room_type,
                       "polygon": [[_r(x), _r(y)] for x, y in r.polygon],
                       "floor_material": r.floor_material, "wall_material": r.wall_material,
                       "area": _r(r.area)} for r in self.rooms],
            "openings": [{"rooms": list(o.rooms), "center": [_r(o.center[0]), _r(o.center[1])],
                          "width": _r(o.width), "axis": o.axis, "kind": o.kind, "height": _r(o.height),
                          "leaf_center": None if o.leaf_center is None else [_r(v) for v in o.leaf_center],
                          "leaf_half_size": None if o.leaf_half_size is None else [_r(v) for v in o.leaf_half_size],
                          "leaf_room": o.leaf_room} for o in self.openings],
            "walls": [{"center": [_r(v) for v in w.center], "half_size": [_r(v) for v in w.half_size],
                       "material": w.material, "room_id": w.room_id} for w in self.walls],
            "lights": [{"position": [_r(v) for v in li.position], "room_id": li.room_id} for li in self.lights],
            "materials": {m: MATERIALS[m] for m in used},
        }


def _r(v: float) -> float:
    return round(float(v), 4) + 0.0


# ---------------------------------------------------------------------------------------------
# polygon helpers


def _polygon_rects(poly) -> tuple[tuple[float, float, float, float], ...]:
    """Decompose a rectilinear simple polygon into x-slabs, merging equal neighbours."""
    xs = sorted({round(p[0], 9) for p in poly})
    n = len(poly)
    edges = [(poly[i], poly[(i + 1) % n]) for i in range(n)]
    slabs = []
    for xa, xb in zip(xs[:-1], xs[1:]):
        xm = (xa + xb) / 2
        ys = sorted(p0[1] for p0, p1 in edges
                    if abs(p0[1] - p1[1]) < 1e-9 and min(p0[0], p1[0]) < xm < max(p0[0], p1[0]))
        ivs = tuple((ys[k], ys[k + 1]) for k in range(0, len(ys) - 1, 2))
        if slabs and slabs[-1][2] == ivs and abs(slabs[-1][1] - xa) < 1e-9:
            slabs[-1][1] = xb
        else:
            slabs.append([xa, xb, ivs])
    out = []
    for xa, xb, ivs in slabs:
        for y0, y1 in ivs:
            out.append((float(xa), float(y0), float(xb), float(y1)))
    return tuple(out)


def _inset_polygon(poly, d):
    n = len(poly)
    out = []
    for i in range(n):
        p_prev, p, p_next = np.array(poly[i - 1]), np.array(poly[i]), np.array(poly[(i + 1) % n])
        e1 = p - p_prev
        e2 = p_next - p
        n1 = np.array([-e1[1], e1[0]]) / norm(e1)  # left normal = inward for CCW
        n2 = np.array([-e2[1], e2[0]]) / norm(e2)
        q = p + d * (n1 + n2)
        out.append((_r(q[0]), _r(q[1])))
    return tuple(out)


def _mask_polygon(mask: np.ndarray, ox: float, oy: float, c: float):
    """CCW outline of a single simply-connected cell mask (mask[i, j], i along x)."""
    nxt = {}
    ii, jj = np.nonzero(mask)
    m = np.pad(mask, 1)
    for i, j in zip(ii.tolist(), jj.tolist()):
        pi, pj = i + 1, j + 1
        if not m[pi, pj - 1]:
            nxt[(i, j)] = (i + 1, j)
        if not m[pi + 1, pj]:
            nxt[(i + 1, j)] = (i + 1, j + 1)
        if not m[pi, pj + 1]:
            nxt[(i + 1, j + 1)] = (i, j + 1)
        if not m[pi - 1, pj]:
            nxt[(i, j + 1)] = (i, j)
    start = min(nxt)
    loop = [start]
    p = nxt[start]
    while p != start:
        loop.append(p)
        p = nxt[p]
    pts = []
    n = len(loop)
    for k in range(n):
        a, b, cc = loop[k - 1], loop[k], loop[(k + 1) % n]
        if (b[0] - a[0]) * (cc[1] - b[1]) - (b[1] - a[1]) * (cc[0] - b[0]) != 0:
            pts.append(b)
    return tuple((_r(ox + i * c), _r(oy + j * c)) for i, j in pts)


def _corner_count(mask: np.ndarray) -> tuple[int, bool]:
    """(number of outline corners, has a diagonal pinch) of a boolean cell mask."""
    m = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), np.int8)
    m[1:-1, 1:-1] = mask
    a, b, cc, d = m[:-1, :-1], m[1:, :-1], m[:-1, 1:], m[1:, 1:]
    s = a + b + cc + d
    corners = int(np.count_nonzero((s == 1) | (s == 3)))
    pinch = bool(np.any((s == 2) & (a == d)))
    return corners, pinch


def _thin_cells(mask: np.ndarray, k: int) -> bool:
    """True if some cell of mask is not covered by any k x k square inside mask."""
    if k <= 1:
        return False
    nx, ny = mask.shape
    if nx < k or ny < k:
        return bool(mask.any())
    cs = np.zeros((nx + 1, ny + 1), np.int32)
    cs[1:, 1:] = mask
    cs = cs.cumsum(0).cumsum(1)
    win = cs[k:, k:] - cs[:-k, k:] - cs[k:, :-k] + cs[:-k, :-k]  # window starting at (i, j)
    full = (win == k * k).astype(np.int32)
    # dilate: cell (i,j) covered if any full window starts in [i-k+1, i] x [j-k+1, j]
    cs2 = np.zeros((full.shape[0] + 2 * k - 1, full.shape[1] + 2 * k - 1), np.int32)
    cs2[k:k + full.shape[0], k:k + full.shape[1]] = full
    cs2 = cs2.cumsum(0).cumsum(1)
    cov = cs2[k:, k:] - cs2[:-k, k:] - cs2[k:, :-k] + cs2[:-k, :-k]
    cov = cov[: nx, : ny] > 0
    return bool(np.any(mask & ~cov))


# ---------------------------------------------------------------------------------------------
# config validation


def _fail(msg: str):
    raise RimbenchError(msg)


def _validate(cfg: FloorPlanConfig) -> tuple[list, dict, int]:
    """(room specs that fit, area range per room type, min room width in cells) of a valid
    config; a RimbenchError naming the first bad field otherwise."""
    _validate_scalars(cfg)
    k = int(math.ceil(cfg.min_room_width / cfg.cell - 1e-9))
    if cfg.min_room_width <= 0 or k * cfg.cell < cfg.door_width_range[1] + 2 * cfg.door_margin:
        _fail(f"FloorPlanConfig.min_room_width={cfg.min_room_width}: must be > 0 and hold a door "
              f"({cfg.door_width_range[1] + 2 * cfg.door_margin:.2f} m)")
    cw = max(1, int(round(cfg.corridor_width / cfg.cell)))
    if cfg.max_extent <= 0:
        _fail(f"FloorPlanConfig.max_extent={cfg.max_extent}: must be > 0")
    ranges = _validate_area_ranges(cfg)
    specs = _validate_room_specs(cfg, ranges)
    # fit within max_extent: the smallest footprint of each spec (square house of the min areas)
    fitting = []
    need_min = math.inf
    for w, types in specs:
        a = sum(ranges[t][0] for t in types if t != _C)
        if _C in types:
            a += cw * cfg.cell * 2 * k * cfg.cell
        side = math.sqrt(a) + cfg.wall_thickness
        side = max(side, k * cfg.cell + cfg.wall_thickness)
        need_min = min(need_min, side)
        if side * 1.05 <= cfg.max_extent:
            fitting.append((w, types))
    if not fitting:
        _fail(f"FloorPlanConfig.max_extent={cfg.max_extent}: too small for the requested rooms "
              f"(needs at least {need_min * 1.05:.1f} m)")
    return fitting, ranges, k


def _validate_scalars(cfg: FloorPlanConfig) -> None:
    for name in ("cell", "wall_thickness", "open_connection_prob", "max_extent", "door_margin",
                 "open_min_width", "door_height", "door_clearance", "min_room_width", "corridor_width",
                 "notch_prob"):
        v = getattr(cfg, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            _fail(f"FloorPlanConfig.{name}={v!r}: must be a finite number")
    for name in ("min_rooms", "max_rooms", "max_attempts"):
        v = getattr(cfg, name)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
            _fail(f"FloorPlanConfig.{name}={v!r}: must be an integer")
    if cfg.min_rooms < 1:
        _fail(f"FloorPlanConfig.min_rooms={cfg.min_rooms}: must be >= 1")
    if cfg.max_rooms < cfg.min_rooms:
        _fail(f"FloorPlanConfig.max_rooms={cfg.max_rooms}: must be >= min_rooms={cfg.min_rooms}")
    if cfg.max_attempts < 1:
        _fail(f"FloorPlanConfig.max_attempts={cfg.max_attempts}: must be >= 1")
    if not (0.05 <= cfg.cell <= 1.0):
        _fail(f"FloorPlanConfig.cell={cfg.cell}: must be in [0.05, 1.0] m")
    if not (0.0 < cfg.wall_thickness <= 0.4):
        _fail(f"FloorPlanConfig.wall_thickness={cfg.wall_thickness}: must be in (0, 0.4] m")
    if not (cfg.wall_thickness / 2 < cfg.door_margin):
        _fail(f"FloorPlanConfig.door_margin={cfg.door_margin}: must exceed wall_thickness/2="
              f"{cfg.wall_thickness / 2}")
    for name in ("wall_height_range", "door_width_range"):
        v = getattr(cfg, name)
        if (not isinstance(v, (tuple, list)) or len(v) != 2
                or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
            _fail(f"FloorPlanConfig.{name}={v!r}: must be a (min, max) pair of numbers")
        if v[0] <= 0 or v[1] < v[0]:
            _fail(f"FloorPlanConfig.{name}={tuple(v)}: needs 0 < min <= max")
    if cfg.door_width_range[0] < 0.8:
        _fail(f"FloorPlanConfig.door_width_range={tuple(cfg.door_width_range)}: doors must be >= 0.8 m wide")
    if not (0.0 < cfg.door_height < cfg.wall_height_range[0]):
        _fail(f"FloorPlanConfig.door_height={cfg.door_height}: must be in (0, wall_height_range min="
              f"{cfg.wall_height_range[0]})")
    for name in ("open_connection_prob", "notch_prob"):
        if not (0.0 <= getattr(cfg, name) <= 1.0):
            _fail(f"FloorPlanConfig.{name}={getattr(cfg, name)}: must be in [0, 1]")
    if cfg.open_min_width < cfg.door_width_range[0]:
        _fail(f"FloorPlanConfig.open_min_width={cfg.open_min_width}: must be >= door_width_range min")
    if cfg.door_clearance < 0:
        _fail(f"FloorPlanConfig.door_clearance={cfg.door_clearance}: must be >= 0")


def _validate_area_ranges(cfg: FloorPlanConfig) -> dict[str, tuple[float, float]]:
    ranges = {}
    try:
        for t, lo, hi in cfg.room_area_ranges:
            if t not in ROOM_TYPES:
                _fail(f"FloorPlanConfig.room_area_ranges: unknown room type {t!r}; known: {', '.join(ROOM_TYPES)}")
            if not (0 < lo <= hi):
                _fail(f"FloorPlanConfig.room_area_ranges[{t!r}]=({lo}, {hi}): needs 0 < min <= max")
            ranges[t] = (float(lo), float(hi))
    except (TypeError, ValueError):
        _fail(f"FloorPlanConfig.room_area_ranges={cfg.room_area_ranges!r}: must be (type, min, max) triples")
    return ranges


def _validate_room_specs(cfg: FloorPlanConfig, ranges) -> list[tuple[float, tuple[str, ...]]]:
    """The weighted room specs with min_rooms..max_rooms rooms and a weight above 0."""
    specs = []
    try:
        items = list(cfg.room_specs)
    except TypeError:
        _fail(f"FloorPlanConfig.room_specs={cfg.room_specs!r}: must be a tuple of (weight, room types)")
    for item in items:
        try:
            w, types = item
            types = tuple(types)
        except (TypeError, ValueError):
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: must be (weight, (room_type, ...))")
        if not isinstance(w, (int, float)) or not (w >= 0) or not math.isfinite(w):
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: weight must be >= 0")
        if not types:
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: needs at least one room")
        for t in types:
            if t not in ROOM_TYPES:
                _fail(f"FloorPlanConfig.room_specs: unknown room type {t!r}; known: {', '.join(ROOM_TYPES)}")
            if t not in ranges:
                _fail(f"FloorPlanConfig.room_area_ranges: no area range for room type {t!r}")
        if types.count(_C) > 1:
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: at most one corridor per house")
        if types.count(_C) and len(types) < 3:
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: a corridor needs at least 2 other rooms")
        if types.count(_T) == len(types) and len(types) > 1:
            _fail(f"FloorPlanConfig.room_specs entry {item!r}: bathrooms need a non-bathroom room to open onto")
        if cfg.min_rooms <= len(types) <= cfg.max_rooms and w > 0:
            specs.append((float(w), types))
    if not specs:
        _fail(f"FloorPlanConfig.room_specs: no spec with weight > 0 has between min_rooms={cfg.min_rooms} "
              f"and max_rooms={cfg.max_rooms} rooms")
    return specs


# ---------------------------------------------------------------------------------------------
# growth on the grid

FREE = -2
_MAX_ROOM_ASPECT = 3.0  # bounding-box aspect ratio limit for rooms other than the corridor
VOID = -1
_DIRS = ((1, 0), (-1, 0), (0, 1), (0, -1))


class _Fail(Exception):
    pass


def _strip(rect, d):
    """Cells just beyond side d of rect (x0, y0, x1, y1): index slices into the grid."""
    x0, y0, x1, y1 = rect
    if d == 0:
        return (slice(x1, x1 + 1), slice(y0, y1))
    if d == 1:
        return (slice(x0 - 1, x0), slice(y0, y1))
    if d == 2:
        return (slice(x0, x1), slice(y1, y1 + 1))
    return (slice(x0, x1), slice(y0 - 1, y0))


def _grown(rect, d, n=1):
    x0, y0, x1, y1 = rect
    if d == 0:
        return (x0, y0, x1 + n, y1)
    if d == 1:
        return (x0 - n, y0, x1, y1)
    if d == 2:
        return (x0, y0, x1, y1 + n)
    return (x0, y0 - n, x1, y1)


def _aspect(rect):
    w = rect[2] - rect[0]
    h = rect[3] - rect[1]
    return max(w, h) / max(1, min(w, h))


def _attempt(rng, types, ranges, k, cfg: FloorPlanConfig):
    """One try at dividing a sampled footprint among the rooms: (grid of room indices, target
    areas). Raises _Fail when the rooms do not fit; the caller re-draws from the same rng."""
    n = len(types)
    target_areas = np.array([0.0 if t == _C else rng.uniform(*ranges[t]) for t in types])
    grid, corridor_fraction, swap = _footprint(rng, n, float(target_areas.sum()), _C in types, k, cfg)
    rects: list[list] = [[] for _ in range(n)]
    if _C in types:
        _lay_corridor(rng, grid, types.index(_C), rects, corridor_fraction, k, cfg)
    _seed_rooms(rng, grid, types, rects, k, cfg.cell)
    target_cells = target_areas / (cfg.cell * cfg.cell)
    growers = [i for i in range(n) if types[i] != _C]
    _grow_rectangles(rng, grid, rects, growers, target_cells)
    _grow_arms(rng, grid, rects, growers, target_cells, k)
    # fill the rest (any room, rectangular or L-keeping growth, smallest ratio first)
    progress = True
    while progress and np.any(grid == FREE):
        progress = False
        by_ratio = sorted(growers, key=lambda i: (_cells_of(grid, i) / target_cells[i], i))
        for i in by_ratio:
            if _grow_generic(grid, i, rng, k):
                progress = True
                break
    # pockets: absorb whole into a neighbour keeping its shape, else void if on the outside
    if np.any(grid == FREE):
        _absorb_pockets(grid, growers, rng, k)
    if swap:  # the long axis (and the corridor) along y instead of x
        grid = np.ascontiguousarray(grid.T)
    return grid, target_areas


def _footprint(rng, n: int, total_area: float, has_corridor: bool, k: int, cfg: FloorPlanConfig):
    """The house outline as a grid of FREE cells in a VOID border, with an optional notch at a
    corner: (grid, the corridor's share of the long side, whether to swap the axes at the end)."""
    c = cfg.cell
    aspect = rng.uniform(1.0, min(2.7, 1.2 + 0.2 * n))
    notch = n >= 3 and rng.random() < cfg.notch_prob
    notch_fraction = (rng.uniform(0.25, 0.45), rng.uniform(0.25, 0.45)) if notch else (0.0, 0.0)
    area = total_area / (1.0 - notch_fraction[0] * notch_fraction[1])
    if has_corridor:
        corridor_fraction = rng.uniform(0.55, 0.95)
        corridor_w = max(1, int(round(cfg.corridor_width / c))) * c
        W = aspect * (corridor_w * corridor_fraction
                      + math.sqrt((corridor_w * corridor_fraction) ** 2 + 4 * area / aspect)) / 2
        H = (area + corridor_w * corridor_fraction * W) / W
    else:
        corridor_fraction = 0.0
        W = math.sqrt(area * aspect)
        H = area / W
    limit = (cfg.max_extent - cfg.wall_thickness) / c
    nx = int(round(W / c))
    ny = int(round(H / c))
    if nx > limit:
        nx = int(limit)
        ny = int(round(area / (nx * c * c)))
    ny = min(ny, int(limit))
    nx = max(nx, k)
    ny = max(ny, k)
    swap = rng.random() < 0.5
    grid = np.full((nx + 2, ny + 2), VOID, dtype=np.int16)
    grid[1:-1, 1:-1] = FREE
    if notch:
        kx = max(k, int(round(notch_fraction[0] * nx)))
        ky = max(k, int(round(notch_fraction[1] * ny)))
        if nx - kx >= 2 * k and ny - ky >= 2 * k:
            corner = int(rng.integers(4))
            xs = slice(1, 1 + kx) if corner in (0, 3) else slice(nx + 1 - kx, nx + 1)
            ys = slice(1, 1 + ky) if corner in (0, 1) else slice(ny + 1 - ky, ny + 1)
            grid[xs, ys] = VOID
    return grid, corridor_fraction, swap


def _lay_corridor(rng, grid, ci: int, rects, corridor_fraction: float, k: int, cfg: FloorPlanConfig) -> None:
    """The corridor (room ci) first: a straight strip along x (the long axis before the
    optional swap)."""
    cw = max(1, int(round(cfg.corridor_width / cfg.cell)))
    ny = grid.shape[1] - 2
    lo_j = 1 + k
    hi_j = ny + 1 - k - cw
    if hi_j < lo_j:
        raise _Fail("no room for corridor")
    j0 = int(rng.integers(max(lo_j, int(1 + 0.3 * ny - cw / 2)),
                          max(lo_j, min(hi_j, int(1 + 0.7 * ny - cw / 2))) + 1))
    band = np.all(grid[:, j0:j0 + cw] == FREE, axis=1)
    idx = np.nonzero(band)[0]
    if len(idx) < 2 * k:
        raise _Fail("corridor band")
    xa, xb = int(idx[0]), int(idx[-1]) + 1  # contiguous because the notch is at a corner
    length = max(2 * k, int(round(corridor_fraction * (xb - xa))))
    length = min(length, xb - xa)
    if rng.random() < 0.6:
        x0 = xa if rng.random() < 0.5 else xb - length
    else:
        x0 = int(rng.integers(xa, xb - length + 1))
    rects[ci] = [(x0, j0, x0 + length, j0 + cw)]
    grid[x0:x0 + length, j0:j0 + cw] = ci


_SEED_PRIORITY = {_L: 0, _K: 1, _D: 2, _G: 3, _B: 4, _O: 5, _T: 6}   # big/public rooms first
_PREFERRED_NEIGHBOURS = {_K: (_L, _D), _D: (_L, _K), _T: (_B, _C), _O: (_L, _C), _B: (_C,), _G: (_C, _L)}


def _seed_rooms(rng, grid, types, rects, k: int, c: float) -> None:
    """A k x k seed square for every room but the corridor: apart from the rooms seeded
    before it and near its preferred neighbours."""
    order = sorted((i for i in range(len(types)) if types[i] != _C), key=lambda i: (_SEED_PRIORITY[types[i]], i))
    seeds = {}
    if _C in types:
        r0 = rects[types.index(_C)][0]
        seeds[types.index(_C)] = ((r0[0] + r0[2]) / 2, (r0[1] + r0[3]) / 2)
    for i in order:
        free = (grid == FREE).astype(np.int32)
        cs = np.pad(free, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
        window = cs[k:, k:] - cs[:-k, k:] - cs[k:, :-k] + cs[:-k, :-k]
        cand = np.argwhere(window == k * k)
        if len(cand) == 0:
            raise _Fail("no seed space")
        centers = cand + k / 2.0
        weight = np.ones(len(cand))
        if seeds:
            seeded = np.array(list(seeds.values()))
            dist = np.sqrt(((centers[:, None, :] - seeded[None, :, :]) ** 2).sum(-1)) * c
            weight *= (dist.min(1) + 0.5) ** 2
            preferred = [seeds[j] for j in seeds if types[j] in _PREFERRED_NEIGHBOURS.get(types[i], ())]
            if preferred:
                pp = np.array(preferred)
                dp = np.sqrt(((centers[:, None, :] - pp[None, :, :]) ** 2).sum(-1)).min(1) * c
                weight *= exp(-dp / 2.5)
        weight /= weight.sum()
        pick = cand[int(rng.choice(len(cand), p=weight))]
        x0, y0 = int(pick[0]), int(pick[1])
        rects[i] = [(x0, y0, x0 + k, y0 + k)]
        grid[x0:x0 + k, y0:y0 + k] = i
        seeds[i] = (x0 + k / 2.0, y0 + k / 2.0)


def _rect_cells(rects) -> int:
    return sum((r[2] - r[0]) * (r[3] - r[1]) for r in rects)


def _grow_rectangles(rng, grid, rects, growers, target_cells) -> None:
    """Grow the rooms as rectangles, one cell strip at a time, in proportion to their deficit."""
    blocked = set()
    while True:
        live = [i for i in growers if i not in blocked and _rect_cells(rects[i]) < target_cells[i]]
        if not live:
            break
        p = np.array([(target_cells[i] - _rect_cells(rects[i])) / target_cells[i] for i in live])
        i = live[int(rng.choice(len(live), p=p / p.sum()))]
        rect = rects[i][0]
        options, option_weights = [], []
        for d in range(4):
            if np.all(grid[_strip(rect, d)] == FREE):
                grown = _grown(rect, d)
                a = _aspect(grown)
                if a <= 2.0 or a < _aspect(rect):
                    options.append(grown)
                    option_weights.append(1.0 / a ** 2)
        if not options:
            blocked.add(i)
            continue
        option_weights = np.array(option_weights)
        nr = options[int(rng.choice(len(options), p=option_weights / option_weights.sum()))]
        grid[nr[0]:nr[2], nr[1]:nr[3]] = np.where(grid[nr[0]:nr[2], nr[1]:nr[3]] == FREE, i,
                                                  grid[nr[0]:nr[2], nr[1]:nr[3]])
        rects[i] = [nr]


def _grow_arms(rng, grid, rects, growers, target_cells, k: int) -> None:
    """An L arm for every room well short of its target, grown until it reaches it."""
    for i in growers:
        if _rect_cells(rects[i]) >= 0.85 * target_cells[i]:
            continue
        best = _best_arm(rng, grid, rects[i][0], k)
        if best is None:
            continue
        _, arm, d = best
        grid[arm[0]:arm[2], arm[1]:arm[3]] = i
        rects[i].append(arm)
        while _rect_cells(rects[i]) < target_cells[i]:
            strip = _strip(arm, d)
            if not np.all(grid[strip] == FREE):
                break
            arm = _grown(arm, d)
            grid[strip] = i
            rects[i][1] = arm


def _best_arm(rng, grid, rect, k: int):
    """(score, arm rect, side) of the longest free k-deep arm off a side of rect, or None."""
    best = None
    for d in range(4):
        strip = grid[_strip(rect, d)].ravel()
        m = len(strip)
        free = strip == FREE
        for end in (0, 1):
            run = 0
            seq = free if end == 0 else free[::-1]
            while run < m and seq[run]:
                run += 1
            if run < k or run >= m:
                continue
            x0, y0, x1, y1 = rect
            if d in (0, 1):
                ya, yb = (y0, y0 + run) if end == 0 else (y1 - run, y1)
                xa, xb = (x1, x1 + k) if d == 0 else (x0 - k, x0)
            else:
                xa, xb = (x0, x0 + run) if end == 0 else (x1 - run, x1)
                ya, yb = (y1, y1 + k) if d == 2 else (y0 - k, y0)
            if xa < 0 or ya < 0 or xb > grid.shape[0] or yb > grid.shape[1]:
                continue
            if np.all(grid[xa:xb, ya:yb] == FREE):
                score = run + rng.random()
                if best is None or score > best[0]:
                    best = (score, (xa, ya, xb, yb), d)
    return best


def _cells_of(grid, i):
    return int(np.count_nonzero(grid == i))


def _shape_ok(mask):
    corners, pinch = _corner_count(mask)
    return (corners in (4, 6)) and not pinch


def _grow_generic(grid, i, rng, k) -> bool:
    """Grow room i by one free run of cells on one of its faces, keeping rect/L shape."""
    mask = grid == i
    xs, ys = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    cand = []
    for d, (dx, dy) in enumerate(_DIRS):
        beyond = np.roll(mask, (dx, dy), axis=(0, 1))  # the grid border is void padding
        beyond &= (grid == FREE)
        if not beyond.any():
            continue
        bx, by = np.nonzero(beyond)
        line = bx if dx != 0 else by
        along = by if dx != 0 else bx
        for ln in np.unique(line):
            sel = np.sort(along[line == ln])
            splits = np.nonzero(np.diff(sel) > 1)[0]
            starts = np.concatenate([[0], splits + 1])
            ends = np.concatenate([splits, [len(sel) - 1]])
            for s, e in zip(starts, ends):
                cand.append((d, int(ln), int(sel[s]), int(sel[e]) + 1))
    if not cand:
        return False
    perm = rng.permutation(len(cand))
    for ci in perm:
        d, ln, a, b = cand[ci]
        trial = mask.copy()
        if d in (0, 1):
            trial[ln, a:b] = True
            bx0, bx1, by0, by1 = min(x0, ln), max(x1, ln + 1), y0, y1
        else:
            trial[a:b, ln] = True
            bx0, bx1, by0, by1 = x0, x1, min(y0, ln), max(y1, ln + 1)
        sub = trial[bx0:bx1, by0:by1]
        if _shape_ok(sub) and not _thin_cells(sub, k):
            grid[trial & ~mask] = i
            return True
    return False


def _label_components(mask):
    lab, n = ndimage.label(mask)
    return lab, n


def _absorb_pockets(grid, growers, rng, k):
    lab, n = _label_components(grid == FREE)
    for comp in range(1, n + 1):
        cm = lab == comp
        dil = np.zeros_like(cm)
        dil[1:] |= cm[:-1]
        dil[:-1] |= cm[1:]
        dil[:, 1:] |= cm[:, :-1]
        dil[:, :-1] |= cm[:, 1:]
        nbrs = sorted({int(v) for v in np.unique(grid[dil & ~cm])})
        done = False
        for i in [v for v in nbrs if v >= 0]:
            trial = (grid == i) | cm
            xs, ys = np.nonzero(trial)
            sub = trial[xs.min():xs.max() + 1, ys.min():ys.max() + 1]
            if i in growers:
                ok = _shape_ok(sub) and not _thin_cells(sub, k)
            else:  # the corridor may only lengthen, staying a straight strip
                ok = bool(sub.all()) and min(sub.shape) == min(np.count_nonzero(grid == i, axis=a).max()
                                                                for a in (0, 1))
            if ok:
                grid[cm] = i
                done = True
                break
        if not done:
            xs, ys = np.nonzero(cm)
            sub = cm[xs.min():xs.max() + 1, ys.min():ys.max() + 1]
            if VOID in nbrs and not _thin_cells(sub, k):
                grid[cm] = VOID
            else:
                raise _Fail("unfillable pocket")


def _check_grid(grid, types, k, cw, c):
    n = len(types)
    if np.any(grid == FREE):
        raise _Fail("free cells")
    for i in range(n):
        mask = grid == i
        if not mask.any():
            raise _Fail("empty room")
        xs, ys = np.nonzero(mask)
        sub = mask[xs.min():xs.max() + 1, ys.min():ys.max() + 1]
        if not _shape_ok(sub):
            raise _Fail("shape")
        if _thin_cells(sub, cw if types[i] == _C else k):
            raise _Fail("thin")
        if types[i] != _C and max(sub.shape) > _MAX_ROOM_ASPECT * min(sub.shape):
            raise _Fail("elongated")
        a = mask.sum() * c * c
        lo, hi = AREA_LIMITS[types[i]]
        if not (lo <= a <= hi):
            raise _Fail(f"area {types[i]} {a}")
    # the house outline (void) must not pinch either, and the house must be one piece
    house = grid >= 0
    _, pinch = _corner_count(house)
    if pinch:
        raise _Fail("house pinch")
    _, ncomp = _label_components(house)
    if ncomp != 1:
        raise _Fail("house split")
    # no enclosed void
    _, nv = _label_components(grid == VOID)
    if nv != 1:
        raise _Fail("courtyard")


# ---------------------------------------------------------------------------------------------
# openings


def _shared_runs(grid, c):
    """{(a, b): [(axis, coord, start, end, side_of_a)]} for every straight shared wall run.
    axis: direction the wall runs; side_of_a: -1 if room a is on the low-coordinate side."""
    runs: dict = {}
    gx, gy = grid.shape

    def add(a, b, axis, coord, s, e):
        key = (min(a, b), max(a, b))
        side = -1 if a == key[0] else 1
        runs.setdefault(key, []).append((axis, coord, s, e, side))

    # vertical lines between column i-1 and i (world x = (i-1) * c)
    for i in range(1, gx):
        left, right = grid[i - 1], grid[i]
        j = 0
        while j < gy:
            a, b = int(left[j]), int(right[j])
            if a >= 0 and b >= 0 and a != b:
                j1 = j
                while j1 < gy and int(left[j1]) == a and int(right[j1]) == b:
                    j1 += 1
                add(a, b, "y", (i - 1) * c, (j - 1) * c, (j1 - 1) * c)
                j = j1
            else:
                j += 1
    for j in range(1, gy):
        low, high = grid[:, j - 1], grid[:, j]
        i = 0
        while i < gx:
            a, b = int(low[i]), int(high[i])
            if a >= 0 and b >= 0 and a != b:
                i1 = i
                while i1 < gx and int(low[i1]) == a and int(high[i1]) == b:
                    i1 += 1
                add(a, b, "x", (j - 1) * c, (i - 1) * c, (i1 - 1) * c)
                i = i1
            else:
                i += 1
    return runs


def _choose_openings(rng, types, runs, cfg: FloorPlanConfig):
    """The openings between rooms (dicts): a randomised spanning tree of doors over the rooms
    but bathrooms, some extra loops, and one door per bathroom; each placed on the pair's
    longest shared wall run."""
    n = len(types)
    best_len = {key: max(r[3] - r[2] for r in rs) for key, rs in runs.items()}
    door_ok = {key for key, L in best_len.items()
               if L >= cfg.door_width_range[0] + 2 * cfg.door_margin - 1e-9}
    chosen = _connect_rooms(rng, types, door_ok)
    for bathroom in (i for i in range(n) if types[i] == _T):
        chosen.append(_bathroom_door(rng, types, door_ok, bathroom))
    if _C in types and n >= 3:
        ci = types.index(_C)
        if sum(ci in e for e in chosen) < 2:
            raise _Fail("corridor connects < 2 rooms")
    chosen.sort()
    return [_opening(rng, types, runs[(a, b)], a, b, cfg) for a, b in chosen]


def _connect_rooms(rng, types, door_ok) -> list[tuple[int, int]]:
    """Room pairs that get an opening: a randomised maximum spanning tree (Kruskal, weighted by
    type-pair preference) over the non-bathroom rooms, plus loops by type pair."""
    n = len(types)
    edges = []
    for (a, b) in sorted(door_ok):
        if types[a] == _T or types[b] == _T:
            continue
        pref = _PAIR_PREF.get(frozenset((types[a], types[b])), 1.0)
        edges.append((pref * rng.uniform(0.5, 1.5), a, b))
    edges.sort(key=lambda e: (-e[0], e[1], e[2]))
    parent = list(range(n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    chosen, rest = [], []
    for _, a, b in edges:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            chosen.append((a, b))
        else:
            rest.append((a, b))
    if len({find(i) for i in range(n) if types[i] != _T}) > 1:
        raise _Fail("not connected")
    for a, b in rest:
        pair = frozenset((types[a], types[b]))
        if pair <= {_L, _K, _D}:
            p = _LOOP_PROB_PUBLIC
        elif _C in pair:
            p = _LOOP_PROB_CORRIDOR
        else:
            p = _LOOP_PROB_OTHER
        if rng.random() < p:
            chosen.append((a, b))
    return chosen


def _bathroom_door(rng, types, door_ok, bathroom: int) -> tuple[int, int]:
    """The one door of a bathroom, to its most suitable (jittered preference) neighbour."""
    options = []
    for (a, b) in sorted(door_ok):
        if bathroom in (a, b):
            other = b if a == bathroom else a
            if types[other] == _T:
                continue
            options.append((_BATH_PREF.get(types[other], 1.0) * rng.uniform(0.7, 1.3), other))
    if not options:
        raise _Fail("bathroom unreachable")
    options.sort(key=lambda e: (-e[0], e[1]))
    other = options[0][1]
    return (min(bathroom, other), max(bathroom, other))


def _opening(rng, types, pair_runs, a: int, b: int, cfg: FloorPlanConfig) -> dict:
    """A door or an open connection between rooms a and b on their longest shared run, its
    width and centre on a 1 cm raster."""
    m = cfg.door_margin
    run = sorted(pair_runs, key=lambda r: (-(r[3] - r[2]), r[1], r[2]))[0]
    L = run[3] - run[2]
    kind = "door"
    if (frozenset((types[a], types[b])) in _OPEN_PAIRS and L >= cfg.open_min_width + 2 * m - 1e-9
            and rng.random() < cfg.open_connection_prob):
        kind = "open"
    if kind == "open":
        full = L - 2 * m
        if rng.random() < 0.5:
            w = full
        else:
            w = rng.uniform(cfg.open_min_width, max(cfg.open_min_width, min(full, 3.0)))
    else:
        w = rng.uniform(cfg.door_width_range[0], min(cfg.door_width_range[1], L - 2 * m))
    w = math.floor(w * 100 + 1e-6) / 100
    lo = run[2] + m + w / 2
    hi = run[3] - m - w / 2
    cpos = rng.uniform(lo, hi) if hi > lo else lo
    cpos = min(max(round(cpos, 2), math.ceil((lo - 1e-9) * 100) / 100), math.floor((hi + 1e-9) * 100) / 100)
    return {"rooms": (a, b), "axis": run[0], "coord": run[1], "lo": cpos - w / 2, "hi": cpos + w / 2,
            "center_along": cpos, "width": w, "kind": kind, "side_a": run[4]}


# ---------------------------------------------------------------------------------------------
# walls


def _face_runs(grid, c):
    """Boundary runs of every region (rooms and void=-1) with corner types at both ends.

    Returns dicts: region, axis ("x": horizontal line), coord (line position), s, e (along),
    normal (+1: region lies on the high side of the line), end types "convex"/"reflex"."""
    out = []
    gx, gy = grid.shape
    regions = sorted(int(v) for v in np.unique(grid))
    for r in regions:
        m = grid == r
        for dx, dy in _DIRS:
            sh = np.roll(grid, (-dx, -dy), axis=(0, 1))  # sh[i, j] = grid[i + dx, j + dy]
            nb = sh == r
            face = m & ~nb
            if r == VOID:
                # the void's faces only towards rooms (not towards the array border)
                face &= sh >= 0
            if not face.any():
                continue
            fx, fy = np.nonzero(face)
            if dx != 0:  # vertical line at x index fx + (dx > 0)
                lines, along = fx, fy
            else:
                lines, along = fy, fx
            for ln in np.unique(lines):
                sel = np.sort(along[lines == ln])
                splits = np.nonzero(np.diff(sel) > 1)[0]
                starts = np.concatenate([[0], splits + 1])
                ends = np.concatenate([splits, [len(sel) - 1]])
                for s_i, e_i in zip(starts, ends):
                    a0, a1 = int(sel[s_i]), int(sel[e_i]) + 1
                    ln = int(ln)

                    def inside(p, q):
                        if 0 <= p < gx and 0 <= q < gy:
                            return int(grid[p, q]) == r
                        return r == VOID

                    if dx != 0:
                        t0 = "reflex" if inside(ln, a0 - 1) else "convex"
                        t1 = "reflex" if inside(ln, a1) else "convex"
                        coord = (ln + (1 if dx > 0 else 0) - 1) * c
                        axis = "y"
                        normal = -dx  # region lies on the side opposite the face normal
                    else:
                        t0 = "reflex" if inside(a0 - 1, ln) else "convex"
                        t1 = "reflex" if inside(a1, ln) else "convex"
                        coord = (ln + (1 if dy > 0 else 0) - 1) * c
                        axis = "x"
                        normal = -dy
                    out.append({"region": r, "axis": axis, "coord": coord, "s": (a0 - 1) * c,
                                "e": (a1 - 1) * c, "normal": normal, "t0": t0, "t1": t1})
    return out


def _build_walls(face_runs, openings, rooms_mat, H, t):
    h = t / 2
    walls = []
    for fr in face_runs:
        r = fr["region"]
        s, e = fr["s"], fr["e"]
        horiz = fr["axis"] == "x"
        if horiz:  # horizontal bands own the corner squares
            s_eff = s - (h if fr["t0"] == "reflex" else 0.0)
            e_eff = e + (h if fr["t1"] == "reflex" else 0.0)
        else:
            s_eff = s + (h if fr["t0"] == "convex" else 0.0)
            e_eff = e - (h if fr["t1"] == "convex" else 0.0)
        pieces = [(s_eff, e_eff)]
        cuts = []
        if r >= 0:
            for o in openings:
                if r in o["rooms"] and o["axis"] == fr["axis"] and abs(o["coord"] - fr["coord"]) < 1e-6:
                    if o["lo"] < e and o["hi"] > s:
                        cuts.append(o)
        for o in sorted(cuts, key=lambda o: o["lo"]):
            new = []
            for a, b in pieces:
                if o["hi"] <= a or o["lo"] >= b:
                    new.append((a, b))
                    continue
                if o["lo"] - a > 1e-6:
                    new.append((a, o["lo"]))
                if b - o["hi"] > 1e-6:
                    new.append((o["hi"], b))
            pieces = new
        mat = EXTERIOR_MATERIAL if r < 0 else rooms_mat[r]
        rid = None if r < 0 else r
        off = fr["coord"] + fr["normal"] * h / 2  # band centre across the line
        for a, b in pieces:
            mid, half = (a + b) / 2, (b - a) / 2
            if horiz:
                walls.append(WallBox((_r(mid), _r(off), _r(H / 2)), (_r(half), _r(h / 2), _r(H / 2)), mat, rid))
            else:
                walls.append(WallBox((_r(off), _r(mid), _r(H / 2)), (_r(h / 2), _r(half), _r(H / 2)), mat, rid))
        # door lintels (both halves of the wall)
        for o in cuts:
            if o["kind"] != "door":
                continue
            zc, zh = (o["door_height"] + H) / 2, (H - o["door_height"]) / 2
            mid, half = (o["lo"] + o["hi"]) / 2, (o["hi"] - o["lo"]) / 2
            if horiz:
                walls.append(WallBox((_r(mid), _r(off), _r(zc)), (_r(half), _r(h / 2), _r(zh)), mat, rid))
            else:
                walls.append(WallBox((_r(off), _r(mid), _r(zc)), (_r(h / 2), _r(half), _r(zh)), mat, rid))
    return walls


_LEAF_PASSAGE = 1.0  # free depth beyond a 90-degree leaf: TIAGo (0.54 m wide) needs ~0.2 m to spare in 0.25 m steps


def _place_leaves(rng, openings, grid, face_runs, walls, c, t, door_height, clearance):
    """Give every door a leaf: swung fully open flat against the wall beside the gap where
    there is room, else opened 90 degrees at a jamb.  A leaf never overlaps a wall box, any
    opening's clearance zone (gap width x ``clearance`` each side) or another leaf, and lies
    inside its room.  Raises _Fail if a door has no valid leaf."""
    h = t / 2
    th = 0.04
    z0, z1 = 0.02, door_height - 0.02
    boxes = [_wall_rect(w) for w in walls if w.center[2] - w.half_size[2] < door_height]
    zones = []
    for o in openings:
        for lo_, hi_ in ((o["coord"] - h - clearance, o["coord"] - h), (o["coord"] + h, o["coord"] + h + clearance)):
            zones.append(_oriented(o["axis"], o["lo"], lo_, o["hi"], hi_))
    leaves = []

    def room_of(x, y):
        i = int(math.floor(x / c)) + 1
        j = int(math.floor(y / c)) + 1
        if 0 <= i < grid.shape[0] and 0 <= j < grid.shape[1]:
            return int(grid[i, j])
        return VOID

    for o in openings:
        o["leaf"] = None
        if o["kind"] != "door":
            continue
        a, b = o["rooms"]
        w = o["width"]
        options = [(room, hinge) for room in (a, b) for hinge in (-1, 1)]
        perm = rng.permutation(len(options))
        options = [options[p] for p in perm]
        cands = []
        for style in ("flat", "swing"):
            for room, hinge in options:
                normal = o["side_a"] if room == a else -o["side_a"]
                if style == "flat":
                    # it must lie against this room's wall face, not past the wall's end
                    fr = next((f for f in face_runs if f["region"] == room and f["axis"] == o["axis"]
                               and abs(f["coord"] - o["coord"]) < 1e-6 and f["s"] <= o["lo"] + 1e-9
                               and f["e"] >= o["hi"] - 1e-9), None)
                    if fr is None:
                        continue
                    lo, hi = (o["hi"] + 0.01, o["hi"] + 0.01 + w) if hinge > 0 else (o["lo"] - 0.01 - w, o["lo"] - 0.01)
                    n0, n1 = h + 0.005, h + 0.005 + th
                    if lo < fr["s"] + h + 0.01 or hi > fr["e"] - h - 0.01:
                        continue
                else:
                    lo, hi = (o["hi"] + 0.005, o["hi"] + 0.005 + th) if hinge > 0 else (o["lo"] - 0.005 - th, o["lo"] - 0.005)
                    n0, n1 = h + 0.01, h + 0.01 + w
                a0, a1 = sorted((o["coord"] + normal * n0, o["coord"] + normal * n1))
                # a swung leaf must leave a robot-wide passage beyond its edge
                n2 = n1 + (_LEAF_PASSAGE if style == "swing" else 0.0)
                b0, b1 = sorted((o["coord"] + normal * n0, o["coord"] + normal * n2))
                cands.append((room, _oriented(o["axis"], lo, a0, hi, a1), _oriented(o["axis"], lo, b0, hi, b1)))
        placed = None
        for room, rect, reach in cands:
            corners = ((reach[0] + 1e-3, reach[1] + 1e-3), (reach[2] - 1e-3, reach[1] + 1e-3),
                       (reach[0] + 1e-3, reach[3] - 1e-3), (reach[2] - 1e-3, reach[3] - 1e-3))
            if any(room_of(x, y) != room for x, y in corners):
                continue
            if any(_rects_overlap(reach, q) for q in boxes) or any(_rects_overlap(rect, q) for q in zones):
                continue
            if any(_rects_overlap(reach, q, -0.02) for q in leaves):
                continue
            placed = (room, rect)
            break
        if placed is None:
            raise _Fail("no room for a door leaf")
        room, rect = placed
        leaves.append(rect)
        zc, zh = (z0 + z1) / 2, (z1 - z0) / 2
        o["leaf"] = ((_r((rect[0] + rect[2]) / 2), _r((rect[1] + rect[3]) / 2), _r(zc)),
                     (_r((rect[2] - rect[0]) / 2), _r((rect[3] - rect[1]) / 2), _r(zh)), room)


def _oriented(axis, along0, across0, along1, across1):
    """(xmin, ymin, xmax, ymax) of a rectangle given along/across the wall."""
    if axis == "x":
        return (along0, across0, along1, across1)
    return (across0, along0, across1, along1)


def _wall_rect(w):
    return (w.center[0] - w.half_size[0], w.center[1] - w.half_size[1],
            w.center[0] + w.half_size[0], w.center[1] + w.half_size[1])


def _rects_overlap(p, q, tol=1e-6):
    return p[0] < q[2] - tol and q[0] < p[2] - tol and p[1] < q[3] - tol and q[1] < p[3] - tol


# ---------------------------------------------------------------------------------------------
# main entry


def generate_floorplan(seed: int, config: FloorPlanConfig = FloorPlanConfig()) -> FloorPlan:
    """A deterministic procedural house for ``seed`` (same seed + config -> same plan)."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        _fail(f"generate_floorplan seed={seed!r}: must be a non-negative integer")
    cfg = config
    specs, ranges, k = _validate(cfg)
    rng = np.random.default_rng(int(seed))
    c = cfg.cell
    cw = max(1, int(round(cfg.corridor_width / c)))
    weights = np.array([w for w, _ in specs])
    spec_i = int(rng.choice(len(specs), p=weights / weights.sum()))
    types = specs[spec_i][1]
    result = None
    for attempt in range(cfg.max_attempts):
        if attempt and attempt % 40 == 0:  # a spec that keeps failing: draw another one
            spec_i = int(rng.choice(len(specs), p=weights / weights.sum()))
            types = specs[spec_i][1]
        try:
            grid, _targets = _attempt(rng, types, ranges, k, cfg)
            _check_grid(grid, types, k, cw, c)
            runs = _shared_runs(grid, c)
            openings = _choose_openings(rng, types, runs, cfg)
            H = round(float(rng.uniform(*cfg.wall_height_range)), 2)
            rooms = []
            for i, t in enumerate(types):
                fm = FLOOR_CHOICES[t][int(rng.integers(len(FLOOR_CHOICES[t])))]
                wm = WALL_CHOICES[t][int(rng.integers(len(WALL_CHOICES[t])))]
                poly = _mask_polygon((grid == i)[1:-1, 1:-1], 0.0, 0.0, c)
                rooms.append(Room(i, t, poly, fm, wm))
            for o in openings:
                o["door_height"] = cfg.door_height
            face_runs = _face_runs(grid, c)
            walls = _build_walls(face_runs, openings, [r.wall_material for r in rooms], H, cfg.wall_thickness)
            _place_leaves(rng, openings, grid, face_runs, walls, c, cfg.wall_thickness, cfg.door_height, cfg.door_clearance)
        except _Fail:
            continue
        result = (grid, openings, rooms, walls, H)
        break
    if result is None:
        raise RimbenchError(f"generate_floorplan seed={seed}: no valid floor plan after "
                            f"max_attempts={cfg.max_attempts} tries; loosen the config")
    grid, openings, rooms, walls, H = result
    ops = []
    for o in openings:
        ca = o["center_along"]
        center = (ca, o["coord"]) if o["axis"] == "x" else (o["coord"], ca)
        leaf = o.get("leaf")
        ops.append(Opening(rooms=tuple(o["rooms"]), center=(_r(center[0]), _r(center[1])), width=_r(o["width"]),
                           axis=o["axis"], kind=o["kind"],
                           height=_r(cfg.door_height if o["kind"] == "door" else H),
                           leaf_center=None if leaf is None else leaf[0],
                           leaf_half_size=None if leaf is None else leaf[1],
                           leaf_room=None if leaf is None else int(leaf[2])))
    lights = []
    for r in rooms:
        rects = sorted(r.rects, key=lambda q: -(q[2] - q[0]) * (q[3] - q[1]))
        pts = []
        if len(rects) == 1:
            x0, y0, x1, y1 = rects[0]
            if r.area > 20.0:
                if x1 - x0 >= y1 - y0:
                    pts = [(x0 + (x1 - x0) / 4, (y0 + y1) / 2), (x0 + 3 * (x1 - x0) / 4, (y0 + y1) / 2)]
                else:
                    pts = [((x0 + x1) / 2, y0 + (y1 - y0) / 4), ((x0 + x1) / 2, y0 + 3 * (y1 - y0) / 4)]
            else:
                pts = [((x0 + x1) / 2, (y0 + y1) / 2)]
        else:
            for q in rects[:2]:
                if (q[2] - q[0]) * (q[3] - q[1]) >= 3.0 or not pts:
                    pts.append(((q[0] + q[2]) / 2, (q[1] + q[3]) / 2))
        for x, y in pts:
            lights.append(Light((_r(x), _r(y), _r(H - 0.1)), r.room_id))
    return FloorPlan(seed=int(seed), rooms=tuple(rooms), openings=tuple(ops), walls=tuple(walls),
                     lights=tuple(lights), wall_height=H, wall_thickness=cfg.wall_thickness,
                     door_clearance=cfg.door_clearance, spec=tuple(types))
