"""A small copy of objectnav-habitat for end-to-end runs: a shorter step budget and a few
episodes of one val house, written under a test's folder."""

from __future__ import annotations

from pathlib import Path

from rimbench.resources import data_path
from rimbench.tasks.benchmark import get_benchmark
from rimbench.tasks.episodes import generate_episode_set


def small_task(root: Path, max_steps: int, per_house: int, seed: int = 7) -> tuple[Path, Path]:
    """(benchmark TOML, episode file) under root: objectnav-habitat with `max_steps`, and
    `per_house` val episodes of house `seed`."""
    toml = data_path("tasks", "objectnav-habitat.toml").read_text()
    assert "max_steps = 500" in toml, "the shipped benchmark's budget changed: update small_task"
    bench = root / "objectnav-habitat.toml"
    bench.write_text(toml.replace("max_steps = 500", f"max_steps = {max_steps}"))
    episodes = generate_episode_set(get_benchmark("objectnav-habitat"), "val", seeds=[seed],
                                    per_house=per_house, progress=False)
    return bench, episodes.save(root / "val.json.gz")
