"""The velocity base against the teleported one: speed, then the policies' gap on the same
episodes (docs/velocity-base.md).

    python benchmarks/velocity_base.py [--steps 200] [--episodes 20] [--policies fbe random]
                                       [--benchmarks objectnav-habitat objectnav-tiago]
                                       [--out DIR] [--json FILE]

Speed, in one run, on the first val episode of each benchmark (a generated house): the same
random action sequence (mostly move_forward, never stop) on the teleported base and on the
velocity base, then on the continuous env (ObjectNavContinuous-v0) at 10 Hz and 5 Hz,
holding each of those actions' velocity command for its nominal time. Reported: env steps
per second, and the real-time factor (simulated / wall seconds) of the whole step (render
included) and of the physics alone. A teleported step has no simulated time of its own; it
is given the time its action takes on the real robot at the velocity base's speeds (a move
1.25 s, a 30 deg turn 2.62 s), so every factor answers "how much faster than the robot".

Gap: each policy over the first `--episodes` val episodes of each benchmark with
`rimbench.tasks.evaluation.evaluate` (run seed 0), once per base, in separate results
folders under --out; success, SPL, SoftSPL, collisions and steps per base, the paired
difference (velocity - teleport) on the same episodes, and episodes per hour of each run.
`--episodes 0` skips it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import rimbench  # noqa: F401
import numpy as np

NOMINAL = {1: 0.25 / 0.2, 2: math.radians(30) / 0.2, 3: math.radians(30) / 0.2}
CONTINUOUS_HZ = (10.0, 5.0)   # the default control rate, and one whose RTF clears 20


def speed(benchmark_name: str, steps: int) -> dict:
    """Steps/s and real-time factors of one benchmark's first val episode, both bases."""
    from rimbench.tasks.env import ObjectNavEnv

    rng = np.random.default_rng(0)
    actions = [int(a) for a in rng.choice([1, 1, 1, 2, 3], size=steps)]
    out = {}
    for base in ("teleport", "velocity"):
        env = ObjectNavEnv(benchmark_name, "val", base=base)
        env.reset(options={"episode_index": 0})
        env.step(2)                      # warm up (first frame), then from the start again
        env.reset(options={"episode_index": 0})
        simulated = 0.0
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, info = env.step(action)
            simulated += info.get("sim_seconds", NOMINAL[action])
            if terminated or truncated:
                env.reset(options={"episode_index": 0})
        wall = time.perf_counter() - start
        out[base] = {"steps_per_s": steps / wall, "sim_seconds": simulated,
                     "rtf": simulated / wall, "collisions_last_episode": info["collisions"]}
        if base == "velocity":
            out[base].update(physics_only(env, actions))
        env.close()
    for hz in CONTINUOUS_HZ:
        out[f"continuous-{hz:g}hz"] = continuous_speed(benchmark_name, actions, hz)
    return out


def physics_only(env, actions) -> dict:
    """The same actions on the base model alone: no rendering, no measures."""
    from rimbench.tasks.actions import Action

    env.reset(options={"episode_index": 0})
    base, rules = env.base, env.benchmark
    simulated = 0.0
    start = time.perf_counter()
    for action in actions:
        if action == Action.MOVE_FORWARD:
            simulated += base.move(rules.forward_step).seconds
        else:
            sign = 1.0 if action == Action.TURN_LEFT else -1.0
            simulated += base.turn(sign * math.radians(rules.turn_angle_deg)).seconds
    wall = time.perf_counter() - start
    return {"physics_rtf": simulated / wall, "physics_steps_per_s": len(actions) / wall}


def continuous_speed(benchmark_name: str, actions: list[int], control_hz: float) -> dict:
    """The continuous env at a control rate (one rendered observation per period), driving
    the discrete actions' commands for their nominal time: the same kind of path, so that
    the frames cost what they cost on the discrete bases (rendering depends on the view)."""
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv(benchmark_name, "val", base="velocity", continuous=True,
                       base_options={"control_hz": control_hz})
    commands = []
    for action in actions:
        command = {1: (0.2, 0.0), 2: (0.0, 0.2), 3: (0.0, -0.2)}[action]
        commands += [np.array([*command, 0.0], np.float32)] * round(NOMINAL[action] * control_hz)
    env.reset(options={"episode_index": 0})
    env.step(np.zeros(3, np.float32))
    env.reset(options={"episode_index": 0})
    period = env.base_config.control_period
    start = time.perf_counter()
    for command in commands:
        _, _, terminated, truncated, _ = env.step(command)
        if terminated or truncated:
            env.reset(options={"episode_index": 0})
    wall = time.perf_counter() - start
    env.close()
    return {"steps_per_s": len(commands) / wall, "rtf": len(commands) * period / wall,
            "control_hz": 1 / period}


def gap(benchmark_name: str, policy: str, episodes: int, root: Path) -> dict:
    """The policy on both bases over the same episodes: means, paired differences, speed."""
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.evaluation import evaluate

    keys = ("success", "spl", "soft_spl", "collisions", "steps")
    rows, per_episode = {}, {}
    for base in ("teleport", "velocity"):
        bench = dataclasses.replace(get_benchmark(benchmark_name), base=base)
        out = root / f"{benchmark_name}-{policy}-{base}"
        start = time.perf_counter()
        evaluate(policy, bench, "val", episodes=episodes, seed=0, out=out, plots=0,
                 progress=False)
        wall = time.perf_counter() - start
        records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()
                   if line.strip()]
        per_episode[base] = {r["episode_id"]: r for r in records}
        rows[base] = {k: float(np.mean([r[k] for r in records])) for k in keys}
        rows[base]["episodes_per_hour"] = 3600 * len(records) / wall
    ids = sorted(set(per_episode["teleport"]) & set(per_episode["velocity"]))
    diff = {k: [per_episode["velocity"][i][k] - per_episode["teleport"][i][k] for i in ids]
            for k in keys}
    rows["velocity_minus_teleport"] = {k: float(np.mean(v)) for k, v in diff.items()}
    rows["paired_episodes"] = len(ids)
    return rows


def report(results: dict) -> str:
    lines = ["## Speed (first val episode; RTF = simulated s / wall s)", "",
             "| benchmark | base | steps/s | RTF (env step) | RTF (physics alone) |",
             "| --- | --- | --- | --- | --- |"]
    for name, s in results["speed"].items():
        for base in ("teleport", "velocity"):
            r = s[base]
            physics = f"{r['physics_rtf']:.0f}" if "physics_rtf" in r else "-"
            lines.append(f"| {name} | {base} | {r['steps_per_s']:.0f} | {r['rtf']:.0f} | {physics} |")
        for hz in CONTINUOUS_HZ:
            c = s[f"continuous-{hz:g}hz"]
            lines.append(f"| {name} | continuous ({hz:g} Hz) | {c['steps_per_s']:.0f} "
                         f"| {c['rtf']:.1f} | - |")
    if results["gap"]:
        lines += ["", "## Gap (same episodes, run seed 0)", "",
                  "| benchmark | policy | base | success | SPL | SoftSPL | collisions | steps "
                  "| episodes/h |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for (name, policy), g in results["gap"].items():
            for base in ("teleport", "velocity", "velocity_minus_teleport"):
                r = g[base]
                eph = f"{r['episodes_per_hour']:.0f}" if "episodes_per_hour" in r else "-"
                label = base if base != "velocity_minus_teleport" else f"gap (n={g['paired_episodes']})"
                lines.append(f"| {name} | {policy} | {label} | {r['success']:+.3f} | "
                             f"{r['spl']:+.3f} | {r['soft_spl']:+.3f} | {r['collisions']:+.1f} | "
                             f"{r['steps']:+.1f} | {eph} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="actions per speed measurement")
    parser.add_argument("--episodes", type=int, default=20, help="val episodes per gap run")
    parser.add_argument("--policies", nargs="+", default=["fbe", "random"])
    parser.add_argument("--benchmarks", nargs="+",
                        default=["objectnav-habitat", "objectnav-tiago"])
    parser.add_argument("--out", default=None, help="results folders (default: a temporary one)")
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()

    from rimbench.io import atomic_write_text

    results = {"speed": {}, "gap": {}}
    for name in args.benchmarks:
        results["speed"][name] = speed(name, args.steps)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="velocity-base-"))
    if args.episodes > 0:
        for name in args.benchmarks:
            for policy in args.policies:
                results["gap"][(name, policy)] = gap(name, policy, args.episodes, root)
    text = report(results)
    print(text)
    if args.json:
        plain = {"speed": results["speed"],
                 "gap": {f"{n}/{p}": g for (n, p), g in results["gap"].items()}}
        atomic_write_text(args.json, json.dumps(plain, indent=2) + "\n")


if __name__ == "__main__":
    main()
