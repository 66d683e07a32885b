"""RGB-D frames per second of the robot camera, next to raw MuJoCo rendering of the same model.

    python benchmarks/render_speed.py [--frames 300] [--camera tiago-d435-tilt20]

"raw" is the bare loop mjv_updateScene + mjr_render + mjr_readPixels(rgb, depth) with no
post-processing; "rimbench" adds what users get: row flip, metric depth and range clipping.
"mujoco.Renderer" renders RGB and depth as two passes, as the high-level API does.
"""

from __future__ import annotations

import argparse
import time

import rimbench  # noqa: F401  (GL backend first)
import rimbench.sim.render
import mujoco
import numpy as np

from rimbench.scenes.empty_room import empty_room
from rimbench.sim.camera import camera_preset
from rimbench.sim.render import Renderer
from rimbench.sim.world import World


def _rate(step, frames: int) -> float:
    for _ in range(10):
        step()
    start = time.perf_counter()
    for _ in range(frames):
        step()
    return frames / (time.perf_counter() - start)


def measure(preset: str, width: int, height: int, frames: int, scene=None) -> dict[str, float]:
    spec = camera_preset(preset).replace(width=width, height=height)
    world = World(spec, scene=scene if scene is not None else empty_room())
    model, data = world.model, world.data
    renderer = Renderer(model, width, height)

    # Raw MuJoCo on the renderer's own context, scene and buffers.
    scene_, context, option = renderer._scene, renderer._context, renderer._option
    view = renderer.camera(world.camera_id)
    rect = mujoco.MjrRect(0, 0, width, height)
    rgb = np.empty((height, width, 3), np.uint8)
    zbuf = np.empty((height, width), np.float32)

    def raw():
        mujoco.mjv_updateScene(model, data, option, None, view, mujoco.mjtCatBit.mjCAT_ALL, scene_)
        mujoco.mjr_render(rect, scene_, context)
        mujoco.mjr_readPixels(rgb, zbuf, rect, context)

    def ours():
        renderer.render(data, world.camera_id, depth_range=spec.depth_range)

    high_level = mujoco.Renderer(model, height, width)

    def two_pass():
        high_level.update_scene(data, camera=world.camera_id)
        high_level.disable_depth_rendering()
        high_level.render()
        high_level.enable_depth_rendering()
        high_level.render()

    # Interleave to share the machine's noise fairly; keep the best of three rounds.
    results = {"raw": 0.0, "rimbench": 0.0, "mujoco.Renderer": 0.0}
    for _ in range(3):
        for name, fn in (("raw", raw), ("rimbench", ours), ("mujoco.Renderer", two_pass)):
            if name == "mujoco.Renderer":
                rimbench.sim.render._current = None  # its context becomes current
            else:
                renderer.make_current()
            results[name] = max(results[name], _rate(fn, frames))
    high_level.close()
    renderer.close()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--camera", default="tiago-d435-tilt20")
    args = parser.parse_args()
    print(f"camera {args.camera}, empty room, MUJOCO_GL={rimbench.GL_BACKEND}")
    print(f"{'size':>9s} {'raw fps':>9s} {'rimbench fps':>13s} {'ratio':>6s} {'mujoco.Renderer rgb+depth':>26s}")
    for width, height in ((160, 120), (640, 480)):
        frames = args.frames if width <= 160 else max(30, args.frames // 5)
        r = measure(args.camera, width, height, frames)
        print(f"{width:>4d}x{height:<4d} {r['raw']:9.1f} {r['rimbench']:13.1f} "
              f"{r['rimbench'] / r['raw']:6.2f} {r['mujoco.Renderer']:26.1f}")


if __name__ == "__main__":
    main()
