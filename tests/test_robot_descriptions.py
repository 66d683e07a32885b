"""The shipped robot descriptions (robots/tiago_dual, robots/habitat_agent).

The numbers checked here are the TIAGo++ kinematics of the reference card (section 3):
joint layout and limits, link offsets, masses, camera and head heights, the base laser's
open field of view and the tucked navigation pose of the arms.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

ROOT = Path(__file__).resolve().parents[1]
TIAGO_DIR = ROOT / "robots" / "tiago_dual"
HABITAT_DIR = ROOT / "robots" / "habitat_agent"
DEG = math.pi / 180.0
MIRROR = np.diag([1.0, -1.0, 1.0])


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------
def load(path: Path) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)


@pytest.fixture(scope="module")
def tiago() -> yourdfpy.URDF:
    return load(TIAGO_DIR / "tiago_dual.urdf")


@pytest.fixture(scope="module")
def habitat() -> yourdfpy.URDF:
    return load(HABITAT_DIR / "habitat_agent.urdf")


@pytest.fixture(scope="module")
def tiago_toml() -> dict:
    return tomllib.loads((TIAGO_DIR / "embodiment.toml").read_text())


@pytest.fixture(scope="module")
def habitat_toml() -> dict:
    return tomllib.loads((HABITAT_DIR / "embodiment.toml").read_text())


def set_pose(urdf: yourdfpy.URDF, cfg: dict | None = None) -> None:
    """All actuated joints at 0 except those in cfg."""
    full = {name: 0.0 for name in urdf.actuated_joint_names}
    full.update(cfg or {})
    urdf.update_cfg(full)


def world(urdf: yourdfpy.URDF, link: str) -> np.ndarray:
    return urdf.get_transform(frame_to=link, frame_from=urdf.base_link)


def collision_prims(urdf: yourdfpy.URDF, link: str):
    """(world transform of the geometry, geometry) of each collision of link."""
    T = world(urdf, link)
    out = []
    for c in urdf.link_map[link].collisions:
        origin = np.eye(4) if c.origin is None else c.origin
        out.append((T @ origin, c.geometry))
    return out


def surface_points(geom, n: int = 9) -> np.ndarray:
    """Points on the surface of a primitive, in its own frame."""
    if geom.box is not None:
        h = np.asarray(geom.box.size) / 2
        g = np.linspace(-1, 1, n)
        u, v = (a.ravel() for a in np.meshgrid(g, g))
        faces = []
        for ax in range(3):
            o1, o2 = [a for a in range(3) if a != ax]
            for s in (-1, 1):
                p = np.zeros((u.size, 3))
                p[:, ax], p[:, o1], p[:, o2] = s * h[ax], u * h[o1], v * h[o2]
                faces.append(p)
        return np.concatenate(faces)
    if geom.cylinder is not None:
        r, hl = geom.cylinder.radius, geom.cylinder.length / 2
        ang = np.linspace(0, 2 * np.pi, 4 * n, endpoint=False)
        ring = np.column_stack([np.cos(ang), np.sin(ang)]) * r
        pts = [np.column_stack([ring, np.full(len(ang), z)]) for z in np.linspace(-hl, hl, n)]
        pts += [np.column_stack([ring * f, np.full(len(ang), s * hl)])
                for s in (-1, 1) for f in (0.0, 0.5)]
        return np.concatenate(pts)
    if geom.sphere is not None:
        k = np.arange(8 * n * n) + 0.5
        phi = np.arccos(1 - 2 * k / len(k))
        th = np.pi * (1 + 5 ** 0.5) * k
        return geom.sphere.radius * np.column_stack(
            [np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
    raise AssertionError("robot descriptions use primitives only")


def world_points(urdf: yourdfpy.URDF, link: str) -> np.ndarray:
    pts = [surface_points(g) @ T[:3, :3].T + T[:3, 3] for T, g in collision_prims(urdf, link)]
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def signed_distance(T: np.ndarray, geom, pts: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) of world points to a placed primitive."""
    q = (pts - T[:3, 3]) @ T[:3, :3]
    if geom.box is not None:
        d = np.abs(q) - np.asarray(geom.box.size) / 2
    elif geom.cylinder is not None:
        d = np.column_stack([np.hypot(q[:, 0], q[:, 1]) - geom.cylinder.radius,
                             np.abs(q[:, 2]) - geom.cylinder.length / 2])
    else:
        return np.linalg.norm(q, axis=1) - geom.sphere.radius
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)


def arm_links(urdf: yourdfpy.URDF, side: str) -> list[str]:
    return [name for name, link in urdf.link_map.items()
            if name.startswith((f"arm_{side}_", f"gripper_{side}_")) and link.collisions]


def mass(urdf: yourdfpy.URDF, names) -> float:
    return sum(urdf.link_map[n].inertial.mass for n in names if urdf.link_map[n].inertial)


def navigation_cfg(toml: dict) -> dict:
    return dict(toml["keyframes"]["navigation"])


# ---------------------------------------------------------------------------------------
# TIAGo++: structure and conventions
# ---------------------------------------------------------------------------------------
ARM_LIMITS_DEG = [(-67.5, 90), (-67.5, 90), (-45, 225), (-22.5, 135), (-120, 120),
                  (-81, 81), (-120, 120)]
ARM_AXES = ["z", "y", "x", "y", "x", "y", "x"]
ARM_OFFSETS = [0.125, 0.0895, 0.222, 0.162, 0.15, 0.0, 0.046]
UNIT = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}


def expected_joints() -> dict:
    """name -> (type, axis, lower, upper); lower/upper None for continuous joints."""
    exp = {
        "torso_lift_joint": ("prismatic", (0, 0, 1), 0.0, 0.35),
        "head_1_joint": ("revolute", (0, 0, 1), -75 * DEG, 75 * DEG),
        "head_2_joint": ("revolute", (0, -1, 0), -1.0472, 0.7854),
        "wheel_left_joint": ("continuous", (0, 1, 0), None, None),
        "wheel_right_joint": ("continuous", (0, 1, 0), None, None),
    }
    for fb in ("front", "back"):
        for side in ("left", "right"):
            exp[f"caster_{fb}_{side}_1_joint"] = ("continuous", (0, 0, 1), None, None)
            exp[f"caster_{fb}_{side}_2_joint"] = ("continuous", (0, 1, 0), None, None)
    for side, flip in (("left", np.ones(3)), ("right", np.array([-1.0, 1.0, -1.0]))):
        for i, ((lo, hi), ax) in enumerate(zip(ARM_LIMITS_DEG, ARM_AXES)):
            exp[f"arm_{side}_{i + 1}_joint"] = ("revolute", tuple(UNIT[ax] * flip),
                                               lo * DEG, hi * DEG)
        exp[f"gripper_{side}_left_finger_joint"] = ("prismatic", (0, 1, 0), 0.0, 0.045)
        exp[f"gripper_{side}_right_finger_joint"] = ("prismatic", (0, -1, 0), 0.0, 0.045)
    return exp


def test_tiago_parses_with_root_on_the_floor(tiago):
    assert tiago.base_link == "base_footprint"
    assert tiago.link_map["base_footprint"].collisions == []
    set_pose(tiago)
    assert np.allclose(world(tiago, "base_link")[:3, 3], [0, 0, 0.0985])


def test_tiago_joint_names_types_axes_and_limits(tiago):
    exp = expected_joints()
    movable = {n: j for n, j in tiago.joint_map.items() if j.type != "fixed"}
    assert set(movable) == set(exp)
    for name, (kind, axis, lo, hi) in exp.items():
        j = movable[name]
        assert j.type == kind, name
        assert np.allclose(j.axis, axis), name
        assert j.limit is not None and j.limit.velocity > 0, name
        if name.startswith("caster_"):
            assert j.limit.effort == 0, name    # passive: the MuJoCo loader adds no actuator
        else:
            assert j.limit.effort > 0, name
        if lo is not None:
            assert j.limit.lower == pytest.approx(lo, abs=1e-4), name
            assert j.limit.upper == pytest.approx(hi, abs=1e-4), name


def test_tiago_published_efforts_and_velocities(tiago):
    jm = tiago.joint_map
    assert jm["torso_lift_joint"].limit.effort == pytest.approx(2000)
    assert jm["torso_lift_joint"].limit.velocity == pytest.approx(0.07)
    assert jm["head_2_joint"].limit.effort == pytest.approx(5.2)
    efforts = [43, 43, 26, 26, 3, 6.6, 6.6]
    for side in ("left", "right"):
        for i, e in enumerate(efforts):
            lim = jm[f"arm_{side}_{i + 1}_joint"].limit
            assert lim.effort == pytest.approx(e)
            assert 1.7 <= lim.velocity <= 2.4
        assert jm[f"gripper_{side}_left_finger_joint"].limit.effort == pytest.approx(16)
    assert jm["wheel_left_joint"].limit.effort == pytest.approx(6)
    assert jm["wheel_left_joint"].limit.velocity == pytest.approx(10)


def test_tiago_frames_are_aligned_at_zero(tiago):
    for j in tiago.joint_map.values():
        assert np.allclose(j.origin[:3, :3], np.eye(3)), j.name
    set_pose(tiago)
    for name in tiago.link_map:
        assert np.allclose(world(tiago, name)[:3, :3], np.eye(3)), name


def test_tiago_joint_origins_match_reference(tiago):
    origin = {n: j.origin[:3, 3] for n, j in tiago.joint_map.items()}
    assert np.allclose(origin["torso_fixed_joint"], [-0.062, 0, 0.193])
    assert np.allclose(origin["torso_lift_joint"], [0, 0, 0.597])
    assert np.allclose(origin["head_1_joint"], [0.182, 0, 0])
    assert np.allclose(origin["head_2_joint"], [0.005, 0, 0.098])
    assert np.allclose(origin["head_d435_joint"], [0.091, 0, 0.08])
    assert np.allclose(origin["base_laser_joint"], [0.202, 0, -0.004])
    assert tiago.joint_map["base_laser_joint"].parent == "base_link"
    assert tiago.joint_map["head_d435_joint"].parent == "head_2_link"
    assert np.allclose(origin["wheel_left_joint"], [0, 0.2022, 0])
    assert np.allclose(origin["wheel_right_joint"], [0, -0.2022, 0])
    for side, s in (("left", 1), ("right", -1)):
        assert np.allclose(origin[f"arm_{side}_1_joint"], [0.0256, s * 0.19, -0.171])
        assert tiago.joint_map[f"arm_{side}_1_joint"].parent == "torso_lift_link"
        for i in range(1, 7):
            assert np.allclose(origin[f"arm_{side}_{i + 1}_joint"], [ARM_OFFSETS[i - 1], 0, 0])
        assert np.allclose(origin[f"arm_{side}_tool_joint"], [ARM_OFFSETS[6], 0, 0])
        grasp = tiago.joint_map[f"gripper_{side}_grasping_frame_joint"]
        assert grasp.parent == f"gripper_{side}_link"
        assert np.allclose(grasp.origin[:3, 3], [0.12, 0, 0])


def test_tiago_wheels_and_casters_touch_the_floor(tiago):
    set_pose(tiago)
    for side in ("left", "right"):
        (T, g), = collision_prims(tiago, f"wheel_{side}_link")
        assert g.cylinder.radius == pytest.approx(0.0985)
        assert 0.03 <= g.cylinder.length <= 0.05
        assert T[2, 3] == pytest.approx(0.0985)
    bottoms = {}
    for name in tiago.link_map:
        pts = world_points(tiago, name)
        if len(pts):
            bottoms[name] = pts[:, 2].min()
    on_floor = {n for n, z in bottoms.items() if z < 0.005}
    assert on_floor == {"wheel_left_link", "wheel_right_link"} | {
        f"caster_{fb}_{s}_2_link" for fb in ("front", "back") for s in ("left", "right")}
    assert min(bottoms.values()) == pytest.approx(0.0, abs=1e-3)
    for fb in ("front", "back"):
        for s in ("left", "right"):
            (T, g), = collision_prims(tiago, f"caster_{fb}_{s}_2_link")
            assert g.cylinder.radius == pytest.approx(0.025)
            assert np.hypot(T[0, 3], T[1, 3]) < 0.27


def test_tiago_base_fits_footprint(tiago):
    set_pose(tiago)
    names = ["base_link", "wheel_left_link", "wheel_right_link"] + [
        n for n in tiago.link_map if n.startswith("caster_")]
    pts = np.concatenate([world_points(tiago, n) for n in names])
    assert np.hypot(pts[:, 0], pts[:, 1]).max() <= 0.27 + 1e-9
    base = world_points(tiago, "base_link")
    assert base[:, 2].max() == pytest.approx(0.30, abs=1e-6)
    assert base[:, 2].min() == pytest.approx(0.02, abs=1e-6)


def test_tiago_masses(tiago):
    links = tiago.link_map
    base = ["base_link", "wheel_left_link", "wheel_right_link"] + [
        n for n in links if n.startswith("caster_")]
    assert mass(tiago, base) == pytest.approx(28.0, abs=1.0)
    for side in ("left", "right"):
        arm = [n for n in links if n.startswith((f"arm_{side}_", f"gripper_{side}_"))]
        assert len(arm_links(tiago, side)) == 10
        assert mass(tiago, arm) == pytest.approx(10.0, abs=0.6)
    upper = ["torso_fixed_link", "torso_lift_link", "head_1_link", "head_2_link",
             "head_d435_link"]
    assert 20.0 <= mass(tiago, upper) <= 28.0
    assert links["head_d435_link"].inertial.mass == pytest.approx(0.072)
    assert 72.0 <= mass(tiago, links) <= 78.0


def test_tiago_every_link_with_geometry_has_a_valid_inertial(tiago):
    for name, link in tiago.link_map.items():
        assert len(link.visuals) == len(link.collisions), name
        if not link.collisions:
            continue
        inertial = link.inertial
        assert inertial is not None and inertial.mass > 0, name
        I = inertial.inertia
        assert np.allclose(I, I.T), name
        ev = np.linalg.eigvalsh(I)
        assert ev.min() > 0, name
        assert ev[0] + ev[1] >= ev[2] * (1 - 1e-9), name   # triangle inequality
        for v in link.visuals:
            assert v.material is not None and v.material.color is not None, name


def test_tiago_heights_by_forward_kinematics(tiago):
    for torso, lift_z, cam_z in ((0.0, 0.8885, 1.0665), (0.35, 1.2385, 1.4165)):
        set_pose(tiago, {"torso_lift_joint": torso})
        assert world(tiago, "torso_lift_link")[2, 3] == pytest.approx(lift_z, abs=1e-6)
        cam = world(tiago, "head_d435_link")[:3, 3]
        assert cam[2] == pytest.approx(cam_z, abs=1e-6)
        assert cam[2] == pytest.approx(cam_z + 0.0005, abs=1e-3)   # card: 1.067 / 1.417
        assert cam[0] == pytest.approx(0.216, abs=0.01)              # ~0.22 m ahead
        assert cam[1] == pytest.approx(0.0)
        shoulder = world(tiago, "arm_left_1_link")[:3, 3]
        assert shoulder[2] == pytest.approx(lift_z - 0.171)
        head = np.concatenate([world_points(tiago, n)
                               for n in ("head_1_link", "head_2_link", "head_d435_link")])
        assert head[:, 2].max() == pytest.approx(1.11 + torso, abs=0.01)
        everything = np.concatenate([world_points(tiago, n) for n in tiago.link_map])
        assert everything[:, 2].max() == pytest.approx(head[:, 2].max())
    set_pose(tiago)


def test_tiago_d435_body(tiago):
    (T, g), = collision_prims(tiago, "head_d435_link")
    assert np.allclose(sorted(g.box.size), sorted([0.025, 0.090, 0.025]))
    assert g.box.size[1] == pytest.approx(0.090)
    cam = world(tiago, "head_d435_link")
    # the case lies behind the optical centre, so the camera does not look out of its case
    local = (surface_points(g) @ T[:3, :3].T + T[:3, 3] - cam[:3, 3]) @ cam[:3, :3]
    assert local[:, 0].max() <= 0.0


def test_tiago_head_tilt_positive_looks_up_and_pan_positive_looks_left(tiago):
    set_pose(tiago, {"head_2_joint": 0.5})
    fwd = world(tiago, "head_d435_link")[:3, 0]
    assert fwd[2] == pytest.approx(math.sin(0.5))
    set_pose(tiago, {"head_2_joint": -0.5})
    assert world(tiago, "head_d435_link")[2, 0] < 0
    set_pose(tiago, {"head_1_joint": 0.5})
    assert world(tiago, "head_d435_link")[1, 0] == pytest.approx(math.sin(0.5))
    set_pose(tiago)


def test_tiago_arms_are_mirror_images(tiago):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = [rng.uniform(lo, hi) * DEG for lo, hi in ARM_LIMITS_DEG]
        f = rng.uniform(0, 0.045)
        cfg = {}
        for side in ("left", "right"):
            cfg.update({f"arm_{side}_{i + 1}_joint": v for i, v in enumerate(q)})
            cfg.update({f"gripper_{side}_left_finger_joint": f,
                        f"gripper_{side}_right_finger_joint": f})
        set_pose(tiago, cfg)
        for name in tiago.link_map:
            if not name.startswith(("arm_left", "gripper_left")):
                continue
            mirror = name.replace("_left", "_right", 1)
            if "finger" in name:   # the +y finger is 'left' in both grippers
                mirror = mirror.replace("left_finger", "X").replace("right_finger",
                                                                    "left_finger")
                mirror = mirror.replace("X", "right_finger")
            L, R = world(tiago, name), world(tiago, mirror)
            assert np.allclose(MIRROR @ L[:3, 3], R[:3, 3], atol=1e-9), name
            assert np.allclose(MIRROR @ L[:3, :3] @ MIRROR, R[:3, :3], atol=1e-9), name
            pl, pr = world_points(tiago, name), world_points(tiago, mirror)
            assert np.allclose(np.sort(pl @ MIRROR, axis=0), np.sort(pr, axis=0), atol=1e-7)
    set_pose(tiago)


def test_tiago_fingers_open_along_y(tiago):
    set_pose(tiago)
    closed = {n: world(tiago, f"gripper_left_{n}_finger_link")[:3, 3] for n in ("left", "right")}
    set_pose(tiago, {"gripper_left_left_finger_joint": 0.045,
                     "gripper_left_right_finger_joint": 0.045})
    opened = {n: world(tiago, f"gripper_left_{n}_finger_link")[:3, 3] for n in ("left", "right")}
    assert np.allclose(opened["left"] - closed["left"], [0, 0.045, 0])
    assert np.allclose(opened["right"] - closed["right"], [0, -0.045, 0])
    set_pose(tiago)


# ---------------------------------------------------------------------------------------
# TIAGo++: base laser and tucked navigation pose
# ---------------------------------------------------------------------------------------
def laser_hits(tiago, angles_deg, max_range=1.0, step=0.002) -> np.ndarray:
    """For each horizontal ray from the laser, the nearest sample inside robot geometry."""
    T = world(tiago, "base_laser_link")
    o = T[:3, 3]
    ranges = np.arange(0.0, max_range, step)
    prims = [p for n in tiago.link_map for p in collision_prims(tiago, n)]
    out = []
    for a in np.radians(angles_deg):
        d = T[:3, :3] @ np.array([math.cos(a), math.sin(a), 0.0])
        pts = o + ranges[:, None] * d
        inside = np.zeros(len(ranges), bool)
        for P, g in prims:
            inside |= signed_distance(P, g, pts) < 0
        out.append(ranges[inside].min() if inside.any() else np.inf)
    return np.array(out)


def test_tiago_laser_height(tiago):
    set_pose(tiago)
    T = world(tiago, "base_laser_link")
    assert np.allclose(T[:3, 3], [0.202, 0, 0.0945])
    assert np.allclose(T[:3, :3], np.eye(3))


@pytest.mark.parametrize("pose", ["zero", "navigation"])
def test_tiago_laser_sees_220_degrees_unobstructed(tiago, tiago_toml, pose):
    set_pose(tiago, {} if pose == "zero" else navigation_cfg(tiago_toml))
    hits = laser_hits(tiago, np.linspace(-110, 110, 221))
    assert np.isinf(hits).all(), "robot geometry inside the laser's field of view"
    # the real PMB2 blocks the laser behind; so does the model (rear block)
    back = laser_hits(tiago, [180.0, 160.0, -160.0])
    assert np.isfinite(back).all() and back.max() < 0.45
    set_pose(tiago)


def test_tiago_navigation_keyframe_within_limits(tiago, tiago_toml):
    kf = navigation_cfg(tiago_toml)
    assert set(kf) == {f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)}
    for name, v in kf.items():
        lim = tiago.joint_map[name].limit
        assert lim.lower <= v <= lim.upper, name
        assert kf[name.replace("left", "right")] == v   # mirror values


@pytest.mark.parametrize("torso", [0.0, 0.35])
def test_tiago_tucked_arms_stay_inside_footprint(tiago, tiago_toml, torso):
    cfg = navigation_cfg(tiago_toml)
    cfg["torso_lift_joint"] = torso
    set_pose(tiago, cfg)
    column = collision_prims(tiago, "torso_fixed_link")
    torso_and_head = [p for n in ("torso_lift_link", "head_1_link", "head_2_link",
                                  "head_d435_link") for p in collision_prims(tiago, n)]
    for side, sign in (("left", 1), ("right", -1)):
        links = arm_links(tiago, side)
        assert f"gripper_{side}_link" in links and f"arm_{side}_7_link" in links
        for name in links:
            pts = world_points(tiago, name)
            r = np.hypot(pts[:, 0], pts[:, 1])
            assert r.max() <= 0.27 - 0.009, name            # ~1 cm margin
            assert pts[:, 2].min() > 0.31, name             # above the base top (0.30)
            assert (sign * pts[:, 1]).min() > 0, name       # arms never cross the mid plane
            for T, g in column:
                assert signed_distance(T, g, pts).min() > 0, name
            if name != f"arm_{side}_1_link":                # the shoulder sits in the torso
                for T, g in torso_and_head:
                    assert signed_distance(T, g, pts).min() > 0, name
    set_pose(tiago)


def chain_index(name: str) -> int:
    """Position along an arm; links joined by fixed joints share one index."""
    if "finger" in name:
        return 8
    if name.startswith("gripper_") or name.endswith("_tool_link"):
        return 7
    return int(name.split("_")[2])


def test_tiago_tucked_arm_links_clear_each_other(tiago, tiago_toml):
    set_pose(tiago, navigation_cfg(tiago_toml))
    for side in ("left", "right"):
        links = arm_links(tiago, side)
        for a in links:
            pts = world_points(tiago, a)
            for b in links:
                if a == b or abs(chain_index(a) - chain_index(b)) < 2 and not (
                        "finger" in a and "finger" in b):
                    continue
                for T, g in collision_prims(tiago, b):
                    assert signed_distance(T, g, pts).min() > 0.001, (a, b)
    set_pose(tiago)


def test_tiago_zero_pose_arms_reach_out_of_footprint(tiago):
    """Sanity check of the test above: the untucked arms do leave the footprint."""
    set_pose(tiago)
    pts = world_points(tiago, "gripper_left_link")
    assert np.hypot(pts[:, 0], pts[:, 1]).max() > 0.6


# ---------------------------------------------------------------------------------------
# TIAGo++: embodiment.toml and the generator
# ---------------------------------------------------------------------------------------
def test_tiago_embodiment_toml(tiago, tiago_toml):
    e = tiago_toml
    assert e["name"] == "tiago_dual"
    assert (TIAGO_DIR / e["urdf"]).is_file()
    assert e["radius"] == pytest.approx(0.27)
    assert e["height"] == pytest.approx(1.10)
    assert e["camera_mount"] in tiago.link_map
    assert tiago.joint_map[e["height_joint"]].type == "prismatic"
    assert tiago.joint_map[e["tilt_joint"]].type == "revolute"
    assert np.allclose(tiago.joint_map[e["tilt_joint"]].axis, [0, -1, 0])
    lidar = e["lidar"]
    assert lidar["link"] in tiago.link_map
    assert lidar["fov_deg"] == pytest.approx(220.0)
    assert lidar["rays"] == 111
    assert lidar["max_range"] == pytest.approx(10.0)
    assert lidar["min_range"] == pytest.approx(0.05)


def test_tiago_keyframe_matches_the_generators_tuck(tiago_toml):
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_urdf", TIAGO_DIR / "make_urdf.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    kf = navigation_cfg(tiago_toml)
    for i, v in gen.TUCK.items():
        assert kf[f"arm_left_{i}_joint"] == pytest.approx(v)


def test_tiago_urdf_is_what_the_generator_writes(tmp_path):
    out = tmp_path / "tiago_dual.urdf"
    subprocess.run([sys.executable, str(TIAGO_DIR / "make_urdf.py"), "-o", str(out)],
                   check=True, capture_output=True, text=True)
    assert out.read_text() == (TIAGO_DIR / "tiago_dual.urdf").read_text()


# ---------------------------------------------------------------------------------------
# Habitat agent
# ---------------------------------------------------------------------------------------
def test_habitat_agent_urdf(habitat):
    assert habitat.base_link == "base_footprint"
    set_pose(habitat)
    (T, g), = collision_prims(habitat, "base_link")
    assert g.cylinder.radius == pytest.approx(0.18)
    assert g.cylinder.length == pytest.approx(0.88)
    pts = world_points(habitat, "base_link")
    assert pts[:, 2].min() == pytest.approx(0.0)
    assert pts[:, 2].max() == pytest.approx(0.88)
    assert habitat.link_map["base_link"].inertial.mass == pytest.approx(30.0, abs=5.0)
    for link in habitat.link_map.values():
        if link.visuals or link.collisions:
            assert link.inertial is not None and np.linalg.eigvalsh(link.inertial.inertia).min() > 0
    cam = world(habitat, "camera_link")
    assert np.allclose(cam[:3, 3], [0, 0, 0.88])   # at the top of the cylinder by default
    assert np.allclose(cam[:3, :3], np.eye(3))
    j = habitat.joint_map["camera_tilt_joint"]
    assert j.type == "revolute" and np.allclose(j.axis, [0, -1, 0])
    assert j.limit.lower == pytest.approx(-math.pi / 2, abs=1e-4)
    assert j.limit.upper == pytest.approx(math.pi / 2, abs=1e-4)
    set_pose(habitat, {"camera_tilt_joint": 0.3})
    assert world(habitat, "camera_link")[2, 0] == pytest.approx(math.sin(0.3))
    set_pose(habitat)


def test_habitat_agent_embodiment_toml(habitat, habitat_toml):
    e = habitat_toml
    assert e["name"] == "habitat_agent"
    assert (HABITAT_DIR / e["urdf"]).is_file()
    assert e["radius"] == pytest.approx(0.18)
    assert e["height"] == pytest.approx(0.88)
    assert e["camera_mount"] == "camera_link" and "camera_link" in habitat.link_map
    assert e["tilt_joint"] == "camera_tilt_joint"
    if "height_joint" in e:   # optional virtual mast raising the camera from 0.88 m
        j = habitat.joint_map[e["height_joint"]]
        assert j.type == "prismatic" and np.allclose(j.axis, [0, 0, 1])
        assert j.limit.lower <= 0.0 <= j.limit.upper
    assert "lidar" not in e
    assert e["keyframes"]["navigation"] == {}
