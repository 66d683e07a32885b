"""Houses of a split: build time (cold and cached), size, memory and robot-camera frame rate.

    python benchmarks/house_speed.py [--split val] [--houses 20] [--frames 200]

Cold builds use an empty temporary cache (the shipped convex decompositions still apply,
as on a fresh machine); cached loads read the house folder back. Frame rates are RGB-D at
160x120 from the TIAGo++ camera (tiago-d435-tilt20) at navigable poses inside the house,
next to raw mjr_render + mjr_readPixels of the same model in the same run (raw draws every
geom; rimbench's renderer leaves out the geoms outside the camera's view frustum).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time

import rimbench  # noqa: F401
import mujoco
import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="val")
    parser.add_argument("--houses", type=int, default=20)
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    os.environ["RIMBENCH_CACHE"] = tempfile.mkdtemp(prefix="rimbench-bench-")

    import tracemalloc

    from rimbench.robots.embodiment import get_embodiment
    from rimbench.scenes.house import load_house
    from rimbench.scenes.splits import split_seeds
    from rimbench.sim.camera import camera_preset
    from rimbench.sim.render import Renderer
    from rimbench.sim.world import World

    seeds = list(split_seeds(args.split))[: args.houses]
    spec = camera_preset("tiago-d435-tilt20").replace(width=160, height=120)
    tiago = get_embodiment("tiago_dual")
    cold, cached, geoms, bodies, raw_fps, our_fps, memory = [], [], [], [], [], [], []
    for seed in seeds:
        start = time.perf_counter()
        house = load_house(seed)
        cold.append(time.perf_counter() - start)
        start = time.perf_counter()
        house = load_house(seed)
        cached.append(time.perf_counter() - start)
        tracemalloc.start()
        world = World(spec, embodiment=tiago, scene=house.mjcf_model())
        memory.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
        geoms.append(world.model.ngeom)
        bodies.append(world.model.nbody)
        nav = house.navmesh(tiago.radius, tiago.height)
        rng = np.random.default_rng(seed)
        poses = [(*xy, rng.uniform(-np.pi, np.pi)) for xy in nav.sample(rng, 16)]
        renderer = Renderer(world.model, spec.width, spec.height)
        view = renderer.camera(world.camera_id)
        rect = mujoco.MjrRect(0, 0, spec.width, spec.height)
        rgb = np.empty((spec.height, spec.width, 3), np.uint8)
        zbuf = np.empty((spec.height, spec.width), np.float32)

        def raw():
            mujoco.mjv_updateScene(world.model, world.data, renderer._option, None, view,
                                   mujoco.mjtCatBit.mjCAT_ALL, renderer._scene)
            mujoco.mjr_render(rect, renderer._scene, renderer._context)
            mujoco.mjr_readPixels(rgb, zbuf, rect, renderer._context)

        def ours():
            renderer.render(world.data, world.camera_id, depth_range=spec.depth_range)

        rates = {}
        for name, fn in (("raw", raw), ("ours", ours), ("raw2", raw), ("ours2", ours)):
            t0 = time.perf_counter()
            for i in range(args.frames):
                world.set_base_pose(*poses[i % len(poses)])
                fn()
            rates[name] = args.frames / (time.perf_counter() - t0)
        raw_fps.append(max(rates["raw"], rates["raw2"]))
        our_fps.append(max(rates["ours"], rates["ours2"]))
        renderer.close()
        print(f"house {seed:4d}: cold {cold[-1]:5.2f} s, cached {cached[-1]:5.2f} s, "
              f"{geoms[-1]} geoms, {bodies[-1]} bodies, {len(house.objects)} objects, "
              f"raw {raw_fps[-1]:6.1f} fps, rimbench {our_fps[-1]:6.1f} fps, "
              f"model {memory[-1]:.1f} MiB (Python-side)")

    def med(values):
        return statistics.median(values)

    print(f"\n{args.split} split, {len(seeds)} houses (medians; max in brackets):")
    print(f"  build per house: cold {med(cold):.2f} s [{max(cold):.2f}], cached {med(cached):.2f} s "
          f"[{max(cached):.2f}]")
    print(f"  geoms {med(geoms):.0f} [{max(geoms)}], bodies {med(bodies):.0f} [{max(bodies)}]")
    print(f"  RGB-D 160x120: raw MuJoCo {med(raw_fps):.0f} fps, rimbench {med(our_fps):.0f} fps "
          f"(ratio {med(our_fps) / med(raw_fps):.2f}; slowest house {min(our_fps):.0f} fps)")
    print(f"  memory per loaded house (Python-side while building the world) {med(memory):.1f} MiB; "
          f"process peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
