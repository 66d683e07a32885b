"""Soak test of resuming: kill -9 `rimbench run` at random moments until it finishes, then check
that no episode is lost, duplicated or damaged and that the records equal an uninterrupted run.

    python benchmarks/soak_resume.py --out /tmp/soak [--episodes 2000] [--policy random]
        [--reference 50] [--kill-min 5] [--kill-max 40] [--alternate-workers] [--seed 0]

Episodes: objectnav-habitat's shipped val-large split (1,600 episodes, houses 3000-3079)
followed, when more are asked for, by its val and test splits (300 each), written as one
episode file in --out (split "val-large"; ids prefixed by the split they come from, since
each split numbers its own from 0). Houses missing from the house cache are built first,
which takes minutes each.

One command (`rimbench run ... --out OUT/soak`) is started, killed with SIGKILL (its whole
process group, so workers die with it) after a random 5-40 s, and started again, until a
start runs to the end; with --alternate-workers every other start runs with --workers 2.
Then OUT/soak/episodes.jsonl must hold every episode exactly once on an undamaged line, and
--reference episodes spread evenly over the run, run once more in one uninterrupted start
with one worker into OUT/reference, must give records equal to the killed run's (all fields
but the wall time and the index in the file run). Prints the kills, the throughput and the
checks; exits 1 on any loss, duplicate, damaged line or mismatch.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))   # this checkout's rimbench, here and in the runs started

BENCHMARK, SPLIT = "objectnav-habitat", "val-large"
SOURCES = ("val-large", "val", "test")
MAX_STALLED = 20   # starts in a row that finish no episode: the kills come before any work


def shipped_episodes(count: int) -> tuple[list, dict, dict, dict]:
    """The first `count` episodes of SOURCES, ids prefixed by their split; and the goals,
    scene hashes and category ids they need."""
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.episodes import EpisodeSet

    bench = get_benchmark(BENCHMARK)
    episodes, goals, hashes = [], {}, {}
    for split in SOURCES:
        if len(episodes) >= count:
            break
        part = EpisodeSet.load(bench.episode_file(split))
        episodes += [dataclasses.replace(e, episode_id=f"{split}/{e.episode_id}")
                     for e in part.episodes]
        goals.update(part.goals_by_category)
        hashes.update(part.scene_hashes)
    if len(episodes) < count:
        sys.exit(f"--episodes {count}: {BENCHMARK} ships {len(episodes)} in {', '.join(SOURCES)}")
    return episodes[:count], goals, hashes, part.category_to_task_category_id


def save_episodes(path: Path, episodes: list, goals: dict, hashes: dict, category_ids: dict) -> None:
    """An episode file of `episodes` with only the goals and hashes they use (every start of
    the runner reads the whole file)."""
    from rimbench.tasks.episodes import EpisodeSet

    keys = {f"{e.scene_id}_{e.object_category}" for e in episodes}
    scenes = {e.scene_id for e in episodes}
    EpisodeSet(BENCHMARK, SPLIT, episodes, {k: v for k, v in goals.items() if k in keys},
               {k: v for k, v in hashes.items() if k in scenes}, category_ids).save(path)


def build_missing_houses(episodes: list) -> None:
    """Build the houses the cache lacks before the soak: a build takes minutes, longer than
    the runner lives between kills, so the runner would never get past it."""
    from rimbench.scenes.house import house_dir
    from rimbench.scenes.house import house_for_scene

    missing = sorted({e.scene_id for e in episodes
                      if not (house_dir(e.scene_id) / "house.json").is_file()})
    for number, scene_id in enumerate(missing, start=1):
        print(f"building {scene_id} ({number} of {len(missing)}, not in the house cache)",
              flush=True)
        house_for_scene(scene_id)


def command(args, episode_file: Path, out: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "rimbench.cli", "run", "--policy", args.policy,
            "--benchmark", BENCHMARK, "--split", SPLIT, "--episode-file", str(episode_file),
            "--workers", str(workers), "--seed", str(args.seed), "--plots", "0", "--out", str(out)]


def run_env() -> dict:
    path = os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": path}


def complete_lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.is_file() else 0


def start(cmd: list[str], log: Path, limit_s: float | None) -> tuple[int, float]:
    """Run cmd, SIGKILLed with its process group after limit_s; (return code, seconds)."""
    began = time.monotonic()
    with open(log, "ab") as log_file:
        proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, env=run_env(),
                                cwd=ROOT, start_new_session=True)
        try:
            proc.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:   # it ended in between
                pass
            proc.wait()
    return proc.returncode, time.monotonic() - began


def soak(args, episode_file: Path, out: Path, log: Path) -> dict:
    """Start, kill and restart the run until one start finishes; what happened."""
    rng = np.random.default_rng(args.seed)
    results = out / "episodes.jsonl"
    runs, kills, torn, with_two, stalled = 0, 0, 0, 0, 0
    began = time.monotonic()
    while True:
        workers = 2 if args.alternate_workers and runs % 2 else 1
        before = complete_lines(results)
        limit = float(rng.uniform(args.kill_min, args.kill_max))
        rc, seconds = start(command(args, episode_file, out, workers), log, limit)
        runs += 1
        with_two += workers == 2
        after = complete_lines(results)
        what = "finished" if rc == 0 else "killed" if rc == -signal.SIGKILL else f"exited {rc}"
        print(f"start {runs:3d}  workers {workers}  {what} after {seconds:5.1f} s  "
              f"episodes {before} -> {after}", flush=True)
        if rc == 0:
            return {"runs": runs, "kills": kills, "torn": torn, "with_two": with_two,
                    "seconds": time.monotonic() - began}
        if rc != -signal.SIGKILL:
            sys.exit(f"the run failed on its own (exit {rc}); see {log}")
        kills += 1
        # a kill during a write leaves a torn last line, which the next start must cut off
        data = results.read_bytes() if results.is_file() else b""
        if data and not data.endswith(b"\n"):
            torn += 1
        stalled = 0 if after > before else stalled + 1
        if stalled >= MAX_STALLED:
            sys.exit(f"{stalled} starts in a row finished no episode; raise --kill-min")


def read_lines(path: Path) -> tuple[list[dict], list[str]]:
    """The records of an episodes.jsonl and its damaged lines (not JSON, no id, no newline)."""
    records, damaged = [], []
    *lines, last = path.read_bytes().split(b"\n")
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except ValueError:
            record = None
        if isinstance(record, dict) and "episode_id" in record:
            records.append(record)
        else:
            damaged.append(f"line {number}")
    if last:
        damaged.append("an unterminated last line")
    return records, damaged


def comparable(record: dict) -> dict:
    """A record but its wall time and its episode_index (its place in the file it was run
    from: the reference sample has a file of its own)."""
    return {k: v for k, v in record.items() if k not in ("wall_time_s", "episode_index")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="a new folder for the runs")
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--policy", default="random", help="random or fbe (any rimbench run --policy)")
    parser.add_argument("--reference", type=int, default=50,
                        help="episodes to run again without kills and compare (0: none)")
    parser.add_argument("--kill-min", type=float, default=5.0, help="seconds")
    parser.add_argument("--kill-max", type=float, default=40.0, help="seconds")
    parser.add_argument("--alternate-workers", action="store_true",
                        help="every other start runs with --workers 2")
    parser.add_argument("--seed", type=int, default=0, help="of the kill times and of the runs")
    args = parser.parse_args()
    if not 0 < args.kill_min <= args.kill_max:
        parser.error("need 0 < --kill-min <= --kill-max")
    if not 0 <= args.reference <= args.episodes:
        parser.error("need 0 <= --reference <= --episodes")
    if args.out.exists() and any(args.out.iterdir()):
        parser.error(f"{args.out} is not empty; give a new --out")
    args.out.mkdir(parents=True, exist_ok=True)

    episodes, *needs = shipped_episodes(args.episodes)
    episode_file = args.out / "episodes.json.gz"
    save_episodes(episode_file, episodes, *needs)
    expected = [e.episode_id for e in episodes]
    build_missing_houses(episodes)
    soak_out, log = args.out / "soak", args.out / "runs.log"
    splits = sorted({i.split("/")[0] for i in expected}, key=SOURCES.index)
    print(f"soak: {args.episodes} episodes of {BENCHMARK} {'+'.join(splits)}, policy "
          f"{args.policy}, seed {args.seed}, kills after {args.kill_min:g}-{args.kill_max:g} s; "
          f"runner output in {log}", flush=True)
    stats = soak(args, episode_file, soak_out, log)

    problems = []
    records, damaged = read_lines(soak_out / "episodes.jsonl")
    counts = Counter(r["episode_id"] for r in records)
    missing = [i for i in expected if not counts[i]]
    duplicated = sorted(i for i, n in counts.items() if n > 1)
    unexpected = sorted(set(counts) - set(expected))
    for label, items in (("lost", missing), ("duplicated", duplicated),
                         ("not in the episode file", unexpected), ("damaged", damaged)):
        if items:
            problems.append(f"{len(items)} {label}: {', '.join(map(str, items[:10]))}")
    summary = json.loads((soak_out / "summary.json").read_text())
    if summary["episodes"] != args.episodes:
        problems.append(f"summary.json counts {summary['episodes']} episodes")

    reference_rate, differ = None, []
    if args.reference:
        # a sample spread over the whole run, so that it meets starts with either worker count
        picks = np.linspace(0, args.episodes - 1, args.reference).round().astype(int)
        reference_file, reference_out = args.out / "reference.json.gz", args.out / "reference"
        save_episodes(reference_file, [episodes[i] for i in picks], *needs)
        rc, seconds = start(command(args, reference_file, reference_out, 1), log, None)
        if rc != 0:
            sys.exit(f"the reference run failed (exit {rc}); see {log}")
        reference_rate = args.reference / seconds * 3600
        reference, _ = read_lines(reference_out / "episodes.jsonl")
        killed = {r["episode_id"]: r for r in records}
        differ = [r["episode_id"] for r in reference
                  if comparable(r) != comparable(killed.get(r["episode_id"], {}))]
        if len(reference) != args.reference or differ:
            problems.append(f"{len(differ)} of {len(reference)} reference records differ from "
                            f"the killed run's: {', '.join(differ[:10])}")

    rate = args.episodes / stats["seconds"] * 3600
    print(f"kills: {stats['kills']} in {stats['runs']} starts ({stats['with_two']} with "
          f"--workers 2); {stats['torn']} left a torn last line")
    print(f"throughput: {rate:.0f} episodes/hour with the kills and restarts "
          f"({stats['seconds']:.0f} s)" + (f"; the reference in one start: {reference_rate:.0f} "
                                             f"episodes/hour" if reference_rate else ""))
    print(f"episodes.jsonl: {len(records)} records, {len(counts)} episode ids of "
          f"{len(expected)}: {len(missing)} lost, {len(duplicated)} duplicated, "
          f"{len(damaged)} damaged lines")
    if args.reference:
        print(f"reference: {args.reference} episodes spread over the run, run again without "
              f"kills: records equal (all fields but wall_time_s, episode_index): "
              f"{'no' if differ else 'yes'}")
    print("FAILED: " + "; ".join(problems) if problems else "OK")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
