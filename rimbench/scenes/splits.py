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


def split_seeds(split: str) -> range:
    splits = _splits()
    if split not in splits:
        raise RimbenchError(f"unknown scene split '{split}'; expected one of {', '.join(splits)}")
    start, stop = splits[split]["seeds"]
    return range(int(start), int(stop))
