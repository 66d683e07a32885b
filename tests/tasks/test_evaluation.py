"""evaluate(): outputs, resume after a kill, determinism, workers, refusing foreign out dirs.

One tiny episode set (one house, 3 episodes) is built once for the module and run with a
copy of objectnav-habitat whose step budget is 60, so every episode is short.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.resources import data_path
from rimbench.tasks.actions import Action
from rimbench.tasks.benchmark import get_benchmark
from rimbench.tasks.episodes import EpisodeSet, generate_episode_set
from rimbench.tasks.evaluation import evaluate
from rimbench.tasks.results import read_episode_results
from rimbench.tasks.metrics import DEFAULT_KEYS

from rimbench.policies.base import Policy

MAX_STEPS = 60
HERE = "tests.tasks.test_evaluation"


class OraclePolicy(Policy):
    """Follows expert_action; `interrupt_at` (class attribute) fakes a Ctrl-C at that act call."""

    name = "test-oracle"
    needs = frozenset({"expert"})
    interrupt_at: int | None = None
    calls = 0

    def __init__(self, context, **kwargs):
        self.context = context
        assert context.max_steps == MAX_STEPS

    def reset(self, index, objectgoal):
        pass

    def act(self, observations):
        type(self).calls += 1
        if self.interrupt_at is not None and type(self).calls >= self.interrupt_at:
            raise KeyboardInterrupt
        return np.asarray(observations["expert_action"]).reshape(-1).astype(np.int64)


class ForwardPolicy(Policy):
    """Walks straight ahead; stops after 5 actions."""

    name = "test-forward"
    needs = frozenset()

    def __init__(self, context, **kwargs):
        self.context = context
        self.steps = np.zeros(context.num_envs, dtype=int)

    def reset(self, index, objectgoal):
        self.steps[index] = 0

    def act(self, observations):
        assert "expert_action" not in observations and "semantic" not in observations
        self.steps += 1
        return np.where(self.steps >= 5, int(Action.STOP), int(Action.MOVE_FORWARD))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluation")
    toml = data_path("tasks", "objectnav-habitat.toml").read_text()
    assert "max_steps = 500" in toml
    bench_path = root / "objectnav-habitat.toml"
    bench_path.write_text(toml.replace("max_steps = 500", f"max_steps = {MAX_STEPS}"))
    episodes = generate_episode_set(get_benchmark("objectnav-habitat"), "val", seeds=[7],
                                    per_house=3, progress=False)
    assert len(episodes.episodes) == 3
    episode_file = episodes.save(root / "val.json.gz")
    return {"root": root, "benchmark": str(bench_path), "episode_file": episode_file}


def run(setup, out, policy="OraclePolicy", **kwargs):
    kwargs.setdefault("plots", 0)
    return evaluate(f"{HERE}:{policy}", benchmark=setup["benchmark"], split="val",
                    episode_file=setup["episode_file"], out=out, progress=False, **kwargs)


def per_episode(out):
    return {r["episode_id"]: {k: r[k] for k in (*DEFAULT_KEYS, "trajectory", "actions", "seed")}
            for r in read_episode_results(Path(out) / "episodes.jsonl")}


def metrics_of(summary):
    return {k: summary[k] for k in ("overall", "per_category", "counts", "episodes")}


@pytest.fixture(scope="module")
def full_run(setup):
    out = setup["root"] / "full"
    summary = run(setup, out, plots=2, video=True)
    return out, summary


def test_run_writes_results_summary_and_plots(setup, full_run, capsys):
    out, summary = full_run
    run_info = json.loads((out / "run.json").read_text())
    for field in ("benchmark", "episode_set_version", "episode_set_hash", "split", "policy",
                  "camera", "seed", "rimbench_version", "started_at"):
        assert field in run_info and run_info[field] is not None
    assert run_info["benchmark"] == "objectnav-habitat" and run_info["policy"] == "test-oracle"
    assert run_info["camera"]["width"] == 160 and run_info["task"]["max_steps"] == MAX_STEPS

    lines = (out / "episodes.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    episodes = EpisodeSet.load(setup["episode_file"]).episodes
    assert [r["episode_id"] for r in records] == [e.episode_id for e in episodes]
    for record, episode in zip(records, episodes):
        assert record["scene_id"] == episode.scene_id
        assert record["object_category"] == episode.object_category
        assert record["geodesic_distance"] == pytest.approx(episode.info["geodesic_distance"])
        assert len(record["actions"]) == record["steps"] <= MAX_STEPS
        assert len(record["trajectory"]) == record["steps"] + 1
        assert record["trajectory"][0] == pytest.approx(list(episode.start_position[:2]), abs=1e-3)
        assert record["wall_time_s"] > 0
        for key in DEFAULT_KEYS:
            assert np.isfinite(record[key])
    # the oracle walks the shortest path: it gets closer, and what it finishes is efficient
    assert all(r["soft_spl"] > 0 for r in records)
    for r in records:
        if r["success"]:
            assert r["spl"] > 0.5 and r["actions"][-1] == int(Action.STOP)
        else:
            assert r["steps"] == MAX_STEPS

    assert summary["episodes"] == 3 and sum(summary["counts"].values()) == 3
    assert summary["overall"]["success"]["mean"] == pytest.approx(
        np.mean([r["success"] for r in records]))
    assert summary["overall"]["spl"]["ci_low"] <= summary["overall"]["spl"]["mean"] \
        <= summary["overall"]["spl"]["ci_high"]
    assert set(summary["per_category"]) == {r["object_category"] for r in records}
    assert json.loads((out / "summary.json").read_text())["overall"] == summary["overall"]
    md = (out / "summary.md").read_text()
    assert "| SPL |" in md and "| Category |" in md and "objectnav-habitat" in md

    pngs = sorted(p.name for p in (out / "trajectories").iterdir())
    assert pngs == [f"{episodes[0].episode_id}.png", f"{episodes[1].episode_id}.png"]
    import cv2

    image = cv2.imread(str(out / "trajectories" / pngs[0]))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 100
    videos = out / "videos"
    if videos.is_dir() and any(videos.iterdir()):   # MP4 writing may be unavailable
        assert sorted(p.name for p in videos.iterdir()) == [
            f"{episodes[0].episode_id}.mp4", f"{episodes[1].episode_id}.mp4"]
        capture = cv2.VideoCapture(str(videos / f"{episodes[0].episode_id}.mp4"))
        assert capture.isOpened() and capture.read()[0]
        from rimbench.sim.views import video_codec

        if video_codec() == "h264":   # the `video` extra: what browsers play
            import imageio_ffmpeg

            meta = next(imageio_ffmpeg.read_frames(str(videos / f"{episodes[0].episode_id}.mp4")))
            assert meta["codec"] == "h264"


def test_killed_run_resumes_to_the_same_summary(setup, full_run, monkeypatch):
    full_out, full_summary = full_run
    out = setup["root"] / "resumed"
    run(setup, out, episodes=2)
    assert len(read_episode_results(out / "episodes.jsonl")) == 2
    # a kill in the middle of writing the next record leaves half a line
    with open(out / "episodes.jsonl", "ab") as f:
        f.write(b'{"episode_id": "2", "scene_id": "rimbench-v1/hou')
    # and a Ctrl-C during the third episode
    monkeypatch.setattr(OraclePolicy, "calls", 0)
    monkeypatch.setattr(OraclePolicy, "interrupt_at", 3)
    with pytest.raises(KeyboardInterrupt):
        run(setup, out, episodes=3)
    text = (out / "episodes.jsonl").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 2   # the half line is gone
    monkeypatch.setattr(OraclePolicy, "interrupt_at", None)
    summary = run(setup, out)          # all episodes of the set: 3
    ids = [json.loads(line)["episode_id"] for line in
           (out / "episodes.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) == 3
    assert metrics_of(summary) == metrics_of(full_summary)
    # same seed -> identical per-episode results (trajectories and actions too)
    assert per_episode(out) == per_episode(full_out)
    # a finished run re-run only rewrites the summary
    again = run(setup, out)
    assert metrics_of(again) == metrics_of(full_summary)
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 3


def test_workers_give_the_same_per_episode_results(setup, full_run):
    full_out, full_summary = full_run
    out = setup["root"] / "workers2"
    summary = run(setup, out, workers=2)
    assert per_episode(out) == per_episode(full_out)
    assert metrics_of(summary) == metrics_of(full_summary)


def test_forward_policy_by_module_path(setup):
    out = setup["root"] / "forward"
    summary = run(setup, out, policy="ForwardPolicy", episodes=1, plots=1)
    (record,) = read_episode_results(out / "episodes.jsonl")
    assert record["actions"] == [int(Action.MOVE_FORWARD)] * 4 + [int(Action.STOP)]
    assert record["steps"] == 5 and summary["episodes"] == 1
    assert summary["policy"] == "test-forward"
    assert (out / "trajectories" / f"{record['episode_id']}.png").is_file()


def test_foreign_out_dir_is_refused(setup, full_run):
    full_out, _ = full_run
    cases = {"benchmark": "objectnav-tiago", "seed": 5, "split": "test",
             "episode_set_hash": "0" * 64, "policy_spec": "random"}
    for field, value in cases.items():
        out = setup["root"] / f"foreign-{field}"
        shutil.copytree(full_out, out)
        info = json.loads((out / "run.json").read_text())
        info[field] = value
        (out / "run.json").write_text(json.dumps(info))
        with pytest.raises(RimbenchError) as err:
            run(setup, out)
        message = str(err.value)
        assert "\n" not in message and str(out) in message and "use another --out" in message
        if field == "benchmark":
            assert message == f"{out} holds objectnav-tiago results; use another --out"
    # a second run into a directory another run is writing to
    from rimbench.tasks.runs import DirectoryLock as _DirectoryLock

    with _DirectoryLock(full_out):
        with pytest.raises(RimbenchError, match="in use by another evaluation run"):
            run(setup, full_out)
    out = setup["root"] / "foreign-camera"
    shutil.copytree(full_out, out)
    with pytest.raises(RimbenchError, match="camera.*width"):
        run(setup, out, camera={"width": 320})
    with pytest.raises(RimbenchError, match="unknown policy|cannot import|no 'Nope'"):
        evaluate(f"{HERE}:Nope", benchmark=setup["benchmark"], split="val",
                 episode_file=setup["episode_file"], out=setup["root"] / "nope", progress=False)


class WanderingOracle(OraclePolicy):
    """The expert's path without its stop (a turn instead): never succeeds on its own."""

    name = "test-wandering-oracle"

    def __init__(self, context, own_stop=True):
        super().__init__(context)
        self.own_stop = own_stop

    def act(self, observations):
        a = super().act(observations)
        return np.where(a == int(Action.STOP), int(Action.TURN_LEFT), a)


def test_oracle_stop_ends_the_episode_in_the_success_region(setup, full_run):
    full_out, _ = full_run
    own = setup["root"] / "wander-own"
    assert run(setup, own, policy="WanderingOracle")["overall"]["success"]["mean"] == 0.0
    assert "oracle_stop" not in json.loads((own / "run.json").read_text())
    out = setup["root"] / "wander"
    summary = run(setup, out, policy="WanderingOracle", oracle_stop=True)
    assert summary["oracle_stop"] is True and summary["overall"]["success"]["mean"] == 1.0
    assert summary["policy_kwargs"] == {"own_stop": False}
    assert "oracle stop" in (out / "summary.md").read_text()
    expert = per_episode(full_out)
    for eid, r in per_episode(out).items():
        # the expert stops on its first step in the region, so the oracle stop does the same
        assert r["actions"][-1] == int(Action.STOP) and r["success"] == 1.0
        assert r["actions"] == expert[eid]["actions"] and r["spl"] == expert[eid]["spl"]
    with pytest.raises(RimbenchError, match="with the oracle stop; use another --out"):
        run(setup, out, policy="WanderingOracle")
    with pytest.raises(RimbenchError, match="without the oracle stop; use another --out"):
        run(setup, own, oracle_stop=True, policy="WanderingOracle")
    with pytest.raises(RimbenchError, match="cannot withhold its own stop"):
        run(setup, setup["root"] / "oracle-own", oracle_stop=True)


def test_records_name_shipped_files_relative_to_the_data_root(setup, tmp_path):
    """run.json must not name this machine's checkout: a shipped benchmark file is recorded
    as tasks/NAME.toml (a user's own file keeps the path it was given)."""
    from rimbench.resources import recorded_path
    from rimbench.tasks.runs import new_run_info

    shipped = get_benchmark("objectnav-habitat")
    assert recorded_path(shipped.path) == "tasks/objectnav-habitat.toml"
    assert recorded_path(shipped.episode_file("val")) == "tasks/episodes/objectnav-habitat/val.json.gz"
    assert recorded_path(setup["benchmark"]) == setup["benchmark"]
    episodes = EpisodeSet.load(shipped.episode_file("val"))
    info = new_run_info(shipped, "val", episodes, shipped.episode_file("val"), "random", {},
                        shipped.camera(), 0, False)
    assert info["benchmark_file"] == "tasks/objectnav-habitat.toml"
    assert not Path(info["episode_file"]).is_absolute()
