"""Shipped canonical meshes: the furniture's non-convex parts as versioned data.

The bowls, basins, tubs, foliage, clothes piles and bean bags of rimbench.scenes.assets are
*canonical* meshes that depend only on (kind, variant). Some are manifold booleans, whose
triangulation changes with the installed manifold3d, so the meshes are computed once and
shipped, as Habitat ships its scene datasets, and a house build reads them instead:

    scenes/assets/canonical.npz    keys (names like "tub(2)"), v<i> float64, f<i> int64
    scenes/assets/canonical.json   format, the library versions that made them, the command,
                                   and the sha256 of each mesh (checked on load)

A builder decorated with `@shipped` returns the stored mesh (one object per key and process,
as functools.cache did). A key missing from the store (an asset kind added since) is built
with the installed libraries, with a warning that it is not reproducible across versions
until the store is rewritten:

    python -m rimbench.scenes.canonical           # rebuild and report what differs
    python -m rimbench.scenes.canonical --write   # rewrite the store (needs manifold3d);
                                                  # then `python -m rimbench.scenes.convex`

Rewriting the store changes houses: do it only with a new GENERATOR_VERSION.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import warnings
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path

import numpy as np
import trimesh

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, atomic_write_text
from rimbench.resources import data_path

FORMAT = "rimbench-canonical-meshes-1"
COMMAND = "python -m rimbench.scenes.canonical --write"
# Libraries whose output the stored meshes are (recorded, not checked).
_MAKERS = ("manifold3d", "trimesh", "numpy", "scipy")

Arrays = tuple[np.ndarray, np.ndarray]

# When a dict (inside recording()), builders run and record their meshes here instead of reading.
_REBUILD: dict[str, Arrays] | None = None


def store_paths() -> tuple[Path, Path]:
    return data_path("scenes", "assets", "canonical.npz"), data_path("scenes", "assets", "canonical.json")


def mesh_digest(vertices: np.ndarray, faces: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (np.ascontiguousarray(vertices, "<f8"), np.ascontiguousarray(faces, "<i8")):
        h.update(np.array(a.shape, "<i8").tobytes())
        h.update(a.tobytes())
    return h.hexdigest()


@functools.cache
def _store() -> dict[str, Arrays]:
    npz, manifest_path = store_paths()
    if not npz.is_file():
        return {}
    try:
        manifest = json.loads(manifest_path.read_text())
        digests = manifest["meshes"]
        with np.load(npz, allow_pickle=False) as z:
            keys = [str(k) for k in z["keys"]]
            meshes = {k: (np.asarray(z[f"v{i}"], np.float64), np.asarray(z[f"f{i}"], np.int64))
                      for i, k in enumerate(keys)}
    except Exception as exc:  # noqa: BLE001 - any unreadable store
        raise RimbenchError(f"{npz}: unreadable canonical mesh store ({type(exc).__name__}: {exc})") from None
    for key, (v, f) in meshes.items():
        if digests.get(key) != mesh_digest(v, f):
            raise RimbenchError(f"{npz}: canonical mesh {key!r} does not match {manifest_path.name} "
                                f"(damaged or edited store)")
    return meshes


def _arrays(mesh: trimesh.Trimesh) -> Arrays:
    return np.asarray(mesh.vertices, np.float64).copy(), np.asarray(mesh.faces, np.int64).copy()


def shipped(builder: Callable[..., trimesh.Trimesh]) -> Callable[..., trimesh.Trimesh]:
    """Decorate a canonical-mesh builder `_canon_<name>(*args)` to read the shipped store."""
    name = builder.__name__.removeprefix("_canon_")
    memo: dict[str, trimesh.Trimesh] = {}

    @functools.wraps(builder)
    def canonical(*args) -> trimesh.Trimesh:
        key = f"{name}({', '.join(repr(a) for a in args)})"
        if _REBUILD is not None:
            mesh = builder(*args)
            _REBUILD[key] = _arrays(mesh)
            return mesh
        if key not in memo:
            stored = _store().get(key)
            if stored is None:
                warnings.warn(f"canonical mesh {key!r} is not in the shipped store: built with the "
                              f"installed libraries, so houses using it may differ between versions "
                              f"(run {COMMAND})", stacklevel=2)
                memo[key] = builder(*args)
            else:
                memo[key] = trimesh.Trimesh(stored[0].copy(), stored[1].copy(), process=False)
        return memo[key]

    return canonical


@contextlib.contextmanager
def recording() -> Iterator[dict[str, Arrays]]:
    """While open, canonical builders run with the installed libraries instead of reading the
    store, and record their meshes in the dict it yields (scenes.rebuild walks the assets)."""
    global _REBUILD
    _REBUILD = {}
    try:
        yield _REBUILD
    finally:
        _REBUILD = None


def write_store(meshes: dict[str, Arrays]) -> None:
    npz, manifest_path = store_paths()
    payload: dict[str, np.ndarray] = {"keys": np.array(list(meshes), dtype=str)}
    for i, (v, f) in enumerate(meshes.values()):
        payload[f"v{i}"], payload[f"f{i}"] = v, f
    buf = io.BytesIO()
    np.savez_compressed(buf, **payload)
    made_with = {}
    for lib in _MAKERS:
        try:
            made_with[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            made_with[lib] = None
    manifest = {"format": FORMAT, "command": COMMAND, "made_with": made_with,
                "meshes": {k: mesh_digest(v, f) for k, (v, f) in meshes.items()}}
    atomic_write_bytes(npz, buf.getvalue())
    atomic_write_text(manifest_path, json.dumps(manifest, indent=1) + "\n")
    _store.cache_clear()


if __name__ == "__main__":
    # `python -m rimbench.scenes.canonical [--write]`: the rebuild walks every asset, and assets
    # imports this module, so it lives in scenes.rebuild (imported only when run as a script)
    from rimbench.scenes.rebuild import canonical_main

    raise SystemExit(canonical_main())
