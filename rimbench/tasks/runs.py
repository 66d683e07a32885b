"""A run's identity (run.json) and the lock on its folder.

run.json is written before the first episode and says what was run. Re-running into a
folder resumes it only if the identity matches; anything else is refused with a one-line
RimbenchError, so results of two different runs never mix in one episodes.jsonl. The camera
is recorded with every field (CameraSpec.to_dict); a run.json without one (from before
cameras were recorded) is read as its benchmark's camera of that time (recorded_camera).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import rimbench
from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, file_sha256
from rimbench.resources import recorded_path
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.benchmark import Benchmark, recorded_camera
from rimbench.tasks.episodes import EpisodeSet
from rimbench.tasks.equivalence import same_recorded
from rimbench.tasks.results import (EPISODES_FILE, RUN_FILE, jsonable, read_json, safe_name,
                                    timestamp)

try:
    import fcntl
except ImportError:   # pragma: no cover (not POSIX): runs go unlocked
    fcntl = None

# run.json fields that must match for a directory to be resumed (in the order checked)
IDENTITY_FIELDS = ("benchmark", "split", "episode_set_version", "episode_set_hash", "task",
                   "policy_spec", "oracle_stop", "policy_kwargs", "camera", "seed", "shard")


def default_out(benchmark: Benchmark, split: str, policy: str, seed: int) -> Path:
    """results/BENCHMARK-SPLIT-POLICY-sSEED, POLICY shortened from a module:Class or a path."""
    if ":" in policy and not Path(policy).exists():
        name = safe_name(policy.rsplit(":", 1)[-1])
    else:
        name = safe_name(Path(policy).stem if "/" in policy or Path(policy).suffix else policy)
    return Path("results", f"{benchmark.name}-{split}-{name}-s{seed}")


def new_run_info(benchmark: Benchmark, split: str, episode_set: EpisodeSet, episode_path: Path,
                 policy: str, policy_kwargs: dict, camera: CameraSpec, seed: int,
                 oracle_stop: bool, shard: dict | None = None) -> dict:
    """run.json's content before the policy is built (record_policy adds its name, weights).
    `shard`: {"index": i, "count": n, "episodes": N} of a `--shard i/n` run, shard i of the
    N episodes selected (rimbench.tasks.distributed.shard_items)."""
    info = {"benchmark": benchmark.name, "benchmark_file": recorded_path(benchmark.path),
            "task": {"robot": benchmark.robot, "forward_step": benchmark.forward_step,
                     "turn_angle_deg": benchmark.turn_angle_deg,
                     "tilt_angle_deg": benchmark.tilt_angle_deg,
                     "max_steps": benchmark.max_steps,
                     "success_distance": benchmark.success_distance},
            "split": split, "episode_set_version": episode_set.version,
            "episode_set_hash": file_sha256(episode_path), "episode_file": recorded_path(episode_path),
            "episodes_in_split": len(episode_set.episodes),
            "policy_spec": str(policy), "policy_kwargs": jsonable(policy_kwargs),
            "camera": jsonable(camera.to_dict()), "seed": int(seed),
            "rimbench_version": rimbench.__version__, "started_at": timestamp()}
    if oracle_stop:   # only when on: run.json files from before the option stay resumable
        info["oracle_stop"] = True
    if shard is not None:   # likewise: unsharded run.json files carry no shard field
        info["shard"] = dict(shard)
    if benchmark.base != "teleport":   # likewise: a velocity run never resumes a teleport one
        info["task"]["base"] = benchmark.base
        info["task"]["velocity_base"] = dataclasses.asdict(benchmark.velocity_base)
    return info


def check_out(out: Path, run_info: dict) -> dict | None:
    """The run.json already in `out` (None if none), refused if it is another run's."""
    run_path, results_path = out / RUN_FILE, out / EPISODES_FILE
    if run_path.is_file():
        old_info = read_json(run_path)
        check_identity(out, _with_camera(old_info), run_info, IDENTITY_FIELDS)
        return old_info
    if results_path.is_file() and results_path.stat().st_size > 0:
        raise RimbenchError(f"{out} holds episode results without a {RUN_FILE}; use another --out")
    return None


def _with_camera(info: dict) -> dict:
    """A run.json's content with its camera; one without (recorded before cameras were)
    as its benchmark's camera of that time."""
    if info.get("camera"):
        return info
    camera = recorded_camera(None, info.get("benchmark"))
    return {**info, "camera": camera.to_dict() if camera is not None else None}


def record_policy(out: Path, run_info: dict, old_info: dict | None, agent) -> dict:
    """The run's identity with the built policy's name and weights: a new run writes it to
    run.json; a resumed one must match the run.json it began with, which stays as it is."""
    run_info["policy"] = str(getattr(agent, "name", type(agent).__name__))
    identity = getattr(agent, "identity", None)
    weights = jsonable(identity()) if callable(identity) else {}
    if weights:
        run_info["weights"] = weights
    if old_info is None:
        atomic_write_text(out / RUN_FILE, json.dumps(run_info, indent=2) + "\n")
        return run_info
    check_identity(out, old_info, run_info, ("policy",))
    _check_weights(out, old_info.get("weights"), weights)
    return {**old_info, "policy": old_info.get("policy", run_info["policy"])}


def check_identity(out: Path, old: dict, new: dict, fields) -> None:
    for field in fields:
        a, b = jsonable(old.get(field)), jsonable(new.get(field))
        # a file rewritten with the same episodes resumes (tasks/episodes/equivalent.json)
        if not same_recorded(field, a, b):
            raise _identity_error(out, field, old.get(field), new.get(field))


def _diff(old: dict, new: dict, sep: str) -> str:
    return ", ".join(f"{k}{sep}{old.get(k)!r} (not {new.get(k)!r})"
                     for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))


def _identity_error(out: Path, field: str, old: Any, new: Any) -> RimbenchError:
    if field == "benchmark":
        return RimbenchError(f"{out} holds {old} results; use another --out")
    if field == "camera" and isinstance(old, dict) and isinstance(new, dict):
        return RimbenchError(f"{out} holds results with another camera ({_diff(old, new, ' ')}); "
                             f"use another --out")
    if field in ("task", "policy_kwargs") and isinstance(old, dict) and isinstance(new, dict):
        return RimbenchError(f"{out} holds results with other {field.replace('_', ' ')} "
                             f"({_diff(old, new, '=')}); use another --out")
    if field == "shard":
        return RimbenchError(f"{out} holds results of {_shard_text(old)} (not "
                             f"{_shard_text(new)}); use another --out")
    if field == "oracle_stop":
        return RimbenchError(f"{out} holds results {'with' if old else 'without'} the oracle stop; "
                             f"use another --out")
    label = {"episode_set_version": "episode-set version", "episode_set_hash": "episode set",
             "policy_spec": "policy", "policy": "policy"}.get(field, field)
    if field == "episode_set_hash":
        old, new = str(old)[:12], str(new)[:12]
    return RimbenchError(f"{out} holds results of {label} {old!r} (not {new!r}); use another --out")


def _shard_text(shard) -> str:
    if not isinstance(shard, dict):
        return "the whole run"
    return f"shard {shard.get('index')}/{shard.get('count')} of {shard.get('episodes')} episodes"


def _check_weights(out: Path, old: dict | None, new: dict) -> None:
    """Refuse to resume a run with other weights (checkpoint or encoder) than it began with."""
    if (old or {}) == new:
        return
    if old is None:
        raise RimbenchError(f"{out} was begun before runs recorded their checkpoint's content "
                            f"hash, so it cannot be resumed with certainty; use another --out")
    for key in sorted(set(old) | set(new)):
        if old.get(key) != new.get(key) and key != "checkpoint":
            raise RimbenchError(f"{out} holds a run of other weights: {key} was "
                                f"{_short_hash(old.get(key))}, now {_short_hash(new.get(key))}; "
                                f"use another --out")


def _short_hash(value) -> str:
    return str(value)[:16] if value is not None else "none"


class DirectoryLock:
    """An exclusive lock on out/.lock, so two runs never append to one episodes.jsonl."""

    def __init__(self, directory: Path):
        self.path = directory / ".lock"
        self._file = None

    def __enter__(self):
        if fcntl is None:   # pragma: no cover
            return self
        self._file = open(self.path, "a+")
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            self._file = None
            raise RimbenchError(f"{self.path.parent} is in use by another evaluation run; wait "
                                f"for it to finish or use another --out") from None
        return self

    def __exit__(self, *exc):
        if self._file is not None:
            self._file.close()   # closing releases the lock
        return False
