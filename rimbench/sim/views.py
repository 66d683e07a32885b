"""Pictures for people: robot and house sheets (camera RGB, coloured depth, a third-person
view, the top-down house map), and an evaluated episode's trajectory map and MP4 video."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, check_writable
from rimbench.robots.embodiment import Embodiment
from rimbench.scenes.floorplan import ROOM_TYPE_COLORS  # BGR
from rimbench.scenes.house import view_region
from rimbench.scenes.navigability import draw_topdown
from rimbench.sim.camera import CameraSpec
from rimbench.sim.render import Renderer
from rimbench.sim.world import World

PANEL_HEIGHT = 360
VIDEO_HEIGHT = 360
VIDEO_FPS = 10
# what writing an MP4 can raise: the caller goes on without video
VIDEO_ERRORS = (OSError, cv2.error)

# colours (RGB) of the trajectory figures
START_COLOUR, STOP_COLOUR, PATH_COLOUR = (220, 30, 30), (30, 170, 60), (30, 80, 220)
GOAL_COLOUR, VIEW_POINT_COLOUR = (230, 130, 0), (250, 190, 60)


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


class MapFrame:
    """A house map with the episode's goals, and a world -> pixel transform for overlays."""

    def __init__(self, house, nav, goals, px_per_cell: int = 3):
        self.p = px_per_cell
        self.grid = nav.grid
        self.image = house_map(house, nav, px_per_cell=px_per_cell)
        self.height = self.image.shape[0]
        rad = max(2, px_per_cell)
        for goal in goals:
            for vp in goal.view_points:
                cv2.circle(self.image, self.px(vp.position[:2]), max(1, rad // 2),
                           VIEW_POINT_COLOUR, -1, cv2.LINE_AA)
        objects = {o.instance_id: o for o in house.objects}
        for goal in goals:
            obj = objects.get(goal.object_id)
            if obj is not None and obj.footprint:
                poly = np.array([self.px(c) for c in obj.footprint], dtype=np.int32)
                cv2.polylines(self.image, [poly], True, GOAL_COLOUR, 2, cv2.LINE_AA)
            cv2.drawMarker(self.image, self.px(goal.position[:2]), GOAL_COLOUR,
                           cv2.MARKER_STAR, 6 * rad, 2)

    def px(self, xy) -> tuple[int, int]:
        """The pixel of a world (x, y)."""
        scale = self.p / self.grid.resolution
        u = (float(xy[0]) - self.grid.origin[0]) * scale
        v = self.height - (float(xy[1]) - self.grid.origin[1]) * scale
        return int(round(u)), int(round(v))

    def with_path(self, points, heading: float | None = None, finished: bool = True) -> np.ndarray:
        """The map with a path: a start dot and, at the end, a stop square (finished) or a
        dot (under way); with `heading`, an arrow the way the robot faces."""
        img = self.image.copy()
        pts = np.array([self.px(p) for p in points], dtype=np.int32)
        rad = max(4, 2 * self.p)
        if len(pts) >= 2:
            cv2.polylines(img, [pts], False, PATH_COLOUR, 2, cv2.LINE_AA)
        if len(pts):
            cv2.circle(img, tuple(int(v) for v in pts[0]), rad, START_COLOUR, -1, cv2.LINE_AA)
            end = tuple(int(v) for v in pts[-1])
            if finished:
                cv2.rectangle(img, (end[0] - rad, end[1] - rad), (end[0] + rad, end[1] + rad),
                              STOP_COLOUR, -1)
            else:
                cv2.circle(img, end, rad, PATH_COLOUR, -1, cv2.LINE_AA)
            if heading is not None:
                tip = (int(end[0] + 2.5 * rad * math.cos(heading)),
                       int(end[1] - 2.5 * rad * math.sin(heading)))
                cv2.arrowedLine(img, end, tip, PATH_COLOUR, 2, cv2.LINE_AA, tipLength=0.4)
        return img


def _caption(img: np.ndarray, lines: list[str]) -> np.ndarray:
    pad = 22 * len(lines) + 8
    out = np.full((img.shape[0] + pad, img.shape[1], 3), 255, dtype=np.uint8)
    out[pad:] = img
    for i, text in enumerate(lines):
        cv2.putText(out, text, (6, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return out


def trajectory_figure(house, nav, goals, record: dict) -> np.ndarray:
    """The RIM-paper style top-down figure of one finished episode (RGB uint8)."""
    trajectory = record["trajectory"]
    frame = MapFrame(house, nav, goals)
    img = frame.with_path(trajectory, finished=True)
    return _caption(img, [
        f"episode {record['episode_id']}  {record['scene_id']}  goal: {record['object_category']}",
        f"success {record['success']:.0f}  SPL {record['spl']:.3f}  DTG {record['distance_to_goal']:.2f} m  "
        f"steps {record['steps']:.0f}  (start red, stop green, goals orange)"])


class VideoRecorder:
    """Writes one episode's MP4 (camera RGB beside the map with the path so far)."""

    def __init__(self, path: Path, frame: MapFrame):
        self.path, self.map = path, frame
        self.tmp = path.with_name(f".{path.stem}.partial.mp4")
        self.writer = None
        self.size: tuple[int, int] | None = None

    def add(self, rgb: np.ndarray, points, heading: float, finished: bool = False) -> None:
        top = self.map.with_path(points, heading=heading, finished=finished)
        scale = VIDEO_HEIGHT / top.shape[0]
        top = cv2.resize(top, (max(1, round(top.shape[1] * scale)), VIDEO_HEIGHT),
                         interpolation=cv2.INTER_AREA)
        eye = cv2.resize(np.ascontiguousarray(rgb), (max(1, round(rgb.shape[1] * VIDEO_HEIGHT
                                                                  / rgb.shape[0])), VIDEO_HEIGHT),
                         interpolation=cv2.INTER_NEAREST)
        image = np.concatenate([eye, top], axis=1)
        if self.writer is None:
            w = image.shape[1] + image.shape[1] % 2
            self.size = (w, VIDEO_HEIGHT)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"),
                                          VIDEO_FPS, self.size)
            if not self.writer.isOpened():
                self.writer = None
                raise OSError(f"cv2.VideoWriter cannot write {self.tmp} with codec mp4v")
        if image.shape[1] != self.size[0]:
            image = np.pad(image, ((0, 0), (0, self.size[0] - image.shape[1]), (0, 0)))
        self.writer.write(np.ascontiguousarray(image[..., ::-1]))

    def finish(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
            if not self.tmp.is_file() or self.tmp.stat().st_size == 0:
                raise OSError(f"cv2.VideoWriter wrote nothing to {self.tmp}")
            os.replace(self.tmp, self.path)

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        try:
            self.tmp.unlink()
        except FileNotFoundError:
            pass
