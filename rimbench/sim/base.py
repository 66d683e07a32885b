"""A physics-driven mobile base: a planar velocity servo in its own small MuJoCo model.

The rendered world (sim/world.py) holds the whole robot and the house with every visual
geom at a 2 ms timestep; stepping it for a 1.25 s move would cost ~600 full steps. The base
is instead simulated in a second model that holds only what navigation contacts need: one
body carrying the robot's footprint (a cylinder of the navigability radius, from the floor
band to the robot's height: the same solid the navigation mesh is inflated by, so both
bases block on the same obstacles), on planar joints x, y (slides) and yaw (hinge), and the
house's static collision geometry, copied at its world pose. Arms, wheels and the floor are
not in it, so they never collide. After each action the env copies the base pose into the
rendered world.

The servo: MuJoCo velocity actuators on x, y and yaw (force = kv (target - velocity), force
limited by an acceleration bound times the mass or inertia). With the implicitfast
integrator the actuator damping is integrated implicitly, so the servo stays stable at a
10 ms timestep for any gain; contacts use MuJoCo's soft constraints, whose time constant is
kept at twice the timestep. The x/y target is the commanded forward speed along the current
heading (re-aimed every physics step), so the base resists sliding sideways like a
differential drive, yet can be bumped, slide along a wall or stall against it.

`WheelOdometry` turns the true motion into what a base's wheel odometry would report, with
drift whose standard deviation grows with the square root of the distance driven and the
angle turned (the usual odometry error model), drawn from a generator seeded per episode.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from rimbench.errors import RimbenchError
from rimbench.sim.contact import (BASE_HULL_CONAFFINITY, BASE_HULL_CONTYPE,
                                  BASE_STATIC_CONAFFINITY, BASE_STATIC_CONTYPE)

BASE_KINDS = ("teleport", "velocity")
ODOMETRY_KINDS = ("ground-truth", "wheel")
HULL = "base_hull"
# A move or turn ends when this little of it is left (m, rad).
DONE_TOLERANCE = (1e-3, math.radians(0.1))
# A period in contact that gains less than this (m, rad) counts toward a stall.
STALL_PROGRESS = (5e-4, math.radians(0.05))
STALL_PERIODS = 3            # control periods in contact without progress: the move has stalled
CONTACT_FRICTION = 0.3       # sliding friction of the hull against walls and furniture
SERVO_TIME_CONSTANT = 0.02   # s, velocity servo lag below its force limit
BRAKING_MARGIN = 0.8         # brake along 80% of the acceleration bound: the servo lags a little
PUSH_FACTOR = 3.0            # servo force limit: this x mass x acceleration bound
HEADING_GAIN = 5.0           # 1/s: a move steers back to its start heading after a bump
REST_SPEED = 1e-3            # m/s, rad/s: after an action the base is at rest below this


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True)
class VelocityBaseConfig:
    """The velocity base's settings: a benchmark TOML's [velocity_base] table, or the env's
    `base_options`. Defaults: the paper's real-robot speeds (0.2 m/s, 0.2 rad/s)."""

    linear_speed: float = 0.2         # m/s: discrete moves, and the continuous action's bound
    angular_speed: float = 0.2        # rad/s: discrete turns, and the continuous bound
    linear_accel: float = 1.0         # m/s^2 the servo may apply (force limit = mass * this)
    angular_accel: float = 4.0        # rad/s^2 (torque limit = inertia * this)
    control_hz: float = 10.0          # command updates per second; one continuous step each
    timestep: float = 0.01            # s, physics step of the base model
    timeout_factor: float = 2.0       # a discrete action gives up after this x its nominal time
    end_on_unseen_contact: bool = False   # end the episode on touching what the lidar misses
    lidar_height: float = 0.10        # m above the floor, for a robot without a lidar
    odometry: str = "ground-truth"    # or "wheel": gps/compass from drifting wheel odometry
    odometry_linear_drift: float = 0.02   # m of distance error per sqrt(m) driven (1 sigma)
    odometry_angular_drift: float = 0.02  # rad of heading error per sqrt(rad) turned
    odometry_heading_drift: float = 0.01  # rad of heading error per sqrt(m) driven
    odometry_seed: int = 0            # drift of an episode: from this and its episode id

    @classmethod
    def from_dict(cls, values: dict | None, where: str) -> "VelocityBaseConfig":
        """The settings from a table, every value checked; a bad one is one line naming
        `where` and the field."""
        values = dict(values or {})
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(defaults))
        if unknown:
            raise RimbenchError(f"{where}: unknown field(s) {', '.join(unknown)}; expected "
                                f"{', '.join(defaults)}")
        for key, value in values.items():
            kind = type(defaults[key])
            if kind is float:   # an int is a fine float; a bool is not a number here
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            else:
                ok = isinstance(value, kind) and (kind is bool or not isinstance(value, bool))
            if not ok:
                raise RimbenchError(f"{where}: {key} = {value!r}: expected a {kind.__name__}")
        config = cls(**{k: float(v) if type(defaults[k]) is float else v
                        for k, v in values.items()})
        config.check(where)
        return config

    def check(self, where: str) -> None:
        """One line naming `where` and the field for a value out of range."""
        for key in ("linear_speed", "angular_speed", "linear_accel", "angular_accel",
                    "control_hz", "timestep"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise RimbenchError(f"{where}: {key} = {value!r}: must be a number > 0")
        for key in ("lidar_height", "odometry_linear_drift", "odometry_angular_drift",
                    "odometry_heading_drift"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise RimbenchError(f"{where}: {key} = {value!r}: must be a number >= 0")
        if not (math.isfinite(self.timeout_factor) and self.timeout_factor >= 1):
            raise RimbenchError(f"{where}: timeout_factor = {self.timeout_factor!r}: must be >= 1")
        if self.odometry not in ODOMETRY_KINDS:
            raise RimbenchError(f"{where}: odometry = {self.odometry!r}; expected one of "
                                f"{', '.join(ODOMETRY_KINDS)}")
        ratio = self.control_period / self.timestep
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise RimbenchError(f"{where}: control_hz = {self.control_hz:g} must divide the "
                                f"physics rate 1/timestep = {1 / self.timestep:g} Hz into a "
                                f"whole number of steps")

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return max(1, round(self.control_period / self.timestep))

    def replace(self, **changes) -> "VelocityBaseConfig":
        return VelocityBaseConfig.from_dict({**dataclasses.asdict(self), **changes},
                                            "base_options")


@dataclass
class Motion:
    """What one drive, move or turn did."""

    seconds: float = 0.0               # simulated time it took
    touched: frozenset[int] = frozenset()   # static geoms (base model ids) the hull touched
    new_contact: bool = False          # it touched a geom untouched at its start and before
    unseen_contact: bool = False       # one it touched is invisible to the 2D lidar
    stalled: bool = False              # a discrete action ended by contact or timeout


@dataclass(frozen=True)
class StaticGeom:
    """A collision geom of the house, copied into the base model at its world pose."""

    type: int
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    vertices: np.ndarray | None        # mesh vertices in the geom frame (collides as their hull)
    z_range: tuple[float, float]       # world height it spans


def static_collision_geoms(model: mujoco.MjModel, data: mujoco.MjData,
                           geoms) -> list[StaticGeom]:
    """The given geoms of a compiled model (boxes, spheres, capsules, cylinders, meshes) at
    their current world pose, each with the height band it spans."""
    out = []
    for g in geoms:
        kind = int(model.geom_type[g])
        rot = data.geom_xmat[g].reshape(3, 3)
        pos = data.geom_xpos[g].copy()
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
        size = model.geom_size[g].copy()
        vertices = None
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            start = model.mesh_vertadr[mesh]
            vertices = model.mesh_vert[start:start + model.mesh_vertnum[mesh]].astype(float)
            z = pos[2] + vertices @ rot[2]
            z_range = (float(z.min()), float(z.max()))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            half = float(np.abs(rot[2]) @ size)
            z_range = (pos[2] - half, pos[2] + half)
        elif kind in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                      mujoco.mjtGeom.mjGEOM_CYLINDER):
            half = float(model.geom_rbound[g])   # a bound is enough for the lidar test
            z_range = (pos[2] - half, pos[2] + half)
        else:   # planes (floors) and height fields: the hull, above the floor band, misses them
            continue
        out.append(StaticGeom(kind, size, pos, quat, vertices, (float(z_range[0]), float(z_range[1]))))
    return out


def _base_spec(statics: list[StaticGeom], radius: float, z_range: tuple[float, float],
               mass: float, config: VelocityBaseConfig) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = "rimbench_base"
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, 0.0]     # planar joints only: gravity does no work
    solref = [2 * config.timestep, 1.0]
    for i, s in enumerate(statics):
        attrs = dict(type=mujoco.mjtGeom(s.type), size=s.size, pos=s.pos, quat=s.quat,
                     friction=[CONTACT_FRICTION, 0.005, 0.0001], solref=solref,
                     contype=BASE_STATIC_CONTYPE, conaffinity=BASE_STATIC_CONAFFINITY, condim=3)
        if s.vertices is not None:
            spec.add_mesh(name=f"mesh{i}", uservert=s.vertices.ravel().tolist())
            attrs.update(meshname=f"mesh{i}")
        spec.worldbody.add_geom(name=f"static{i}", **attrs)
    z0, z1 = z_range
    body = spec.worldbody.add_body(name="base", pos=[0.0, 0.0, (z0 + z1) / 2])
    inertia = 0.5 * mass * radius ** 2
    body.add_geom(name=HULL, type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                  size=[radius, (z1 - z0) / 2, 0.0], contype=BASE_HULL_CONTYPE,
                  conaffinity=BASE_HULL_CONAFFINITY, condim=3,
                  friction=[CONTACT_FRICTION, 0.005, 0.0001], solref=solref, mass=mass)
    for name, kind, axis in (("x", mujoco.mjtJoint.mjJNT_SLIDE, [1, 0, 0]),
                             ("y", mujoco.mjtJoint.mjJNT_SLIDE, [0, 1, 0]),
                             ("yaw", mujoco.mjtJoint.mjJNT_HINGE, [0, 0, 1])):
        body.add_joint(name=name, type=kind, axis=axis)
        rotational = name == "yaw"
        # the command ramps at the acceleration bound (PlanarBase._step); the force limit is
        # what the base can push against an obstacle with
        effort = PUSH_FACTOR * (inertia * config.angular_accel if rotational
                                else mass * config.linear_accel)
        gain = (inertia if rotational else mass) / SERVO_TIME_CONSTANT
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_velocity(kv=gain)
        actuator.forcelimited = True
        actuator.forcerange = [-effort, effort]
    return spec


class PlanarBase:
    """The base model and its servo. Poses are (x, y, yaw) in the house's frame."""

    def __init__(self, statics: list[StaticGeom], radius: float, z_range: tuple[float, float],
                 mass: float, lidar_z: float, config: VelocityBaseConfig):
        self.config = config
        try:
            self.model = _base_spec(statics, radius, z_range, mass, config).compile()
        except ValueError as exc:
            raise RimbenchError(f"MuJoCo could not compile the velocity base: {exc}") from None
        self.data = mujoco.MjData(self.model)
        self.hull = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, HULL)
        # geoms the lidar's scan plane does not cross (table tops, shelves, overhangs)
        self.unseen = np.array([not (s.z_range[0] <= lidar_z <= s.z_range[1]) for s in statics]
                               + [False] * (self.model.ngeom - len(statics)), dtype=bool)
        self.radius = radius
        self.seconds = 0.0          # simulated time since the last set_pose
        self.last_touched: frozenset[int] = frozenset()   # what the previous action touched
        self.command = (0.0, 0.0)   # the servo's current (forward, yaw rate) target

    # -- state -------------------------------------------------------------------------------
    def pose(self) -> np.ndarray:
        x, y, yaw = self.data.qpos[:3]
        return np.array([x, y, wrap(yaw)])

    def set_pose(self, x: float, y: float, yaw: float) -> None:
        """Place the base at rest (a reset: no velocity, no contacts remembered)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = (x, y, yaw)
        mujoco.mj_forward(self.model, self.data)
        self.seconds = 0.0
        self.last_touched = frozenset()
        self.command = (0.0, 0.0)

    def touching(self) -> set[int]:
        """Static geoms the hull is in contact with now."""
        geoms = self.data.contact.geom[: self.data.ncon]
        return {int(a if b == self.hull else b) for a, b in geoms if self.hull in (a, b)}

    # -- driving -----------------------------------------------------------------------------
    def drive(self, linear: float, angular: float, periods: int = 1) -> Motion:
        """Command (forward m/s, yaw rad/s) for whole control periods."""
        start, touched, clock = self.touching(), set(), self.seconds
        for _ in range(periods):
            touched |= self._period(linear, angular)
        return self._motion(start, touched, self.seconds - clock)

    def _period(self, linear: float, angular: float) -> set[int]:
        touched: set[int] = set()
        for _ in range(self.config.substeps):   # the heading is re-aimed every physics step
            self._step(linear, angular)
            if self.data.ncon:
                touched |= self.touching()
        return touched

    def _motion(self, start: set[int], touched: set[int], seconds: float,
                stalled: bool = False) -> Motion:
        """A contact is new if the hull touched neither that geom when the action began nor
        during the previous action (soft contacts flicker while the base presses on)."""
        new = bool(touched - start - self.last_touched)
        self.last_touched = frozenset(touched)
        return Motion(seconds=seconds, touched=frozenset(touched), new_contact=new,
                      unseen_contact=bool(touched and self.unseen[list(touched)].any()),
                      stalled=stalled)

    def move(self, distance: float) -> Motion:
        """Drive `distance` m straight ahead at the configured speed (decelerating into the
        end point), until done, stalled by contact, or timed out."""
        return self._discrete(distance, self.config.linear_speed, self.config.linear_accel, 0)

    def turn(self, angle: float) -> Motion:
        """Rotate `angle` rad (positive: counter-clockwise) on the spot, likewise."""
        return self._discrete(angle, self.config.angular_speed, self.config.angular_accel, 1)

    def _discrete(self, amount: float, speed: float, accel: float, axis: int) -> Motion:
        """A move (axis 0) or turn (axis 1) of `amount` as the base's own controller runs it:
        a velocity command at every physics step, braking along the acceleration bound so
        that it stops on the end point, holding the start heading while it moves."""
        config, data, sign, target = self.config, self.data, math.copysign(1.0, amount), abs(amount)
        x0, y0, yaw0 = data.qpos[:3].copy()
        start, touched, clock = self.touching(), set(), self.seconds
        steps = math.ceil(config.timeout_factor * target / speed / config.timestep)
        brake, lag = 2 * BRAKING_MARGIN * accel, accel * SERVO_TIME_CONSTANT
        done, stuck, stalled, window = 0.0, 0, True, 0.0
        last = (x0, y0)
        for step in range(1, steps + 1):
            x, y, yaw = data.qpos[:3]
            if axis == 0:   # distance travelled, along a wall too, as wheel encoders count it
                done += math.hypot(x - last[0], y - last[1])
                last = (x, y)
            else:
                done = sign * wrap(yaw - yaw0)
            remaining = target - done
            if remaining <= DONE_TOLERANCE[axis]:
                stalled = False
                break
            # the braking curve, less the servo's lag behind a decelerating command
            command = sign * max(0.0, min(speed, math.sqrt(brake * remaining) - lag,
                                          remaining / config.timestep))
            linear, angular = (command, HEADING_GAIN * wrap(yaw0 - yaw)) if axis == 0 else (0.0, command)
            self._step(linear, angular)
            if data.ncon:
                touched |= self.touching()
            if step % config.substeps == 0:   # once a control period: has contact stalled it?
                stuck = stuck + 1 if data.ncon and done - window < STALL_PROGRESS[axis] else 0
                window = done
                if stuck >= STALL_PERIODS:
                    break
        for _ in range(config.substeps):       # come to rest
            if abs(data.qvel[:3]).max() < REST_SPEED:
                break
            self._step(0.0, 0.0)
            if data.ncon:
                touched |= self.touching()
        return self._motion(start, touched, self.seconds - clock, stalled)

    def _step(self, linear: float, angular: float) -> None:
        """One physics step towards the command (forward m/s, yaw rad/s), which reaches the
        servo through the acceleration bounds (a ramp in the robot's frame: a per-axis force
        limit would bend the path while the base speeds up)."""
        c, dt = self.config, self.config.timestep
        v = self.command[0] + float(np.clip(linear - self.command[0], -c.linear_accel * dt,
                                            c.linear_accel * dt))
        w = self.command[1] + float(np.clip(angular - self.command[1], -c.angular_accel * dt,
                                            c.angular_accel * dt))
        self.command = (v, w)
        yaw = self.data.qpos[2]
        self.data.ctrl[:] = (v * math.cos(yaw), v * math.sin(yaw), w)
        mujoco.mj_step(self.model, self.data)
        self.seconds += dt


class WheelOdometry:
    """The pose a base's wheel odometry reports: the true increments of each step, with
    zero-mean Gaussian errors whose variance grows with the distance driven and the angle
    turned, integrated from the episode's start pose."""

    def __init__(self, config: VelocityBaseConfig):
        self.config = config
        self.rng = np.random.default_rng(0)
        self.estimate = np.zeros(3)

    def reset(self, pose, seed: int) -> None:
        self.rng = np.random.default_rng([int(self.config.odometry_seed), int(seed)])
        self.estimate = np.asarray(pose, dtype=float).copy()

    def update(self, before, after) -> np.ndarray:
        """The estimate after the base went from the true pose `before` to `after`."""
        b, a = np.asarray(before, float), np.asarray(after, float)
        dx, dy = a[:2] - b[:2]
        forward = dx * math.cos(b[2]) + dy * math.sin(b[2])    # signed distance driven
        lateral = -dx * math.sin(b[2]) + dy * math.cos(b[2])   # sideways slip (contacts)
        turned = wrap(a[2] - b[2])
        c = self.config
        distance = math.hypot(forward, lateral)
        forward += self.rng.normal() * c.odometry_linear_drift * math.sqrt(distance)
        turned += self.rng.normal() * math.sqrt(c.odometry_angular_drift ** 2 * abs(turned)
                                                + c.odometry_heading_drift ** 2 * distance)
        x, y, yaw = self.estimate   # the increments, in the frame the estimate believes in
        self.estimate = np.array([x + forward * math.cos(yaw) - lateral * math.sin(yaw),
                                  y + forward * math.sin(yaw) + lateral * math.cos(yaw),
                                  wrap(yaw + turned)])
        return self.estimate.copy()
