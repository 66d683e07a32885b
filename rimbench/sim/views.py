"""Pictures for people, all of them: robot and house sheets (camera RGB, coloured depth, a
third-person view, the top-down house map), an evaluated episode's trajectory map and MP4
video, and the floor-plan and furniture-placement debugging pictures."""

from __future__ import annotations

import hashlib
import math
import os
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, check_writable
from rimbench.robots.embodiment import Embodiment
from rimbench.scenes.floorplan import FloorPlan
from rimbench.scenes.house import view_region
from rimbench.scenes.navigability import NavigationMesh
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


def video_codec() -> str:
    """The codec episode videos are written with: "h264" where imageio-ffmpeg (the `video`
    extra, whose wheel bundles an ffmpeg with libx264) is installed, which every browser
    plays; otherwise OpenCV's "mp4v" (MPEG-4 part 2: desktop players only)."""
    try:
        import imageio_ffmpeg  # noqa: F401  (optional dependency)
    except ImportError:
        return "mp4v"
    return "h264"


class _H264Sink:
    """Frames (RGB, H x W x 3 uint8) piped to the bundled ffmpeg's libx264."""

    def __init__(self, path: Path, size: tuple[int, int]):
        import imageio_ffmpeg
        # yuv420p + faststart: what browsers' decoders take and start playing before the end
        self.gen = imageio_ffmpeg.write_frames(
            str(path), size, fps=VIDEO_FPS, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])
        self._call(self.gen.send, None)

    @staticmethod
    def _call(fn, *args):
        try:
            return fn(*args)
        except (RuntimeError, StopIteration) as exc:   # ffmpeg died: the caller goes on without video
            raise OSError(f"ffmpeg (libx264) failed: {exc}") from exc

    def write(self, rgb: np.ndarray) -> None:
        self._call(self.gen.send, np.ascontiguousarray(rgb))

    def release(self) -> None:
        self._call(self.gen.close)


class _OpenCVSink:
    """Frames (RGB) to OpenCV's MPEG-4 part 2 writer, where imageio-ffmpeg is not installed."""

    def __init__(self, path: Path, size: tuple[int, int]):
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, size)
        if not self.writer.isOpened():
            raise OSError(f"cv2.VideoWriter cannot write {path} with codec mp4v")

    def write(self, rgb: np.ndarray) -> None:
        self.writer.write(np.ascontiguousarray(rgb[..., ::-1]))

    def release(self) -> None:
        self.writer.release()


class VideoRecorder:
    """Writes one episode's MP4 (camera RGB beside the map with the path so far), H.264 where
    `video_codec()` says so; the file appears only when the episode's video is complete."""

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
            w = image.shape[1] + image.shape[1] % 2   # yuv420p needs even sides
            self.size = (w, VIDEO_HEIGHT)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sink = _H264Sink if video_codec() == "h264" else _OpenCVSink
            self.writer = sink(self.tmp, self.size)
        if image.shape[1] != self.size[0]:
            image = np.pad(image, ((0, 0), (0, self.size[0] - image.shape[1]), (0, 0)))
        self.writer.write(image)

    def finish(self) -> None:
        if self.writer is not None:
            writer, self.writer = self.writer, None
            writer.release()
            if not self.tmp.is_file() or self.tmp.stat().st_size == 0:
                raise OSError(f"the video writer wrote nothing to {self.tmp}")
            os.replace(self.tmp, self.path)

    def abort(self) -> None:
        if self.writer is not None:
            writer, self.writer = self.writer, None
            try:
                writer.release()
            except OSError:
                pass
        try:
            self.tmp.unlink()
        except FileNotFoundError:
            pass


# ----------------------------------------------------------------------------- the house map
_C_NAV = (236, 236, 228)
_C_OCC = (45, 45, 50)
_C_GREY = (165, 165, 165)
_PALETTE = [
    (230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 200, 200), (240, 50, 230), (160, 120, 40), (0, 128, 128), (128, 0, 0),
]


def draw_topdown(
    nav: NavigationMesh,
    path: str | None = None,
    rooms: Sequence[tuple[Any, str, tuple[int, int, int]]] | None = None,
    objects: Sequence[tuple[Any, str]] | None = None,
    trajectories: Sequence[dict] | None = None,
    px_per_cell: int = 2,
) -> np.ndarray:
    """RGB uint8 top-down map, +x right and +y up.

    Navigable cells light, occupied cells dark, free-but-not-navigable cells (the
    inflation margin, regions outside nav's component) grey. rooms: (polygon (k, 2) world
    points, label, rgb) drawn as tinted areas with their label; objects: (xy, label)
    markers; trajectories: dicts {points: (k, 2), color: rgb (optional), label (optional)}
    drawn as polylines with a circle at the start and a square at the end. Writes a PNG
    when path is given.
    """
    canvas = _TopDownCanvas(nav, int(max(1, px_per_cell)))
    if rooms:
        canvas.tint_rooms(rooms)
    if trajectories:
        for i, trajectory in enumerate(trajectories):
            canvas.trajectory(trajectory, _PALETTE[i % len(_PALETTE)])
    if objects:
        for i, (xy, label) in enumerate(objects):
            canvas.marker(xy, label, _PALETTE[i % len(_PALETTE)])
    if rooms:   # labels last, over everything
        for poly, label, rgb in rooms:
            if label:
                c = np.asarray(poly, dtype=float).reshape(-1, 2).mean(axis=0)
                canvas.text(str(label), tuple(int(v) for v in canvas.px(c)[0]), tuple(int(v * 0.5) for v in rgb))
    img = canvas.img
    if path is not None:
        if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise RimbenchError(f"could not write the top-down map to {path}")
    return img


class _TopDownCanvas:
    """The navigability image of draw_topdown (rows flipped so +y is up) and its pen."""

    def __init__(self, nav: NavigationMesh, px_per_cell: int):
        g = nav.grid
        self.nav, self.grid, self.px_per_cell = nav, g, px_per_cell
        ny, nx = g.shape
        base = np.empty((ny, nx, 3), dtype=np.uint8)
        base[:] = _C_GREY
        base[nav.navigable] = _C_NAV
        base[g.occupied] = _C_OCC
        self.img = np.ascontiguousarray(np.repeat(np.repeat(base[::-1], px_per_cell, axis=0), px_per_cell, axis=1))
        self.H, self.W = self.img.shape[:2]
        self.scale = px_per_cell / g.resolution
        self.font_scale = float(np.clip(min(self.H, self.W) / 900.0, 0.35, 0.8))
        self.thickness = max(1, int(round(self.font_scale * 2)))

    def px(self, xy: Any) -> np.ndarray:
        """World (x, y) points -> (k, 2) int pixel (u, v)."""
        a = np.asarray(xy, dtype=float).reshape(-1, 2)
        u = (a[:, 0] - self.grid.origin[0]) * self.scale
        v = self.H - (a[:, 1] - self.grid.origin[1]) * self.scale
        return np.round(np.stack([u, v], -1)).astype(np.int32)

    def text(self, s: str, org: tuple[int, int], color=(20, 20, 20)) -> None:
        """s centred on org, kept inside the image, on a white halo."""
        fs, th = self.font_scale, self.thickness
        (tw, tht), _ = cv2.getTextSize(s, cv2.FONT_HERSHEY_SIMPLEX, fs, th)
        x = int(np.clip(org[0] - tw // 2, 0, max(self.W - tw, 0)))
        y = int(np.clip(org[1] + tht // 2, tht, self.H - 1))
        cv2.putText(self.img, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), th + 2, cv2.LINE_AA)
        cv2.putText(self.img, s, (x, y), cv2.FONT_HERSHEY_SIMPLEX, fs, color, th, cv2.LINE_AA)

    def tint_rooms(self, rooms) -> None:
        """Tint the navigable floor of each room (walls and margins stay), then outline it."""
        p = self.px_per_cell
        overlay = self.img.copy()
        for poly, _label, rgb in rooms:
            cv2.fillPoly(overlay, [self.px(poly)], tuple(int(v) for v in rgb))
        tint = cv2.addWeighted(overlay, 0.35, self.img, 0.65, 0)
        nav_px = np.repeat(np.repeat(self.nav.navigable[::-1], p, axis=0), p, axis=1)
        self.img[nav_px] = tint[nav_px]
        for poly, _label, rgb in rooms:
            cv2.polylines(self.img, [self.px(poly)], True, tuple(int(v * 0.6) for v in rgb), 1, cv2.LINE_AA)

    def trajectory(self, trajectory: dict, default_color) -> None:
        """A polyline with a circle at the start, a square at the end and its label."""
        th = self.thickness
        pts = self.px(trajectory["points"])
        col = tuple(int(v) for v in trajectory.get("color", default_color))
        if len(pts) >= 2:
            cv2.polylines(self.img, [pts], False, col, max(2, th), cv2.LINE_AA)
        if len(pts):
            rad = max(4, 2 * th + 2)
            cv2.circle(self.img, tuple(int(v) for v in pts[0]), rad, col, -1, cv2.LINE_AA)
            e = pts[-1]
            cv2.rectangle(self.img, (int(e[0]) - rad, int(e[1]) - rad), (int(e[0]) + rad, int(e[1]) + rad), col, -1)
            if trajectory.get("label"):
                self.text(str(trajectory["label"]), (int(pts[0][0]), int(pts[0][1]) - 3 * rad), col)

    def marker(self, xy, label: str, col) -> None:
        """A tilted cross (black halo) with its label above."""
        th = self.thickness
        q = self.px(xy)[0]
        rad = max(3, 2 * th + 1)
        cv2.drawMarker(self.img, (int(q[0]), int(q[1])), (0, 0, 0), cv2.MARKER_TILTED_CROSS, 3 * rad, th + 2)
        cv2.drawMarker(self.img, (int(q[0]), int(q[1])), col, cv2.MARKER_TILTED_CROSS, 3 * rad, th)
        if label:
            self.text(str(label), (int(q[0]), int(q[1]) - 3 * rad), col)


# ----------------------------------------------------------------------------- plan debugging pictures
ROOM_TYPE_COLORS = {  # BGR
    "living_room": (150, 200, 240), "kitchen": (140, 230, 200), "dining_room": (190, 220, 150),
    "bedroom": (230, 190, 170), "bathroom": (240, 230, 140), "office": (200, 170, 220),
    "gym": (170, 170, 170), "corridor": (215, 215, 215),
}


def draw_structure(img: np.ndarray, plan: FloorPlan, px) -> None:
    """Draw walls (black; lintels skipped), openings (doors orange, open green) and door
    leaves (brown) into a BGR image; px(x, y) maps world metres to pixel coordinates."""
    for w in plan.walls:
        if w.center[2] - w.half_size[2] > 0.5:  # lintels
            continue
        cx, cy, _ = w.center
        hx, hy, _ = w.half_size
        cv2.rectangle(img, px(cx - hx, cy + hy), px(cx + hx, cy - hy), (0, 0, 0), -1)
    for o in plan.openings:
        (ax, ay), (bx, by) = o.clear_rect(o.width, plan.wall_thickness)
        col = (0, 140, 255) if o.kind == "door" else (0, 180, 0)
        cv2.rectangle(img, px(ax, by), px(bx, ay), col, -1)
        if o.leaf_center is not None:
            (lx, ly, _), (hx, hy, _) = o.leaf_center, o.leaf_half_size
            cv2.rectangle(img, px(lx - hx, ly + hy), px(lx + hx, ly - hy), (30, 60, 120), -1)


def plan_canvas(plan: FloorPlan, px_per_m: int):
    """A white BGR image over the plan's bounds (0.5 m margin) and px(x, y) -> pixel."""
    (x0, y0), (x1, y1) = plan.bounds()
    pad = 0.5
    W = int(math.ceil((x1 - x0 + 2 * pad) * px_per_m))
    Hh = int(math.ceil((y1 - y0 + 2 * pad) * px_per_m))
    img = np.full((Hh, W, 3), 255, np.uint8)

    def px(x, y):
        return (int(round((x - x0 + pad) * px_per_m)), int(round((y1 + pad - y) * px_per_m)))
    return img, px


def draw_floorplan(plan: FloorPlan, path, px_per_m: int = 40) -> None:
    """Write a PNG: rooms coloured by type, walls black, doors orange (leaf brown), open
    connections green, lights yellow dots, room labels."""
    img, px = plan_canvas(plan, px_per_m)

    for r in plan.rooms:
        pts = np.array([px(x, y) for x, y in r.polygon], np.int32)
        cv2.fillPoly(img, [pts], ROOM_TYPE_COLORS.get(r.room_type, (200, 200, 200)))
    draw_structure(img, plan, px)
    for li in plan.lights:
        cv2.circle(img, px(li.position[0], li.position[1]), max(2, px_per_m // 10), (0, 220, 255), -1)
    for r in plan.rooms:
        rect = max(r.rects, key=lambda q: (q[2] - q[0]) * (q[3] - q[1]))
        cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
        label = f"{r.room_id}:{r.room_type.replace('_room', '')} {r.area:.0f}m2"
        scale = px_per_m / 100.0
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        p = px(cx, cy)
        cv2.putText(img, label, (p[0] - tw // 2, p[1] + th // 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (40, 40, 40), 1,
                    cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def _kind_color(kind: str) -> tuple[int, int, int]:
    h = hashlib.sha256(kind.encode()).digest()
    return (40 + h[0] % 170, 40 + h[1] % 170, 40 + h[2] % 170)


def draw_placement(plan: FloorPlan, objects, path, px_per_m: int = 60) -> None:
    """Write a PNG: rooms (light tint by type), walls black, doors orange with brown leaves,
    open connections green, door clearance zones hatched grey, floor footprints filled with a
    colour per kind (darker outline, a line from the centre to the front), on-wall objects as
    thick bars, on-top objects outlined, labels with kind and instance id."""
    img, px = plan_canvas(plan, px_per_m)

    def poly(pts):
        return np.array([px(float(a), float(b)) for a, b in pts], np.int32)

    for r in plan.rooms:
        c = ROOM_TYPE_COLORS.get(r.room_type, (200, 200, 200))
        c = tuple(int(255 - (255 - v) * 0.45) for v in c)
        cv2.fillPoly(img, [poly(r.polygon)], c)
    for (zx0, zy0), (zx1, zy1) in plan.door_clearance_zones():
        cv2.rectangle(img, px(zx0, zy1), px(zx1, zy0), (215, 215, 215), 1)
    draw_structure(img, plan, px)
    objs = list(objects)
    order = sorted(objs, key=lambda o: (0 if (o.support is None and o.position[2] == 0.0) else 1))
    scale = px_per_m / 160.0
    for o in order:
        q = poly(o.footprint)
        col = _kind_color(o.kind)
        anchor = None if o.support is not None else ("on_wall" if o.position[2] > 0 else "floor")
        if o.support is not None:
            cv2.polylines(img, [q], True, (0, 0, 200), 2, cv2.LINE_AA)
        elif anchor == "on_wall":
            cv2.fillPoly(img, [q], (0, 0, 0))
            cv2.polylines(img, [q], True, col, 4, cv2.LINE_AA)
        else:
            cv2.fillPoly(img, [q], col)
            cv2.polylines(img, [q], True, tuple(int(v * 0.5) for v in col), 1, cv2.LINE_AA)
            c = np.mean(np.array(o.footprint), axis=0)
            f = c + 0.25 * np.array([math.cos(o.yaw), math.sin(o.yaw)])
            cv2.line(img, px(*c), px(*f), (255, 255, 255), 2, cv2.LINE_AA)
    for o in order:
        c = np.mean(np.array(o.footprint), axis=0)
        label = f"{o.kind.replace('_', ' ')[:10]}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        p = px(*c)
        cv2.putText(img, label, (p[0] - tw // 2, p[1] + th // 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 1,
                    cv2.LINE_AA)
    for r in plan.rooms:
        rect = max(r.rects, key=lambda q: (q[2] - q[0]) * (q[3] - q[1]))
        label = f"{r.room_id}:{r.room_type.replace('_room', '')}"
        p = px(rect[0] + 0.15, rect[3] - 0.3)
        cv2.putText(img, label, p, cv2.FONT_HERSHEY_SIMPLEX, px_per_m / 110.0, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


# ----------------------------------------------------------------------------- bar charts
BAR_COLOURS = ((30, 80, 220), (230, 130, 0), (30, 170, 60), (150, 60, 170))   # RGB, per metric


def metric_bar_chart(title: str, groups, metrics) -> np.ndarray:
    """An RGB bar chart of a few metrics (percent) per group, with CIs as whiskers and
    reference numbers as black ticks. groups: (name, subtitle, stats {key: {mean, ci_low,
    ci_high}}, reference {key: value}) each; metrics: (key, label) pairs, at most four."""
    group, bar, left, top, height = 150, 34, 60, 50, 300
    img = np.full((top + height + 80, max(left + group * len(groups) + 20, 420), 3), 255, np.uint8)
    ceiling = max(10.0, *(st[k]["ci_high"] for _, _, st, _ in groups for k, _ in metrics),
                  *(ref.get(k, 0.0) for _, _, _, ref in groups for k, _ in metrics))
    ceiling = 10.0 * math.ceil(ceiling / 10.0)

    def y(value: float) -> int:
        return int(round(top + height - value / ceiling * height))

    font = cv2.FONT_HERSHEY_SIMPLEX
    for tick in np.arange(0.0, ceiling + 1e-9, ceiling / 5):
        cv2.line(img, (left, y(tick)), (img.shape[1] - 10, y(tick)), (225, 225, 225), 1)
        cv2.putText(img, f"{tick:g}", (8, y(tick) + 4), font, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    for i, (name, subtitle, stats, reference) in enumerate(groups):
        x0 = left + i * group + 15
        for j, (key, _) in enumerate(metrics):
            stat, x = stats[key], x0 + j * (bar + 4)
            cv2.rectangle(img, (x, y(stat["mean"])), (x + bar, y(0.0)), BAR_COLOURS[j], -1)
            mid = x + bar // 2
            cv2.line(img, (mid, y(stat["ci_low"])), (mid, y(stat["ci_high"])), (20, 20, 20), 1)
            if key in reference:
                ref = y(reference[key])
                cv2.line(img, (x - 3, ref), (x + bar + 3, ref), (0, 0, 0), 2)
        cv2.putText(img, name[:22], (x0 - 10, top + height + 18), font, 0.38, (20, 20, 20), 1,
                    cv2.LINE_AA)
        # the subtitle is what tells the groups apart (a camera's tilt comes last): wrapped, not cut
        for k, line in enumerate(textwrap.wrap(subtitle, 24)[:3]):
            cv2.putText(img, line, (x0 - 10, top + height + 34 + 14 * k), font, 0.32, (90, 90, 90), 1,
                        cv2.LINE_AA)
    cv2.putText(img, title, (8, 20), font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    for j, (_, label) in enumerate(metrics):
        x = left + j * 90
        cv2.rectangle(img, (x, 30), (x + 12, 42), BAR_COLOURS[j], -1)
        cv2.putText(img, label, (x + 16, 41), font, 0.4, (20, 20, 20), 1, cv2.LINE_AA)
    return img
