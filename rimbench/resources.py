"""Where the benchmark's shipped data lives.

In a source checkout the data folders sit at the repository root (robots/, scenes/, tasks/,
baselines/); an installed wheel carries them under rimbench/_data/ (see pyproject.toml).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from rimbench.errors import RimbenchError
from rimbench.io import check_writable

_PACKAGE = Path(__file__).resolve().parent
DATA_FOLDERS = ("robots", "scenes", "tasks", "baselines")


def data_root() -> Path:
    """The folder holding robots/, scenes/, tasks/ and baselines/."""
    installed = _PACKAGE / "_data"
    if (installed / "robots").is_dir():
        return installed
    checkout = _PACKAGE.parent
    if (checkout / "robots").is_dir():
        return checkout
    raise RimbenchError(f"rimbench data folders not found under {installed} or {checkout}")


def data_path(folder: str, *parts: str) -> Path:
    """Path of a shipped file, e.g. data_path("robots", "tiago_dual", "tiago_dual.urdf")."""
    if folder not in DATA_FOLDERS:
        raise ValueError(f"unknown data folder {folder!r}; expected one of {DATA_FOLDERS}")
    return data_root().joinpath(folder, *parts)


def recorded_path(path: Path | str) -> str:
    """`path` as a record (run.json, summary.json) names it: a shipped file relative to the
    data root ("tasks/objectnav-habitat.toml"), so that records do not name the machine's
    checkout; any other path as given."""
    path = Path(path)
    try:
        return path.resolve().relative_to(data_root().resolve()).as_posix()
    except (ValueError, RimbenchError):
        return str(path)


def cache_dir() -> Path:
    """Root of rimbench's on-disk caches ($RIMBENCH_CACHE, default ~/.cache/rimbench)."""
    root = os.environ.get("RIMBENCH_CACHE")
    if root:
        path = Path(root).expanduser()
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = Path(base) / "rimbench"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RimbenchError(f"cache {path}: cannot create it ({exc.strerror or exc}); set "
                            f"RIMBENCH_CACHE to a writable directory") from None
    if path not in _WRITABLE_CACHES:   # probed once per process: it is asked for often
        check_writable(path, what="cache (RIMBENCH_CACHE)")
        _WRITABLE_CACHES.add(path)
    return path


_WRITABLE_CACHES: set[Path] = set()


def source_revision() -> str:
    """Short git revision of the source tree ('+dirty' with uncommitted changes to tracked
    files), or 'unknown' outside a git checkout; recorded next to every artifact."""
    root = _PACKAGE.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if rev.returncode or not rev.stdout.strip():
        return "unknown"
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


# The libraries whose output a house, its navmesh or an episode set is made of.
SCENE_LIBRARIES = ("numpy", "scipy", "trimesh", "manifold3d", "coacd", "mujoco", "dm-control",
                   "opencv-python-headless", "scikit-fmm")


def library_versions(names=SCENE_LIBRARIES) -> str:
    """'numpy 2.4.6, scipy 1.17.1, ...' of the installed versions ('-' where missing)."""
    from importlib import metadata

    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "-"

    return ", ".join(f"{name} {version(name)}" for name in names)
