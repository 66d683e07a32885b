"""Convex decomposition of asset meshes (CoACD) with an on-disk cache.

MuJoCo collides meshes through their convex hulls, so every non-convex visual part of an
asset (a toilet bowl, a basin, a bath tub, plant foliage) is split into convex pieces with
CoACD. Decompositions are slow (seconds per part) and deterministic given the mesh and the
parameters, so they are cached by content:

    key = sha256(format tag, vertices as little-endian float64, faces as int64,
                 the DecompositionParams fields)

The coacd version is left out on purpose: any version's pieces are a valid decomposition of
the same mesh, and keeping the shipped pieces when coacd is upgraded keeps scenes
byte-identical (their content hash is what episode sets record).

Lookup order: the shipped folder ``scenes/assets/coacd`` (``data_path``), then the user
cache ``cache_dir() / "coacd"``. Misses are computed and written to the user cache as
``<key>.npz`` (arrays ``count``, ``v0``, ``f0``, ``v1``, ...), atomically. A file that cannot
be read back is treated as a miss: the pieces are recomputed and the user-cache file replaced.

The asset builders (rimbench.scenes.assets) decompose *canonical* part meshes that depend
only on (kind, variant); a seed's dimension jitter is an affine scale applied afterwards to
the visual mesh and the pieces alike, so the shipped folder covers every seed.
``python -m rimbench.scenes.convex`` rebuilds the shipped folder (scenes.rebuild).
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from rimbench.io import atomic_write_bytes
from rimbench.resources import cache_dir, data_path

_FORMAT_TAG = b"rimbench-coacd-cache-v1"


@dataclass(frozen=True)
class DecompositionParams:
    """CoACD settings (see coacd.run_coacd); part of the cache key."""

    threshold: float = 0.08
    max_convex_hull: int = 12
    preprocess_resolution: int = 30
    resolution: int = 1000
    seed: int = 0


def cache_key(mesh: trimesh.Trimesh, params: DecompositionParams = DecompositionParams()) -> str:
    h = hashlib.sha256()
    h.update(_FORMAT_TAG)
    v = np.ascontiguousarray(np.asarray(mesh.vertices), dtype="<f8")
    f = np.ascontiguousarray(np.asarray(mesh.faces), dtype="<i8")
    h.update(np.array(v.shape, dtype="<i8").tobytes())
    h.update(v.tobytes())
    h.update(np.array(f.shape, dtype="<i8").tobytes())
    h.update(f.tobytes())
    h.update(json.dumps(asdict(params), sort_keys=True).encode())
    return h.hexdigest()


def shipped_dir() -> Path:
    return data_path("scenes", "assets", "coacd")


def user_dir() -> Path:
    return cache_dir() / "coacd"


# Memory cache: key -> list of (vertices, faces) arrays. Cleared by clear_memory_cache().
_MEMORY: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}


@dataclass
class BuildTarget:
    """A folder being rebuilt: lookups read and write only there; keys records what was used."""

    folder: Path
    keys: set[str] = field(default_factory=set)


def clear_memory_cache() -> None:
    _MEMORY.clear()


def _to_meshes(arrays: list[tuple[np.ndarray, np.ndarray]]) -> list[trimesh.Trimesh]:
    return [trimesh.Trimesh(v.copy(), f.copy(), process=False) for v, f in arrays]


def _load(path: Path) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """The pieces stored in path, or None if it is missing or unreadable."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            n = int(z["count"])
            out = []
            for i in range(n):
                v = np.asarray(z[f"v{i}"], dtype=np.float64)
                f = np.asarray(z[f"f{i}"], dtype=np.int64)
                if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
                    return None
                if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or f.min() < 0 or f.max() >= len(v):
                    return None
                out.append((v, f))
        return out if out else None
    except Exception:
        return None


def _save(path: Path, arrays: list[tuple[np.ndarray, np.ndarray]]) -> None:
    payload: dict[str, np.ndarray] = {"count": np.array(len(arrays), dtype=np.int64)}
    for i, (v, f) in enumerate(arrays):
        payload[f"v{i}"] = np.asarray(v, dtype=np.float64)
        payload[f"f{i}"] = np.asarray(f, dtype=np.int64)
    buf = io.BytesIO()
    np.savez_compressed(buf, **payload)
    atomic_write_bytes(path, buf.getvalue())


def _clean_piece(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        hull = trimesh.convex.convex_hull(np.asarray(vertices, dtype=np.float64))
    except Exception:
        return None
    if len(hull.faces) < 4 or hull.volume <= 1e-12:
        return None
    return np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)


def decompose(mesh: trimesh.Trimesh, params: DecompositionParams = DecompositionParams()) -> list[tuple[np.ndarray, np.ndarray]]:
    """Run CoACD (no caching). Returns (vertices, faces) of each convex piece."""
    import coacd  # lazy: only a cache miss needs it, and house builds read the shipped pieces

    try:
        coacd.set_log_level("error")
    except Exception:  # pragma: no cover
        pass
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=params.threshold,
        max_convex_hull=params.max_convex_hull,
        preprocess_resolution=params.preprocess_resolution,
        resolution=params.resolution,
        seed=params.seed,
    )
    pieces = [p for p in (_clean_piece(v) for v, _ in result) if p is not None]
    if not pieces:
        whole = _clean_piece(mesh.vertices)
        if whole is not None:
            pieces = [whole]
    return pieces


def convex_parts(mesh: trimesh.Trimesh, params: DecompositionParams = DecompositionParams(),
                 build: BuildTarget | None = None) -> list[trimesh.Trimesh]:
    """Convex pieces whose union approximates the solid bounded by mesh (cached).

    build: look up and write only in build.folder (rebuilding the shipped folder), recording
    the keys used."""
    if len(mesh.faces) == 0:
        return []
    key = cache_key(mesh, params)
    if build is not None:
        build.keys.add(key)
    hit = _MEMORY.get(key)
    if hit is not None:
        if build is not None and _load(build.folder / f"{key}.npz") is None:
            _save(build.folder / f"{key}.npz", hit)
        return _to_meshes(hit)

    folders = [build.folder] if build is not None else [shipped_dir(), user_dir()]
    for folder in folders:
        arrays = _load(folder / f"{key}.npz")
        if arrays is not None:
            _MEMORY[key] = arrays
            return _to_meshes(arrays)

    if mesh.is_convex:
        whole = _clean_piece(mesh.vertices)
        arrays = [whole] if whole is not None else []
    else:
        arrays = decompose(mesh, params)
    write_dir = build.folder if build is not None else user_dir()
    _save(write_dir / f"{key}.npz", arrays)  # replaces a corrupt file, if any
    _MEMORY[key] = arrays
    return _to_meshes(arrays)


if __name__ == "__main__":
    # `python -m rimbench.scenes.convex` rebuilds the shipped folder; the build walks every
    # asset, and assets imports this module, so it lives in scenes.rebuild (imported here only
    # when run as a script, never when imported)
    from rimbench.scenes.rebuild import decompositions_main

    raise SystemExit(decompositions_main())
