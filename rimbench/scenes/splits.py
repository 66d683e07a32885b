"""Scene splits (scenes/splits.toml): seed ranges of procedural houses."""

from __future__ import annotations

import sys

from rimbench.errors import RimbenchError
from rimbench.resources import data_path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _splits() -> dict:
    # lazy: house loads MuJoCo and the whole generator, and the CLI lists splits without them
    from rimbench.scenes.house import GENERATOR_VERSION

    path = data_path("scenes", "splits.toml")
    spec = tomllib.loads(path.read_text())
    if spec.get("generator_version") != GENERATOR_VERSION:
        raise RimbenchError(f"{path}: splits are for generator version "
                            f"{spec.get('generator_version')!r}, this rimbench builds "
                            f"version {GENERATOR_VERSION!r}")
    return spec["splits"]


def split_names() -> list[str]:
    return list(_splits())


def split_seeds(split: str) -> list[int]:
    """The house seeds of a split, in order: `seeds = [start, stop)` or a list of such ranges
    (a split grows by a new range at its end, so its first seeds stay its first)."""
    splits = _splits()
    if split not in splits:
        raise RimbenchError(f"unknown scene split '{split}'; expected one of {', '.join(splits)}")
    return _seeds(split, splits[split]["seeds"])


def _seeds(split: str, spec) -> list[int]:
    ranges = spec if spec and isinstance(spec[0], list) else [spec]
    try:
        return [seed for start, stop in ranges for seed in range(int(start), int(stop))]
    except (TypeError, ValueError):
        raise RimbenchError(f"{data_path('scenes', 'splits.toml')}: split '{split}' seeds must be "
                            f"[start, stop] or a list of them, got {spec!r}") from None


def check_disjoint() -> None:
    """No house seed is in two splits (val and test houses stay unseen in training)."""
    owner: dict[int, str] = {}
    for split, entry in _splits().items():
        for seed in _seeds(split, entry["seeds"]):
            if seed in owner:
                raise RimbenchError(f"{data_path('scenes', 'splits.toml')}: house seed {seed} is in "
                                    f"both '{owner[seed]}' and '{split}'")
            owner[seed] = split
