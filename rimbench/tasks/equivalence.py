"""Episode-set files that hold the same episodes: which run records compare with which.

A run records the sha256 of its episode file, and leaderboards, `compare` and resuming all
require it to match. When a file is written again with the same episodes but other bytes
(the houses' content hashes changed, not the houses), tasks/episodes/equivalent.json lists
the old sha256 with the new one, so that committed runs stay comparable with new ones.
Each entry records what differs between the two files, as tools/episode_equivalence.py
measured it; that tool refuses to record files whose episodes, goals or view points differ.
"""

from __future__ import annotations

import functools
import json

from rimbench.errors import RimbenchError
from rimbench.resources import data_path

FORMAT = "rimbench-equivalent-episode-sets-1"


def equivalence_path():
    return data_path("tasks", "episodes", "equivalent.json")


@functools.cache
def _replaced_by() -> dict[str, str]:
    path = equivalence_path()
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {FORMAT!r}")
        return {str(e["was"]): str(e["now"]) for e in doc["sets"]}
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise RimbenchError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from None


def episode_set_identity(sha256: str | None) -> str | None:
    """The sha256 of the newest file holding the same episodes as the file of `sha256`."""
    seen = set()
    while sha256 in _replaced_by() and sha256 not in seen:
        seen.add(sha256)
        sha256 = _replaced_by()[sha256]
    return sha256


def same_recorded(field: str, a, b) -> bool:
    """Whether two run records agree on `field`; episode-file sha256s agree when they name
    the same episodes."""
    if field == "episode_set_hash":
        return episode_set_identity(a) == episode_set_identity(b)
    return a == b

