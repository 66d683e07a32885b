"""Run a policy over a benchmark split and write resumable results: `rimbench evaluate`.

Output directory layout (`out`):

- run.json        written before the first episode: what was run (benchmark and its task
                  settings, split, episode-set version and content hash, policy, camera,
                  seed, rimbench version, start time). It is the run's identity: re-running
                  into the same directory with a different identity is refused.
- episodes.jsonl  one JSON object per finished episode, appended and flushed (and fsynced) as
                  each episode ends: ids, category, every metric, the start's geodesic
                  distance, the trajectory [[x, y], ...] (start included), the actions and
                  the wall time. Re-running the same command resumes: finished episodes are
                  skipped, a half-written last line (a killed run) is cut off and redone.
- summary.json    aggregate() overall and per category with 95% bootstrap CIs, counts and the
  summary.md      run.json fields; written atomically at the end from the selected episodes
                  in file order, so an interrupted-and-resumed run summarises exactly as an
                  uninterrupted one.
- trajectories/EPISODE.png   top-down maps of the first `plots` episodes (start red, stop
                  green, path blue, goal objects and their view points marked).
- videos/EPISODE.mp4         with video=True, for the same first `plots` episodes: the camera
                  RGB beside the map with the path so far.

Determinism: every episode's env reset is seeded from (seed, episode_id), and the policy's
`reset` is given the episode's own policy seed (rimbench.policies.base.policy_seed, from the
same pair) for whatever it draws; episodes never share state through the env, so
per-episode results do not depend on `workers`, on the order episodes run in, or on resuming
(as long as the policy's behaviour in an episode depends only on that episode's observations
and that seed).

Oracle stop (oracle_stop=True, `rimbench run --oracle-stop`): a diagnostic, not a policy
result. The policy's own `stop` is withheld (it is built with own_stop=False, so it must take
that option: the learned policies and random do) and the runner sends `stop` for it the first
step it stands within the success region (where oracle_success turns 1). SR and SPL then say
how well the navigation alone does, i.e. what a perfect stop decision would give; the run
is marked (run.json, the summary, leaderboard labels).

Workers: workers=1 runs one ObjectNavEnv in this process. workers>1 runs a
gymnasium AsyncVectorEnv of ObjectNavEnvs (spawned processes, autoreset disabled): the
pending episodes are cut into `workers` contiguous, disjoint shares (contiguous keeps each
worker on few houses, so few scene loads); every sub-env is reset explicitly, one at a time
with a reset mask, to the next episode of its own share. The policy sees the whole batch on
every step; a sub-env whose share is exhausted is stepped with `stop` and its results are
ignored until the others finish.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import math
import os
import sys
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable, file_sha256
from rimbench.tasks.actions import NUM_ACTIONS, Action
from rimbench.tasks.benchmark import Benchmark, get_benchmark
from rimbench.tasks.metrics import DEFAULT_KEYS, aggregate

RUN_FILE, EPISODES_FILE = "run.json", "episodes.jsonl"
SUMMARY_JSON, SUMMARY_MD = "summary.json", "summary.md"
METRIC_KEYS = DEFAULT_KEYS
# run.json fields that must match for a directory to be resumed (in the order checked)
IDENTITY_FIELDS = ("benchmark", "split", "episode_set_version", "episode_set_hash", "task",
                   "policy_spec", "oracle_stop", "policy_kwargs", "camera", "seed")
METRIC_LABELS = {"success": "SR", "spl": "SPL", "soft_spl": "SoftSPL",
                 "distance_to_goal": "DTG (m)", "oracle_success": "Oracle SR",
                 "path_length": "Path length (m)", "steps": "Steps", "collisions": "Collisions"}
VIDEO_HEIGHT = 360
VIDEO_FPS = 10

# colours (RGB) of the trajectory figures
START_COLOUR, STOP_COLOUR, PATH_COLOUR = (220, 30, 30), (30, 170, 60), (30, 80, 220)
GOAL_COLOUR, VIEW_POINT_COLOUR = (230, 130, 0), (250, 190, 60)


# ------------------------------------------------------------------------------------------
# Small helpers
# ------------------------------------------------------------------------------------------

def episode_seed(seed: int, episode_id: str) -> int:
    """The env reset seed of an episode: a stable 32-bit hash of (seed, episode_id)."""
    digest = hashlib.sha256(f"{int(seed)}/{episode_id}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def _jsonable(value: Any) -> Any:
    """What the value reads back as from JSON (tuples become lists, paths strings)."""
    return json.loads(json.dumps(value, default=str))


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _safe_name(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text)) or "_"


def _slug(policy: str) -> str:
    """A directory name for a policy given by name, module:Class or checkpoint path."""
    if ":" in policy and not Path(policy).exists():
        return _safe_name(policy.rsplit(":", 1)[-1])
    return _safe_name(Path(policy).stem if "/" in policy or Path(policy).suffix else policy)


def _rimbench_version() -> str:
    import rimbench

    return getattr(rimbench, "__version__", "unknown")


def read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RimbenchError(f"{path}: not found") from None
    except (OSError, ValueError) as exc:
        raise RimbenchError(f"{path}: unreadable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RimbenchError(f"{path}: expected a JSON object")
    return data


# ------------------------------------------------------------------------------------------
# episodes.jsonl: read (with repair), append
# ------------------------------------------------------------------------------------------

def read_episode_results(path: str | Path, repair: bool = False) -> list[dict]:
    """The finished episodes of an episodes.jsonl, first record of each episode id kept.

    A last line without its newline (or not valid JSON) is what a killed run leaves: it is
    ignored, and with repair=True cut off the file so that appending goes on cleanly. A bad
    line anywhere else means the file was edited or damaged and raises RimbenchError.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise RimbenchError(f"{path}: cannot read ({exc.strerror or exc})") from None
    good_end = data.rfind(b"\n") + 1          # what follows the last newline is unfinished
    lines = data[:good_end].split(b"\n")[:-1]
    records: list[dict] = []
    seen: set[str] = set()
    offset = 0
    for number, line in enumerate(lines, start=1):
        line_start, offset = offset, offset + len(line) + 1
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            _check_record(record)
        except (ValueError, RecursionError) as exc:   # RecursionError: absurdly deep nesting
            if number == len(lines):          # a torn last line: redo that episode
                good_end = line_start
                break
            raise RimbenchError(f"{path}:{number}: corrupt episode record ({exc}); remove the "
                                f"line or use another --out") from None
        if str(record["episode_id"]) not in seen:
            seen.add(str(record["episode_id"]))
            records.append(record)
    if repair and good_end != len(data):
        with open(path, "r+b") as f:
            f.truncate(good_end)
            f.flush()
            os.fsync(f.fileno())
    return records


def _check_record(record) -> None:
    """ValueError unless `record` is an episode record: an episode id, and the fields that
    summaries and comparisons read, where present, of the right type."""
    if not isinstance(record, dict) or not isinstance(record.get("episode_id"), (str, int)):
        raise ValueError("not an episode record")
    for key in ("scene_id", "object_category"):
        if key in record and not isinstance(record[key], str):
            raise ValueError(f"{key} is {record[key]!r:.60}, not a string")
    for key in METRIC_KEYS:
        if key in record and (isinstance(record[key], bool)
                              or not isinstance(record[key], (int, float))):
            raise ValueError(f"{key} is {record[key]!r:.60}, not a number")


class _ResultWriter:
    """Appends one JSON line per finished episode, flushed and fsynced before returning."""

    def __init__(self, path: Path):
        self.path = path
        self._file = open(path, "a", encoding="utf-8")

    def write(self, record: dict) -> None:
        self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


# ------------------------------------------------------------------------------------------
# Summaries (also used by the leaderboard)
# ------------------------------------------------------------------------------------------

def summarize(records: list[dict], run_info: dict, n_boot: int = 1000) -> dict:
    """summary.json's content: the run fields, counts and aggregate() with CIs."""
    if not records:
        raise RimbenchError(f"no finished episodes to summarise for {run_info.get('benchmark')}")
    stats = aggregate(records, keys=METRIC_KEYS, by="object_category", n_boot=n_boot, seed=0)
    counts: dict[str, int] = {}
    for r in records:
        counts[r["object_category"]] = counts.get(r["object_category"], 0) + 1
    return {**run_info, "episodes": len(records),
            "counts": dict(sorted(counts.items())),
            "overall": stats["overall"], "per_category": stats["per_category"],
            "wall_time_s": float(sum(float(r.get("wall_time_s", 0.0)) for r in records)),
            "summarized_at": _now()}


def _ci(stat: dict, digits: int = 3) -> str:
    return f"{stat['mean']:.{digits}f} [{stat['ci_low']:.{digits}f}, {stat['ci_high']:.{digits}f}]"


def summary_markdown(summary: dict) -> str:
    camera = summary.get("camera") or {}
    lines = [f"# {summary['benchmark']} / {summary['split']}: {summary.get('policy', '?')}", "",
             f"- policy: `{summary.get('policy_spec', summary.get('policy'))}`",
             f"- episodes: {summary['episodes']} (episode set v{summary.get('episode_set_version')}, "
             f"sha256 {str(summary.get('episode_set_hash', ''))[:12]})",
             f"- camera: {camera.get('name')} {camera.get('width')}x{camera.get('height')}, "
             f"hfov {camera.get('hfov_deg')} deg, tilt {camera.get('tilt_deg')} deg",
             f"- seed: {summary.get('seed')}, rimbench {summary.get('rimbench_version')}, "
             f"started {summary.get('started_at')}",
             *(["- oracle stop: the policy's own stop withheld, `stop` sent the first step "
                "within the success region (a diagnostic of the navigation alone)"]
               if summary.get("oracle_stop") else []), "",
             "| Metric | Mean | 95% CI |", "|---|---:|---:|"]
    for key in METRIC_KEYS:
        s = summary["overall"][key]
        digits = 2 if key in ("distance_to_goal", "path_length", "steps", "collisions") else 3
        lines.append(f"| {METRIC_LABELS[key]} | {s['mean']:.{digits}f} | "
                     f"[{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}] |")
    lines += ["", "## Per category", "",
              "| Category | Episodes | SR | SPL | SoftSPL | DTG (m) |",
              "|---|---:|---:|---:|---:|---:|"]
    for category, stats in summary["per_category"].items():
        lines.append(f"| {category} | {stats['success']['n']} | {_ci(stats['success'])} | "
                     f"{_ci(stats['spl'])} | {_ci(stats['soft_spl'])} | "
                     f"{_ci(stats['distance_to_goal'], 2)} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------
# Pictures: trajectory maps and videos
# ------------------------------------------------------------------------------------------

class _Scenes:
    """Houses and their navigable space for drawing, loaded once per scene."""

    def __init__(self, benchmark: Benchmark):
        from rimbench.robots.embodiment import get_embodiment

        self.embodiment = get_embodiment(benchmark.robot)
        self._cache: dict[str, tuple[Any, Any]] = {}

    def get(self, scene_id: str):
        if scene_id not in self._cache:
            from rimbench.tasks.env import house_for_scene

            house = house_for_scene(scene_id)
            self._cache = {scene_id: (house, house.navmesh(self.embodiment.radius,
                                                           self.embodiment.height))}
        return self._cache[scene_id]


class _MapFrame:
    """A house map with the episode's goals, and a world -> pixel transform for overlays."""

    def __init__(self, house, nav, goals, start_xy, px_per_cell: int = 3):
        import cv2

        from rimbench.sim.views import house_map

        self.p = px_per_cell
        self.grid = nav.grid
        self.image = house_map(house, nav, px_per_cell=px_per_cell)
        self.height = self.image.shape[0]
        rad = max(2, px_per_cell)
        for goal in goals:
            for vp in goal.view_points:
                cv2.circle(self.image, self.px(vp.position[:2]), max(1, rad // 2),
                           VIEW_POINT_COLOUR, -1, cv2.LINE_AA)
        objects = {o.instance_id: o for o in house.objects}
        for goal in goals:
            obj = objects.get(goal.object_id)
            if obj is not None and obj.footprint:
                poly = np.array([self.px(c) for c in obj.footprint], dtype=np.int32)
                cv2.polylines(self.image, [poly], True, GOAL_COLOUR, 2, cv2.LINE_AA)
            cv2.drawMarker(self.image, self.px(goal.position[:2]), GOAL_COLOUR,
                           cv2.MARKER_STAR, 6 * rad, 2)
        self.start = start_xy

    def px(self, xy) -> tuple[int, int]:
        scale = self.p / self.grid.resolution
        u = (float(xy[0]) - self.grid.origin[0]) * scale
        v = self.height - (float(xy[1]) - self.grid.origin[1]) * scale
        return int(round(u)), int(round(v))

    def with_path(self, points, heading: float | None = None, finished: bool = True) -> np.ndarray:
        import cv2

        img = self.image.copy()
        pts = np.array([self.px(p) for p in points], dtype=np.int32)
        rad = max(4, 2 * self.p)
        if len(pts) >= 2:
            cv2.polylines(img, [pts], False, PATH_COLOUR, 2, cv2.LINE_AA)
        if len(pts):
            cv2.circle(img, tuple(int(v) for v in pts[0]), rad, START_COLOUR, -1, cv2.LINE_AA)
            end = tuple(int(v) for v in pts[-1])
            if finished:
                cv2.rectangle(img, (end[0] - rad, end[1] - rad), (end[0] + rad, end[1] + rad),
                              STOP_COLOUR, -1)
            else:
                cv2.circle(img, end, rad, PATH_COLOUR, -1, cv2.LINE_AA)
            if heading is not None:
                tip = (int(end[0] + 2.5 * rad * math.cos(heading)),
                       int(end[1] - 2.5 * rad * math.sin(heading)))
                cv2.arrowedLine(img, end, tip, PATH_COLOUR, 2, cv2.LINE_AA, tipLength=0.4)
        return img


def _caption(img: np.ndarray, lines: list[str]) -> np.ndarray:
    import cv2

    pad = 22 * len(lines) + 8
    out = np.full((img.shape[0] + pad, img.shape[1], 3), 255, dtype=np.uint8)
    out[pad:] = img
    for i, text in enumerate(lines):
        cv2.putText(out, text, (6, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return out


def trajectory_figure(house, nav, goals, record: dict) -> np.ndarray:
    """The RIM-paper style top-down figure of one finished episode (RGB uint8)."""
    trajectory = record["trajectory"]
    frame = _MapFrame(house, nav, goals, trajectory[0] if trajectory else None)
    img = frame.with_path(trajectory, finished=True)
    return _caption(img, [
        f"episode {record['episode_id']}  {record['scene_id']}  goal: {record['object_category']}",
        f"success {record['success']:.0f}  SPL {record['spl']:.3f}  DTG {record['distance_to_goal']:.2f} m  "
        f"steps {record['steps']:.0f}  (start red, stop green, goals orange)"])


class _VideoRecorder:
    """Writes one episode's MP4 (camera RGB beside the map with the path so far)."""

    def __init__(self, path: Path, frame: _MapFrame):
        self.path, self.map = path, frame
        self.tmp = path.with_name(f".{path.stem}.partial.mp4")
        self.writer = None
        self.size: tuple[int, int] | None = None

    def add(self, rgb: np.ndarray, points, heading: float, finished: bool = False) -> None:
        import cv2

        top = self.map.with_path(points, heading=heading, finished=finished)
        scale = VIDEO_HEIGHT / top.shape[0]
        top = cv2.resize(top, (max(1, round(top.shape[1] * scale)), VIDEO_HEIGHT),
                         interpolation=cv2.INTER_AREA)
        eye = cv2.resize(np.ascontiguousarray(rgb), (max(1, round(rgb.shape[1] * VIDEO_HEIGHT
                                                                  / rgb.shape[0])), VIDEO_HEIGHT),
                         interpolation=cv2.INTER_NEAREST)
        image = np.concatenate([eye, top], axis=1)
        if self.writer is None:
            w = image.shape[1] + image.shape[1] % 2
            self.size = (w, VIDEO_HEIGHT)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"),
                                          VIDEO_FPS, self.size)
            if not self.writer.isOpened():
                self.writer = None
                raise OSError(f"cv2.VideoWriter cannot write {self.tmp} with codec mp4v")
        if image.shape[1] != self.size[0]:
            image = np.pad(image, ((0, 0), (0, self.size[0] - image.shape[1]), (0, 0)))
        self.writer.write(np.ascontiguousarray(image[..., ::-1]))

    def finish(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
            if not self.tmp.is_file() or self.tmp.stat().st_size == 0:
                raise OSError(f"cv2.VideoWriter wrote nothing to {self.tmp}")
            os.replace(self.tmp, self.path)

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        try:
            self.tmp.unlink()
        except FileNotFoundError:
            pass


# ------------------------------------------------------------------------------------------
# Env runners: one in-process env, or an AsyncVectorEnv
# ------------------------------------------------------------------------------------------

def _make_env(benchmark, split, camera, episodes, semantic, expert, lidar=False):
    from rimbench.tasks.env import ObjectNavEnv

    return ObjectNavEnv(benchmark=benchmark, split=split, camera=camera, episodes=episodes,
                        semantic=semantic, expert=expert, lidar=lidar)


def _make_worker_env(*args):
    """_make_env in an AsyncVectorEnv worker: Ctrl-C is the main process's to handle (it
    stops the workers), so a worker does not die half-way through a step on its own."""
    import multiprocessing
    import signal

    if multiprocessing.parent_process() is not None:   # AsyncVectorEnv also calls it here once
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return _make_env(*args)


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class _SingleRunner:
    num_envs = 1

    def __init__(self, env):
        self.env = env

    def reset(self, slot: int, index: int, seed: int):
        return self.env.reset(seed=seed, options={"episode_index": index})

    def step(self, actions):
        obs, _, terminated, truncated, info = self.env.step(int(actions[0]))
        return [(obs, bool(terminated or truncated), info)]

    def close(self, terminate: bool = False) -> None:
        self.env.close()


class _VectorRunner:
    def __init__(self, env_fns):
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode

        # spawn: the workers start clean (no GL context or threads inherited from this process)
        self.envs = AsyncVectorEnv(env_fns, context="spawn", autoreset_mode=AutoresetMode.DISABLED)
        self.num_envs = len(env_fns)

    @staticmethod
    def _info(infos: dict, i: int) -> dict:
        return {k: _plain(v[i]) for k, v in infos.items()
                if not k.startswith("_") and bool(infos.get(f"_{k}", np.ones(i + 1, bool))[i])}

    def reset(self, slot: int, index: int, seed: int):
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[slot] = True
        seeds = [seed if i == slot else None for i in range(self.num_envs)]
        obs, infos = self.envs.reset(seed=seeds, options={"reset_mask": mask,
                                                          "episode_index": index})
        return {k: v[slot] for k, v in obs.items()}, self._info(infos, slot)

    def step(self, actions):
        obs, _, terminated, truncated, infos = self.envs.step(np.asarray(actions, dtype=np.int64))
        return [({k: v[i] for k, v in obs.items()}, bool(terminated[i] or truncated[i]),
                 self._info(infos, i)) for i in range(self.num_envs)]

    def close(self, terminate: bool = False) -> None:
        if not terminate:
            self.envs.close()
            return
        # after an error or Ctrl-C the workers may be mid-call (or interrupted themselves):
        # stop them without talking to them
        self.envs.closed = True   # keeps AsyncVectorEnv.__del__ from waiting on the workers
        for process in self.envs.processes:
            if process.is_alive():
                process.terminate()
        for pipe in self.envs.parent_pipes:
            if pipe is not None:
                pipe.close()
        for process in self.envs.processes:
            process.join(timeout=10)


class _Episode:
    """The bookkeeping of one running episode."""

    def __init__(self, index: int, episode, seed: int, info: dict, video=None):
        self.index, self.episode, self.seed = index, episode, seed
        self.trajectory = [[round(float(v), 4) for v in info["position"]]]
        self.actions: list[int] = []
        self.started = time.perf_counter()
        self.video = video

    def step(self, action: int, info: dict) -> None:
        self.actions.append(int(action))
        self.trajectory.append([round(float(v), 4) for v in info["position"]])

    def record(self, info: dict) -> dict:
        e = self.episode
        rec = {"episode_id": e.episode_id, "episode_index": self.index, "scene_id": e.scene_id,
               "object_category": e.object_category}
        rec.update({k: float(info[k]) for k in METRIC_KEYS})
        rec.update(geodesic_distance=float(e.info.get("geodesic_distance", float("nan"))),
                   seed=self.seed, trajectory=self.trajectory, actions=self.actions,
                   wall_time_s=round(time.perf_counter() - self.started, 4))
        return rec


# ------------------------------------------------------------------------------------------
# evaluate
# ------------------------------------------------------------------------------------------

def _identity_error(out: Path, field: str, old: Any, new: Any) -> RimbenchError:
    if field == "benchmark":
        return RimbenchError(f"{out} holds {old} results; use another --out")
    if field == "camera" and isinstance(old, dict) and isinstance(new, dict):
        diff = ", ".join(f"{k} {old.get(k)!r} (not {new.get(k)!r})"
                         for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))
        return RimbenchError(f"{out} holds results with another camera ({diff}); use another --out")
    if field in ("task", "policy_kwargs") and isinstance(old, dict) and isinstance(new, dict):
        diff = ", ".join(f"{k}={old.get(k)!r} (not {new.get(k)!r})"
                         for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))
        return RimbenchError(f"{out} holds results with other {field.replace('_', ' ')} "
                             f"({diff}); use another --out")
    if field == "oracle_stop":
        return RimbenchError(f"{out} holds results {'with' if old else 'without'} the oracle stop; "
                             f"use another --out")
    label = {"episode_set_version": "episode-set version", "episode_set_hash": "episode set",
             "policy_spec": "policy", "policy": "policy"}.get(field, field)
    if field == "episode_set_hash":
        old, new = str(old)[:12], str(new)[:12]
    return RimbenchError(f"{out} holds results of {label} {old!r} (not {new!r}); use another --out")


def _check_identity(out: Path, old: dict, new: dict, fields) -> None:
    for field in fields:
        if _jsonable(old.get(field)) != _jsonable(new.get(field)):
            raise _identity_error(out, field, old.get(field), new.get(field))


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


def _policy_context(benchmark: Benchmark, camera, num_envs: int, seed: int):
    from rimbench.policies.base import PolicyContext

    if hasattr(PolicyContext, "from_benchmark"):   # measures the camera's height and offset
        return PolicyContext.from_benchmark(benchmark, camera, num_envs=num_envs, seed=seed)
    values = dict(camera=camera, categories=tuple(benchmark.categories),
                  forward_step=benchmark.forward_step, turn_angle_deg=benchmark.turn_angle_deg,
                  tilt_angle_deg=benchmark.tilt_angle_deg, max_steps=benchmark.max_steps,
                  success_distance=benchmark.success_distance, num_envs=num_envs, seed=seed)
    names = {f.name for f in dataclasses.fields(PolicyContext)}
    return PolicyContext(**{k: v for k, v in values.items() if k in names})


def _share(items: list, parts: int) -> list[list]:
    """`parts` contiguous, disjoint, nearly equal pieces of items (deterministic)."""
    bounds = np.linspace(0, len(items), parts + 1).round().astype(int)
    return [items[bounds[i]:bounds[i + 1]] for i in range(parts)]


def evaluate(policy: str, benchmark: str = "objectnav-tiago", split: str = "val",
             episodes: int | None = None, workers: int = 1, camera: dict | None = None,
             seed: int = 0, out: str | Path | None = None,
             episode_file: str | Path | None = None, plots: int = 4, video: bool = False,
             progress: bool = True, policy_kwargs: dict | None = None,
             oracle_stop: bool = False) -> dict:
    """Run `policy` on the first `episodes` episodes of the split (all if None); returns the
    summary. out defaults to results/BENCHMARK-SPLIT-POLICY-sSEED. See the module docstring."""
    from rimbench.tasks.env import load_episode_set

    bench = benchmark if isinstance(benchmark, Benchmark) else get_benchmark(benchmark)
    if episodes is not None and (int(episodes) != episodes or episodes < 1):
        raise RimbenchError(f"episodes must be a positive number of episodes, got {episodes!r}")
    if int(workers) != workers or workers < 1:
        raise RimbenchError(f"workers must be a positive integer, got {workers!r}")
    if plots < 0:
        raise RimbenchError(f"plots must be >= 0, got {plots!r}")
    camera_spec = bench.camera(**(camera or {}))
    episode_path = Path(episode_file) if episode_file is not None else bench.episode_file(split)
    if episode_path is None:
        load_episode_set(bench, split, None)   # raises the "ships no episodes" error
    if not episode_path.is_file():
        raise RimbenchError(f"{episode_path}: episode file not found")
    episode_set = load_episode_set(bench, split, episode_path)
    if episode_set.benchmark != bench.name:
        raise RimbenchError(f"{episode_path} holds episodes of benchmark {episode_set.benchmark}, "
                            f"not {bench.name}")
    if episode_set.split != split:
        raise RimbenchError(f"{episode_path} holds the '{episode_set.split}' split, not '{split}'")
    selected = episode_set.episodes[:episodes] if episodes is not None else episode_set.episodes
    if not selected:
        raise RimbenchError(f"{episode_path} holds no episodes")
    policy_kwargs = dict(policy_kwargs or {})
    if oracle_stop:
        from rimbench.policies.base import policy_class

        cls = policy_class(str(policy))
        if "own_stop" not in inspect.signature(cls).parameters:
            raise RimbenchError(f"oracle stop: policy '{policy}' cannot withhold its own stop "
                                f"(it takes no own_stop option)")
        policy_kwargs["own_stop"] = False
    out = Path(out) if out is not None else Path(
        "results", f"{bench.name}-{split}-{_slug(str(policy))}-s{seed}")

    run_info = {"benchmark": bench.name, "benchmark_file": str(bench.path),
                "task": {"robot": bench.robot, "forward_step": bench.forward_step,
                         "turn_angle_deg": bench.turn_angle_deg,
                         "tilt_angle_deg": bench.tilt_angle_deg, "max_steps": bench.max_steps,
                         "success_distance": bench.success_distance},
                "split": split, "episode_set_version": episode_set.version,
                "episode_set_hash": file_sha256(episode_path), "episode_file": str(episode_path),
                "episodes_in_split": len(episode_set.episodes),
                "policy_spec": str(policy), "policy_kwargs": _jsonable(policy_kwargs),
                "camera": _jsonable(dataclasses.asdict(camera_spec)), "seed": int(seed),
                "rimbench_version": _rimbench_version(), "started_at": _now()}
    if oracle_stop:   # only when on: run.json files from before the option stay resumable
        run_info["oracle_stop"] = True
    _check_out(out, run_info)   # before creating anything: a foreign directory stays as it is
    check_writable(out, what="results folder")
    out.mkdir(parents=True, exist_ok=True)
    with _DirectoryLock(out):
        old_info = _check_out(out, run_info)   # again, now that no other run can write here
        return _evaluate_locked(policy, bench, split, camera_spec, episode_set, episode_path,
                                selected, workers, seed, out, plots, video, progress,
                                policy_kwargs, run_info, old_info)


def _check_out(out: Path, run_info: dict) -> dict | None:
    """The run.json already in `out` (None if none), refused if it is another run's."""
    run_path, results_path = out / RUN_FILE, out / EPISODES_FILE
    if run_path.is_file():
        old_info = read_json(run_path)
        _check_identity(out, old_info, run_info, IDENTITY_FIELDS)
        return old_info
    if results_path.is_file() and results_path.stat().st_size > 0:
        raise RimbenchError(f"{out} holds episode results without a {RUN_FILE}; use another --out")
    return None


class _DirectoryLock:
    """An exclusive lock on out/.lock, so two runs never append to one episodes.jsonl."""

    def __init__(self, directory: Path):
        self.path = directory / ".lock"
        self._file = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:   # pragma: no cover (not POSIX): run unlocked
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


def _evaluate_locked(policy, bench, split, camera_spec, episode_set, episode_path, selected,
                     workers, seed, out, plots, video, progress, policy_kwargs, run_info,
                     old_info) -> dict:
    run_path, results_path = out / RUN_FILE, out / EPISODES_FILE
    finished = {r["episode_id"]: r for r in read_episode_results(results_path, repair=True)}
    pending = [(i, e) for i, e in enumerate(selected) if e.episode_id not in finished]
    n_envs = max(1, min(int(workers), len(pending)))
    scenes = _Scenes(bench)

    if pending:
        from rimbench.policies.base import make_policy

        context = _policy_context(bench, camera_spec, n_envs, int(seed))
        agent = make_policy(str(policy), context, **policy_kwargs)
        run_info["policy"] = str(getattr(agent, "name", type(agent).__name__))
        identity = getattr(agent, "identity", None)
        weights = _jsonable(identity()) if callable(identity) else {}
        if weights:
            run_info["weights"] = weights
        if old_info is not None:
            _check_identity(out, old_info, run_info, ("policy",))
            _check_weights(out, old_info.get("weights"), weights)
            run_info = {**old_info, "policy": old_info.get("policy", run_info["policy"])}
        else:
            atomic_write_text(run_path, json.dumps(run_info, indent=2) + "\n")
        _run_episodes(agent, bench, split, camera_spec, episode_set, episode_path, pending,
                      finished, selected, n_envs, int(seed), out, results_path, scenes,
                      video_ids={e.episode_id for e in selected[:plots]} if video else set(),
                      progress=progress, oracle_stop=bool(run_info.get("oracle_stop")))
    else:
        run_info = {**old_info} if old_info is not None else run_info

    records = [finished[e.episode_id] for e in selected]
    summary = summarize(records, run_info)
    atomic_write_text(out / SUMMARY_JSON, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / SUMMARY_MD, summary_markdown(summary))
    _write_plots(records[:plots], episode_set, scenes, out / "trajectories")
    return summary


def _run_episodes(agent, bench, split, camera_spec, episode_set, episode_path, pending, finished,
                  selected, n_envs, seed, out, results_path, scenes, video_ids, progress,
                  oracle_stop: bool = False) -> None:
    from tqdm import tqdm

    from rimbench.policies.base import policy_seed, reset_policy

    needs = frozenset(getattr(agent, "needs", frozenset()))
    semantic, expert, lidar = "semantic" in needs, "expert" in needs, "lidar" in needs
    selected_ids = {e.episode_id for e in selected}
    done = [finished[i] for i in finished if i in selected_ids]
    bar = tqdm(total=len(selected), initial=len(done), unit="ep", disable=not progress,
               desc=f"{bench.name}/{split} {getattr(agent, 'name', '')}".strip(),
               dynamic_ncols=True)

    def postfix() -> None:
        if done:
            bar.set_postfix(SR=f"{np.mean([r['success'] for r in done]):.3f}",
                            SPL=f"{np.mean([r['spl'] for r in done]):.3f}", refresh=False)

    postfix()
    writer = _ResultWriter(results_path)
    runner = None
    slots: list[_Episode | None] = [None] * n_envs
    interrupted = False
    video_ok = [True]
    try:
        if n_envs == 1:
            runner = _SingleRunner(_make_env(bench, split, camera_spec, episode_set, semantic,
                                             expert, lidar))
        else:
            runner = _VectorRunner([functools.partial(_make_worker_env, bench, split, camera_spec,
                                                      str(episode_path), semantic, expert, lidar)
                                    for _ in range(n_envs)])
        queues = [deque(share) for share in _share(pending, n_envs)]
        current: list[dict | None] = [None] * n_envs
        in_reach = [False] * n_envs   # within the success region now (oracle stop)

        def start(slot: int) -> None:
            slots[slot] = None
            if not queues[slot]:
                return
            index, episode = queues[slot].popleft()
            s = episode_seed(seed, episode.episode_id)
            obs, info = runner.reset(slot, index, s)
            reset_policy(agent, slot, int(np.asarray(obs["objectgoal"]).reshape(-1)[0]),
                         policy_seed(seed, episode.episode_id))
            recorder = None
            if episode.episode_id in video_ids and video_ok[0]:
                house, nav = scenes.get(episode.scene_id)
                recorder = _VideoRecorder(out / "videos" / f"{_safe_name(episode.episode_id)}.mp4",
                                          _MapFrame(house, nav, episode_set.goals(episode),
                                                    info["position"]))
            slots[slot] = _Episode(index, episode, s, info, recorder)
            current[slot] = obs
            in_reach[slot] = bool(info.get("oracle_success", 0.0))
            video_frame(slots[slot], obs, info, finished_=False)

        def video_frame(state: _Episode, obs, info, finished_: bool) -> None:
            if state.video is None:
                return
            try:
                state.video.add(np.asarray(obs["rgb"]), state.trajectory, float(info["heading"]),
                                finished=finished_)
                if finished_:
                    state.video.finish()
            except (OSError, cv2_error()) as exc:
                state.video.abort()
                state.video = None
                video_ok[0] = False
                print(f"rimbench: cannot write MP4 videos ({exc}); continuing without video",
                      file=sys.stderr)

        for slot in range(n_envs):
            start(slot)
        while any(s is not None for s in slots):
            batch = {k: np.stack([np.asarray(current[i][k]) for i in range(n_envs)])
                     for k in current[0]}
            actions = np.asarray(agent.act(batch)).reshape(-1)
            if actions.shape[0] != n_envs:
                raise RimbenchError(f"policy {getattr(agent, 'name', agent)} returned "
                                    f"{actions.shape[0]} actions for a batch of {n_envs}")
            send = []
            for i in range(n_envs):
                if slots[i] is None:
                    send.append(int(Action.STOP))
                    continue
                a = int(actions[i])
                if not 0 <= a < NUM_ACTIONS:
                    raise RimbenchError(f"policy {getattr(agent, 'name', agent)} returned action "
                                        f"{a}; expected 0..{NUM_ACTIONS - 1}")
                send.append(int(Action.STOP) if oracle_stop and in_reach[i] else a)
            for i, (obs, ended, info) in enumerate(runner.step(send)):
                state = slots[i]
                if state is None:
                    continue
                state.step(send[i], info)
                current[i] = obs
                in_reach[i] = bool(info.get("oracle_success", 0.0))
                video_frame(state, obs, info, finished_=ended)
                if ended:
                    record = state.record(info)
                    writer.write(record)
                    finished[record["episode_id"]] = record
                    done.append(record)
                    bar.update(1)
                    postfix()
                    start(i)
    except KeyboardInterrupt:
        interrupted = True
        print(f"rimbench: interrupted with {len(done)} of {len(selected)} episodes in "
              f"{results_path}; run the same command again to resume", file=sys.stderr)
        raise
    except BaseException:
        interrupted = True   # the workers may be mid-call: stop them rather than wait
        raise
    finally:
        for state in slots:
            if state is not None and state.video is not None:
                state.video.abort()
        writer.close()
        bar.close()
        if runner is not None:
            runner.close(terminate=interrupted)


def cv2_error():
    import cv2

    return cv2.error


def _write_plots(records: list[dict], episode_set, scenes: _Scenes, directory: Path) -> None:
    from rimbench.sim.views import write_png

    by_id = {e.episode_id: e for e in episode_set.episodes}
    for record in records:
        path = directory / f"{_safe_name(record['episode_id'])}.png"
        if path.is_file():
            continue
        episode = by_id[record["episode_id"]]
        house, nav = scenes.get(episode.scene_id)
        write_png(path, trajectory_figure(house, nav, episode_set.goals(episode), record))
