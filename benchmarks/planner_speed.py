"""Planning cost in real houses: the geodesic field and path that every episode's metrics and
the shortest-path expert use, and the FBE policy's step.

    python benchmarks/planner_speed.py [--benchmark objectnav-habitat] [--episodes 3] [--steps 200]

Per val episode: the goal field's build (ms) by fast marching ("auto", scikit-fmm) beside the
Dijkstra fallback on the same grid, one shortest path from the start, and FBE's act() (ms a
step, its own map update and frontier plan) beside the env's step in the same episode (the
render and physics a policy's step adds to). Medians over the episodes; one process, one core.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def _ms(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return 1000.0 * (time.perf_counter() - t0), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmark", default="objectnav-habitat")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()

    import numpy as np

    from rimbench.policies.base import PolicyContext, make_policy
    from rimbench.scenes.navigability import GeodesicField
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv(args.benchmark, "val", semantic=True)
    rows = {"field fmm": [], "field dijkstra": [], "path": [], "fbe act": [], "env step": []}
    for index in range(args.episodes):
        obs, _ = env.reset(options={"episode_index": index})
        targets = env.goal_field.targets
        start = np.asarray(env._position[:2], float)
        rows["field fmm"].append(_ms(lambda: GeodesicField(env.nav, targets))[0])
        rows["field dijkstra"].append(_ms(lambda: GeodesicField(env.nav, targets, method="dijkstra"))[0])
        rows["path"].append(_ms(lambda: env.goal_field.shortest_path(start))[0])
        policy = make_policy("fbe", PolicyContext.from_benchmark(args.benchmark))
        policy.reset(0, int(obs["objectgoal"][0]))
        acts, steps = [], []
        for _ in range(args.steps):
            ms, action = _ms(lambda: policy.act({k: v[None] for k, v in obs.items()}))
            acts.append(ms)
            ms, (obs, _, terminated, truncated, _) = _ms(lambda: env.step(int(action[0])))
            steps.append(ms)
            if terminated or truncated:
                break
        rows["fbe act"].append(statistics.median(acts))
        rows["env step"].append(statistics.median(steps))
    env.close()
    grid = env.nav.navigable.shape
    print(f"{args.benchmark} val, {args.episodes} episodes (last grid {grid[0]} x {grid[1]} cells); "
          f"medians, ms (fbe act and env step: per step)")
    for name, values in rows.items():
        print(f"  {name:15s} {statistics.median(values):8.1f}")


if __name__ == "__main__":
    main()
