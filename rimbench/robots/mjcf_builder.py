"""URDF -> MuJoCo model, built as a dm_control.mjcf object so it can be attached into a world.

Each URDF link becomes a body (named after the link), each movable joint a MuJoCo joint of
the same name placed at the child body's origin. Visual geometry is rendered, collision
geometry is hidden and collides with the world. Every revolute/prismatic joint gets a
position actuator and every continuous joint with an effort limit a velocity actuator
(wheels; continuous joints without one are passive, like caster swivels), named after their
joint. A mobile robot's root body gets the planar base joints base_x, base_y, base_yaw
plus a vertical base_z slide, so that gravity presses its wheels on the floor and a
differential drive moves it through wheel friction. The root body is raised or lowered so
that the lowest collision geometry, with every joint at zero, rests on the floor (z = 0):
a URDF's root frame is often the base's centre, not its footprint.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import trimesh
from dm_control import mjcf

from rimbench.errors import RimbenchError
from rimbench.robots.urdf import RobotDescription
from rimbench.sim.contact import (COLLISION_GROUP, ROBOT_CONAFFINITY, ROBOT_CONTYPE,
                                  ROBOT_VISUAL_GROUP)

BASE_JOINTS = ("base_x", "base_y", "base_z", "base_yaw")
DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)
# Position gains give the joint's full effort at this error (rad or m): stiff enough that
# gravity sags a TIAGo arm by under a degree, soft enough for a 2 ms step.
FULL_EFFORT_ERROR = 0.02
DEFAULT_EFFORT = 100.0
# A robot whose lowest collision point is this close to the floor stays where its URDF puts it
# (the shipped robots do, and their models must not move by a rounding error).
FLOOR_TOLERANCE = 1e-3


def _pose(matrix: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if matrix is None:
        return np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(matrix[:3, :3]).ravel())
    return np.asarray(matrix[:3, 3], dtype=float), quat


def _mesh_asset(root: mjcf.RootElement, cache: dict, path: Path, scale, where: str) -> str:
    """Add a mesh file (any format trimesh reads) as a binary-STL asset; return its name."""
    scale = tuple(np.broadcast_to(np.asarray(1.0 if scale is None else scale, float), (3,)))
    key = (str(path), scale)
    if key not in cache:
        try:
            mesh = trimesh.load(str(path), force="mesh")
        except Exception as exc:
            raise RimbenchError(f"{where}: cannot read mesh {path}: {exc}") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise RimbenchError(f"{where}: mesh {path} contains no triangles")
        name = f"mesh{len(cache)}_{path.stem}"
        root.asset.add("mesh", name=name, scale=scale,
                       file=mjcf.Asset(contents=mesh.export(file_type="stl"), extension=".stl"))
        cache[key] = name
    return cache[key]


def _add_geom(body, root, description: RobotDescription, element, kind: str, index: int,
              mesh_cache: dict, rgba) -> None:
    geometry = element.geometry
    pos, quat = _pose(element.origin)
    attrs = dict(name=f"{body.name}_{kind}{index}", pos=pos, quat=quat)
    where = f"{description.path}: link '{body.name}' <{kind}>"
    if geometry is None:
        raise RimbenchError(f"{where} has no <geometry>")
    if geometry.box is not None:
        attrs.update(type="box", size=np.asarray(geometry.box.size) / 2)
    elif geometry.cylinder is not None:
        attrs.update(type="cylinder", size=[geometry.cylinder.radius, geometry.cylinder.length / 2])
    elif geometry.sphere is not None:
        attrs.update(type="sphere", size=[geometry.sphere.radius])
    elif geometry.mesh is not None:
        path = description.mesh_files[geometry.mesh.filename]
        attrs.update(type="mesh",
                     mesh=_mesh_asset(root, mesh_cache, path, geometry.mesh.scale, where))
    else:
        raise RimbenchError(f"{where}: unsupported geometry")
    if kind == "visual":
        attrs.update(group=ROBOT_VISUAL_GROUP, contype=0, conaffinity=0, density=0,
                     rgba=rgba if rgba is not None else DEFAULT_RGBA)
    else:
        attrs.update(group=COLLISION_GROUP, contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY,
                     rgba=(0.9, 0.3, 0.3, 0.4))
    body.add("geom", **attrs)


def lowest_collision_z(root: mjcf.RootElement, description: RobotDescription) -> float:
    """World z of the lowest point of the robot's collision geometry, every joint at zero."""
    try:
        model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    except ValueError as exc:
        raise RimbenchError(f"{description.path}: MuJoCo could not compile the robot: "
                            f"{' '.join(str(exc).split())}") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    lowest = np.inf
    for geom in np.flatnonzero(model.geom_contype == ROBOT_CONTYPE):
        # Row 2 of the geom's rotation: the world z of each of its local axes.
        up = data.geom_xmat[geom].reshape(3, 3)[2]
        size = model.geom_size[geom]
        kind = model.geom_type[geom]
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            depth = size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            depth = np.abs(up) @ size
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            depth = abs(up[2]) * size[1] + size[0] * np.sqrt(max(0.0, 1.0 - up[2] ** 2))
        else:  # a mesh (the builder makes no other kind): its vertices are in the geom frame,
            # and it collides as their convex hull
            mesh = model.geom_dataid[geom]
            start = model.mesh_vertadr[mesh]
            depth = -(model.mesh_vert[start:start + model.mesh_vertnum[mesh]] @ up).min()
        lowest = min(lowest, data.geom_xpos[geom][2] - depth)
    return float(lowest) if np.isfinite(lowest) else 0.0


def build_mjcf(description: RobotDescription, mobile_base: bool = True) -> mjcf.RootElement:
    """The robot as an mjcf model: bodies, joints, geoms, inertials and actuators."""
    root = mjcf.RootElement(model=description.name)
    root.compiler.angle = "radian"
    root.compiler.autolimits = True
    mesh_cache: dict[str, str] = {}

    def add_link(parent, link_name: str, joint) -> None:
        link = description.links[link_name]
        pos, quat = _pose(joint.origin) if joint is not None else (np.zeros(3), None)
        body = parent.add("body", name=link_name, pos=pos,
                          **({"quat": quat} if quat is not None else {}))
        if joint is None and mobile_base:
            for name, jtype, axis in (("base_x", "slide", (1, 0, 0)), ("base_y", "slide", (0, 1, 0)),
                                      ("base_z", "slide", (0, 0, 1)),
                                      ("base_yaw", "hinge", (0, 0, 1))):
                body.add("joint", name=name, type=jtype, axis=axis, damping=1.0)
        if joint is not None and joint.type != "fixed":
            axis = np.asarray(joint.axis if joint.axis is not None else (1, 0, 0), dtype=float)
            attrs = dict(name=joint.name, axis=axis / np.linalg.norm(axis),
                         type="slide" if joint.type == "prismatic" else "hinge",
                         armature=0.01,
                         damping=(joint.dynamics.damping if joint.dynamics and
                                  joint.dynamics.damping else 0.1))
            if joint.dynamics and joint.dynamics.friction:
                attrs["frictionloss"] = joint.dynamics.friction
            if joint.type != "continuous":
                attrs["range"] = (joint.limit.lower, joint.limit.upper)
            body.add("joint", **attrs)
        inertial = link.inertial
        if inertial is not None and inertial.mass:
            origin = inertial.origin if inertial.origin is not None else np.eye(4)
            rotation = np.asarray(origin[:3, :3], dtype=float)
            # MJCF takes fullinertia or a frame rotation, not both: rotate the tensor instead.
            inertia = rotation @ np.asarray(inertial.inertia, dtype=float) @ rotation.T
            body.add("inertial", pos=origin[:3, 3], mass=inertial.mass,
                     fullinertia=[inertia[0, 0], inertia[1, 1], inertia[2, 2],
                                  inertia[0, 1], inertia[0, 2], inertia[1, 2]])
        elif joint is not None and joint.type != "fixed" and not link.collisions:
            # A moving frame with no mass of its own: MuJoCo needs some inertia on it.
            body.add("inertial", pos=[0, 0, 0], mass=1e-3, diaginertia=[1e-6] * 3)
        for i, visual in enumerate(link.visuals):
            _add_geom(body, root, description, visual, "visual", i, mesh_cache,
                      description.material_rgba(visual.material))
        for i, collision in enumerate(link.collisions):
            _add_geom(body, root, description, collision, "collision", i, mesh_cache, None)
        for child_joint in description.child_joints.get(link_name, []):
            add_link(body, child_joint.child, child_joint)

    add_link(root.worldbody, description.root_link, None)
    lowest = lowest_collision_z(root, description)
    if abs(lowest) > FLOOR_TOLERANCE:
        root.find("body", description.root_link).pos = [0.0, 0.0, -lowest]

    for joint in description.urdf.robot.joints:
        if joint.type == "fixed":
            continue
        limit = joint.limit
        effort = limit.effort if limit is not None and limit.effort else DEFAULT_EFFORT
        if joint.type == "continuous":
            if limit is None or not limit.effort:
                continue  # no effort limit: a passive joint (caster swivel, free roller)
            velocity = limit.velocity if limit.velocity else 10.0
            root.actuator.add("velocity", name=joint.name, joint=joint.name,
                              kv=effort / (0.1 * velocity), ctrlrange=(-velocity, velocity),
                              forcerange=(-effort, effort))
        else:
            root.actuator.add("position", name=joint.name, joint=joint.name,
                              kp=effort / FULL_EFFORT_ERROR, dampratio=1.0,
                              ctrlrange=(limit.lower, limit.upper), forcerange=(-effort, effort))
    return root
