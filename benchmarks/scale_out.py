"""Evaluation episodes per hour on one process, `--workers 2`, and Ray with 2 CPUs, in one run.

    python benchmarks/scale_out.py [--benchmark objectnav-habitat] [--policy random]
                                   [--episodes 8] [--cpus 2] [--address ADDRESS]

Each row is one `evaluate()` of the split's first `--episodes` episodes into a fresh folder:
`--workers 1`, `--workers CPUS` (spawned workers on this machine), and `--backend ray` with
CPUS actors on a local Ray cluster of CPUS CPUs that this script starts (or, with --address,
the cluster there; the cluster's start is then not timed). Episodes/hour is given two ways:
the whole run (start-up, imports, the first scene loads and, on Ray, the actors' start
included) and the steady rate (the episodes that finish after the first, over the time from
the first finished episode to the last). The records of every row are checked equal, timing
aside. Printed with the numbers: the load average before and after, since a shared machine's
other jobs take the cores the workers need.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import rimbench  # noqa: F401  (the GL backend before mujoco)


def measure(policy: str, benchmark: str, episodes: int, root: Path, **options) -> dict:
    """Wall time, steady rate and the records (timing aside) of one evaluate() run."""
    from rimbench.tasks import runners
    from rimbench.tasks.evaluation import evaluate
    from rimbench.tasks.results import read_episode_results

    arrivals = []   # the time each finished episode is booked by this process
    real_add = runners.FinishedEpisodes.add

    def add(self, record):
        arrivals.append(time.perf_counter())
        real_add(self, record)

    runners.FinishedEpisodes.add = add
    try:
        start = time.perf_counter()
        evaluate(policy, benchmark=benchmark, split="val", episodes=episodes, out=root,
                 plots=0, progress=False, seed=0, **options)
        whole = time.perf_counter() - start
    finally:
        runners.FinishedEpisodes.add = real_add
    steady = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) * 3600 if len(arrivals) > 1 \
        else float("nan")
    records = {r["episode_id"]: {k: v for k, v in r.items() if k != "wall_time_s"}
               for r in read_episode_results(root / "episodes.jsonl")}
    return {"whole_s": whole, "per_hour": episodes / whole * 3600, "steady": steady,
            "records": records}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--benchmark", default="objectnav-habitat")
    parser.add_argument("--policy", default="random")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("--address", default=None, help="a running Ray cluster instead")
    args = parser.parse_args()

    import ray

    print(f"{args.policy} on {args.benchmark} val, {args.episodes} episodes, {os.cpu_count()} "
          f"cores, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}, "
          f"load {os.getloadavg()[0]:.2f}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rows.append(("1 process", measure(args.policy, args.benchmark, args.episodes,
                                          Path(tmp, "one"), workers=1)))
        rows.append((f"--workers {args.cpus}", measure(args.policy, args.benchmark, args.episodes,
                                                       Path(tmp, "workers"), workers=args.cpus)))
        start = time.perf_counter()
        if args.address:
            ray.init(address=args.address, log_to_driver=False)
        else:
            ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
        cluster_s = time.perf_counter() - start
        try:
            rows.append((f"ray, {args.cpus} CPUs", measure(args.policy, args.benchmark,
                                                          args.episodes, Path(tmp, "ray"),
                                                          backend="ray", workers=args.cpus)))
        finally:
            ray.shutdown()
    same = all(row["records"] == rows[0][1]["records"] for _, row in rows)
    print(f"| run | whole run (s) | episodes/hour, whole run | episodes/hour, steady |")
    print("| --- | --- | --- | --- |")
    for name, row in rows:
        print(f"| {name} | {row['whole_s']:.1f} | {row['per_hour']:.0f} | {row['steady']:.0f} |")
    print(f"ray cluster start (not in the ray row): {cluster_s:.1f} s; records equal across rows: "
          f"{same}; load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
