"""Rebuilding the shipped asset data: canonical meshes and convex decompositions.

    python -m rimbench.scenes.canonical [--write]   # canonical_main
    python -m rimbench.scenes.convex [FOLDER]       # decompositions_main

Both walk every asset kind and variant, so they live here, above assets, canonical and
convex (which assets imports).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from rimbench.scenes import assets, canonical, convex


def rebuild_canonical_meshes() -> dict[str, canonical.Arrays]:
    """Every canonical mesh of every asset kind and variant, built with the installed libraries."""
    with canonical.recording() as meshes:
        for kind in assets.asset_kinds():
            for variant in range(assets.num_variants(kind)):
                assets.make_asset(kind, variant, seed=0)
        return dict(sorted(meshes.items()))


def build_shipped_decompositions(folder: str | Path | None = None, prune: bool = True,
                                 verbose: bool = False) -> dict:
    """Decompose every non-convex part of every asset variant (seed 0) into folder (default:
    the shipped one), removing files no asset uses when prune.

    Returns a summary: folder, files, bytes, removed, seconds, and per-asset seconds.
    """
    build = convex.BuildTarget(Path(folder) if folder is not None else convex.shipped_dir())
    build.folder.mkdir(parents=True, exist_ok=True)
    convex.clear_memory_cache()
    per_asset: dict[str, float] = {}
    t0 = time.perf_counter()
    for kind in assets.asset_kinds():
        for variant in range(assets.num_variants(kind)):
            t = time.perf_counter()
            assets.make_asset(kind, variant, seed=0, build=build)
            per_asset[f"{kind}/{variant}"] = time.perf_counter() - t
            if verbose:
                print(f"{kind}/{variant}: {per_asset[f'{kind}/{variant}']:.2f} s", flush=True)
    removed = 0
    if prune:
        for path in build.folder.iterdir():
            if path.suffix == ".npz" and path.stem not in build.keys:
                path.unlink()
                removed += 1
            elif path.name.endswith(".tmp"):
                path.unlink()
    files = sorted(p for p in build.folder.iterdir() if p.suffix == ".npz")
    return {
        "folder": str(build.folder),
        "files": len(files),
        "bytes": sum(p.stat().st_size for p in files),
        "removed": removed,
        "seconds": time.perf_counter() - t0,
        "per_asset_seconds": per_asset,
    }


def decompositions_main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    summary = build_shipped_decompositions(argv[0] if argv else None, verbose=True)
    print(f"{summary['files']} decompositions, {summary['bytes'] / 1024:.1f} KiB in {summary['folder']} "
          f"({summary['seconds']:.1f} s, {summary['removed']} stale removed)")
    return 0


def canonical_main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        meshes = rebuild_canonical_meshes()
        stored = canonical._store()
    except ImportError as exc:
        print(f"rimbench: error: rebuilding canonical meshes needs {exc.name} "
              f"(pip install 'rimbench[assets]')", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - e.g. a trimesh without the manifold engine
        print(f"rimbench: error: the installed libraries cannot rebuild the canonical meshes "
              f"({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    changed = [k for k, (v, f) in meshes.items()
               if k not in stored or canonical.mesh_digest(v, f) != canonical.mesh_digest(*stored[k])]
    print(f"{len(meshes)} canonical meshes; {len(changed)} differ from the shipped store"
          + (f": {', '.join(changed)}" if changed else ""))
    if "--write" in argv:
        canonical.write_store(meshes)
        print(f"wrote {canonical.store_paths()[0]}")
    return 0
