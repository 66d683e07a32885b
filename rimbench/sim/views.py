"""Pictures for people: camera RGB, coloured depth and a third-person view side by side."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, check_writable
from rimbench.robots.embodiment import Embodiment
from rimbench.sim.camera import CameraSpec
from rimbench.sim.render import Renderer
from rimbench.sim.world import World

PANEL_HEIGHT = 360


def colorize_depth(depth: np.ndarray, depth_range: tuple[float, float]) -> np.ndarray:
    """RGB image of a depth map: near = warm, far = cool, holes (0) black."""
    near, far = depth_range
    scaled = np.clip((depth - near) / (far - near), 0.0, 1.0)
    image = cv2.applyColorMap((255 * (1.0 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
    image[depth <= 0] = 0
    return image[..., ::-1]


def _panel(image: np.ndarray, label: str) -> np.ndarray:
    h, w = image.shape[:2]
    width = max(1, round(w * PANEL_HEIGHT / h))
    panel = cv2.resize(image, (width, PANEL_HEIGHT), interpolation=cv2.INTER_NEAREST)
    panel = np.ascontiguousarray(panel)
    cv2.putText(panel, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2,
                cv2.LINE_AA)
    return panel


def write_png(path: Path, rgb: np.ndarray) -> None:
    if path.suffix.lower() != ".png":
        raise RimbenchError(f"{path}: output must be a .png file")
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RimbenchError(f"{path}: could not encode PNG")
    atomic_write_bytes(path, encoded.tobytes())


def robot_view_sheet(embodiment: Embodiment, camera: CameraSpec, out: Path) -> str:
    """Render the robot's camera (RGB + depth) and a third-person view into one PNG."""
    check_writable(out, kind="file", what="image")
    world = World(camera.replace(robot=embodiment.name), embodiment=embodiment)
    eye = Renderer(world.model, camera.width, camera.height)
    frame = eye.render(world.data, world.camera_id, depth_range=camera.depth_range,
                       noise=camera.noise_model, rng=np.random.default_rng(0))
    outside = Renderer(world.model, 640, 480)
    third = outside.render(world.data, world.third_person_view(), depth=False).rgb
    sheet = np.concatenate([_panel(frame.rgb, f"{camera.name} RGB"),
                            _panel(colorize_depth(frame.depth, camera.depth_range), "depth"),
                            _panel(third, embodiment.name)], axis=1)
    write_png(out, sheet)
    position, _ = world.camera_pose()
    joints = ""
    if embodiment.height_joint:
        joints += f", {embodiment.height_joint} {world.joint(embodiment.height_joint):.3f} m"
    if embodiment.tilt_joint:
        joints += f", {embodiment.tilt_joint} {np.degrees(world.joint(embodiment.tilt_joint)):.1f} deg"
    return (f"wrote {out}: {embodiment.name} camera '{camera.name}' {camera.width}x{camera.height} "
            f"at {position[2]:.3f} m, tilt {world.camera_tilt_deg():.1f} deg{joints}")


def house_map(house, nav, trajectories=None, px_per_cell: int = 2) -> np.ndarray:
    """Top-down map: rooms tinted by type, labelled objects marked, navigable space light."""
    from rimbench.scenes.navigability import draw_topdown

    from rimbench.scenes.floorplan import ROOM_TYPE_COLORS  # BGR

    rooms = [(np.asarray(r.polygon), r.room_type.replace("_", " "),
              ROOM_TYPE_COLORS.get(r.room_type, (180, 180, 180))[::-1]) for r in house.rooms]
    objects = [(((np.asarray(o.bbox_min) + np.asarray(o.bbox_max)) / 2)[:2], o.category)
               for o in house.objects if o.category is not None]
    return draw_topdown(nav, rooms=rooms, objects=objects, trajectories=trajectories,
                        px_per_cell=px_per_cell)


def house_sheet(house, embodiment: Embodiment, camera: CameraSpec, out: Path, views: int = 3,
                seed: int = 0) -> str:
    """Write a PNG: the house's top-down map beside robot-camera views of a few objects."""
    check_writable(out, kind="file", what="image")
    from rimbench.scenes.house import view_region

    nav = house.navmesh(embodiment.radius, embodiment.height)
    world = World(camera.replace(robot=embodiment.name), embodiment=embodiment,
                  scene=house.mjcf_model())
    renderer = Renderer(world.model, camera.width, camera.height)
    rng = np.random.default_rng(seed)
    labelled = [o for o in house.objects if o.category is not None]
    chosen = [labelled[i] for i in rng.permutation(len(labelled))[:views]]
    geom_object = house.object_of_geom(world.model, attached=True)
    panels, poses = [], []
    for obj in chosen:
        cells = np.argwhere(view_region(nav, obj.footprint, radius=2.5))
        if not len(cells):
            continue
        centre = (np.asarray(obj.bbox_min[:2]) + np.asarray(obj.bbox_max[:2])) / 2
        points = nav.grid.cell_to_world((cells[:, 0], cells[:, 1]))
        # Of a few standpoints facing the object, keep the one that sees most of it.
        best, best_pixels = None, -1
        for point in points[rng.permutation(len(points))[:12]]:
            yaw = float(np.arctan2(*(centre - point)[::-1]))
            world.set_base_pose(float(point[0]), float(point[1]), yaw)
            seg = renderer.render(world.data, world.camera_id, depth=False,
                                  segmentation=True).segmentation
            pixels = int((geom_object[seg[seg >= 0]] == obj.instance_id).sum())
            if pixels > best_pixels:
                best, best_pixels = (point, yaw), pixels
        (x, y), yaw = best
        world.set_base_pose(float(x), float(y), yaw)
        frame = renderer.render(world.data, world.camera_id, depth=False)
        panels.append(_panel(frame.rgb, obj.category))
        poses.append({"points": np.array([[x, y], [x + 0.5 * np.cos(yaw), y + 0.5 * np.sin(yaw)]]),
                      "color": (200, 30, 30)})
    top = house_map(house, nav, trajectories=poses)
    height = PANEL_HEIGHT * max(1, len(panels))
    scale = height / top.shape[0]
    top = cv2.resize(top, (max(1, round(top.shape[1] * scale)), height), interpolation=cv2.INTER_AREA)
    columns = [top]
    if panels:
        columns.append(np.concatenate(panels, axis=0))
    write_png(out, np.concatenate(columns, axis=1))
    counts = {}
    for obj in labelled:
        counts[obj.category] = counts.get(obj.category, 0) + 1
    return (f"wrote {out}: {house.scene_id}, {len(house.rooms)} rooms, {len(labelled)} labelled "
            f"objects ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}), "
            f"navigable area {nav.area:.1f} m2 for {embodiment.name}")
