"""Benchmarks as data (tasks/NAME.toml): embodiment, camera, action sizes, budget, episodes.

TaskRules holds the task's numbers and their defaults (Habitat's ObjectNav rules, reference
card §1); a Benchmark and the PolicyContext a policy gets both carry them. The camera is a
preset name (`camera = "habitat"`) or a `[camera]` table of CameraSpec fields over a preset
(docs/cameras.md); `Benchmark.camera` resolves it, and `recorded_camera` reads a camera back
from a file that recorded one, or did not yet. `base = "teleport"` (the default: Habitat's
instant steps) or `"velocity"` (a physics-driven base, sim/base.py) with an optional
`[velocity_base]` table of VelocityBaseConfig fields says how the actions move the robot
(docs/velocity-base.md).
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
from rimbench.sim.base import BASE_KINDS, VelocityBaseConfig
from rimbench.sim.camera import CameraFieldError, CameraSpec, default_preset

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CATEGORY_SETS = {"mp3d": MP3D_CATEGORIES, "hm3d": HM3D_CATEGORIES}
DEFAULT_BENCHMARK = "objectnav-tiago"

# The camera each shipped benchmark rendered with before demo manifests and checkpoints
# recorded theirs (rimbench 0.1.0 before issue 17): a file without a camera was made with
# this one. Written out, not looked up, so that a later change of a preset or a benchmark
# does not change what old files are read as.
LEGACY_CAMERAS = {
    "objectnav-tiago": CameraSpec(name="tiago-d435-tilt20", robot="tiago_dual", width=160,
                                  height=120, hfov_deg=55.0, vfov_deg=42.0, height_m=1.20,
                                  tilt_deg=-20.0),
    "objectnav-habitat": CameraSpec(name="habitat", robot="habitat_agent", width=160,
                                    height=120, hfov_deg=79.0, height_m=0.88, tilt_deg=0.0),
}
# keys of a benchmark TOML's [camera] table besides CameraSpec fields; `robot` is the
# benchmark's own
CAMERA_TABLE_EXTRA = ("preset",)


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
    camera_fields: dict = field(default_factory=dict)   # the TOML's [camera] fields over the preset
    base: str = "teleport"            # how actions move the robot: "teleport" or "velocity"
    velocity_base: VelocityBaseConfig = field(default_factory=VelocityBaseConfig)

    @property
    def embodiment(self) -> Embodiment:
        return get_embodiment(self.robot)

    def camera(self, preset: str | None = None, base: CameraSpec | None = None,
               **overrides) -> CameraSpec:
        """The benchmark's camera: the resolver of camera settings for a benchmark.

        Its own camera (its preset with its TOML's [camera] fields), or `preset` instead at
        the benchmark's render size, or `base` (a recorded camera, e.g. a demo folder's) with
        `preset` at base's size; then CameraSpec field overrides (None for unset;
        CameraSpec.replace), carried by the benchmark's robot as Embodiment.camera resolves
        them: a preset made for another robot is accepted (Embodiment.carry_camera), and a
        height or tilt the robot's joints cannot reach is refused on one line when a World
        places it. ObjectNavEnv(camera=dict), evaluate(camera=dict), collect_demos and
        refeature_demos(camera=dict) and the CLI's camera options all come here.
        """
        embodiment = self.embodiment
        if base is not None:
            size = (base.width, base.height)
            return embodiment.camera(preset or base, size=size if preset else None, **overrides)
        if preset:
            return embodiment.camera(preset, size=(self.width, self.height), **overrides)
        spec = embodiment.camera(self.camera_preset, size=(self.width, self.height),
                                 **self.camera_fields)
        return spec.replace(**overrides)

    def check_camera(self, camera: CameraSpec, embodiment: Embodiment | None = None) -> CameraSpec:
        """`camera` as the benchmark's robot carries it (Embodiment.carry_camera)."""
        return (embodiment or self.embodiment).carry_camera(camera)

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


def recorded_camera(camera: dict | None, benchmark: str | None) -> CameraSpec | None:
    """The camera a file recorded (CameraSpec.to_dict), or for a file from before cameras
    were recorded (`camera` None or empty) its benchmark's camera of that time:
    LEGACY_CAMERAS for the shipped benchmarks (objectnav-tiago: tiago-d435-tilt20 at
    160x120), the benchmark's camera as it is now for another benchmark file, None when
    that cannot be loaded (the camera is unknown)."""
    if camera:
        return CameraSpec.from_dict(camera)
    name = benchmark or DEFAULT_BENCHMARK
    if name in LEGACY_CAMERAS:
        return LEGACY_CAMERAS[name]
    try:
        return get_benchmark(name).camera()
    except RimbenchError:
        return None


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
    base = spec.pop("base", "teleport")
    if base not in BASE_KINDS:
        raise RimbenchError(f"{path}: base = {base!r}; expected one of {', '.join(BASE_KINDS)}")
    velocity = spec.pop("velocity_base", {})
    if not isinstance(velocity, dict):
        raise RimbenchError(f"{path}: velocity_base = {velocity!r}: a [velocity_base] table")
    velocity = VelocityBaseConfig.from_dict(velocity, f"{path}: [velocity_base]")
    try:
        robot = spec.pop("robot")
        preset, fields, size = _camera_entry(path, spec.pop("camera"), robot, spec)
        benchmark = Benchmark(name=spec.pop("name"), robot=robot, camera_preset=preset,
                              width=size[0], height=size[1], camera_fields=fields,
                              categories=CATEGORY_SETS[categories], path=path, base=base,
                              velocity_base=velocity, **spec)
    except (KeyError, TypeError) as exc:
        raise RimbenchError(f"{path}: bad benchmark definition: {exc}") from None
    _check_camera_entry(path, benchmark)
    return benchmark


def _camera_entry(path: Path, camera, robot: str, spec: dict) -> tuple[str, dict, tuple]:
    """(preset, [camera] fields, (width, height)) of a benchmark TOML's `camera`: a preset
    name, or a table with an optional `preset` (default: the robot's) and CameraSpec fields.
    The image size is the top-level width/height or the table's, not both."""
    if isinstance(camera, str):
        return camera, {}, (spec.pop("width"), spec.pop("height"))
    if not isinstance(camera, dict):
        raise RimbenchError(f"{path}: camera = {camera!r}: a preset name or a [camera] table")
    fields = dict(camera)
    allowed = {f.name for f in dataclasses.fields(CameraSpec)} - {"robot"}
    unknown = sorted(set(fields) - allowed - set(CAMERA_TABLE_EXTRA))
    if unknown:
        raise RimbenchError(f"{path}: [camera]: unknown field(s) {', '.join(unknown)}; expected "
                            f"{', '.join(sorted(allowed | set(CAMERA_TABLE_EXTRA)))}")
    preset = fields.pop("preset", None) or default_preset(robot)
    size = []
    for key in ("width", "height"):
        if key in fields and key in spec:
            raise RimbenchError(f"{path}: {key} is given both at the top and in [camera]; "
                                f"give it once")
        size.append(fields.pop(key) if key in fields else spec.pop(key))
    return preset, fields, tuple(size)


def _check_camera_entry(path: Path, benchmark: Benchmark) -> None:
    """Resolve the benchmark's camera once, so that a bad [camera] value is a one-line error
    naming the file and the field now rather than when an env is built."""
    try:
        benchmark.camera()
    except CameraFieldError as exc:
        where = "[camera] " if exc.field in benchmark.camera_fields else ""
        raise RimbenchError(f"{path}: {where}{exc.problem}") from None
    except RimbenchError as exc:
        raise RimbenchError(f"{path}: camera: {exc}") from None
