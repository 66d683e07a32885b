#!/usr/bin/env python3
"""Do two episode-set files hold the same episodes? Record it if they do.

    python tools/episode_equivalence.py OLD NEW            # print what differs
    python tools/episode_equivalence.py OLD NEW --record   # and list them in
                                                           # tasks/episodes/equivalent.json

OLD and NEW are paths, or `REV:PATH` for a file as committed at a git revision. They are the
same episode set when the header (benchmark, split, version, categories), the scene ids,
every episode (start, rotation, category, distances, closest goal) and every goal object
are equal, goal positions agree within 1 mm, and at most one view point in 10,000 is added
or removed; scene content hashes and view-point IoUs (the fraction of 24 rays that reach
sampled surface points) may differ, and the entry records by how much. Runs made on OLD
then compare with runs made on NEW (rimbench.tasks.equivalence).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import subprocess
import sys
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rimbench.io import atomic_write_text  # noqa: E402
from rimbench.tasks.equivalence import FORMAT, equivalence_path  # noqa: E402

MAX_VIEW_POINT_CHANGE = 1e-4     # share of view points added or removed
MAX_GOAL_SHIFT = 1e-3            # m


def read(spec: str) -> tuple[bytes, str]:
    if ":" in spec and not Path(spec).exists():
        rev, path = spec.split(":", 1)
        data = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                              capture_output=True).stdout
        return data, path
    return Path(spec).read_bytes(), spec


def differences(old: dict, new: dict) -> tuple[list[str], dict]:
    """(reasons they are not the same set, counts of what differs anyway)."""
    problems = []
    for key in sorted((set(old) | set(new)) - {"scene_hashes", "episodes", "goals_by_category"}):
        if old.get(key) != new.get(key):
            problems.append(f"header field {key!r} differs")
    if sorted(old["scene_hashes"]) != sorted(new["scene_hashes"]):
        problems.append("other scenes")
    episodes = sum(a != b for a, b in zip(old["episodes"], new["episodes"]))
    if len(old["episodes"]) != len(new["episodes"]) or episodes:
        problems.append(f"{episodes} of {len(old['episodes'])} episodes differ")
    counts = {"scene_hashes_changed": sum(old["scene_hashes"][k] != new["scene_hashes"].get(k)
                                          for k in old["scene_hashes"]),
              "view_points": 0, "view_points_added": 0, "view_points_removed": 0,
              "view_point_ious_changed": 0, "largest_goal_shift_m": 0.0}
    goals_old, goals_new = old["goals_by_category"], new["goals_by_category"]
    if sorted(goals_old) != sorted(goals_new):
        problems.append("other (scene, category) goal lists")
    for key in goals_old:
        for a, b in zip(goals_old[key], goals_new.get(key, [])):
            if (a["object_id"], a["object_category"], a.get("room_id")) != \
                    (b["object_id"], b["object_category"], b.get("room_id")):
                problems.append(f"{key}: goal {a['object_id']} is another object")
            shift = max(abs(x - y) for x, y in zip(a["position"], b["position"]))
            counts["largest_goal_shift_m"] = max(counts["largest_goal_shift_m"], round(shift, 6))
            va = {tuple(v["agent_state"]["position"]): v for v in a["view_points"]}
            vb = {tuple(v["agent_state"]["position"]): v for v in b["view_points"]}
            counts["view_points"] += len(va)
            counts["view_points_added"] += len(vb.keys() - va.keys())
            counts["view_points_removed"] += len(va.keys() - vb.keys())
            counts["view_point_ious_changed"] += sum(va[p]["iou"] != vb[p]["iou"] for p in va.keys() & vb.keys())
        if len(goals_old[key]) != len(goals_new.get(key, [])):
            problems.append(f"{key}: another number of goals")
    changed = counts["view_points_added"] + counts["view_points_removed"]
    if changed > MAX_VIEW_POINT_CHANGE * max(counts["view_points"], 1):
        problems.append(f"{changed} of {counts['view_points']} view points added or removed")
    if counts["largest_goal_shift_m"] > MAX_GOAL_SHIFT:
        problems.append(f"a goal moved {counts['largest_goal_shift_m']} m")
    return problems, counts


def record(entry: dict) -> None:
    path = equivalence_path()
    doc = json.loads(path.read_text()) if path.is_file() else {"format": FORMAT, "sets": []}
    doc["sets"] = [e for e in doc["sets"] if e["was"] != entry["was"]] + [entry]
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("old")
    parser.add_argument("new")
    parser.add_argument("--record", action="store_true")
    parser.add_argument("--why", default="", help="one line: why the file was written again")
    args = parser.parse_args()
    try:
        (old_bytes, old_name), (new_bytes, new_name) = read(args.old), read(args.new)
        old, new = (json.loads(gzip.decompress(b)) for b in (old_bytes, new_bytes))
    except (OSError, ValueError, subprocess.CalledProcessError) as exc:
        print(f"episode_equivalence: cannot read {args.old} and {args.new} as gzipped episode "
              f"sets ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    problems, counts = differences(old, new)
    print(f"{old_name} -> {new_name}: {json.dumps(counts)}")
    if problems:
        print("not the same episode set: " + "; ".join(problems[:10]))
        return 1
    print("same episode set")
    if args.record:
        record({"file": new_name, "was": hashlib.sha256(old_bytes).hexdigest(),
                "now": hashlib.sha256(new_bytes).hexdigest(), "date": date.today().isoformat(),
                "why": args.why, "differences": counts})
        print(f"recorded in {equivalence_path()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
