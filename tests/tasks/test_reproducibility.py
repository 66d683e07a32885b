"""Every built-in policy gives the same per-episode records with 1 or 2 workers and across a
kill -9 at a random moment followed by a resume (learned policies: the same actions).

The random policy drew every episode from one stream, so a resumed or parallel run replayed
other episodes' draws; each episode now gets its own policy seed from (run seed, episode id).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rimbench.tasks.metrics import DEFAULT_KEYS
from rimbench.tasks.results import read_episode_results
from tests.tasks.small_task import small_task

MAX_STEPS = 40
LEARNED = ("rim", "gru", "episodic")
POLICIES = ("random", "fbe", "oracle", *LEARNED)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from rimbench.policies.checkpoint import save_checkpoint
    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model

    root = tmp_path_factory.mktemp("reproducibility")
    bench, episodes = small_task(root, MAX_STEPS, per_house=4)
    import dataclasses

    import torch

    # untrained tiny models on the shipped encoder's features: what is compared is the plumbing
    config = dataclasses.replace(CONFIGS["tiny"], rgb_dim=256, depth_dim=128)
    checkpoints = {}
    for kind in LEARNED:
        torch.manual_seed(1)
        checkpoints[kind] = save_checkpoint(root / f"{kind}.safetensors",
                                            make_model(kind, config), config)
    return {"root": root, "benchmark": str(bench),
            "episode_file": str(episodes), "checkpoints": checkpoints}


def command(setup, policy, out, workers=1):
    args = [sys.executable, "-m", "rimbench.cli", "run", "--policy", policy,
            "--benchmark", setup["benchmark"], "--episode-file", setup["episode_file"],
            "--plots", "0", "--workers", str(workers), "--seed", "3", "--out", str(out)]
    if policy in LEARNED:
        args += ["--checkpoint", str(setup["checkpoints"][policy])]
    return args


def records(out, learned: bool):
    keys = ("actions",) if learned else (*DEFAULT_KEYS, "trajectory", "actions", "seed")
    return {r["episode_id"]: {k: r[k] for k in keys}
            for r in read_episode_results(Path(out) / "episodes.jsonl")}


def run_cli(args):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]


def kill_at_random_moment(args, results: Path, rng: np.random.Generator) -> None:
    """Start the run, wait for its first finished episode, kill -9 it a random 0-2 s later."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if results.is_file() and results.stat().st_size > 0:
            time.sleep(float(rng.uniform(0.0, 2.0)))
            break
        time.sleep(0.05)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize("policy", POLICIES)
def test_same_records_with_workers_and_across_a_kill(setup, policy):
    root, learned = setup["root"], policy in LEARNED
    clean, parallel, killed = (root / f"{policy}-{name}" for name in ("clean", "w2", "killed"))
    run_cli(command(setup, policy, clean))
    expected = records(clean, learned)
    assert len(expected) == 4
    run_cli(command(setup, policy, parallel, workers=2))
    assert records(parallel, learned) == expected
    rng = np.random.default_rng(POLICIES.index(policy))
    kill_at_random_moment(command(setup, policy, killed), killed / "episodes.jsonl", rng)
    run_cli(command(setup, policy, killed))   # resume
    assert records(killed, learned) == expected
    ids = [r["episode_id"] for r in read_episode_results(killed / "episodes.jsonl")]
    assert len(ids) == len(set(ids)) == 4


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["gru", "rim"])
def test_a_learned_policy_in_the_workers_takes_the_same_actions(setup, policy):
    """`--policy-in-workers`: a copy of the model beside each env (batch 1) takes the actions
    of the batched one in one process, drawn moves included (their streams are per episode).
    RIM's map state is computed from its weights, so it must hold no autograd graph to pickle."""
    root = setup["root"]
    one, two = root / f"{policy}-sample-one", root / f"{policy}-sample-w2-in-workers"
    run_cli(command(setup, policy, one) + ["--sample"])
    run_cli(command(setup, policy, two, workers=2) + ["--sample", "--policy-in-workers"])
    assert records(two, True) == records(one, True) and len(records(one, True)) == 4


def test_random_policy_episodes_differ_but_repeat():
    """The per-episode streams are distinct (not one stream restarted) and repeat per seed."""
    from rimbench.policies.base import PolicyContext, policy_seed
    from rimbench.policies.random import RandomPolicy

    context = PolicyContext.from_benchmark("objectnav-habitat", measure_camera=False)

    def actions(episode_id, slot=0):
        policy = RandomPolicy(context)
        for i in range(slot + 1):
            policy.reset(i, 0, seed=policy_seed(3, "other"))
        policy.reset(slot, 0, seed=policy_seed(3, episode_id))
        batch = {"objectgoal": np.zeros((slot + 1, 1), np.int64)}
        return [int(policy.act(batch)[slot]) for _ in range(50)]

    assert actions("a") == actions("a", slot=1)
    assert actions("a") != actions("b")
    assert policy_seed(3, "a") != policy_seed(4, "a")


def test_runs_identify_checkpoints_by_content(setup, tmp_path):
    """Retraining into the same path and re-running the same command is refused, not mixed."""
    import dataclasses

    import torch

    from rimbench.errors import RimbenchError
    from rimbench.io import file_sha256
    from rimbench.policies.checkpoint import save_checkpoint
    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model
    from rimbench.tasks.evaluation import evaluate
    from rimbench.tasks.leaderboard import leaderboard

    checkpoint = tmp_path / "gru.safetensors"
    checkpoint.write_bytes(Path(setup["checkpoints"]["gru"]).read_bytes())
    out = tmp_path / "run"

    def run(episodes):
        return evaluate("gru", benchmark=setup["benchmark"], split="val",
                        episode_file=setup["episode_file"], episodes=episodes, out=out,
                        plots=0, progress=False, policy_kwargs={"checkpoint": str(checkpoint)})

    summary = run(1)
    weights = summary["weights"]
    assert weights["checkpoint_sha256"] == file_sha256(checkpoint)
    assert weights["encoder"] == "small-cnn" and len(weights["encoder_fingerprint"]) == 16
    assert json_of(out / "run.json")["weights"] == weights
    board = leaderboard([out], out=tmp_path / "board")
    assert weights["checkpoint_sha256"][:12] in board
    assert weights["checkpoint_sha256"] in (tmp_path / "board" / "leaderboard.csv").read_text()

    config = dataclasses.replace(CONFIGS["tiny"], rgb_dim=256, depth_dim=128)
    torch.manual_seed(2)
    save_checkpoint(checkpoint, make_model("gru", config), config)   # "retrained" in place
    with pytest.raises(RimbenchError, match="other weights: checkpoint_sha256") as info:
        run(2)
    assert "\n" not in str(info.value)
    assert len(read_episode_results(out / "episodes.jsonl")) == 1   # nothing mixed in


def json_of(path):
    import json

    return json.loads(Path(path).read_text())
