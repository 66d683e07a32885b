"""ObjectNav env steps per second (random actions, RGB-D 160x120) next to raw rendering.

    python benchmarks/env_speed.py [--benchmark objectnav-tiago] [--steps 500]

One process, then two workers (gymnasium AsyncVectorEnv), then the poses of the
one-process run rendered again without the env: by rimbench's renderer (view-frustum
culling, metric depth) and by raw mjr_render + mjr_readPixels of every geom, all in the
same run. The env's overhead is measured against rimbench's renderer on the same frames.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time

import rimbench  # noqa: F401
import gymnasium as gym
import mujoco
import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmark", default="objectnav-tiago")
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()

    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.env import ObjectNavEnv
    from rimbench.tasks.episodes import generate_episode_set

    benchmark = get_benchmark(args.benchmark)
    path = benchmark.episode_file("val")
    if path is None or not path.is_file():   # fall back to a small fresh set
        path = tempfile.mktemp(suffix=".json.gz")
        generate_episode_set(benchmark, "val", seeds=[0], per_house=4, progress=False).save(path)
    rng = np.random.default_rng(0)
    actions = rng.choice([1, 1, 1, 2, 3], size=args.steps)   # mostly forward, never stop

    env = ObjectNavEnv(benchmark, "val", episodes=path)
    env.reset(options={"episode_index": 0})
    poses = []
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        poses.append(env.pose)
        if terminated or truncated:
            env.reset(options={"episode_index": 0})
    single = args.steps / (time.perf_counter() - start)

    renderer, world = env.renderer, env.world
    view = renderer.camera(world.camera_id)
    cam = env.camera
    rect = mujoco.MjrRect(0, 0, cam.width, cam.height)
    rgb = np.empty((cam.height, cam.width, 3), np.uint8)
    zbuf = np.empty((cam.height, cam.width), np.float32)
    start = time.perf_counter()
    for pose in poses:
        world.set_base_pose(*pose)
        renderer.render(world.data, world.camera_id, depth_range=cam.depth_range)
    rendered = args.steps / (time.perf_counter() - start)
    renderer.make_current()
    start = time.perf_counter()
    for pose in poses:
        world.set_base_pose(*pose)
        mujoco.mjv_updateScene(world.model, world.data, renderer._option, None, view,
                               mujoco.mjtCatBit.mjCAT_ALL, renderer._scene)
        mujoco.mjr_render(rect, renderer._scene, renderer._context)
        mujoco.mjr_readPixels(rgb, zbuf, rect, renderer._context)
    raw = args.steps / (time.perf_counter() - start)
    env.close()

    # "spawn": forked workers would inherit this process's GL context and hang.
    make = functools.partial(ObjectNavEnv, benchmark=benchmark.name, split="val",
                             episodes=str(path))
    vec = gym.vector.AsyncVectorEnv([make, make], context="spawn")
    vec.reset(seed=0)
    start = time.perf_counter()
    for action in actions[: args.steps // 2]:
        vec.step(np.array([action, action]))
    double = 2 * (args.steps // 2) / (time.perf_counter() - start)
    vec.close()

    print(f"{benchmark.name}, RGB-D {cam.width}x{cam.height}, {args.steps} steps")
    print(f"  raw render, every geom (no env)    {raw:7.1f} frames/s")
    print(f"  rimbench renderer (no env)         {rendered:7.1f} frames/s")
    print(f"  env, 1 process                    {single:7.1f} steps/s  (overhead {1 - single / rendered:.0%} of the renderer)")
    print(f"  env, 2 workers (AsyncVectorEnv)   {double:7.1f} steps/s")


if __name__ == "__main__":
    main()
