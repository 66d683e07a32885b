#!/usr/bin/env python3
"""Generator of robots/tiago_dual/tiago_dual.urdf, the rimbench model of PAL's TIAGo++.

This script is the source of the URDF: edit the dimensions here, never the URDF by hand.
Regenerate with

    python robots/tiago_dual/make_urdf.py            # writes tiago_dual.urdf next to it
    python robots/tiago_dual/make_urdf.py --tuck     # also re-runs the tuck search and
                                                     # prints the [keyframes.navigation]
                                                     # table for embodiment.toml

It needs only the Python standard library and numpy. After --tuck, copy the printed values
into TUCK below and into embodiment.toml's [keyframes.navigation] (the tests check that the
two agree and that the committed URDF is byte-identical to what this script writes).

The navigation tuck: upper arms hang beside the torso, elbows fully folded (135 deg), the
forearms rise backwards along the torso's flanks and the grippers point up behind the
shoulders. Every arm and gripper shape then stays within 0.26 m of the base centre, above
0.31 m, clear of the torso column, upper torso and head, and on its own side of the mid
plane; the search runs in about half a minute (TuckProblem, tuck_search).

The dimensions are PAL's published TIAGo++ kinematics (PMB2 base, lifting torso, pan-tilt
head, two 7-DoF arms with parallel grippers; see docs reference card section 3), with the
stock head camera replaced by the Intel RealSense D435 the RIM paper fitted. Geometry is
made of primitives (boxes, cylinders, spheres) only; each link's inertial is the composite
of its primitives at uniform density, so it is consistent with the collision shapes.

Frame conventions (the MuJoCo loader relies on them):
  * root link base_footprint on the floor, x forward, y left, z up;
  * at zero joint positions every link frame is aligned with base_footprint: all joint
    origins have rpy = 0 and rotations are expressed through joint axes only;
  * cameras look along their mount link's +x with +z up (not the ROS optical convention);
  * head_2_joint (tilt) has axis (0, -1, 0), so a positive angle looks up;
  * the right arm is the mirror image of the left across the xz plane (revolute axes get
    x and z flipped, y kept), so equal joint values give mirror poses.

The base collision leaves a horizontal slot 0.075 to 0.115 m above the floor all around the
front so the base laser (0.0945 m above the floor) sees +-110 deg unobstructed; only a rear
block, entirely behind x = 0, fills the slot.
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
URDF_PATH = HERE / "tiago_dual.urdf"

# --------------------------------------------------------------------------------------
# Published dimensions (metres, radians, kilograms). Each number appears once.
# --------------------------------------------------------------------------------------
DEG = math.pi / 180.0

FOOTPRINT_RADIUS = 0.27
BASE_LINK_Z = 0.0985                 # base_link above base_footprint
BASE_SHELL_RADIUS = 0.265
BASE_SKIRT_Z = (0.020, 0.075)        # lower shell, above the floor
BASE_BODY_Z = (0.115, 0.300)         # upper shell, above the floor (base top 0.30)
BASE_REAR_BLOCK_X = (-0.21, -0.01)   # only geometry in the laser slot, behind x = 0
BASE_REAR_BLOCK_HALF_Y = 0.14
BASE_LINK_MASS = 23.5

WHEEL_RADIUS = 0.0985
WHEEL_SEPARATION = 0.4044
WHEEL_WIDTH = 0.04
WHEEL_MASS = 1.2

CASTER_X = 0.17
CASTER_Y = 0.10
CASTER_WHEEL_RADIUS = 0.025
CASTER_WHEEL_WIDTH = 0.015
CASTER_SWIVEL_Z = 0.065              # swivel joint above the floor
CASTER_TRAIL = 0.015                 # caster wheel axle trails the swivel axis
CASTER_SWIVEL_MASS = 0.25
CASTER_WHEEL_MASS = 0.25

BASE_LASER_XYZ = (0.202, 0.0, -0.004)   # from base_link

TORSO_FIXED_XYZ = (-0.062, 0.0, 0.193)  # from base_link
TORSO_COLUMN_SIZE = (0.18, 0.20, 0.55)  # box above torso_fixed_link's origin
TORSO_COLUMN_MASS = 14.0
TORSO_LIFT_OFFSET = 0.597               # torso_lift_link above torso_fixed_link at 0
TORSO_LIFT_RANGE = (0.0, 0.35)
# Upper torso around the shoulders (torso_lift_link frame): x range, half width, z range.
TORSO_UPPER_X = (-0.11, 0.09)
TORSO_UPPER_HALF_Y = 0.13
TORSO_UPPER_Z = (-0.25, 0.0)
# Plate under the head (torso_lift_link frame).
TORSO_PLATE_X = (0.09, 0.21)
TORSO_PLATE_HALF_Y = 0.05
TORSO_PLATE_Z = (-0.03, 0.0)
TORSO_LIFT_MASS = 9.0

HEAD_1_XYZ = (0.182, 0.0, 0.0)       # from torso_lift_link
HEAD_1_RANGE = (-75 * DEG, 75 * DEG)
HEAD_2_XYZ = (0.005, 0.0, 0.098)     # from head_1_link
HEAD_2_RANGE = (-1.0472, 0.7854)     # -60 .. +45 deg, positive = look up
NECK_RADIUS = 0.04
NECK_HEIGHT = 0.075
NECK_MASS = 0.7
HEAD_X = (-0.08, 0.078)              # head shell around the tilt axis (head_2_link frame)
HEAD_HALF_Y = 0.11
HEAD_Z = (-0.02, 0.1235)             # top 1.11 m above the floor at torso 0
HEAD_MASS = 1.6

D435_XYZ = (0.091, 0.0, 0.08)        # colour optical centre, on head_2_link
D435_SIZE = (0.025, 0.090, 0.025)    # body (depth, width, height)
D435_MASS = 0.072

ARM_SHOULDER_XYZ = (0.0256, 0.19, -0.171)   # left; right has y negated
ARM_OFFSETS = (0.125, 0.0895, 0.222, 0.162, 0.15, 0.0, 0.046)   # 1->2 ... 7->tool
ARM_AXES = ("z", "y", "x", "y", "x", "y", "x")                    # at zero, arm along +x
ARM_LIMITS_DEG = ((-67.5, 90), (-67.5, 90), (-45, 225), (-22.5, 135),
                  (-120, 120), (-81, 81), (-120, 120))
ARM_EFFORT = (43.0, 43.0, 26.0, 26.0, 3.0, 6.6, 6.6)
ARM_VELOCITY = (1.95, 1.95, 2.35, 2.35, 1.95, 1.76, 1.76)
ARM_LINK_MASS = (1.7, 1.8, 2.1, 1.5, 1.2, 0.55, 0.3)
ARM_SHOULDER_RADIUS = 0.05
ARM_UPPER_RADIUS = 0.045
ARM_ELBOW_RADIUS = 0.04
ARM_FOREARM_RADIUS = 0.037
ARM_WRIST_RADIUS = 0.033
ARM_FLANGE_RADIUS = 0.03

GRIPPER_BODY_X = (0.0, 0.07)         # gripper_link frame
GRIPPER_BODY_HALF_Y = 0.04
GRIPPER_BODY_HALF_Z = 0.025
GRIPPER_MASS = 0.75
FINGER_X = 0.07                      # finger joints, from gripper_link
FINGER_LENGTH = 0.09
FINGER_THICKNESS = 0.01
FINGER_CLOSED_GAP = 0.003            # closed fingers do not quite touch (no contact)
FINGER_HEIGHT = 0.025
FINGER_RANGE = (0.0, 0.045)          # each finger, opening along +-y
FINGER_MASS = 0.1
GRASPING_FRAME_X = 0.12

TORSO_EFFORT, TORSO_VELOCITY = 2000.0, 0.07
HEAD_EFFORT, HEAD_VELOCITY = 5.2, 3.0
FINGER_EFFORT, FINGER_VELOCITY = 16.0, 0.05
WHEEL_EFFORT, WHEEL_VELOCITY = 6.0, 10.0
CASTER_EFFORT, CASTER_VELOCITY = 0.0, 20.0   # effort 0: passive, the loader adds no actuator

# Tuck search constraints (base_footprint frame).
TUCK_RADIUS = FOOTPRINT_RADIUS - 0.01
TUCK_MIN_Z = BASE_BODY_Z[1] + 0.01
TUCK_CLEARANCE = 0.005               # from the torso, the head and the mid plane
TUCK_SELF_CLEARANCE = 0.004          # between non-adjacent links of one arm (the sampled
                                     # distance overestimates the true one slightly)

# The navigation keyframe found by tuck_search() (left arm; the right arm uses the same
# values). Re-run with --tuck after changing the arm or torso geometry.
TUCK = {
    1: -0.1783, 2: 1.5031, 3: -0.1491, 4: 2.3502, 5: 0.0590, 6: 0.7969, 7: 2.0121,
}

MATERIALS = {
    "white": (0.92, 0.92, 0.92, 1.0),
    "light_grey": (0.75, 0.75, 0.77, 1.0),
    "dark_grey": (0.25, 0.25, 0.27, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "rubber": (0.05, 0.05, 0.05, 1.0),
    "silver": (0.6, 0.6, 0.62, 1.0),
}


# --------------------------------------------------------------------------------------
# Model: links made of primitives, joints with axes
# --------------------------------------------------------------------------------------
class Prim:
    """A box (size), cylinder (radius, length, axis) or sphere (radius) in a link frame."""

    def __init__(self, kind, xyz, material, size=None, radius=None, length=None, axis="z"):
        self.kind = kind
        self.xyz = np.array(xyz, dtype=float)
        self.material = material
        self.size = None if size is None else np.array(size, dtype=float)
        self.radius = radius
        self.length = length
        self.axis = axis

    @property
    def rpy(self):
        if self.kind != "cylinder" or self.axis == "z":
            return (0.0, 0.0, 0.0)
        return (0.0, math.pi / 2, 0.0) if self.axis == "x" else (math.pi / 2, 0.0, 0.0)

    def rotation(self):
        r, p, y = self.rpy
        return rpy_matrix(r, p, y)

    def volume(self):
        if self.kind == "box":
            return float(np.prod(self.size))
        if self.kind == "cylinder":
            return math.pi * self.radius ** 2 * self.length
        return 4.0 / 3.0 * math.pi * self.radius ** 3

    def local_inertia(self, mass):
        """Inertia about the primitive's centre in its own (geometry) frame."""
        if self.kind == "box":
            a, b, c = self.size
            return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        if self.kind == "cylinder":
            r, h = self.radius, self.length
            side = mass * (3 * r * r + h * h) / 12.0
            return np.diag([side, side, mass * r * r / 2.0])
        return np.eye(3) * 0.4 * mass * self.radius ** 2

    def mirrored(self):
        p = Prim(self.kind, self.xyz * [1, -1, 1], self.material, self.size, self.radius,
                 self.length, self.axis)
        return p

    # --- helpers for the tuck search: surface samples and signed distance -------------
    def surface_points(self, n=6):
        """Points on the surface, in the link frame."""
        if self.kind == "box":
            h = self.size / 2
            g = np.linspace(-1, 1, n)
            pts = []
            for ax in range(3):
                o1, o2 = [a for a in range(3) if a != ax]
                u, v = np.meshgrid(g, g)
                for s in (-1, 1):
                    p = np.zeros((u.size, 3))
                    p[:, ax] = s * h[ax]
                    p[:, o1] = u.ravel() * h[o1]
                    p[:, o2] = v.ravel() * h[o2]
                    pts.append(p)
            local = np.concatenate(pts)
        elif self.kind == "cylinder":
            r, hl = self.radius, self.length / 2
            ang = np.linspace(0, 2 * np.pi, 2 * n + 2, endpoint=False)
            zs = np.linspace(-hl, hl, n)
            ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
            side = np.concatenate([np.column_stack([ring, np.full(len(ang), z)]) for z in zs])
            caps = np.concatenate([np.column_stack([ring * f, np.full(len(ang), s * hl)])
                                   for s in (-1, 1) for f in (0.0, 0.5)])
            local = np.concatenate([side, caps])
        else:
            k = np.arange(8 * n) + 0.5
            phi = np.arccos(1 - 2 * k / len(k))
            th = np.pi * (1 + 5 ** 0.5) * k
            local = self.radius * np.column_stack(
                [np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
        return local @ self.rotation().T + self.xyz

    def sdf(self, pts_link):
        """Signed distance of points (link frame) to this primitive (negative inside)."""
        q = (pts_link - self.xyz) @ self.rotation()
        if self.kind == "box":
            d = np.abs(q) - self.size / 2
            out = np.linalg.norm(np.maximum(d, 0), axis=1)
            return out + np.minimum(d.max(axis=1), 0)
        if self.kind == "cylinder":
            d = np.stack([np.hypot(q[:, 0], q[:, 1]) - self.radius,
                          np.abs(q[:, 2]) - self.length / 2], axis=1)
            out = np.linalg.norm(np.maximum(d, 0), axis=1)
            return out + np.minimum(d.max(axis=1), 0)
        return np.linalg.norm(q, axis=1) - self.radius


class Link:
    def __init__(self, name, mass=0.0, prims=()):
        self.name = name
        self.mass = mass
        self.prims = list(prims)

    def inertial(self):
        """Composite (mass, com, 3x3 inertia about com) at uniform density."""
        vols = np.array([p.volume() for p in self.prims])
        masses = self.mass * vols / vols.sum()
        com = (masses[:, None] * np.array([p.xyz for p in self.prims])).sum(0) / self.mass
        inertia = np.zeros((3, 3))
        for p, m in zip(self.prims, masses):
            rot = p.rotation()
            d = p.xyz - com
            inertia += rot @ p.local_inertia(m) @ rot.T + m * (d @ d * np.eye(3) - np.outer(d, d))
        return self.mass, com, inertia


class Joint:
    def __init__(self, name, kind, parent, child, xyz, axis=None, lower=None, upper=None,
                 effort=None, velocity=None, damping=None, friction=None):
        self.name, self.kind, self.parent, self.child = name, kind, parent, child
        self.xyz = np.array(xyz, dtype=float)
        self.axis = None if axis is None else np.array(axis, dtype=float)
        self.lower, self.upper = lower, upper
        self.effort, self.velocity = effort, velocity
        self.damping, self.friction = damping, friction


AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def axis_angle(axis, angle):
    x, y, z = axis / np.linalg.norm(axis)
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def span(lo, hi):
    """(centre, extent) of an interval."""
    return (lo + hi) / 2.0, hi - lo


def box_between(x, half_y, z, material):
    (cx, sx), (cz, sz) = span(*x), span(*z)
    return Prim("box", (cx, 0.0, cz), material, size=(sx, 2 * half_y, sz))


# --------------------------------------------------------------------------------------
# The robot
# --------------------------------------------------------------------------------------
def build_base(links, joints):
    links.append(Link("base_footprint"))
    skirt_c, skirt_h = span(*BASE_SKIRT_Z)
    body_c, body_h = span(*BASE_BODY_Z)
    gap = (BASE_SKIRT_Z[1], BASE_BODY_Z[0])
    rear = box_between(BASE_REAR_BLOCK_X, BASE_REAR_BLOCK_HALF_Y,
                       (gap[0] - BASE_LINK_Z, gap[1] - BASE_LINK_Z), "dark_grey")
    links.append(Link("base_link", BASE_LINK_MASS, [
        Prim("cylinder", (0, 0, skirt_c - BASE_LINK_Z), "dark_grey",
             radius=BASE_SHELL_RADIUS, length=skirt_h),
        Prim("cylinder", (0, 0, body_c - BASE_LINK_Z), "white",
             radius=BASE_SHELL_RADIUS, length=body_h),
        rear,
    ]))
    joints.append(Joint("base_footprint_joint", "fixed", "base_footprint", "base_link",
                        (0, 0, BASE_LINK_Z)))
    for side, sign in (("left", 1), ("right", -1)):
        name = f"wheel_{side}"
        links.append(Link(f"{name}_link", WHEEL_MASS, [
            Prim("cylinder", (0, 0, 0), "rubber", radius=WHEEL_RADIUS, length=WHEEL_WIDTH,
                 axis="y")]))
        joints.append(Joint(f"{name}_joint", "continuous", "base_link", f"{name}_link",
                            (0, sign * WHEEL_SEPARATION / 2, WHEEL_RADIUS - BASE_LINK_Z),
                            axis=AXES["y"], effort=WHEEL_EFFORT, velocity=WHEEL_VELOCITY,
                            damping=0.05, friction=0.05))
    swivel_h = 0.02
    wheel_z = CASTER_WHEEL_RADIUS - CASTER_SWIVEL_Z
    for fb, sx in (("front", 1), ("back", -1)):
        for side, sy in (("left", 1), ("right", -1)):
            name = f"caster_{fb}_{side}"
            links.append(Link(f"{name}_1_link", CASTER_SWIVEL_MASS, [
                Prim("cylinder", (-CASTER_TRAIL / 2, 0, -swivel_h / 2 + 0.005), "black",
                     radius=0.018, length=swivel_h)]))
            links.append(Link(f"{name}_2_link", CASTER_WHEEL_MASS, [
                Prim("cylinder", (0, 0, 0), "rubber", radius=CASTER_WHEEL_RADIUS,
                     length=CASTER_WHEEL_WIDTH, axis="y")]))
            joints.append(Joint(f"{name}_1_joint", "continuous", "base_link", f"{name}_1_link",
                                (sx * CASTER_X, sy * CASTER_Y, CASTER_SWIVEL_Z - BASE_LINK_Z),
                                axis=AXES["z"], effort=CASTER_EFFORT, velocity=CASTER_VELOCITY,
                                damping=0.0005, friction=0.0))
            joints.append(Joint(f"{name}_2_joint", "continuous", f"{name}_1_link",
                                f"{name}_2_link", (-CASTER_TRAIL, 0, wheel_z), axis=AXES["y"],
                                effort=CASTER_EFFORT, velocity=CASTER_VELOCITY,
                                damping=0.0005, friction=0.0))
    links.append(Link("base_laser_link"))
    joints.append(Joint("base_laser_joint", "fixed", "base_link", "base_laser_link",
                        BASE_LASER_XYZ))


def build_torso_head(links, joints):
    sx, sy, sz = TORSO_COLUMN_SIZE
    links.append(Link("torso_fixed_link", TORSO_COLUMN_MASS, [
        Prim("box", (0, 0, sz / 2), "black", size=TORSO_COLUMN_SIZE)]))
    joints.append(Joint("torso_fixed_joint", "fixed", "base_link", "torso_fixed_link",
                        TORSO_FIXED_XYZ))
    links.append(Link("torso_lift_link", TORSO_LIFT_MASS, [
        box_between(TORSO_UPPER_X, TORSO_UPPER_HALF_Y, TORSO_UPPER_Z, "white"),
        box_between(TORSO_PLATE_X, TORSO_PLATE_HALF_Y, TORSO_PLATE_Z, "light_grey"),
    ]))
    joints.append(Joint("torso_lift_joint", "prismatic", "torso_fixed_link", "torso_lift_link",
                        (0, 0, TORSO_LIFT_OFFSET), axis=AXES["z"], lower=TORSO_LIFT_RANGE[0],
                        upper=TORSO_LIFT_RANGE[1], effort=TORSO_EFFORT,
                        velocity=TORSO_VELOCITY, damping=100.0, friction=10.0))
    links.append(Link("head_1_link", NECK_MASS, [
        Prim("cylinder", (0, 0, NECK_HEIGHT / 2), "dark_grey", radius=NECK_RADIUS,
             length=NECK_HEIGHT)]))
    joints.append(Joint("head_1_joint", "revolute", "torso_lift_link", "head_1_link",
                        HEAD_1_XYZ, axis=AXES["z"], lower=HEAD_1_RANGE[0],
                        upper=HEAD_1_RANGE[1], effort=HEAD_EFFORT, velocity=HEAD_VELOCITY,
                        damping=0.5, friction=0.05))
    links.append(Link("head_2_link", HEAD_MASS, [
        box_between(HEAD_X, HEAD_HALF_Y, HEAD_Z, "white")]))
    joints.append(Joint("head_2_joint", "revolute", "head_1_link", "head_2_link", HEAD_2_XYZ,
                        axis=(0.0, -1.0, 0.0), lower=HEAD_2_RANGE[0], upper=HEAD_2_RANGE[1],
                        effort=HEAD_EFFORT, velocity=HEAD_VELOCITY, damping=0.5,
                        friction=0.05))
    # The D435 body lies just behind its colour optical centre (the link origin) so a
    # camera rendering from the origin does not see the inside of its own case.
    links.append(Link("head_d435_link", D435_MASS, [
        Prim("box", (-D435_SIZE[0] / 2 - 0.0005, 0, 0), "silver", size=D435_SIZE)]))
    joints.append(Joint("head_d435_joint", "fixed", "head_2_link", "head_d435_link", D435_XYZ))


def arm_left():
    """Links and joints of the left arm and gripper, attached to torso_lift_link."""
    L = ARM_OFFSETS
    links = [
        Link("arm_left_1_link", ARM_LINK_MASS[0], [
            Prim("cylinder", (0, 0, 0), "white", radius=ARM_SHOULDER_RADIUS, length=0.10),
            Prim("cylinder", (L[0] / 2 + 0.02, 0, 0), "white", radius=ARM_UPPER_RADIUS,
                 length=L[0] - 0.04, axis="x")]),
        Link("arm_left_2_link", ARM_LINK_MASS[1], [
            Prim("cylinder", (0, 0, 0), "dark_grey", radius=ARM_UPPER_RADIUS, length=0.10,
                 axis="y"),
            Prim("cylinder", (L[1] / 2 + 0.025, 0, 0), "white", radius=ARM_UPPER_RADIUS,
                 length=L[1] - 0.05, axis="x")]),
        Link("arm_left_3_link", ARM_LINK_MASS[2], [
            Prim("cylinder", (L[2] / 2 - 0.01, 0, 0), "white", radius=ARM_UPPER_RADIUS,
                 length=L[2] - 0.06, axis="x")]),
        Link("arm_left_4_link", ARM_LINK_MASS[3], [
            Prim("cylinder", (0, 0, 0), "dark_grey", radius=ARM_ELBOW_RADIUS, length=0.08,
                 axis="y"),
            Prim("cylinder", (L[3] / 2 + 0.02, 0, 0), "white", radius=ARM_FOREARM_RADIUS,
                 length=L[3] - 0.04, axis="x")]),
        Link("arm_left_5_link", ARM_LINK_MASS[4], [
            Prim("cylinder", (L[4] / 2 - 0.005, 0, 0), "white", radius=ARM_FOREARM_RADIUS,
                 length=L[4] - 0.05, axis="x")]),
        Link("arm_left_6_link", ARM_LINK_MASS[5], [
            Prim("cylinder", (0, 0, 0), "dark_grey", radius=ARM_WRIST_RADIUS, length=0.06,
                 axis="y")]),
        Link("arm_left_7_link", ARM_LINK_MASS[6], [
            Prim("cylinder", (0.023, 0, 0), "black", radius=ARM_FLANGE_RADIUS, length=0.036,
                 axis="x")]),
        Link("arm_left_tool_link"),
        Link("gripper_left_link", GRIPPER_MASS, [
            box_between(GRIPPER_BODY_X, GRIPPER_BODY_HALF_Y,
                        (-GRIPPER_BODY_HALF_Z, GRIPPER_BODY_HALF_Z), "white")]),
        Link("gripper_left_left_finger_link", FINGER_MASS, [
            Prim("box", (FINGER_LENGTH / 2, (FINGER_CLOSED_GAP + FINGER_THICKNESS) / 2, 0),
                 "dark_grey", size=(FINGER_LENGTH, FINGER_THICKNESS, FINGER_HEIGHT))]),
        Link("gripper_left_right_finger_link", FINGER_MASS, [
            Prim("box", (FINGER_LENGTH / 2, -(FINGER_CLOSED_GAP + FINGER_THICKNESS) / 2, 0),
                 "dark_grey", size=(FINGER_LENGTH, FINGER_THICKNESS, FINGER_HEIGHT))]),
        Link("gripper_left_grasping_frame"),
    ]
    joints = []
    parent, xyz = "torso_lift_link", ARM_SHOULDER_XYZ
    for i in range(7):
        lo, hi = ARM_LIMITS_DEG[i]
        joints.append(Joint(f"arm_left_{i + 1}_joint", "revolute", parent,
                            f"arm_left_{i + 1}_link", xyz, axis=AXES[ARM_AXES[i]],
                            lower=lo * DEG, upper=hi * DEG, effort=ARM_EFFORT[i],
                            velocity=ARM_VELOCITY[i], damping=1.0, friction=0.1))
        parent, xyz = f"arm_left_{i + 1}_link", (L[i], 0.0, 0.0)
    joints.append(Joint("arm_left_tool_joint", "fixed", "arm_left_7_link",
                        "arm_left_tool_link", xyz))
    joints.append(Joint("gripper_left_joint", "fixed", "arm_left_tool_link",
                        "gripper_left_link", (0, 0, 0)))
    for finger, sign in (("left", 1), ("right", -1)):
        joints.append(Joint(f"gripper_left_{finger}_finger_joint", "prismatic",
                            "gripper_left_link", f"gripper_left_{finger}_finger_link",
                            (FINGER_X, 0, 0), axis=(0.0, float(sign), 0.0),
                            lower=FINGER_RANGE[0], upper=FINGER_RANGE[1],
                            effort=FINGER_EFFORT, velocity=FINGER_VELOCITY, damping=5.0,
                            friction=0.1))
    joints.append(Joint("gripper_left_grasping_frame_joint", "fixed", "gripper_left_link",
                        "gripper_left_grasping_frame", (GRASPING_FRAME_X, 0, 0)))
    return links, joints


def mirror_arm(links, joints):
    """The right arm: the left arm reflected across the xz plane.

    Revolute axes a become (-ax, ay, -az) so equal joint values give mirror poses; the
    finger names are swapped so that the 'left' finger is the +y one in both grippers."""
    swap = {"left_finger": "right_finger", "right_finger": "left_finger"}

    def rename(name):
        name = name.replace("arm_left", "arm_right").replace("gripper_left", "gripper_right")
        for a, b in swap.items():
            if a in name:
                return name.replace(a, b)
        return name

    out_links = [Link(rename(l.name), l.mass, [p.mirrored() for p in l.prims]) for l in links]
    out_joints = []
    for j in joints:
        axis = None
        if j.axis is not None:
            axis = j.axis * ([-1, 1, -1] if j.kind == "revolute" else [1, -1, 1])
        out_joints.append(Joint(rename(j.name), j.kind, rename(j.parent), rename(j.child),
                                j.xyz * [1, -1, 1], axis, j.lower, j.upper, j.effort,
                                j.velocity, j.damping, j.friction))
    return out_links, out_joints


def build_robot():
    links, joints = [], []
    build_base(links, joints)
    build_torso_head(links, joints)
    al, aj = arm_left()
    ar, rj = mirror_arm(al, aj)
    return links + al + ar, joints + aj + rj


# --------------------------------------------------------------------------------------
# Forward kinematics (for the tuck search)
# --------------------------------------------------------------------------------------
def joint_transform(j, q):
    t = np.eye(4)
    t[:3, 3] = j.xyz
    if j.kind in ("revolute", "continuous"):
        m = np.eye(4)
        m[:3, :3] = axis_angle(j.axis, q)
        t = t @ m
    elif j.kind == "prismatic":
        t[:3, 3] += j.axis * q
    return t


def forward_kinematics(joints, q, root="base_footprint"):
    """World transforms of every link reachable from root; q maps joint name -> value."""
    frames = {root: np.eye(4)}
    pending = list(joints)
    while pending:
        rest = []
        for j in pending:
            if j.parent in frames:
                frames[j.child] = frames[j.parent] @ joint_transform(j, q.get(j.name, 0.0))
            else:
                rest.append(j)
        if len(rest) == len(pending):
            raise ValueError("joint tree is not connected")
        pending = rest
    return frames


# --------------------------------------------------------------------------------------
# Tuck search: both arms inside the footprint, above the base, clear of torso and head
# --------------------------------------------------------------------------------------
class TuckProblem:
    def __init__(self, links, joints, n_samples=5):
        self.links = {l.name: l for l in links}
        self.joints = joints
        frames = forward_kinematics(joints, {})
        self.arm_joints = [j for j in joints if j.name.startswith("arm_left_")
                           and j.kind == "revolute"]
        self.lift_T = frames["torso_lift_link"]
        # Obstacles fixed in the world for the tucked left arm (torso at 0, head at 0).
        self.obstacles = []
        for name in ("torso_fixed_link", "torso_lift_link", "head_1_link", "head_2_link",
                     "head_d435_link"):
            for p in self.links[name].prims:
                self.obstacles.append((name, frames[name], p))
        # Chain of left-arm links with geometry and their index along the chain.
        self.chain = [("arm_left_%d_link" % (i + 1), i) for i in range(7)]
        self.chain += [("gripper_left_link", 6), ("gripper_left_left_finger_link", 7),
                       ("gripper_left_right_finger_link", 7)]
        self.samples = {n: np.concatenate([p.surface_points(n_samples)
                                           for p in self.links[n].prims])
                        for n, _ in self.chain}

    def frames(self, x):
        q = {j.name: v for j, v in zip(self.arm_joints, x)}
        sub = [j for j in self.joints if j.name.startswith(("arm_left_", "gripper_left_"))]
        frames = {"torso_lift_link": self.lift_T}
        for j in sub:
            frames[j.child] = frames[j.parent] @ joint_transform(j, q.get(j.name, 0.0))
        return frames

    def margin(self, x):
        """Smallest slack over all constraints (>= 0 means the pose is acceptable)."""
        f = self.frames(x)
        world = {}
        for n, _ in self.chain:
            T = f[n]
            world[n] = self.samples[n] @ T[:3, :3].T + T[:3, 3]
        pts = np.concatenate(list(world.values()))
        slack = [TUCK_RADIUS - np.hypot(pts[:, 0], pts[:, 1]).max(),
                 pts[:, 2].min() - TUCK_MIN_Z,
                 pts[:, 1].min() - TUCK_CLEARANCE]
        for owner, T, p in self.obstacles:
            for n, _ in self.chain:
                if owner == "torso_lift_link" and n == "arm_left_1_link":
                    continue   # the shoulder is mounted in the upper torso
                local = (world[n] - T[:3, 3]) @ T[:3, :3]
                slack.append(p.sdf(local).min() - TUCK_CLEARANCE)
        for a, ia in self.chain:
            for b, ib in self.chain:
                if ib - ia < 2:
                    continue
                Tb = f[b]
                local = (world[a] - Tb[:3, 3]) @ Tb[:3, :3]
                for p in self.links[b].prims:
                    slack.append(p.sdf(local).min() - TUCK_SELF_CLEARANCE)
        return min(slack)


def refine(prob, x, lo, hi, rng, steps, step=0.3):
    """(1+1) evolution strategy maximising prob.margin from x."""
    s = prob.margin(x)
    for _ in range(steps):
        y = np.clip(x + step * rng.standard_normal(len(x)), lo, hi)
        sy = prob.margin(y)
        if sy > s:
            x, s, step = y, sy, min(step * 1.5, 0.5)
        else:
            step = max(step * 0.97, 0.002)
    return x, s


def tuck_search(links, joints, start=None, seed=0, n_random=3000, n_starts=6, n_refine=400,
                n_polish=600):
    """Maximise the smallest constraint slack of the left arm (the right one mirrors it).

    Random poses within the joint limits, a local search from the best few (and from
    start, the stored keyframe, if given), then a polish at finer surface sampling."""
    rng = np.random.default_rng(seed)
    prob = TuckProblem(links, joints, n_samples=5)
    lo = np.array([j.lower for j in prob.arm_joints])
    hi = np.array([j.upper for j in prob.arm_joints])
    cand = lo + (hi - lo) * rng.random((n_random, 7))
    scores = np.array([prob.margin(x) for x in cand])
    starts = [cand[i] for i in np.argsort(-scores)[:n_starts]]
    if start is not None:
        starts.insert(0, np.clip(np.asarray(start, dtype=float), lo, hi))
    best_x, best_s = None, -np.inf
    for x0 in starts:
        x, s = refine(prob, x0.copy(), lo, hi, rng, n_refine)
        if s > best_s:
            best_x, best_s = x, s
    fine = TuckProblem(links, joints, n_samples=9)
    return refine(fine, best_x, lo, hi, rng, n_polish, step=0.02)


# --------------------------------------------------------------------------------------
# URDF writer
# --------------------------------------------------------------------------------------
def fmt(v):
    return " ".join("%.10g" % (0.0 if abs(x) < 1e-12 else x) for x in v)


def geometry_xml(parent, p):
    g = ET.SubElement(parent, "geometry")
    if p.kind == "box":
        ET.SubElement(g, "box", size=fmt(p.size))
    elif p.kind == "cylinder":
        ET.SubElement(g, "cylinder", radius="%.6g" % p.radius, length="%.6g" % p.length)
    else:
        ET.SubElement(g, "sphere", radius="%.6g" % p.radius)


def to_xml(links, joints):
    robot = ET.Element("robot", name="tiago_dual")
    robot.append(ET.Comment(" Generated by robots/tiago_dual/make_urdf.py; do not edit by hand. "))
    for name, rgba in MATERIALS.items():
        m = ET.SubElement(robot, "material", name=name)
        ET.SubElement(m, "color", rgba=fmt(rgba))
    for l in links:
        el = ET.SubElement(robot, "link", name=l.name)
        if not l.prims:
            continue
        mass, com, I = l.inertial()
        inert = ET.SubElement(el, "inertial")
        ET.SubElement(inert, "origin", xyz=fmt(com), rpy="0 0 0")
        ET.SubElement(inert, "mass", value="%.6g" % mass)
        ET.SubElement(inert, "inertia", ixx="%.6g" % I[0, 0], ixy="%.6g" % I[0, 1],
                      ixz="%.6g" % I[0, 2], iyy="%.6g" % I[1, 1], iyz="%.6g" % I[1, 2],
                      izz="%.6g" % I[2, 2])
        for tag in ("visual", "collision"):
            for p in l.prims:
                v = ET.SubElement(el, tag)
                ET.SubElement(v, "origin", xyz=fmt(p.xyz), rpy=fmt(p.rpy))
                geometry_xml(v, p)
                if tag == "visual":   # colour inline too, for parsers that do not resolve names
                    mat = ET.SubElement(v, "material", name=p.material)
                    ET.SubElement(mat, "color", rgba=fmt(MATERIALS[p.material]))
    for j in joints:
        el = ET.SubElement(robot, "joint", name=j.name, type=j.kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        ET.SubElement(el, "origin", xyz=fmt(j.xyz), rpy="0 0 0")
        if j.kind == "fixed":
            continue
        ET.SubElement(el, "axis", xyz=fmt(j.axis))
        lim = {"effort": "%.6g" % j.effort, "velocity": "%.6g" % j.velocity}
        if j.kind != "continuous":
            lim = {"lower": "%.6g" % j.lower, "upper": "%.6g" % j.upper, **lim}
        ET.SubElement(el, "limit", **lim)
        if j.damping is not None:
            ET.SubElement(el, "dynamics", damping="%.6g" % j.damping,
                          friction="%.6g" % j.friction)
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def keyframe_toml(x):
    lines = ["[keyframes.navigation]"]
    for side in ("left", "right"):
        for i, v in enumerate(x):
            lines.append(f"arm_{side}_{i + 1}_joint = {v:.4f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tuck", action="store_true", help="re-run the tuck search")
    ap.add_argument("-o", "--output", type=Path, default=URDF_PATH)
    args = ap.parse_args(argv)
    links, joints = build_robot()
    args.output.write_text(to_xml(links, joints))
    total = sum(l.mass for l in links)
    print(f"wrote {args.output} ({len(links)} links, {len(joints)} joints, {total:.2f} kg)")
    x = np.array([TUCK[i + 1] for i in range(7)])
    if args.tuck:
        x, margin = tuck_search(links, joints, start=x)
        print(f"tuck margin {margin:.4f} m")
        print(keyframe_toml(np.round(x, 4)))
    else:
        print(f"stored tuck margin {TuckProblem(links, joints, 9).margin(x):.4f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
