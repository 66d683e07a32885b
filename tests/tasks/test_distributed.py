"""`--backend ray` gives the records of `--workers 1` (by episode id, timing aside) on a local
Ray cluster the test starts itself, an episode whose worker dies mid-episode is re-run and
written once, and `--shard i/n` + `rimbench merge` give the unsharded run."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from rimbench.errors import RimbenchError
from rimbench.policies.random import RandomPolicy
from rimbench.tasks.distributed import merge_shards, parse_shard
from rimbench.tasks.evaluation import evaluate
from rimbench.tasks.leaderboard import load_summary
from rimbench.tasks.results import read_episode_results
from tests.tasks.small_task import small_task

ROOT = Path(__file__).resolve().parents[2]
MAX_STEPS = 16


class DiesOnce(RandomPolicy):
    """The random policy, whose process exits on its 4th step the first time any process
    runs it (a marker file says it happened): a Ray worker killed mid-episode."""

    def __init__(self, context, marker: str = "", **kwargs):
        super().__init__(context, **kwargs)
        self.marker, self.steps = Path(marker), 0

    def act(self, observations):
        self.steps += 1
        if self.steps == 4 and not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os._exit(1)
        return super().act(observations)


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    root = tmp_path_factory.mktemp("distributed")
    bench, episodes = small_task(root, MAX_STEPS, per_house=4)
    return {"benchmark": str(bench), "episode_file": str(episodes)}


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray", reason="Ray is the optional extra rimbench[ray]")
    # the workers import this checkout's rimbench and tests, as this process does
    path = os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path, "MUJOCO_GL": "egl"}})
    yield ray
    ray.shutdown()


def run(task, policy, out, **options) -> dict:
    evaluate(policy, benchmark=task["benchmark"], split="val", episode_file=task["episode_file"],
             out=out, plots=0, progress=False, seed=5, **options)
    return records(out)


def records(out) -> dict:
    return {r["episode_id"]: {k: v for k, v in r.items() if k != "wall_time_s"}
            for r in read_episode_results(Path(out) / "episodes.jsonl")}


@pytest.mark.parametrize("policy", ["fbe"])   # random: in the dead-worker test
def test_ray_gives_the_records_of_one_process(task, tmp_path, ray_cluster, policy):
    one = run(task, policy, tmp_path / "one", workers=1)
    on_ray = run(task, policy, tmp_path / "ray", backend="ray", workers=2)
    assert len(one) == 4 and on_ray == one
    assert any(len(r["actions"]) > 1 for r in one.values())


def test_a_dead_worker_reruns_its_episode_once(task, tmp_path, ray_cluster):
    marker = tmp_path / "died"
    plain = run(task, "random", tmp_path / "plain", workers=1)
    out = tmp_path / "dies"
    evaluate(f"{__name__}:DiesOnce", benchmark=task["benchmark"], split="val",
             episode_file=task["episode_file"], out=out, plots=0, progress=False, seed=5,
             backend="ray", workers=2, policy_kwargs={"marker": str(marker)})
    assert marker.exists()   # a worker did die
    lines = (out / "episodes.jsonl").read_text().splitlines()
    ids = [json.loads(line)["episode_id"] for line in lines]
    assert sorted(ids) == sorted(plain) and len(ids) == len(set(ids))
    assert records(out) == plain


@pytest.mark.slow
def test_demos_on_ray_are_the_local_ones(tmp_path, ray_cluster, encoder_file):
    import numpy as np

    from rimbench.training.demos import collect_demos

    options = dict(benchmark="objectnav-habitat", split="val", episodes=2, per_house=2,
                   expert="shortest", encoder=encoder_file, progress=False)
    local = collect_demos(tmp_path / "local", **options)
    on_ray = collect_demos(tmp_path / "ray", backend="ray", workers=2, **options)
    shards = sorted(p.name for p in (tmp_path / "local" / "shards").iterdir())
    assert len(shards) == 1 and shards == sorted(p.name for p in (tmp_path / "ray" /
                                                                  "shards").iterdir())
    for name in shards:
        a, b = (np.load(tmp_path / d / "shards" / name) for d in ("local", "ray"))
        assert sorted(a.files) == sorted(b.files)
        assert all(np.array_equal(a[k], b[k]) for k in a.files)
    assert on_ray.stats() == local.stats()


def test_shards_merge_into_the_unsharded_run(task, tmp_path):
    whole = run(task, "random", tmp_path / "whole")
    for i in range(3):
        run(task, "random", tmp_path / f"s{i}", shard=f"{i}/3")
    assert sum(len(records(tmp_path / f"s{i}")) for i in range(3)) == len(whole)
    with pytest.raises(RimbenchError, match=r"shard 0/3 of 4 episodes.*not a leaderboard"):
        load_summary(tmp_path / "s0")
    with pytest.raises(RimbenchError, match=r"shard 2/3 is missing"):
        merge_shards(tmp_path / "partial", [tmp_path / "s0", tmp_path / "s1"])
    merged = merge_shards(tmp_path / "merged", [tmp_path / f"s{i}" for i in (2, 0, 1)])
    assert records(tmp_path / "merged") == whole and merged["episodes"] == len(whole)
    assert [r["episode_index"] for r in read_episode_results(tmp_path / "merged" /
                                                              "episodes.jsonl")] == [0, 1, 2, 3]
    assert load_summary(tmp_path / "merged")["overall"] == load_summary(tmp_path / "whole")["overall"]
    # the merged folder is the unsharded run's: the plain command resumes it (nothing to do)
    assert run(task, "random", tmp_path / "merged") == whole


def test_merge_and_resume_refuse_other_runs(task, tmp_path):
    run(task, "random", tmp_path / "a", shard="0/2")
    evaluate("random", benchmark=task["benchmark"], split="val", episode_file=task["episode_file"],
             out=tmp_path / "b", plots=0, progress=False, seed=6, shard="1/2")
    with pytest.raises(RimbenchError, match=r"^\S*b holds results of seed 5 \(not 6\)"):
        merge_shards(tmp_path / "m", [tmp_path / "a", tmp_path / "b"])
    info = json.loads((tmp_path / "a" / "run.json").read_text())
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "run.json").write_text(json.dumps({k: v for k, v in info.items()
                                                         if k != "shard"}))
    with pytest.raises(RimbenchError, match="c is not a shard"):
        merge_shards(tmp_path / "m", [tmp_path / "a", tmp_path / "c"])
    with pytest.raises(RimbenchError, match="both shard 0/2"):
        merge_shards(tmp_path / "m", [tmp_path / "a", tmp_path / "a"])
    with pytest.raises(RimbenchError, match=r"holds results of shard 0/2 of 4 episodes \(not "
                                            r"shard 1/2"):
        run(task, "random", tmp_path / "a", shard="1/2")
    for bad in ("2/2", "1", "a/b", "0/0"):
        with pytest.raises(RimbenchError, match="shard"):
            parse_shard(bad)
    assert not (tmp_path / "m").exists()


def test_ray_missing_is_one_line(monkeypatch, task, tmp_path):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray here")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(RimbenchError, match=r"^--backend ray needs Ray: pip install rimbench\[ray\]$"):
        run(task, "random", tmp_path / "x", backend="ray")
    assert not (tmp_path / "x").exists()


def test_demo_shards_are_the_whole_collection(tmp_path, encoder_file):
    """`demos collect --shard i/n` collects the i-th part of the houses, each house's demos
    those of the unsharded folder, and the parts train as one set."""
    import numpy as np

    from rimbench.training.demos import DemoSet, collect_demos

    options = dict(benchmark="objectnav-habitat", split="val", episodes=3, per_house=1,
                   expert="shortest", encoder=encoder_file, progress=False)
    whole = collect_demos(tmp_path / "whole", **options)
    parts = [collect_demos(tmp_path / f"part{i}", shard=f"{i}/2", **options) for i in range(2)]
    names = [sorted(p.name for p in (tmp_path / f"part{i}" / "shards").iterdir()) for i in range(2)]
    assert sorted(len(n) for n in names) == [1, 2]
    assert sorted(names[0] + names[1]) == sorted(p.name for p in (tmp_path / "whole" / "shards").iterdir())
    for i, shard_names in enumerate(names):
        for name in shard_names:
            a, b = (np.load(tmp_path / d / "shards" / name) for d in ("whole", f"part{i}"))
            assert all(np.array_equal(a[k], b[k]) for k in a.files)
    joined = DemoSet([tmp_path / "part0", tmp_path / "part1"])
    assert len(joined.episodes) == len(whole.episodes) == sum(len(p.episodes) for p in parts)
    assert sorted(len(e.action) for e in joined.episodes) == sorted(len(e.action) for e in whole.episodes)
    with pytest.raises(RimbenchError, match=r"part0: holds demos with another shard"):
        collect_demos(tmp_path / "part0", shard="1/2", **options)
    with pytest.raises(RimbenchError, match=r"shard '2/2': expected 0 <= I < N"):
        collect_demos(tmp_path / "bad", shard="2/2", **options)
