"""The observation and action contract between a robot and a rimbench policy.

One source of truth, built from a PolicyContext (the benchmark's camera, categories, rules
and lidar) and the policy's `needs`: the server validates every request with it, the
export stores it in its archive, `GET /contract` and `rimbench export` hand it to a robot as
a JSON-Schema-like dict, and docs/robot-interface.md explains it field by field. The
values mirror what rimbench.tasks.env.ObjectNavEnv produces:

- rgb (H, W, 3) uint8, RGB channel order, row 0 at the top of the image;
- depth (H, W, 1) float32 metres along the optical axis (z-depth, not ray length), clipped to
  the camera's depth_range; 0 marks a hole (no measurement), as a D435 reports it;
- gps (2,) float32 metres, the position relative to the episode start in the start's frame:
  [forward along the start heading, to the left of it];
- compass (1,) float32 radians, the heading relative to the start, counter-clockwise
  (a left turn) positive, wrapped to [-pi, pi];
- objectgoal (1,) int64, the goal's index in the category list;
- lidar (rays,) float32 metres on a robot with a 2D lidar, ray i at lidar_angles[i] rad from
  the heading (counter-clockwise, right edge first); inf where nothing is within range;
- semantic (H, W, 1) int32 category index per pixel, -1 for none (privileged: fbe only).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.policies.base import PolicyContext
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.actions import Action
from rimbench.tasks.benchmark import Benchmark, get_benchmark

SCHEMA_VERSION = "rimbench-robot-contract-1"
# A move or turn is blocked when gps and compass show it achieved under half of its command
# (rimbench.policies.inference.CollisionMask.blocked_move), on a teleported, a physics or a
# real base alike.
BLOCKED_RULE = "move_forward or a turn that achieved under half of forward_step / turn_angle_deg"
DEPTH_TOLERANCE = 1e-3     # m: depth a little outside its range still counts as in range

ACTION_MEANINGS = {
    Action.STOP: "end the episode: the robot believes the goal is within reach",
    Action.MOVE_FORWARD: "drive forward_step metres straight ahead",
    Action.TURN_LEFT: "rotate turn_angle_deg counter-clockwise on the spot",
    Action.TURN_RIGHT: "rotate turn_angle_deg clockwise on the spot",
    Action.LOOK_UP: "tilt the camera tilt_angle_deg up (nothing happens beyond the joint range)",
    Action.LOOK_DOWN: "tilt the camera tilt_angle_deg down (nothing happens beyond the joint range)",
}


class ContractError(RimbenchError):
    """An observation that breaks the contract; `errors` holds one line per bad field."""

    def __init__(self, errors: list[str]):
        super().__init__("; ".join(errors))
        self.errors = list(errors)


@dataclass(frozen=True)
class Field:
    """One observation array: its shape, dtype, unit and the values it may hold."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    unit: str
    description: str
    low: float | None = None            # inclusive bounds of the finite values
    high: float | None = None
    special: tuple[float, ...] = ()     # values allowed outside [low, high] (depth's 0, lidar's inf)
    integer: bool = False

    def check(self, value) -> str | None:
        """None if `value` meets this field, else one line saying what is wrong."""
        if not isinstance(value, np.ndarray):
            return f"{self.name}: expected a numpy array, got {type(value).__name__}"
        if value.dtype != np.dtype(self.dtype):
            return f"{self.name}: dtype {value.dtype}, expected {self.dtype}"
        if tuple(value.shape) != self.shape:
            return f"{self.name}: shape {tuple(value.shape)}, expected {self.shape}"
        if not self.integer and np.isnan(value).any():
            return f"{self.name}: {int(np.isnan(value).sum())} NaN value(s); none allowed"
        bad = np.zeros(value.shape, bool)
        if self.low is not None:
            bad |= value < self.low
        if self.high is not None:
            bad |= value > self.high
        for allowed in self.special:
            bad &= value != allowed
        if bad.any():
            worst = value[bad].flat[0].item()
            return (f"{self.name}: {int(bad.sum())} value(s) out of range (e.g. {worst:g}); "
                    f"expected {self._range_text()}")
        return None

    def _range_text(self) -> str:
        text = f"[{self.low:g}, {self.high:g}] {self.unit}".rstrip()
        return text + "".join(f" or {v}" for v in self.special)

    def schema(self, required: bool) -> dict:
        out = {"type": "array", "x-shape": list(self.shape), "x-dtype": self.dtype,
               "x-unit": self.unit, "description": self.description, "x-required": required}
        if self.low is not None:
            out["minimum"] = _json_number(self.low)
        if self.high is not None:
            out["maximum"] = _json_number(self.high)
        if self.special:
            out["x-also-allowed"] = [_json_number(v) for v in self.special]
        return out


def _json_number(value: float):
    """JSON has no infinity: it is written as the string 'inf'."""
    return value if math.isfinite(value) else ("inf" if value > 0 else "-inf")


@dataclass(frozen=True)
class Contract:
    """What a policy reads and returns on one benchmark, and the camera it was trained with."""

    benchmark: str
    policy: str
    camera: CameraSpec
    categories: tuple[str, ...]
    rules: dict                      # TaskRules: forward_step, turn_angle_deg, ...
    fields: tuple[Field, ...]
    required: frozenset[str]         # the fields every act() observation must carry
    lidar_angles: tuple[float, ...] = ()
    lidar_max_range: float | None = None
    robot_radius: float = 0.18

    @classmethod
    def from_context(cls, context: PolicyContext, policy: str, needs=frozenset(),
                     lidar_max_range: float | None = None) -> "Contract":
        """The contract of `policy` (its instance's `needs`) under `context`."""
        cam, n = context.camera, len(context.categories)
        h, w = cam.height, cam.width
        near, far = (float(v) for v in cam.depth_range)
        fields = [
            Field("rgb", (h, w, 3), "uint8", "", "colour image, RGB order, row 0 at the top",
                  0, 255, integer=True),
            Field("depth", (h, w, 1), "float32", "m",
                  f"z-depth along the optical axis clipped to [{near}, {far}] m; 0 = no "
                  f"measurement", near - DEPTH_TOLERANCE, far + DEPTH_TOLERANCE, special=(0.0,)),
            Field("gps", (2,), "float32", "m", "position relative to the episode start in the "
                  "start frame: [forward, left]; a move that covers under half its step counts as blocked",
                  -1e4, 1e4),
            Field("compass", (1,), "float32", "rad", "heading relative to the start, "
                  "counter-clockwise positive, in [-pi, pi]; a turn under half its angle counts as blocked",
                  -math.pi - 1e-5, math.pi + 1e-5),
            Field("objectgoal", (1,), "int64", "", "goal category index (see categories); the "
                  "server fills it from the session", 0, n - 1, integer=True),
        ]
        required = {"rgb", "depth", "gps", "compass"}
        if "lidar" in needs:
            if not context.lidar_angles:
                raise RimbenchError(f"policy {policy} needs the lidar, benchmark "
                                    f"{context.benchmark} has none")
            fields.append(Field("lidar", (len(context.lidar_angles),), "float32", "m",
                                "2D lidar ranges, ray i at lidar_angles[i] rad from the heading "
                                "(counter-clockwise); inf = no return", 0.0,
                                lidar_max_range or 1e3, special=(math.inf,)))
            required.add("lidar")
        if "semantic" in needs:
            fields.append(Field("semantic", (h, w, 1), "int32", "", "category index per pixel, "
                                "-1 for none", -1, n - 1, integer=True))
            required.add("semantic")
        unknown = set(needs) - {"lidar", "semantic"}
        if unknown:
            raise RimbenchError(f"policy {policy} needs {', '.join(sorted(unknown))}, which a "
                                f"robot cannot provide (a simulator-only policy)")
        return cls(benchmark=context.benchmark, policy=policy, camera=cam,
                   categories=tuple(context.categories), rules=dict(context.task_rules()),
                   fields=tuple(fields), required=frozenset(required),
                   lidar_angles=tuple(context.lidar_angles) if "lidar" in needs else (),
                   lidar_max_range=lidar_max_range if "lidar" in needs else None,
                   robot_radius=float(context.robot_radius))

    @classmethod
    def from_benchmark(cls, benchmark: Benchmark | str, policy: str = "rim", needs=None,
                       camera: CameraSpec | None = None) -> "Contract":
        """The contract on a benchmark without building the policy: `needs` defaults to what
        a learned policy asks for there (the lidar where the robot has one)."""
        bench = benchmark if isinstance(benchmark, Benchmark) else get_benchmark(benchmark)
        context = PolicyContext.from_benchmark(bench, camera, measure_camera=False)
        lidar = bench.embodiment.lidar
        if needs is None:
            needs = {"lidar"} if lidar is not None else set()
        return cls.from_context(context, policy, needs, lidar.max_range if lidar else None)

    # -- checking ------------------------------------------------------------------------------
    def spec_of(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def validate(self, observation: dict, require: frozenset[str] | None = None) -> list[str]:
        """One line per bad, missing or unknown field of one (unbatched) observation; [] if it
        meets the contract. `require` overrides the required fields."""
        if not isinstance(observation, dict):
            return [f"observation: expected a dict of arrays, got {type(observation).__name__}"]
        known = {f.name for f in self.fields}
        errors = [f"{name}: missing ({self.spec_of(name).dtype} {self.spec_of(name).shape})"
                  for name in sorted(self.required if require is None else require)
                  if name not in observation]
        errors += [f"{name}: not part of the contract (fields: {', '.join(sorted(known))})"
                   for name in sorted(set(observation) - known)]
        for f in self.fields:
            if f.name in observation:
                problem = f.check(observation[f.name])
                if problem:
                    errors.append(problem)
        return errors

    def check(self, observation: dict, require: frozenset[str] | None = None) -> dict:
        """The observation if it meets the contract, else a ContractError listing every bad field."""
        errors = self.validate(observation, require)
        if errors:
            raise ContractError(errors)
        return observation

    # -- export --------------------------------------------------------------------------------
    def actions(self) -> list[dict]:
        return [{"id": int(a), "name": a.name.lower(), "meaning": ACTION_MEANINGS[a]} for a in Action]

    def camera_json(self) -> dict:
        cam = self.camera
        fx, fy, cx, cy = cam.intrinsics
        out = asdict(cam)
        out.update(vfov_deg=cam.vfov, intrinsics={"fx": fx, "fy": fy, "cx": cx, "cy": cy},
                   depth_range=list(cam.depth_range), offset=list(cam.offset))
        return out

    def to_json(self) -> dict:
        """The contract as a JSON-Schema-like dict (draft 2020-12 keywords; `x-` ones are
        rimbench's: array shapes, dtypes and units, which JSON Schema has no words for)."""
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": f"rimbench observation for {self.policy} on {self.benchmark}",
            "x-version": SCHEMA_VERSION,
            "type": "object",
            "properties": {f.name: f.schema(f.name in self.required) for f in self.fields},
            "required": sorted(self.required),
            "additionalProperties": False,
            "x-benchmark": self.benchmark, "x-policy": self.policy,
            "x-categories": list(self.categories),
            "x-actions": self.actions(),
            "x-rules": self.rules,
            "x-camera": self.camera_json(),
            "x-lidar": ({"angles_rad": list(self.lidar_angles), "max_range_m": self.lidar_max_range}
                        if self.lidar_angles else None),
            "x-robot-radius-m": self.robot_radius,
            "x-blocked-rule": BLOCKED_RULE,
        }
