"""World assembly: a scene and an embodiment carrying its camera, compiled into one MjModel.

The camera is added to the embodiment's mount link looking along the link's +x axis. Its
height and tilt are realised the way the robot would: on the TIAGo++ the tilt is the head's
head_2_joint and the height comes from torso_lift_joint, found by forward kinematics, so a
request outside what the joints reach is an error that states the reachable range.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control import mjcf

import rimbench  # noqa: F401  (GL backend before mujoco)
from rimbench.errors import RimbenchError
from rimbench.robots.embodiment import LIDAR_SITE_PREFIX, Embodiment, get_embodiment
from rimbench.scenes.empty_room import empty_room
from rimbench.scenes.house import FLOOR_BAND
from rimbench.sim.base import PlanarBase, VelocityBaseConfig, static_collision_geoms
from rimbench.sim.camera import CameraSpec
from rimbench.sim.contact import ROBOT_CONTYPE

ROBOT = "robot"            # namespace of the embodiment inside the world model
CAMERA = "robot_camera"    # the camera's name inside the robot namespace
NEAR_PLANE = 0.02          # m; absolute, so large houses do not clip nearby walls
FAR_PLANE = 60.0


def _camera_axes(tilt: float) -> list[float]:
    """MuJoCo camera xyaxes for a camera looking along the mount's +x, pitched up by tilt."""
    return [0.0, -1.0, 0.0, -math.sin(tilt), 0.0, math.cos(tilt)]


class World:
    """One compiled model: `model`, `data`, and helpers in the robot's own names."""

    def __init__(self, camera: CameraSpec, embodiment: Embodiment | str | None = None,
                 scene: mjcf.RootElement | None = None, keyframe: str = "navigation"):
        self.embodiment = get_embodiment(embodiment or camera.robot)
        self.camera_spec = camera.require_robot(self.embodiment.name, "the world's")
        robot = self.embodiment.build_mjcf()
        robot.model = ROBOT
        mount_name = camera.mount or self.embodiment.camera_mount
        mount = robot.find("body", mount_name)
        if mount is None:
            raise RimbenchError(f"camera {camera.name}: mount link '{mount_name}' is not a link "
                                f"of {self.embodiment.name}")
        fx, fy, _, _ = camera.intrinsics
        # The tilt is baked into the camera only if no joint can provide it.
        baked_tilt = 0.0 if self.embodiment.tilt_joint else math.radians(camera.tilt_deg)
        mount.add("camera", name=CAMERA, pos=list(camera.offset), xyaxes=_camera_axes(baked_tilt),
                  resolution=[camera.width, camera.height], focalpixel=[fx, fy],
                  principalpixel=[0.0, 0.0], sensorsize=[1.0, 1.0])

        root = mjcf.RootElement(model="rimbench_world")
        root.option.timestep = 0.002
        root.option.integrator = "implicitfast"
        root.visual.quality.shadowsize = 0
        root.visual.quality.offsamples = 0
        root.visual.headlight.ambient = [0.35, 0.35, 0.35]
        root.visual.headlight.diffuse = [0.45, 0.45, 0.45]
        root.visual.headlight.specular = [0.05, 0.05, 0.05]
        root.attach(scene if scene is not None else empty_room())
        root.worldbody.attach(robot)
        self.mjcf_model = root
        try:
            self.model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        except ValueError as exc:
            raise RimbenchError(f"MuJoCo could not compile the world: {exc}") from None
        extent = self.model.stat.extent
        self.model.vis.map.znear = NEAR_PLANE / extent
        self.model.vis.map.zfar = FAR_PLANE / extent
        self.data = mujoco.MjData(self.model)
        self._update_poses()
        self.camera_id = self._id(mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self._lidar = [self._id(mujoco.mjtObj.mjOBJ_SENSOR, f"{LIDAR_SITE_PREFIX}{i}")
                       for i in range(self.embodiment.lidar.rays)] if self.embodiment.lidar else []
        if keyframe and keyframe in self.embodiment.keyframes:
            for joint, value in self.embodiment.keyframes[keyframe].items():
                self.set_joint(joint, value)
        self.place_camera(camera)

    # -- names ---------------------------------------------------------------------------
    def _id(self, kind, name: str) -> int:
        full = f"{ROBOT}/{name}"
        index = mujoco.mj_name2id(self.model, kind, full)
        if index < 0:
            raise RimbenchError(f"{self.embodiment.name} has no {kind.name[6:].lower()} '{name}'")
        return index

    def joint_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_JOINT, name)

    def joint_range(self, name: str) -> tuple[float, float]:
        lo, hi = self.model.jnt_range[self.joint_id(name)]
        return float(lo), float(hi)

    def joint(self, name: str) -> float:
        return float(self.data.qpos[self.model.jnt_qposadr[self.joint_id(name)]])

    def set_joint(self, name: str, value: float) -> None:
        """Set a joint's position and, if it has a position actuator, its target."""
        self.data.qpos[self.model.jnt_qposadr[self.joint_id(name)]] = value
        actuator = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{ROBOT}/{name}")
        if actuator >= 0 and self.model.actuator_biastype[actuator] == mujoco.mjtBias.mjBIAS_AFFINE:
            self.data.ctrl[actuator] = value
        self._update_poses()

    # -- base ----------------------------------------------------------------------------
    def base_pose(self) -> np.ndarray:
        """(x, y, yaw) of the base in the world."""
        return np.array([self.joint("base_x"), self.joint("base_y"), self.joint("base_yaw")])

    def set_base_pose(self, x: float, y: float, yaw: float) -> None:
        for name, value in (("base_x", x), ("base_y", y), ("base_yaw", yaw)):
            self.data.qpos[self.model.jnt_qposadr[self.joint_id(name)]] = value
        self._update_poses()

    def base_mass(self) -> float:
        """The whole robot's mass (kg): what the base servo accelerates."""
        return float(self.model.body_subtreemass[self.model.jnt_bodyid[self.joint_id("base_x")]])

    def velocity_base(self, config: VelocityBaseConfig) -> PlanarBase:
        """The physics-driven base for this world (sim/base.py): the robot's navigability
        footprint (radius, from FLOOR_BAND to its height) on planar joints, against the
        world's static collision geoms that reach into that band. The robot's own geoms,
        arms and wheels included, are left out, and so is the floor."""
        model, data = self.model, self.data
        mujoco.mj_kinematics(model, data)
        robot = model.geom_contype == ROBOT_CONTYPE
        solid = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        static = model.body_weldid[model.geom_bodyid] == 0
        band = (FLOOR_BAND, self.embodiment.height)
        statics = [g for g in static_collision_geoms(model, data,
                                                     np.flatnonzero(solid & static & ~robot))
                   if g.z_range[1] > band[0] and g.z_range[0] < band[1]]
        lidar_z = config.lidar_height
        if self._lidar:   # the robot's own scan plane
            lidar_z = float(data.site_xpos[model.sensor_objid[self._lidar[0]]][2])
        return PlanarBase(statics, self.embodiment.radius, band, self.base_mass(), lidar_z,
                          config)

    def _update_poses(self) -> None:
        """Body, geom and camera poses for the current qpos (all rendering needs; no contacts)."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def robot_in_collision(self) -> bool:
        """True if the robot penetrates anything in the world other than the floor it stands on.

        Wheels and casters resting on the floor are support, not collision: contacts near
        floor level with a vertical normal are ignored.
        """
        mujoco.mj_forward(self.model, self.data)
        robot = self.model.geom_contype == ROBOT_CONTYPE
        for contact in self.data.contact[: self.data.ncon]:
            if robot[contact.geom1] == robot[contact.geom2] or contact.dist >= 0:
                continue
            if contact.pos[2] < 0.02 and abs(contact.frame[2]) > 0.9:
                continue
            return True
        return False

    # -- camera --------------------------------------------------------------------------
    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the optical centre and its unit viewing direction."""
        pos = self.data.cam_xpos[self.camera_id].copy()
        forward = -self.data.cam_xmat[self.camera_id].reshape(3, 3)[:, 2]
        return pos, forward

    def camera_tilt_deg(self) -> float:
        _, forward = self.camera_pose()
        return math.degrees(math.asin(np.clip(forward[2], -1.0, 1.0)))

    def tilt_range_deg(self) -> tuple[float, float]:
        if not self.embodiment.tilt_joint:
            return (-90.0, 90.0)
        lo, hi = self.joint_range(self.embodiment.tilt_joint)
        return math.degrees(lo), math.degrees(hi)

    def set_tilt_deg(self, tilt_deg: float) -> None:
        """Pitch the camera through the tilt joint (positive = up), within its range."""
        lo, hi = self.tilt_range_deg()
        if not lo - 1e-6 <= tilt_deg <= hi + 1e-6:
            raise RimbenchError(f"camera tilt {tilt_deg:g} deg is outside {self.embodiment.name}'s "
                                f"reachable range {lo:.4g}..{hi:.4g} deg "
                                f"({self.embodiment.tilt_joint or 'fixed mount'})")
        if self.embodiment.tilt_joint:
            self.set_joint(self.embodiment.tilt_joint, math.radians(tilt_deg))

    def place_camera(self, camera: CameraSpec) -> None:
        """Realise the spec's tilt, then its height, through the robot's joints."""
        self.set_tilt_deg(camera.tilt_deg)
        if camera.height_m is None:
            return
        joint = self.embodiment.height_joint
        if joint is None:
            z = self.camera_pose()[0][2]
            if abs(z - camera.height_m) > 0.01:
                raise RimbenchError(f"camera height {camera.height_m:g} m is not reachable: "
                                    f"{self.embodiment.name} has no height joint and its camera "
                                    f"sits at {z:.3f} m")
            return
        lo, hi = self.joint_range(joint)
        heights = []
        for value in (lo, hi):
            self.set_joint(joint, value)
            heights.append(self.camera_pose()[0][2])
        z_lo, z_hi = heights
        # The height joint is a vertical prismatic: camera height is linear in it.
        value = lo + (camera.height_m - z_lo) * (hi - lo) / (z_hi - z_lo)
        if not lo - 1e-9 <= value <= hi + 1e-9:
            raise RimbenchError(f"camera height {camera.height_m:g} m is outside "
                                f"{self.embodiment.name}'s reachable range {z_lo:.3f}..{z_hi:.3f} m "
                                f"at tilt {camera.tilt_deg:g} deg ({joint} {lo:g}..{hi:g} m)")
        self.set_joint(joint, float(np.clip(value, lo, hi)))

    # -- sensors -------------------------------------------------------------------------
    def lidar_ranges(self) -> np.ndarray:
        """2D lidar ranges (m) for the current pose; inf where nothing is within max range."""
        if not self._lidar:
            raise RimbenchError(f"{self.embodiment.name} has no lidar")
        mujoco.mj_forward(self.model, self.data)
        adr = self.model.sensor_adr[self._lidar]
        ranges = self.data.sensordata[adr].copy()
        ranges[(ranges < 0) | (ranges >= self.embodiment.lidar.max_range)] = np.inf
        return ranges

    def third_person_view(self, distance: float = 3.0, azimuth: float = 150.0,
                          elevation: float = -20.0) -> mujoco.MjvCamera:
        """A free camera looking at the robot from behind and above."""
        view = mujoco.MjvCamera()
        view.type = mujoco.mjtCamera.mjCAMERA_FREE
        x, y, yaw = self.base_pose()
        view.lookat[:] = (x, y, 0.7)
        view.distance, view.elevation = distance, elevation
        view.azimuth = math.degrees(yaw) + azimuth
        return view
