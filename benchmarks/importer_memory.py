"""Scene import: peak memory and time against the scan's floor area.

    python benchmarks/importer_memory.py [--rooms 1,2,4,8,16] [--mesh scan.obj --up y]

Synthetic scans are k x k tiled copies of one 5 x 4 m room (floor slab, 0.1 m walls 2.5 m
high with a doorway, a ceiling and a partition at 30 degrees, which the voxels turn into a
staircase of boxes), without labelled objects; --mesh adds a scan of your own (e.g.
pybullet_data's samurai_monastry.obj, y-up). Each import runs in a fresh process, so its
peak RSS is its own; the smallest scan is the baseline of the same run. "floor" is the
bounding box's x * y; "estimate" is what import_scene checks against max_memory_gb before
the voxel work.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOM = (5.0, 4.0)
WALL, HEIGHT = 0.1, 2.5


def _box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    return mesh


def _room(x: float, y: float) -> list[trimesh.Trimesh]:
    w, d = ROOM
    partition = _box([-1.0, -WALL / 2, 0], [1.0, WALL / 2, 2.0])
    partition.apply_transform(trimesh.transformations.rotation_matrix(math.radians(30), [0, 0, 1]))
    partition.apply_translation([x + 2.5, y + 2.5, 0])
    ceiling = trimesh.Trimesh([[x, y, HEIGHT], [x + w, y, HEIGHT], [x + w, y + d, HEIGHT],
                               [x, y + d, HEIGHT]], [[0, 2, 1], [0, 3, 2]], process=False)
    return [_box([x, y, -0.1], [x + w, y + d, 0]), ceiling, partition,
            _box([x, y, 0], [x + w, y + WALL, HEIGHT]),
            _box([x, y + WALL, 0], [x + WALL, y + d, HEIGHT]),
            _box([x + WALL, y + d - WALL, 0], [x + 1.5, y + d, HEIGHT]),      # doorway 1.5-2.5 m
            _box([x + 1.5, y + d - WALL, 2.1], [x + 2.5, y + d, HEIGHT]),
            _box([x + 2.5, y + d - WALL, 0], [x + w, y + d, HEIGHT])]


def _tiled_scan(k: int) -> trimesh.Trimesh:
    return trimesh.util.concatenate([m for i in range(k) for j in range(k)
                                     for m in _room(i * ROOM[0], j * ROOM[1])])


def _child(mesh: str, labels: str) -> None:
    """Import one scan and print its numbers as JSON (run in a fresh process)."""
    from rimbench.scenes import importer

    start = time.perf_counter()
    house = importer.import_scene(mesh, labels, max_memory_gb=math.inf)
    seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds, "boxes": house.xml.count('name="building_col'),
                      "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def _measure(name: str, mesh: Path, labels: Path, up: str) -> dict:
    from rimbench.scenes import importer

    scan = trimesh.load(str(mesh), force="mesh", process=False)
    vertices = np.asarray(scan.vertices, float)
    if up == "y":
        vertices = vertices @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T
    size = vertices.max(axis=0) - vertices.min(axis=0)
    faces = np.asarray(scan.faces)
    out = subprocess.run([sys.executable, __file__, "--child", str(mesh), str(labels)],
                         check=True, stdout=subprocess.PIPE, text=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    return {"name": name, "floor": size[0] * size[1], "size": size, "faces": len(faces),
            "estimate_mb": importer._estimated_gb(vertices, faces, len(faces))[0] * 1e3, **row}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", default="1,2,4,8,16", help="rooms per side of each synthetic scan")
    parser.add_argument("--mesh", help="also import this scan (no labelled objects)")
    parser.add_argument("--up", choices=("y", "z"), help="the up axis of --mesh (default: the "
                        "importer's for its format)")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(*args.child)
        return
    folder = Path(tempfile.mkdtemp(prefix="rimbench-importer-memory-"))
    rows, labels = [], folder / "labels.json"
    labels.write_text(json.dumps({"instances": []}))
    for k in (int(v) for v in args.rooms.split(",")):
        mesh = folder / f"rooms{k}x{k}.ply"
        mesh.write_bytes(_tiled_scan(k).export(file_type="ply"))
        rows.append(_measure(f"{k}x{k} rooms", mesh, labels, "z"))
        _print(rows[-1], rows[0])
    if args.mesh:
        labels = folder / "mesh_labels.json"
        labels.write_text(json.dumps({"instances": [], **({"up": args.up} if args.up else {})}))
        up = args.up or ("y" if Path(args.mesh).suffix.lower() == ".glb" else "z")
        rows.append(_measure(Path(args.mesh).name, Path(args.mesh), labels, up))
        _print(rows[-1], rows[0])


def _print(row: dict, base: dict) -> None:
    if row is base:
        print(f"{'scan':>22} {'floor m^2':>10} {'bounding box m':>18} {'faces':>7} {'boxes':>7} "
              f"{'estimate MB':>11} {'peak RSS MB':>11} {'x base':>6} {'seconds':>8} {'x base':>6}")
    size = " x ".join(f"{v:.0f}" for v in row["size"])
    print(f"{row['name']:>22} {row['floor']:10.0f} {size:>18} {row['faces']:7d} {row['boxes']:7d} "
          f"{row['estimate_mb']:11.0f} {row['peak_mb']:11.0f} {row['peak_mb'] / base['peak_mb']:6.2f} "
          f"{row['seconds']:8.1f} {row['seconds'] / base['seconds']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
