"""Scene import at bounded memory: the sparse, tiled voxel pipeline gives the boxes of the dense
one, and a scan over the memory budget fails up front."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from rimbench.errors import RimbenchError
from rimbench.scenes import importer
from rimbench.scenes.importer import import_scene


def _dense_surface(vertices, faces, pitch):
    """The dense voxelisation the importer used before (the reference)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = cross / np.linalg.norm(cross, axis=1)[:, None]
    lo, hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
    origin = (np.floor(lo / pitch) - 1) * pitch
    shape = (np.floor((hi - origin) / pitch) + 2).astype(np.int64)
    occupied = np.zeros(tuple(shape), dtype=bool)
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    steps = np.maximum(np.ceil(longest / (pitch / 2)).astype(np.int64), 1)
    for t, n in enumerate(steps):
        i, j = np.triu_indices(int(n) + 1)
        a, b = (j - i) / n, i / n
        weights = np.stack([1 - a - b, a, b], axis=1)
        points = weights @ tri[t] - importer._NUDGE * normals[t]
        cells = np.floor((points - origin) / pitch).astype(np.int64)
        occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    return origin, occupied


def _dense_boxes(occupied, max_gap):
    """The dense gap filling and box merging the importer used before (the reference)."""
    filled = occupied.copy()
    for axis in (0, 1):
        n = occupied.shape[axis]
        index = np.arange(n).reshape([n if a == axis else 1 for a in range(3)])
        prev = np.maximum.accumulate(np.where(occupied, index, -1), axis=axis)
        nxt = np.flip(np.minimum.accumulate(np.flip(np.where(occupied, index, n), axis=axis),
                                            axis=axis), axis=axis)
        filled |= (prev >= 0) & (nxt < n) & (nxt - prev - 1 <= max_gap)
    d = np.diff(np.pad(filled.transpose(1, 2, 0), ((0, 0), (0, 0), (1, 1))).astype(np.int8), axis=2)
    starts, ends = np.argwhere(d == 1), np.argwhere(d == -1)
    y, z, x0, x1 = starts[:, 0], starts[:, 1], starts[:, 2], ends[:, 2]
    k, y0, y1 = importer._merge_runs(np.stack([z, x0, x1], 1), y)
    k, z0, z1 = importer._merge_runs(np.stack([k[:, 1], k[:, 2], y0, y1], 1), k[:, 0])
    return filled, np.stack([k[:, 0], k[:, 2], z0, k[:, 1], k[:, 3], z1], 1)


def _random_occupancy(rng, shape):
    """Scattered voxels plus wall slabs along x and y, some with thin gaps inside."""
    occupied = rng.random(shape) < 0.03
    for _ in range(12):
        axis = rng.integers(2)
        lo = [rng.integers(s) for s in shape]
        hi = [min(s, l + rng.integers(1, s)) for s, l in zip(shape, lo)]
        hi[axis] = min(shape[axis], lo[axis] + rng.integers(1, 10))
        occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
        if hi[axis] - lo[axis] > 2:   # hollow it: its two faces with a gap between
            inner = [slice(l, h) for l, h in zip(lo, hi)]
            inner[axis] = slice(lo[axis] + 1, hi[axis] - 1)
            occupied[tuple(inner)] = False
    return occupied


@pytest.mark.parametrize("seed", range(4))
def test_tiled_boxes_equal_dense(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(20, 70)), int(rng.integers(20, 70)), int(rng.integers(1, 12)))
    occupied = _random_occupancy(rng, shape)
    filled, expected = _dense_boxes(occupied, 6)
    # tiles of the smallest side (16 voxels), so runs and fills cross many tile borders
    monkeypatch.setattr(importer, "_TILE_VOXELS", 1)
    cells = np.flatnonzero(occupied.ravel())
    boxes = importer._voxel_boxes(importer._filled_runs(cells, shape, 6))
    np.testing.assert_array_equal(boxes, expected)
    painted = np.zeros(shape, int)
    for x0, y0, z0, x1, y1, z1 in boxes:
        painted[x0:x1, y0:y1, z0:z1] += 1
    np.testing.assert_array_equal(painted, filled)   # cover the filled voxels exactly once


def test_sparse_surface_equals_dense(monkeypatch):
    rng = np.random.default_rng(7)
    boxes = []
    for _ in range(6):
        box = trimesh.creation.box(extents=rng.uniform(0.05, 1.5, 3))
        box.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 3), rng.normal(size=3)))
        box.apply_translation(rng.uniform(-1, 1, 3))
        boxes.append(box)
    mesh = trimesh.util.concatenate(boxes + [trimesh.Trimesh([[0, 0, 0], [6, 0.5, 0.2], [0.3, 5, 0]],
                                                             [[0, 1, 2]])])   # many lattice rows
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    # small batches: the large triangle's lattice is cut into row batches, found voxels merged often
    monkeypatch.setattr(importer, "_SAMPLE_CHUNK", 5000)
    origin, shape, cells = importer._surface_voxels(vertices, faces, 0.05)
    dense_origin, occupied = _dense_surface(vertices, faces, 0.05)
    np.testing.assert_array_equal(origin, dense_origin)
    assert shape == occupied.shape
    np.testing.assert_array_equal(cells, np.flatnonzero(occupied.ravel()))


def test_over_budget_fails_up_front(tmp_path, monkeypatch):
    floor, wall = trimesh.creation.box(extents=[6, 4, 0.1]), trimesh.creation.box(extents=[0.1, 4, 2.6])
    floor.apply_translation([0, 0, -0.05])
    wall.apply_translation([0, 0, 1.3])
    room = trimesh.util.concatenate([floor, wall])
    mesh = tmp_path / "big_room.ply"
    mesh.write_bytes(room.export(file_type="ply"))
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps({"instances": []}))

    def no_voxels(*args):
        raise AssertionError("voxelised a scan over the budget")

    monkeypatch.setattr(importer, "_surface_voxels", no_voxels)
    with pytest.raises(RimbenchError) as info:
        import_scene(mesh, labels, max_memory_gb=0.01)
    message = str(info.value)
    assert "\n" not in message
    assert str(mesh) in message and "6 x 4 x 3 m" in message and "voxels of 0.05 m" in message
    assert "0.01 GB budget" in message and "--max-memory-gb 1" in message
