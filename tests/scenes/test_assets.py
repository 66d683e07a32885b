"""Procedural asset library (rimbench.scenes.assets, categories, priors)."""

from __future__ import annotations

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.scenes import priors
from rimbench.scenes.assets import CLUTTER_KINDS, Asset, asset_kinds, make_asset, num_variants
from rimbench.scenes.categories import HM3D_CATEGORIES, MP3D_CATEGORIES, category_id

ALL = [(k, v) for k in asset_kinds() for v in range(num_variants(k))]


@pytest.fixture(autouse=True)
def _tmp_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RIMBENCH_CACHE", str(tmp_path / "cache"))
    yield


@pytest.fixture(scope="module")
def built() -> dict[tuple[str, int, int], Asset]:
    return {(k, v, s): make_asset(k, v, s) for k, v in ALL for s in (0, 7)}


# categories -------------------------------------------------------------------------------


def test_categories():
    assert len(MP3D_CATEGORIES) == 21
    assert MP3D_CATEGORIES[0] == "chair" and MP3D_CATEGORIES[-1] == "clothes"
    assert MP3D_CATEGORIES[10] == "toilet" and category_id("toilet") == 10
    assert HM3D_CATEGORIES == ("chair", "bed", "plant", "toilet", "tv_monitor", "sofa")
    assert set(HM3D_CATEGORIES) <= set(MP3D_CATEGORIES)
    assert [category_id(c) for c in MP3D_CATEGORIES] == list(range(21))


def test_unknown_category_message():
    with pytest.raises(RimbenchError, match=r"unknown category 'armoire'; expected one of chair, table"):
        category_id("armoire")


def test_unknown_kind_and_bad_variant():
    with pytest.raises(RimbenchError, match="armoire"):
        make_asset("armoire", 0)
    with pytest.raises(RimbenchError, match="armoire"):
        num_variants("armoire")
    with pytest.raises(RimbenchError, match="variant 99"):
        make_asset("toilet", 99)


# structure --------------------------------------------------------------------------------


def test_kinds_and_variants():
    kinds = asset_kinds()
    assert kinds[:21] == MP3D_CATEGORIES
    assert set(CLUTTER_KINDS) == set(kinds[21:]) and len(CLUTTER_KINDS) >= 5
    for c in MP3D_CATEGORIES:
        assert num_variants(c) >= 3, c


def test_every_asset_builds(built):
    for (k, v, s), a in built.items():
        assert a.kind == k and a.variant == v
        assert a.category == (k if k in MP3D_CATEGORIES else None)
        assert a.parts and a.collision
        assert a.triangle_count <= 4000, (k, v, a.triangle_count)
        assert len(a.collision) <= 40, (k, v, len(a.collision))
        names = [p.name for p in a.parts]
        assert len(names) == len(set(names)), (k, v)
        for p in a.parts:
            assert len(p.rgba) == 4 and all(0.0 <= c <= 1.0 for c in p.rgba)
            assert p.mesh.is_watertight, (k, v, p.name)
            assert p.mesh.volume > 0, (k, v, p.name)
            if p.convex:  # the flag is honest
                assert p.mesh.volume == pytest.approx(p.mesh.convex_hull.volume, rel=1e-3), (k, v, p.name)
        assert any(not p.convex for p in a.parts) or all(p.convex for p in a.parts)


def test_frame_bottom_at_floor_and_footprint_centred(built):
    for (k, v, s), a in built.items():
        b = a.bounds
        assert b[0, 2] == pytest.approx(0.0, abs=1e-9), (k, v)
        np.testing.assert_allclose(b[0, :2], -b[1, :2], atol=1e-9)
        np.testing.assert_allclose(a.size, b[1] - b[0])


def test_on_wall_back_touches_wall_plane():
    for kind, v in [("picture", 0), ("picture", 1), ("picture", 2), ("tv_monitor", 1), ("towel", 0), ("towel", 1)]:
        a = make_asset(kind, v, 3)
        back = min(p.mesh.bounds[0, 0] for p in a.parts)
        assert back == pytest.approx(-a.size[0] / 2)
        assert a.size[0] < 0.15


def test_determinism():
    for k, v in [("toilet", 0), ("plant", 1), ("sofa", 2), ("bookshelf", 0), ("clothes", 1)]:
        a, b = make_asset(k, v, 5), make_asset(k, v, 5)
        assert [p.name for p in a.parts] == [p.name for p in b.parts]
        for pa, pb in zip(a.parts, b.parts):
            assert pa.mesh.vertices.tobytes() == pb.mesh.vertices.tobytes()
            assert pa.mesh.faces.tobytes() == pb.mesh.faces.tobytes()
            assert pa.rgba == pb.rgba
        for ca, cb in zip(a.collision, b.collision):
            assert ca.vertices.tobytes() == cb.vertices.tobytes()
        c = make_asset(k, v, 6)
        assert not np.allclose(a.size, c.size)


def test_variants_differ():
    for k in asset_kinds():
        sizes = [tuple(np.round(make_asset(k, v).size, 3)) for v in range(num_variants(k))]
        tris = [make_asset(k, v).triangle_count for v in range(num_variants(k))]
        assert len(set(zip(sizes, tris))) == len(sizes), k


# real-world sizes: (size[0] = depth along x (front), size[1] = width along y, size[2] = height)
SIZES = {
    "chair": ((0.4, 0.7), (0.4, 0.7), (0.8, 1.2)),
    "table": ((0.5, 1.25), (0.85, 2.0), (0.38, 0.8)),
    "picture": ((0.02, 0.05), (0.25, 1.25), (0.25, 1.05)),
    "cabinet": ((0.35, 0.65), (0.55, 1.85), (0.65, 2.15)),
    "cushion": ((0.25, 0.75), (0.3, 0.75), (0.07, 0.2)),
    "sofa": ((0.8, 1.75), (1.6, 2.6), (0.75, 0.95)),
    "bed": ((1.9, 2.2), (0.9, 2.1), (0.85, 1.4)),
    "chest_of_drawers": ((0.33, 0.6), (0.38, 1.45), (0.45, 1.4)),
    "plant": ((0.12, 1.1), (0.12, 1.1), (0.2, 2.0)),
    "sink": ((0.4, 0.6), (0.45, 1.05), (0.8, 1.15)),
    "toilet": ((0.6, 0.8), (0.35, 0.5), (0.7, 0.85)),
    "stool": ((0.3, 0.5), (0.3, 0.5), (0.4, 0.82)),
    "towel": ((0.05, 0.3), (0.25, 0.75), (0.1, 0.7)),
    "tv_monitor": ((0.03, 0.35), (0.45, 1.5), (0.3, 0.95)),
    "shower": ((0.75, 1.0), (0.75, 1.45), (1.9, 2.15)),
    "bathtub": ((0.65, 0.95), (1.45, 1.85), (0.45, 0.95)),
    "counter": ((0.55, 1.7), (1.15, 3.05), (0.85, 1.2)),
    "fireplace": ((0.2, 0.8), (1.2, 2.1), (0.5, 2.55)),
    "gym_equipment": ((0.9, 2.1), (0.45, 1.85), (1.0, 1.5)),
    "seating": ((0.3, 1.0), (0.45, 1.55), (0.35, 1.0)),
    "clothes": ((0.15, 0.7), (0.25, 1.5), (0.05, 1.75)),
}


def test_sizes_are_realistic(built):
    for (k, v, s), a in built.items():
        if k not in SIZES:
            assert np.all(a.size > 0.05) and np.all(a.size < 2.2), (k, v, a.size)
            continue
        for axis, (lo, hi) in enumerate(SIZES[k]):
            assert lo <= a.size[axis] <= hi, (k, v, s, axis, a.size)


def test_specific_sizes():
    for v in range(num_variants("toilet")):
        for s in range(4):
            d, w, h = make_asset("toilet", v, s).size
            assert 0.6 <= d <= 0.8 and 0.35 <= w <= 0.5 and 0.7 <= h <= 0.85
    for v in range(num_variants("sofa")):
        assert 1.6 <= make_asset("sofa", v, 1).size[1] <= 2.6
    for v in range(num_variants("bed")):
        assert 1.9 <= make_asset("bed", v, 1).size[0] <= 2.2


# front faces +x ---------------------------------------------------------------------------


def _centroid(asset: Asset, prefix: str) -> np.ndarray:
    verts = [p.mesh.vertices for p in asset.parts if p.name.split("_")[0] == prefix or p.name.startswith(prefix)]
    assert verts, (asset.kind, prefix, [p.name for p in asset.parts])
    return np.concatenate(verts).mean(axis=0)


@pytest.mark.parametrize(
    "kind,front,back",
    [
        ("toilet", "bowl", "tank"),
        ("sofa", "seat_cushion", "back"),
        ("bed", "pillow", "headboard"),  # pillows at the head; headboard behind them
        ("bed", "duvet", "pillow"),
        ("tv_monitor", "screen", "panel"),
        ("chest_of_drawers", "drawer", "carcass"),
        ("cabinet", "door", "carcass"),
        ("sink", "basin", "faucet"),
        ("fireplace", "hearth", "firebox"),
        ("shower", "tray", "back_panel"),
    ],
)
def test_front_faces_plus_x(kind, front, back):
    for v in range(num_variants(kind)):
        a = make_asset(kind, v, 2)
        names = {p.name.rstrip("0123456789").rstrip("_") for p in a.parts}
        if front not in names or back not in names:
            continue
        assert _centroid(a, front)[0] > _centroid(a, back)[0], (kind, v)


def test_chairs_face_plus_x():
    for v in range(num_variants("chair")):
        a = make_asset("chair", v, 1)
        seat = _centroid(a, "seat")
        backs = [p.mesh.vertices for p in a.parts if p.name.startswith(("back", "top_rail"))]
        assert np.concatenate(backs).mean(axis=0)[0] < seat[0]


# collision --------------------------------------------------------------------------------


def _inside_convex(piece, pts, tol=1e-4):
    n, o = piece.face_normals, piece.triangles[:, 0, :]
    return np.all(pts @ n.T - np.sum(n * o, axis=1) <= tol, axis=1)


def test_collision_covers_the_visual_solid(built):
    rng = np.random.default_rng(0)
    for (k, v, s), a in built.items():
        b = a.bounds
        pts = rng.uniform(b[0], b[1], (4000, 3))
        inside = np.zeros(len(pts), bool)
        for p in a.parts:
            inside |= _inside_convex(p.mesh, pts) if p.convex else p.mesh.contains(pts)
        q = pts[inside]
        assert len(q) > 50, (k, v)
        covered = np.zeros(len(q), bool)
        for c in a.collision:
            assert c.is_watertight and c.volume > 0
            assert c.volume == pytest.approx(c.convex_hull.volume, rel=1e-3)
            covered |= _inside_convex(c, q)
            over = np.max(np.r_[b[0] - c.bounds[0], c.bounds[1] - b[1]])
            assert over <= 0.03, (k, v, s, over)
        assert covered.mean() >= 0.95, (k, v, s, covered.mean())


def test_non_convex_parts_are_decomposed():
    a = make_asset("toilet", 0)
    assert not next(p for p in a.parts if p.name == "bowl").convex
    assert len(a.collision) > len([p for p in a.parts if p.convex])
    # the bowl is hollow: its centre above the bowl floor is free of collision
    bowl = next(p for p in a.parts if p.name == "bowl")
    c = bowl.mesh.bounds.mean(axis=0)
    probe = np.array([[c[0], c[1], bowl.mesh.bounds[1, 2] - 0.05]])
    assert not bowl.mesh.contains(probe)[0]
    assert not any(_inside_convex(p, probe, 0.0)[0] for p in a.collision)


# priors -----------------------------------------------------------------------------------


def test_priors_table():
    assert set(priors.PRIORS) == set(asset_kinds())
    for kind, p in priors.PRIORS.items():
        assert p.kind == kind
        assert p.category == (kind if kind in MP3D_CATEGORIES else None)
        assert [r for r, _ in p.rooms] == list(priors.ROOM_TYPES)
        assert all(w in (0, 1, 2) for _, w in p.rooms) and p.allowed_rooms()
        assert p.anchor in priors.ANCHORS
        assert 0 <= p.min_count <= p.max_count
        assert all(o in asset_kinds() for o in p.on)
        for variant, anchor in p.variant_anchors:
            assert 0 <= variant < num_variants(kind) and anchor in priors.ANCHORS
        if p.anchor == "on_top" or any(a == "on_top" for _, a in p.variant_anchors):
            assert p.on, kind
        if p.anchor == "on_wall" or any(a == "on_wall" for _, a in p.variant_anchors):
            assert p.wall_height is not None, kind
    assert priors.prior("toilet").weight("bathroom") == 2
    assert priors.prior("toilet").weight("kitchen") == 0
    assert priors.prior("tv_monitor").anchor_for(1) == "on_wall"
    assert set(priors.prior("cushion").on) >= {"sofa", "bed", "seating"}
    with pytest.raises(RimbenchError, match="armoire"):
        priors.prior("armoire")
    with pytest.raises(RimbenchError, match="garage"):
        priors.kinds_for_room("garage")


def test_groups():
    names = {g.name for g in priors.GROUPS}
    assert {"dining", "tv_lounge", "desk", "bedside"} <= names
    for g in priors.GROUPS:
        assert g.anchor_kind in priors.PRIORS
        assert all(0 <= v < num_variants(g.anchor_kind) for v in g.anchor_variants)
        assert 0 < g.probability <= 1
        for m in g.members:
            assert m.kind in priors.PRIORS and 0 <= m.min_count <= m.max_count
            assert all(0 <= v < num_variants(m.kind) for v in m.variants)
    dining = next(g for g in priors.GROUPS if g.name == "dining")
    chairs = dining.members[0]
    assert (chairs.kind, chairs.min_count, chairs.max_count) == ("chair", 2, 7)
