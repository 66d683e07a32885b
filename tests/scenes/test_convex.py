"""Convex decomposition and its on-disk cache (rimbench.scenes.convex)."""

from __future__ import annotations

import os

import coacd
import numpy as np
import pytest
import trimesh

from rimbench.scenes import convex
from rimbench.scenes.convex import DecompositionParams, cache_key, convex_parts

SMALL = DecompositionParams(threshold=0.2, max_convex_hull=4, preprocess_resolution=20, resolution=300)


@pytest.fixture(autouse=True)
def _fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RIMBENCH_CACHE", str(tmp_path / "cache"))
    convex.clear_memory_cache()
    yield
    convex.clear_memory_cache()


def _bowl(scale: float = 1.0) -> trimesh.Trimesh:
    prof = np.array([[0, 0], [0.15, 0], [0.2, 0.2], [0.18, 0.2], [0.13, 0.03], [0, 0.03]]) * scale
    return trimesh.creation.revolve(prof, sections=16)


def _count_calls(monkeypatch):
    calls = []
    real = coacd.run_coacd

    def spy(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(coacd, "run_coacd", spy)
    return calls


def _inside(piece, pts, tol=1e-6):
    n, o = piece.face_normals, piece.triangles[:, 0, :]
    return np.all(pts @ n.T - np.sum(n * o, axis=1) <= tol, axis=1)


def _cache_files():
    folder = convex.user_dir()
    return sorted(folder.iterdir()) if folder.is_dir() else []


def test_pieces_are_convex_and_cover_the_solid():
    mesh = _bowl()
    pieces = convex_parts(mesh, SMALL)
    assert 1 <= len(pieces) <= SMALL.max_convex_hull
    for p in pieces:
        assert p.volume > 0
        assert p.volume == pytest.approx(p.convex_hull.volume, rel=1e-6)
    rng = np.random.default_rng(0)
    pts = rng.uniform(mesh.bounds[0], mesh.bounds[1], (4000, 3))
    pts = pts[mesh.contains(pts)]
    covered = np.zeros(len(pts), bool)
    for p in pieces:
        covered |= _inside(p, pts, 1e-4)
    assert covered.mean() >= 0.95
    lo = np.min([p.bounds[0] for p in pieces], axis=0)
    hi = np.max([p.bounds[1] for p in pieces], axis=0)
    assert np.all(lo >= mesh.bounds[0] - 0.03) and np.all(hi <= mesh.bounds[1] + 0.03)


def test_second_call_hits_the_disk_cache(monkeypatch):
    mesh = _bowl()
    first = convex_parts(mesh, SMALL)
    key = cache_key(mesh, SMALL)
    assert (convex.user_dir() / f"{key}.npz").is_file()
    convex.clear_memory_cache()

    def boom(*a, **k):
        raise AssertionError("coacd must not run on a cache hit")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    second = convex_parts(mesh, SMALL)
    assert len(second) == len(first)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
    # and the in-process memory cache too
    third = convex_parts(mesh, SMALL)
    assert len(third) == len(first)


def test_key_depends_on_mesh_and_params():
    mesh = _bowl()
    k = cache_key(mesh, SMALL)
    assert k == cache_key(_bowl(), SMALL)
    assert k != cache_key(_bowl(1.01), SMALL)
    assert k != cache_key(mesh, DecompositionParams(threshold=0.21, max_convex_hull=4, preprocess_resolution=20, resolution=300))
    assert k != cache_key(mesh, DecompositionParams())


@pytest.mark.parametrize("garbage", [b"", b"not an npz file", b"PK\x03\x04broken zip"])
def test_corrupt_cache_file_is_recomputed_and_replaced(monkeypatch, garbage):
    mesh = _bowl()
    key = cache_key(mesh, SMALL)
    path = convex.user_dir() / f"{key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(garbage)
    calls = _count_calls(monkeypatch)
    pieces = convex_parts(mesh, SMALL)
    assert len(calls) == 1 and len(pieces) >= 1
    assert path.read_bytes() != garbage
    with np.load(path) as z:
        assert int(z["count"]) == len(pieces)
    convex.clear_memory_cache()
    assert len(convex_parts(mesh, SMALL)) == len(pieces)
    assert len(calls) == 1


def test_npz_with_bad_contents_is_a_miss(monkeypatch):
    mesh = _bowl()
    key = cache_key(mesh, SMALL)
    path = convex.user_dir() / f"{key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, count=np.array(1), v0=np.zeros((2, 3)), f0=np.array([[0, 1, 5]]))
    calls = _count_calls(monkeypatch)
    pieces = convex_parts(mesh, SMALL)
    assert len(calls) == 1
    assert all(len(p.vertices) >= 4 for p in pieces)


def test_cache_writes_are_atomic(monkeypatch):
    mesh = _bowl()
    written = []
    real = convex.atomic_write_bytes

    def spy(path, data):
        written.append(path)
        return real(path, data)

    monkeypatch.setattr(convex, "atomic_write_bytes", spy)
    convex_parts(mesh, SMALL)
    assert len(written) == 1
    names = [p.name for p in _cache_files()]
    assert names == [f"{cache_key(mesh, SMALL)}.npz"]  # no stray temp files

    # a crash while replacing leaves neither a partial file nor a temp file behind
    convex.clear_memory_cache()
    other = _bowl(1.1)

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        convex_parts(other, SMALL)
    assert [p.name for p in _cache_files()] == names


def test_convex_mesh_needs_no_coacd(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("coacd called for a convex mesh")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    box = trimesh.creation.box((0.3, 0.2, 0.1))
    pieces = convex_parts(box, SMALL)
    assert len(pieces) == 1
    assert pieces[0].volume == pytest.approx(box.volume)


def test_shipped_folder_is_small():
    folder = convex.shipped_dir()
    assert folder.is_dir(), "run python -m rimbench.scenes.convex"
    files = list(folder.glob("*.npz"))
    assert files
    assert sum(f.stat().st_size for f in files) < 5 * 1024 * 1024
    assert not list(folder.glob("*.tmp"))


def test_shipped_decompositions_cover_every_asset_and_seed(monkeypatch):
    """Every non-convex part decomposes from the shipped folder, for any seed (no coacd run)."""
    from rimbench.scenes import assets

    def boom(*a, **k):
        raise AssertionError("shipped decompositions are missing a part: run python -m rimbench.scenes.convex")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    for kind in assets.asset_kinds():
        for variant in range(assets.num_variants(kind)):
            for seed in (0, 12345):
                a = assets.make_asset(kind, variant, seed)
                assert a.collision
    assert _cache_files() == []


def test_rebuilding_the_shipped_folder_keeps_its_files_and_prunes_stale_ones(tmp_path, monkeypatch):
    """The build (scenes.rebuild) finds every piece in a copy of the shipped folder, runs no
    coacd, and removes a file no asset uses."""
    import shutil

    from rimbench.scenes.rebuild import build_shipped_decompositions

    def boom(*a, **k):
        raise AssertionError("coacd ran on a complete folder")

    folder = tmp_path / "coacd"
    shutil.copytree(convex.shipped_dir(), folder)
    (folder / ("0" * 64 + ".npz")).write_bytes(b"stale")
    monkeypatch.setattr(coacd, "run_coacd", boom)
    try:
        summary = build_shipped_decompositions(folder)
    finally:
        convex.clear_memory_cache()
    assert summary["removed"] == 1
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in convex.shipped_dir().glob("*.npz"))
