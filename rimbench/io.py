"""Atomic file writes (a reader never sees a half-written file, a crash leaves the old one)
and file content hashes."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from rimbench.errors import RimbenchError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def check_writable(path: str | os.PathLike, kind: str = "directory", what: str = "output") -> Path:
    """Refuse up front, on one line, an output (a directory, or a file's directory) that
    cannot be written: a read-only mount, an immutable or foreign-owned directory, a path
    through a file. The probe is a temporary file in the deepest existing ancestor, removed
    at once, so nothing is left behind (and root, for whom os.access always says yes, is
    checked for real)."""
    path = Path(path)
    target = path if kind == "directory" else path.parent
    if kind != "directory" and path.is_dir():
        raise RimbenchError(f"{what} {path}: is a directory, expected a file")
    existing = target
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise RimbenchError(f"{what} {path}: {existing} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".rimbench-write-check-", dir=existing)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RimbenchError(f"{what} {path}: cannot write in {existing} "
                            f"({exc.strerror or exc})") from None
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise RimbenchError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        os.fchmod(fd, _FILE_MODE)   # mkstemp makes 0600; give the usual umask-based mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 hex digest of a file's bytes (read in blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
