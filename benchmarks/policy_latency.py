"""Per-step inference latency of rim, gru and episodic, and their peak memory.

    python benchmarks/policy_latency.py [--configs cpu-small paper] [--steps 500] [--threads 2]
                                        [--goal-cells]

Each (model, config) runs in a fresh subprocess: one episode of `--steps` inference steps at
batch 1 on random features (weights random: latency does not depend on them), timing every
model step; printed are the median ms over the 11 steps around steps 1, 100, 250 and 500, and
the process's peak resident memory above what the same process held before building the
model (CPU) or torch's peak allocated memory (CUDA). The GRU is the constant-cost baseline
measured in the same run; RIM's cost should stay flat while the episodic transformer, which
re-encodes its whole history every step, grows with t. `--goal-cells` adds, beside each
row, the same model with the goal cells in its token (rimbench.policies.cells: one more
Linear on 40 numbers a step).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

PROBES = (1, 100, 250, 500)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(kind: str, config: str, steps: int, threads: int, device: str, cells: bool = False) -> dict:
    import dataclasses

    import torch

    torch.set_num_threads(threads)
    from rimbench.policies.checkpoint import count_parameters
    from rimbench.policies.config import get_config
    from rimbench.policies.registry import make_model

    from rimbench.policies.cells import CELLS

    cfg = dataclasses.replace(get_config(config, max_steps=max(steps, 500)), goal_cells=cells)
    before = _rss_mb()
    model = make_model(kind, cfg).to(device).eval()
    state = model.initial_state(1)
    gen = torch.Generator().manual_seed(0)
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    with torch.no_grad():
        for t in range(steps):
            obs = {"rgb": torch.randn(1, cfg.rgb_dim, generator=gen).to(device),
                   "depth": torch.randn(1, cfg.depth_dim, generator=gen).to(device),
                   "gps": torch.randn(1, 2, generator=gen).to(device),
                   "compass": torch.randn(1, 1, generator=gen).to(device),
                   "prev_action": torch.tensor([t % cfg.num_actions], device=device),
                   "step": torch.tensor([t], device=device),
                   "objectgoal": torch.tensor([3], device=device)}
            if cells:
                obs["cells"] = torch.rand(1, cfg.num_categories, CELLS, generator=gen).to(device)
                obs["cell_depth"] = torch.rand(1, CELLS, generator=gen).to(device)
            if device == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            logits, state = model.step(obs, state)
            int(logits.argmax())             # the action is read back, as in a policy
            times.append((time.perf_counter() - t0) * 1000.0)
    at = {}
    for p in PROBES:
        if p <= steps:
            window = times[max(0, p - 6): p + 5]    # steps p-5 .. p+5 (1-based p): median of 11
            at[str(p)] = statistics.median(window)
    peak = (torch.cuda.max_memory_allocated() / 2 ** 20 if device == "cuda"
            else max(0.0, _rss_mb() - before))
    return {"kind": kind + (" + goal cells" if cells else ""), "config": config, "params_m": count_parameters(model) / 1e6,
            "ms_at": at, "mean_ms": statistics.fmean(times), "peak_mb": peak, "device": device,
            "threads": threads}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["cpu-small", "paper"])
    parser.add_argument("--kinds", nargs="+", default=["gru", "rim", "episodic"])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--goal-cells", action="store_true", help="also each model with goal cells")
    parser.add_argument("--one", nargs=2, metavar=("KIND", "CONFIG"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:   # the subprocess
        import rimbench  # noqa: F401
        print(json.dumps(measure(args.one[0], args.one[1], args.steps, args.threads, args.device,
                                 args.goal_cells)))
        return
    rows = []
    for config in args.configs:
        for kind in args.kinds:
            for cells in ((False, True) if args.goal_cells else (False,)):
                out = subprocess.run([sys.executable, __file__, "--one", kind, config, "--steps", str(args.steps),
                                      "--threads", str(args.threads), "--device", args.device]
                                     + (["--goal-cells"] if cells else []), capture_output=True, text=True)
                if out.returncode:
                    sys.exit(f"{kind} {config} failed:\n{out.stderr[-2000:]}")
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    import platform

    print(f"per-step model latency, batch 1, {args.device}, {args.threads} threads, {platform.processor() or platform.machine()}")
    header = "| model | config | params (M) | " + " | ".join(f"ms @ step {p}" for p in PROBES) + " | peak memory (MB) |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for r in rows:
        cells = " | ".join(f"{r['ms_at'].get(str(p), float('nan')):.2f}" for p in PROBES)
        print(f"| {r['kind']} | {r['config']} | {r['params_m']:.2f} | {cells} | {r['peak_mb']:.0f} |")
    for config in args.configs:
        by = {r["kind"]: r for r in rows if r["config"] == config}
        if "rim" in by and "episodic" in by:
            last = str(max(p for p in PROBES if p <= args.steps))
            print(f"{config}: episodic / rim at step {last}: "
                  f"{by['episodic']['ms_at'][last] / by['rim']['ms_at'][last]:.2f}x; mean over the episode "
                  f"{by['episodic']['mean_ms'] / by['rim']['mean_ms']:.2f}x")


if __name__ == "__main__":
    main()
