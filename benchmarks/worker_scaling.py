"""Evaluation steps per second for random, fbe, gru and rim at 1, 2 and 4 workers, in one run.

    python benchmarks/worker_scaling.py [--benchmark objectnav-habitat] [--episodes 8]
                                        [--workers 1,2,4] [--policies random,fbe,rim]

Each cell is one `evaluate()` of the split's first `--episodes` episodes (the same fixed set
for every cell) into a fresh folder. steps/s is the steady rate: the env steps of the
episodes that finish after the first one, over the time from the first finished episode to
the last (worker start-up, imports and the first scene loads excluded: on a loaded 2-core
machine they take tens of seconds and would decide a short run); the whole run's rate,
start-up included, is printed beside it.
random, fbe and gru run twice: "lockstep" (the policy in this process over an
AsyncVectorEnv, every slot stepped together) and "in workers" (a copy of the policy in each
worker, rimbench.tasks.runners.run_in_workers, as `run --policy-in-workers` does), through
subclasses here that only set `parallel_slots`, so the comparison does not depend on which
policies ship declaring it. rim runs lockstep (one batched forward in this process).

Printed with the numbers: the thread settings that decide how many cores one process uses
(Mesa llvmpipe's LP_NUM_THREADS, torch's and OpenCV's threads, OMP_NUM_THREADS) and the load
average before and after, since a shared machine's other jobs take cores from the workers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import rimbench  # noqa: F401  (the GL backend before mujoco)
from rimbench.policies.fbe import FBEPolicy
from rimbench.policies.learned import GRUPolicy
from rimbench.policies.random import RandomPolicy


class LockstepRandom(RandomPolicy):
    parallel_slots = False


class InWorkersRandom(RandomPolicy):
    parallel_slots = True


class LockstepFBE(FBEPolicy):
    parallel_slots = False


class InWorkersFBE(FBEPolicy):
    parallel_slots = True


class InWorkersGRU(GRUPolicy):
    parallel_slots = True


VARIANTS = {"random": [("lockstep", "LockstepRandom"), ("in workers", "InWorkersRandom")],
            "fbe": [("lockstep", "LockstepFBE"), ("in workers", "InWorkersFBE")],
            "rim": [("lockstep", "rim")], "gru": [("lockstep", "gru"), ("in workers", "InWorkersGRU")],
            "oracle": [("lockstep", "oracle")]}


def thread_settings() -> dict:
    import cv2
    import torch

    return {"LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "unset (llvmpipe: one per core)"),
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "unset"),
            "torch threads (this process)": torch.get_num_threads(),
            "cv2 threads": cv2.getNumThreads(), "cores": os.cpu_count(),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL")}


def measure(policy: str, benchmark: str, episodes: int, workers: int,
            root: Path) -> tuple[float, float]:
    """(steady steps/s, whole-run steps/s) of one evaluate() run."""
    from rimbench.tasks import runners
    from rimbench.tasks.evaluation import evaluate

    arrivals = []   # (time, steps) of each finished episode as the main process books it
    real_add = runners.FinishedEpisodes.add

    def add(self, record):
        arrivals.append((time.perf_counter(), len(record["actions"])))
        real_add(self, record)

    out = root / f"{policy.replace(':', '-')}-w{workers}"
    runners.FinishedEpisodes.add = add
    try:
        start = time.perf_counter()
        evaluate(policy, benchmark=benchmark, split="val", episodes=episodes, workers=workers,
                 out=out, plots=0, progress=False)
        seconds = time.perf_counter() - start
    finally:
        runners.FinishedEpisodes.add = real_add
    whole = sum(n for _, n in arrivals) / seconds
    if len(arrivals) < 2:
        return float("nan"), whole
    steady = sum(n for _, n in arrivals[1:]) / (arrivals[-1][0] - arrivals[0][0])
    return steady, whole


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmark", default="objectnav-habitat")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--workers", default="1,2,4")
    parser.add_argument("--policies", default="random,fbe,rim")
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    print(f"{args.benchmark} val, first {args.episodes} episodes; load average before "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for key, value in thread_settings().items():
        print(f"  {key}: {value}")
    print(f"\nsteady steps/s (whole run, start-up included)")
    print(f"{'policy':22s}" + "".join(f"{f'{w} worker(s)':>22s}" for w in counts) + "   2 vs 1")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.policies.split(","):
            for mode, target in VARIANTS[name]:
                path = target if target in VARIANTS else f"{__name__}:{target}"
                rates = {w: measure(path, args.benchmark, args.episodes, w, Path(tmp)) for w in counts}
                ratio = f"{rates[2][0] / rates[1][0]:.2f}x" if 1 in rates and 2 in rates else "-"
                print(f"{name + ' (' + mode + ')':22s}"
                      + "".join(f"{rates[w][0]:12.1f} ({rates[w][1]:6.1f})" for w in counts)
                      + f"   {ratio}", flush=True)
    print(f"\nload average after {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
