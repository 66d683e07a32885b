"""Pictures for people: camera RGB, coloured depth and a third-person view side by side."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes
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
