"""Furniture placement: determinism, geometry invariants, room programmes, reachability."""

from __future__ import annotations

import math
from collections import Counter
from functools import lru_cache

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.scenes.assets import make_asset
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.scenes.floorplan import generate_floorplan
from rimbench.scenes.placement import (
    PlacementConfig,
    PlacedObject,
    asset_summary,
    object_box,
    place_furniture,
    surface_height,
    unreachable_objects,
)
from rimbench.sim.views import draw_placement
from rimbench.scenes.priors import prior

CHECK_SEEDS = range(0, 30)  # geometric invariants
BATH_SEEDS = range(0, 60)
CATEGORY_SEEDS = range(0, 200)


@lru_cache(maxsize=None)
def plan(seed: int):
    return generate_floorplan(seed)


@lru_cache(maxsize=None)
def placed(seed: int) -> tuple[PlacedObject, ...]:
    return place_furniture(plan(seed), seed)


def _sat(a, b, tol=1e-6):
    a, b = np.asarray(a, float), np.asarray(b, float)
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            ax = np.array([-e[1], e[0]]) / np.hypot(*e)
            pa, pb = a @ ax, b @ ax
            if pa.max() <= pb.min() + tol or pb.max() <= pa.min() + tol:
                return False
    return True


def _in_rects(pt, rects, tol=1e-6):
    x, y = pt
    return any(r[0] - tol <= x <= r[2] + tol and r[1] - tol <= y <= r[3] + tol for r in rects)


def _edge_points(q, step=0.02):
    q = np.asarray(q, float)
    pts = []
    for i in range(4):
        a, b = q[i], q[(i + 1) % 4]
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / step)) + 1)
        pts += [a + (b - a) * t for t in np.linspace(0, 1, n)]
    return pts


def _is_on_wall(o: PlacedObject) -> bool:
    return o.support is None and o.position[2] > 1e-9


def _is_floor(o: PlacedObject) -> bool:
    return o.support is None and o.position[2] == 0.0


# ---------------------------------------------------------------------------------------------


def test_deterministic_and_seed_dependent():
    p = plan(3)
    a = place_furniture(p, 3)
    b = place_furniture(p, 3)
    assert a == b
    assert a == placed(3)
    c = place_furniture(p, 4)
    assert c != a
    assert [o.instance_id for o in a] == list(range(len(a)))


def test_bad_arguments():
    with pytest.raises(RimbenchError):
        place_furniture(plan(0), -1)
    with pytest.raises(RimbenchError):
        place_furniture(plan(0), 0, PlacementConfig(clutter_per_room=(3, 1)))


def test_fields_consistent_with_assets():
    for o in placed(1):
        assert o.category == prior(o.kind).category
        info = asset_summary(o.kind, o.variant, o.asset_seed)
        a = make_asset(o.kind, o.variant, o.asset_seed) if o.instance_id < 3 else None
        if a is not None:
            assert np.allclose(a.bounds, np.stack([info.lo, info.hi]))
        # footprint = the asset's xy bounds posed at (position, yaw)
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        lo, hi = info.lo, info.hi
        loc = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        world = loc @ np.array([[c, s], [-s, c]]) + np.array(o.position[:2])
        assert np.allclose(world, np.array(o.footprint), atol=1e-5)
        # CCW
        q = np.array(o.footprint)
        area = 0.5 * sum(q[i, 0] * q[(i + 1) % 4, 1] - q[(i + 1) % 4, 0] * q[i, 1] for i in range(4))
        assert area > 0


def test_no_overlaps_in_3d():
    for seed in CHECK_SEEDS:
        objs = placed(seed)
        boxes = [object_box(o) for o in objs]
        for i, a in enumerate(objs):
            for j in range(i + 1, len(objs)):
                b = objs[j]
                if a.support == b.instance_id or b.support == a.instance_id:
                    continue
                qa, za0, za1 = boxes[i]
                qb, zb0, zb1 = boxes[j]
                if za1 <= zb0 + 1e-6 or zb1 <= za0 + 1e-6:
                    continue
                assert not _sat(qa, qb), (seed, a, b)


def test_inside_rooms_and_on_walls():
    for seed in CHECK_SEEDS:
        p = plan(seed)
        for o in placed(seed):
            room = p.rooms[o.room_id]
            rects = room.interior_rects(p.wall_thickness)
            assert all(_in_rects(pt, rects) for pt in _edge_points(o.footprint)), (seed, o)
            if _is_on_wall(o):
                # its back lies on an interior wall face, within that edge
                poly = np.array(room.interior_polygon(p.wall_thickness))
                back = np.array(o.footprint)[[0, 3]]  # local -x side
                ok = False
                for k in range(len(poly)):
                    e0, e1 = poly[k], poly[(k + 1) % len(poly)]
                    d = (e1 - e0) / np.linalg.norm(e1 - e0)
                    nrm = np.array([-d[1], d[0]])
                    off = (back - e0) @ nrm
                    al = (back - e0) @ d
                    if np.all(np.abs(off) < 1e-4) and al.min() >= -1e-6 and al.max() <= np.linalg.norm(e1 - e0) + 1e-6:
                        ok = True
                assert ok, (seed, o)
                _, z0, z1 = object_box(o)
                assert z1 < p.wall_height


def test_nothing_in_door_zones_or_door_gaps():
    for seed in CHECK_SEEDS:
        p = plan(seed)
        zones = [np.array([[a[0], a[1]], [b[0], a[1]], [b[0], b[1]], [a[0], b[1]]]) for a, b in p.door_clearance_zones()]
        for o in placed(seed):
            if _is_floor(o):
                for z in zones:
                    assert not _sat(o.footprint, z), (seed, o)
            if _is_on_wall(o):  # not hanging over an opening
                for op in p.openings:
                    (ax, ay), (bx, by) = op.clear_rect(op.width, p.wall_thickness + 0.2)
                    gap = np.array([[ax, ay], [bx, ay], [bx, by], [ax, by]])
                    assert not _sat(o.footprint, gap), (seed, o, op)


def test_on_top_inside_support_at_its_height():
    n = 0
    for seed in CHECK_SEEDS:
        objs = placed(seed)
        for o in objs:
            if o.support is None:
                continue
            n += 1
            s = objs[o.support]
            assert s.support is None and s.instance_id < o.instance_id
            assert s.room_id == o.room_id
            sq = np.array(s.footprint)
            for pt in np.array(o.footprint):  # inside the (convex) support footprint
                for i in range(4):
                    a, b = sq[i], sq[(i + 1) % 4]
                    assert (b[0] - a[0]) * (pt[1] - a[1]) - (b[1] - a[1]) * (pt[0] - a[0]) >= -1e-3 * np.hypot(*(b - a))
            # standing on the support's top surface under its footprint
            c, sn = math.cos(s.yaw), math.sin(s.yaw)
            local = (np.array(o.footprint) - np.array(s.position[:2])) @ np.array([[c, -sn], [sn, c]])
            centre = local.mean(axis=0)
            pts = np.concatenate([local + (centre - local) * 0.01, [centre]])
            hts = surface_height(asset_summary(s.kind, s.variant, s.asset_seed), pts)
            assert hts.min() > 0.05
            assert o.position[2] == pytest.approx(s.position[2] + hts.max(), abs=1e-5), (seed, o, s)
            assert o.position[2] <= object_box(s)[2] + 1e-6
            assert o.kind in prior(o.kind).on or o.kind in ("table_lamp", "vase", "box", "tv_monitor") or \
                s.kind in prior(o.kind).on
    assert n > 20


def test_front_clearance():
    for seed in CHECK_SEEDS:
        objs = placed(seed)
        floor = [o for o in objs if _is_floor(o)]
        for o in floor:
            fc = prior(o.kind).front_clearance
            anchor = prior(o.kind).anchor_for(o.variant)
            if fc <= 0 or anchor not in ("wall", "corner") or o.group in ("dining",):
                continue
            if o.group == "tv_lounge" and o.kind == "sofa":
                continue  # a lounge sofa may stand free; its front faces the tv 2-3.5 m away
            info = asset_summary(o.kind, o.variant, o.asset_seed)
            lo, hi = info.lo, info.hi
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            loc = np.array([[hi[0], lo[1]], [hi[0] + fc, lo[1]], [hi[0] + fc, hi[1]], [hi[0], hi[1]]])
            zone = loc @ np.array([[c, s], [-s, c]]) + np.array(o.position[:2])
            for b in floor:
                if b is o or b.room_id != o.room_id or (o.group is not None and b.group == o.group):
                    continue
                assert not _sat(zone, b.footprint), (seed, o, b)


def test_reachability_raster():
    for seed in CHECK_SEEDS:
        bad = unreachable_objects(plan(seed), placed(seed))
        assert bad == {}, (seed, bad)


def test_bathrooms_have_toilets_and_rooms_their_essentials():
    total = Counter()
    have = Counter()
    for seed in BATH_SEEDS:
        p = plan(seed)
        objs = placed(seed)
        for r in p.rooms:
            kinds = {o.kind for o in objs if o.room_id == r.room_id}
            total[r.room_type] += 1
            for k in {"bathroom": ("toilet", "sink", "towel"), "kitchen": ("counter",), "bedroom": ("bed",),
                      "living_room": ("sofa", "tv_monitor"), "dining_room": ("table",)}.get(r.room_type, ()):
                have[(r.room_type, k)] += k in kinds
    assert total["bathroom"] >= 20
    assert have[("bathroom", "toilet")] >= 0.9 * total["bathroom"]
    assert have[("bathroom", "sink")] >= 0.8 * total["bathroom"]
    assert have[("kitchen", "counter")] >= 0.8 * total["kitchen"]
    assert have[("bedroom", "bed")] >= 0.8 * total["bedroom"]
    assert have[("living_room", "sofa")] >= 0.8 * total["living_room"]
    assert have[("dining_room", "table")] >= 0.8 * total["dining_room"]


def test_groups_are_arranged():
    seen = Counter()
    for seed in CHECK_SEEDS:
        objs = placed(seed)
        for o in objs:
            if o.group is None:
                continue
            seen[o.group] += 1
            if o.group == "dining" and o.kind == "chair":
                # faces a dining table of the same room within ~1 m
                tables = [t for t in objs if t.group == "dining" and t.kind == "table" and t.room_id == o.room_id]
                f = np.array([math.cos(o.yaw), math.sin(o.yaw)])
                ok = False
                for t in tables:
                    v = np.array(t.position[:2]) - np.array(o.position[:2])
                    if np.linalg.norm(v) < 1.4 and f @ v / np.linalg.norm(v) > 0.7:
                        ok = True
                assert ok, (seed, o)
            if o.group == "tv_lounge" and o.kind == "tv_monitor":
                sofas = [s for s in objs if s.group == "tv_lounge" and s.kind == "sofa" and s.room_id == o.room_id]
                assert sofas
                d = min(np.linalg.norm(np.array(s.position[:2]) - np.array(o.position[:2])) for s in sofas)
                assert 2.0 < d < 5.5
    assert seen["dining"] and seen["tv_lounge"] and seen["bedside"] and seen["desk"]


@pytest.mark.slow
def test_all_categories_appear():
    counts = Counter()
    nobj = []
    for seed in CATEGORY_SEEDS:
        objs = placed(seed)
        nobj.append(len(objs))
        counts.update(o.category for o in objs if o.category is not None)
    print("\nper-category counts over seeds 0..199:")
    for c in MP3D_CATEGORIES:
        print(f"  {c:18s} {counts[c]}")
    print(f"objects per house: median {int(np.median(nobj))}, max {max(nobj)}")
    for c in MP3D_CATEGORIES:
        assert counts[c] >= 3, (c, counts[c])


def test_density_scales_object_count():
    p = plan(7)
    few = place_furniture(p, 7, PlacementConfig(density=0.3, clutter_per_room=(0, 0)))
    many = place_furniture(p, 7, PlacementConfig(density=1.5))
    assert len(few) < len(many)


def test_draw_placement(tmp_path):
    import cv2

    for seed in (0, 5):
        path = tmp_path / f"house_{seed}.png"
        draw_placement(plan(seed), placed(seed), path)
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10
