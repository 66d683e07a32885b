"""Benchmarks as data (tasks/NAME.toml): embodiment, camera, action sizes, budget, episodes.

TaskRules holds the task's numbers and their defaults (Habitat's ObjectNav rules, reference
card §1); a Benchmark and the PolicyContext a policy gets both carry them.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path

from rimbench.errors import RimbenchError
from rimbench.resources import data_path
from rimbench.robots.embodiment import Embodiment, get_embodiment
from rimbench.scenes.categories import HM3D_CATEGORIES, MP3D_CATEGORIES
from rimbench.sim.camera import CameraSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CATEGORY_SETS = {"mp3d": MP3D_CATEGORIES, "hm3d": HM3D_CATEGORIES}
DEFAULT_BENCHMARK = "objectnav-tiago"


@dataclass(frozen=True, kw_only=True)
class TaskRules:
    """How the task is played: action sizes, the step budget and the success radius."""

    forward_step: float = 0.25        # m per move_forward
    turn_angle_deg: float = 30.0      # turn_left / turn_right
    tilt_angle_deg: float = 30.0      # look_up / look_down
    max_steps: int = 500
    success_distance: float = 0.1     # m to the nearest view point, when stop is called

    def task_rules(self) -> dict:
        """These rules as keywords (for a TaskRules subclass such as PolicyContext)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(TaskRules)}


@dataclass(frozen=True)
class Benchmark(TaskRules):
    name: str
    robot: str
    camera_preset: str
    width: int
    height: int
    view_radius: float = 1.0
    categories: tuple[str, ...] = MP3D_CATEGORIES
    description: str = ""
    episodes: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def embodiment(self) -> Embodiment:
        return get_embodiment(self.robot)

    def camera(self, preset: str | None = None, **overrides) -> CameraSpec:
        """The benchmark's camera: the resolver of camera settings for a benchmark.

        Its own preset, or `preset` instead, at the benchmark's render size, with CameraSpec
        field overrides (None for unset; CameraSpec.replace), as Embodiment.camera resolves
        them. The camera must be the benchmark's robot's (a preset of another robot that it
        cannot carry is refused on one line). ObjectNavEnv(camera=dict), evaluate(camera=dict)
        and the CLI's camera options all come here with these keywords.
        """
        embodiment = self.embodiment
        spec = embodiment.camera(preset or self.camera_preset, size=(self.width, self.height),
                                 **overrides)
        return self.check_camera(spec, embodiment)

    def check_camera(self, camera: CameraSpec, embodiment: Embodiment | None = None) -> CameraSpec:
        """`camera` if the benchmark's robot carries it, else a one-line RimbenchError."""
        robot = (embodiment or self.embodiment).name
        return camera.require_robot(robot, f"benchmark {self.name}'s")

    def episode_file(self, split: str) -> Path | None:
        entry = self._split(split)
        return data_path("tasks", "episodes", entry["file"]) if "file" in entry else None

    def episodes_per_house(self, split: str) -> int:
        return int(self._split(split).get("per_house", 15))

    def _split(self, split: str) -> dict:
        if split not in self.episodes:
            raise RimbenchError(f"benchmark {self.name} has no split '{split}'; expected one of "
                                f"{', '.join(self.episodes)}")
        return self.episodes[split]


def benchmark_names() -> list[str]:
    return sorted(p.stem for p in data_path("tasks").glob("*.toml"))


def get_benchmark(name: str = DEFAULT_BENCHMARK) -> Benchmark:
    """A shipped benchmark by name, or a path to a benchmark TOML."""
    path = Path(name)
    if path.suffix != ".toml":
        path = data_path("tasks", f"{name}.toml")
        if not path.is_file():
            raise RimbenchError(f"unknown benchmark '{name}'; expected one of "
                                f"{', '.join(benchmark_names())}")
    try:
        spec = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RimbenchError(f"{path}: benchmark file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise RimbenchError(f"{path}: malformed TOML: {exc}") from None
    categories = spec.pop("categories", "mp3d")
    if categories not in CATEGORY_SETS:
        raise RimbenchError(f"{path}: unknown category set '{categories}'; expected one of "
                            f"{', '.join(CATEGORY_SETS)}")
    try:
        return Benchmark(name=spec.pop("name"), robot=spec.pop("robot"),
                         camera_preset=spec.pop("camera"), width=spec.pop("width"),
                         height=spec.pop("height"), categories=CATEGORY_SETS[categories],
                         path=path, **spec)
    except (KeyError, TypeError) as exc:
        raise RimbenchError(f"{path}: bad benchmark definition: {exc}") from None
