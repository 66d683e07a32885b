"""Procedural floor plans: determinism, tiling, connectivity, doorways, walls, statistics."""

from __future__ import annotations

import json
from collections import deque

import cv2
import numpy as np
import pytest
from scipy import ndimage

from rimbench.errors import RimbenchError
from rimbench.scenes import floorplan as fp
from rimbench.scenes.floorplan import (
    MATERIALS,
    ROOM_TYPES,
    FloorPlanConfig,
    generate_floorplan,
)

from rimbench.sim.views import draw_floorplan

SEEDS = range(200)
T = 0.12
EPS = 1e-6


@pytest.fixture(scope="module")
def plans():
    return [generate_floorplan(s) for s in SEEDS]


def _box2d(w):
    (cx, cy, _), (hx, hy, _) = w.center, w.half_size
    return (cx - hx, cy - hy, cx + hx, cy + hy)


def _zmin(w):
    return w.center[2] - w.half_size[2]


def _overlap(a, b, tol=EPS):
    return a[0] < b[2] - tol and b[0] < a[2] - tol and a[1] < b[3] - tol and b[1] < a[3] - tol


def _rect(r):
    (x0, y0), (x1, y1) = r
    return (x0, y0, x1, y1)


def _signed_area(poly):
    return 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]))


def _normal_offsets(o, d):
    """Points at distance d either side of the opening centre, across the wall."""
    cx, cy = o.center
    if o.axis == "x":
        return (cx, cy - d), (cx, cy + d)
    return (cx - d, cy), (cx + d, cy)


# ---------------------------------------------------------------------------------------------


def test_deterministic_and_json():
    for s in (0, 7, 123):
        a = generate_floorplan(s).to_dict()
        b = generate_floorplan(s).to_dict()
        assert json.dumps(a, sort_keys=False) == json.dumps(b, sort_keys=False)
        json.loads(json.dumps(a))
    assert generate_floorplan(1).to_dict() != generate_floorplan(2).to_dict()


def test_rooms_tile_without_overlap(plans):
    for p in plans:
        rects = [(r.room_id, q) for r in p.rooms for q in r.rects]
        for i, (ra, a) in enumerate(rects):
            for rb, b in rects[i + 1:]:
                assert not _overlap(a, b), (p.seed, ra, rb)
        (bx0, by0), (bx1, by1) = p.bounds()
        for r in p.rooms:
            assert r.room_type in ROOM_TYPES
            assert len(r.polygon) in (4, 6), (p.seed, r.polygon)  # rectangle or L
            assert _signed_area(list(r.polygon)) > 0  # CCW
            assert abs(_signed_area(list(r.polygon)) - r.area) < 1e-6
            (x0, y0), (x1, y1) = r.bounds
            assert bx0 <= x0 and by0 <= y0 and x1 <= bx1 and y1 <= by1
            assert r.floor_material in MATERIALS and r.wall_material in MATERIALS
            q = max(r.rects, key=lambda q: (q[2] - q[0]) * (q[3] - q[1]))
            assert p.room_at((q[0] + q[2]) / 2, (q[1] + q[3]) / 2) is r
        # the footprint is filled: every 0.5 m cell centre inside the house belongs to a room
        house = np.zeros((int(round((bx1 - bx0) / 0.5)) + 1, int(round((by1 - by0) / 0.5)) + 1), bool)
        for r in p.rooms:
            for x0, y0, x1, y1 in r.rects:
                house[int(round((x0 - bx0 - T / 2) / 0.5)):int(round((x1 - bx0 - T / 2) / 0.5)),
                      int(round((y0 - by0 - T / 2) / 0.5)):int(round((y1 - by0 - T / 2) / 0.5))] = True
        lab, n = ndimage.label(~np.pad(house, 1))
        assert n == 1, f"seed {p.seed}: hole (courtyard) in the house"
        assert p.room_at(bx0 - 1.0, by0 - 1.0) is None


def test_room_areas_and_widths(plans):
    for p in plans:
        for r in p.rooms:
            lo, hi = fp.AREA_LIMITS[r.room_type]
            assert lo <= r.area <= hi, (p.seed, r.room_type, r.area)
            # no part narrower than 1.5 m (corridor: its width, 1.2-1.6 m)
            (x0, y0), (x1, y1) = r.bounds
            nx, ny = int(round((x1 - x0) / 0.5)), int(round((y1 - y0) / 0.5))
            xs = x0 + 0.25 + 0.5 * np.arange(nx)
            ys = y0 + 0.25 + 0.5 * np.arange(ny)
            mask = np.array([[r.contains(x, y) for y in ys] for x in xs])
            if r.room_type == "corridor":
                assert 1.2 <= min(x1 - x0, y1 - y0) <= 1.6
                assert len(r.polygon) == 4
            else:
                assert not fp._thin_cells(mask, 3), (p.seed, r.room_id)


def test_all_rooms_connected(plans):
    for p in plans:
        adj = {r.room_id: set() for r in p.rooms}
        for o in p.openings:
            a, b = o.rooms
            adj[a].add(b)
            adj[b].add(a)
        seen = {0}
        q = deque([0])
        while q:
            u = q.popleft()
            for v in adj[u] - seen:
                seen.add(v)
                q.append(v)
        assert seen == set(adj), f"seed {p.seed}: rooms {set(adj) - seen} unreachable"


def test_openings_geometry(plans):
    dmin, dmax = FloorPlanConfig().door_width_range
    for p in plans:
        solid = [(_box2d(w), w) for w in p.walls if _zmin(w) < 2.0]
        for o in p.openings:
            assert o.kind in ("door", "open") and o.axis in ("x", "y")
            assert o.width >= 0.8
            if o.kind == "door":
                assert dmin - EPS <= o.width <= dmax + EPS
                assert o.leaf_center is not None
            else:
                assert o.width >= 1.5 - EPS
                assert o.leaf_center is None
            # the two rooms lie either side of the opening
            pa, pb = _normal_offsets(o, 0.2)
            got = {getattr(p.room_at(*pa), "room_id", None), getattr(p.room_at(*pb), "room_id", None)}
            assert got == set(o.rooms), (p.seed, o)
            # the shared wall continues at least door_margin (0.15 m) beyond both jambs
            lo, hi = o.interval
            for along in (lo - 0.14, hi + 0.14):
                c = (along, o.center[1]) if o.axis == "x" else (o.center[0], along)
                oo = fp.Opening(o.rooms, c, 0.0, o.axis, o.kind, o.height)
                qa, qb = _normal_offsets(oo, 0.2)
                got = {getattr(p.room_at(*qa), "room_id", None), getattr(p.room_at(*qb), "room_id", None)}
                assert got == set(o.rooms), (p.seed, o, along)
            # clear passage: 0.8 m wide, through the wall plus 0.3 m each side
            clear = _rect(o.clear_rect(0.8, T + 0.6))
            gap = _rect(o.clear_rect(o.width, T))
            for b, w in solid:
                assert not _overlap(clear, b), (p.seed, o, w)
                assert not _overlap(gap, b), (p.seed, o, w)
            for o2 in p.openings:
                if o2.leaf_center is not None:
                    (lx, ly, _), (hx, hy, _) = o2.leaf_center, o2.leaf_half_size
                    assert not _overlap(clear, (lx - hx, ly - hy, lx + hx, ly + hy)), (p.seed, o, o2)


def test_bathrooms_only_doors(plans):
    n_bath = 0
    for p in plans:
        for r in p.rooms:
            if r.room_type != "bathroom":
                continue
            n_bath += 1
            ops = [o for o in p.openings if r.room_id in o.rooms]
            assert ops, p.seed
            assert all(o.kind == "door" for o in ops), p.seed
    assert n_bath > 50


def test_open_connections_and_corridors(plans):
    kinds = [o.kind for p in plans for o in p.openings]
    assert kinds.count("open") > 20 and kinds.count("door") > 200
    for p in plans:
        for r in p.rooms:
            if r.room_type == "corridor":
                assert sum(r.room_id in o.rooms for o in p.openings) >= 2, p.seed


def test_walls_boxes(plans):
    for p in plans:
        assert 2.5 <= p.wall_height <= 3.0
        boxes = np.array([_box2d(w) + (_zmin(w), w.center[2] + w.half_size[2]) for w in p.walls])
        # half-thickness bands: thin side is t/2 (half-size t/4), all reach the ceiling
        for w in p.walls:
            assert min(w.half_size[0], w.half_size[1]) == pytest.approx(T / 4)
            assert w.center[2] + w.half_size[2] == pytest.approx(p.wall_height)
            assert w.material in MATERIALS
        lo, hi = boxes[:, [0, 1, 4]], boxes[:, [2, 3, 5]]
        ov = np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None])
        vol = np.clip(ov, 0, None).prod(-1)
        np.fill_diagonal(vol, 0)
        assert vol.max() < 1e-9, f"seed {p.seed}: overlapping wall boxes"
        # door leaves do not intersect walls
        for o in p.openings:
            if o.leaf_center is None:
                continue
            (lx, ly, lz), (hx, hy, hz) = o.leaf_center, o.leaf_half_size
            assert lz + hz <= 2.1 and hz > 0.9
            assert min(hx, hy) <= 0.03
            leaf = (lx - hx, ly - hy, lx + hx, ly + hy)
            for w in p.walls:
                assert not _overlap(leaf, _box2d(w)), (p.seed, o)
            assert p.room_at(lx, ly) is not None and p.room_at(lx, ly).room_id == o.leaf_room


def test_exterior_closed_and_navigable(plans):
    """Rasterise walls + leaves, inflate by a 0.27 m robot radius: every room's free space is
    one connected component, and the house interior does not leak to the outside."""
    res = 0.05
    for p in plans:
        (x0, y0), (x1, y1) = p.bounds()
        nx, ny = int(np.ceil((x1 - x0) / res)) + 20, int(np.ceil((y1 - y0) / res)) + 20
        occ = np.zeros((nx, ny), bool)

        def mark(b):
            i0 = int(np.floor((b[0] - x0) / res)) + 10
            i1 = int(np.ceil((b[2] - x0) / res)) + 10
            j0 = int(np.floor((b[1] - y0) / res)) + 10
            j1 = int(np.ceil((b[3] - y0) / res)) + 10
            occ[i0:i1, j0:j1] = True

        for w in p.walls:
            if _zmin(w) < 1.5:
                mark(_box2d(w))
        lab, _ = ndimage.label(~occ)
        outside = lab[0, 0]
        for o in p.openings:
            if o.leaf_center is not None:
                (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
                mark((lx - hx, ly - hy, lx + hx, ly + hy))
        r_px = int(np.ceil(0.27 / res))
        yy, xx = np.mgrid[-r_px:r_px + 1, -r_px:r_px + 1]
        disk = xx ** 2 + yy ** 2 <= r_px ** 2
        free = ~ndimage.binary_dilation(occ, structure=disk)
        lab2, _ = ndimage.label(free)
        main = None
        for r in p.rooms:
            inside = np.zeros_like(free)
            for q in r.interior_rects(T):
                inside[int(np.ceil((q[0] - x0) / res)) + 10:int((q[2] - x0) / res) + 10,
                       int(np.ceil((q[1] - y0) / res)) + 10:int((q[3] - y0) / res) + 10] = True
            i, j = np.nonzero(inside)
            assert np.all(lab[i, j] != outside), f"seed {p.seed}: room {r.room_id} open to the outside"
            ids, cnt = np.unique(lab2[i, j][lab2[i, j] > 0], return_counts=True)
            assert len(ids), f"seed {p.seed}: room {r.room_id} has no free space"
            big = ids[np.argmax(cnt)]
            main = big if main is None else main
            assert big == main, f"seed {p.seed}: room {r.room_id} not reachable for the robot"
            assert cnt.max() >= 0.98 * cnt.sum(), f"seed {p.seed}: room {r.room_id} split by a leaf"


def test_lights(plans):
    for p in plans:
        per_room = {r.room_id: 0 for r in p.rooms}
        for li in p.lights:
            x, y, z = li.position
            r = p.room_at(x, y)
            assert r is not None and r.room_id == li.room_id
            assert p.wall_height - 0.3 < z < p.wall_height
            per_room[li.room_id] += 1
        assert all(1 <= v <= 2 for v in per_room.values()), p.seed


def test_door_clearance_zones(plans):
    for p in plans[:40]:
        zones = p.door_clearance_zones()
        n_leaves = sum(o.leaf_center is not None for o in p.openings)
        assert len(zones) == 2 * len(p.openings) + n_leaves
        for (zx0, zy0), (zx1, zy1) in zones[:2]:
            assert zx1 > zx0 and zy1 > zy0
        for o in p.openings:
            d = p.door_clearance
            assert max(o.width, d) >= 0.6


def test_statistics_over_seeds(plans):
    counts = [len(p.rooms) for p in plans]
    assert set(counts) == set(range(1, 9))
    types = {r.room_type for p in plans for r in p.rooms}
    assert types == set(ROOM_TYPES)
    ext = []
    for p in plans:
        (x0, y0), (x1, y1) = p.bounds()
        ext.append(max(x1 - x0, y1 - y0))
        assert max(x1 - x0, y1 - y0) <= FloorPlanConfig().max_extent
    assert 15.0 <= max(ext) <= 25.0
    assert 6.0 <= float(np.median(ext)) <= 14.0


def test_room_count_limits():
    cfg = FloorPlanConfig(min_rooms=3, max_rooms=3)
    for s in range(10):
        assert len(generate_floorplan(s, cfg).rooms) == 3
    cfg = FloorPlanConfig(min_rooms=8, max_rooms=8)
    p = generate_floorplan(0, cfg)
    assert len(p.rooms) == 8


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(min_rooms=5, max_rooms=3), "max_rooms"),
        (dict(min_rooms=0), "min_rooms"),
        (dict(cell=-0.5), "cell"),
        (dict(wall_thickness=-0.1), "wall_thickness"),
        (dict(wall_height_range=(3.0, 2.5)), "wall_height_range"),
        (dict(door_width_range=(0.6, 0.9)), "door_width_range"),
        (dict(open_connection_prob=1.5), "open_connection_prob"),
        (dict(max_extent=3.0), "max_extent"),
        (dict(min_rooms=8, max_extent=8.0), "max_extent"),
        (dict(min_rooms=9, max_rooms=12), "room_specs"),
        (dict(room_specs=((1.0, ("kitchen", "sauna")),)), "room_specs"),
    ],
)
def test_bad_config(kwargs, field):
    with pytest.raises(RimbenchError) as e:
        generate_floorplan(0, FloorPlanConfig(**kwargs))
    msg = str(e.value)
    assert field in msg and "\n" not in msg


def test_bad_seed():
    with pytest.raises(RimbenchError):
        generate_floorplan(-1)


def test_draw_smoke(tmp_path, plans):
    path = tmp_path / "plan.png"
    draw_floorplan(plans[4], path, px_per_m=20)
    img = cv2.imread(str(path))
    (x0, y0), (x1, y1) = plans[4].bounds()
    assert img is not None and img.shape[1] == pytest.approx((x1 - x0 + 1.0) * 20, abs=2)
