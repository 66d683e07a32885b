"""Demonstrations, the trainer and the learned policies, end to end at tiny scale.

A tiny random small-CNN encoder file and two shortest-path demos in one val house are made
once per module; the trainer's tiny config trains on them in seconds.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from rimbench.errors import RimbenchError
from rimbench.policies.encoders import SmallCNNConfig, SmallCNNEncoder
from rimbench.tasks.actions import Action
from rimbench.training.demos import DemoSet, collect_demos, demo_summary, refeature_demos
from rimbench.tasks.targets import egocentric_map, semantic_targets
from rimbench.training.trainer import get_train_config, train

BENCH = "objectnav-habitat"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory, encoder_file):
    out = tmp_path_factory.mktemp("demos") / "shortest"
    collect_demos(out, benchmark=BENCH, split="val", episodes=3, per_house=3, expert="shortest",
                  encoder=encoder_file, progress=False)
    return out


# ----------------------------------------------------------------------------- targets

def test_semantic_targets_count_pixels():
    sem = np.full((10, 20, 1), -1, np.int32)
    sem[:2, :10] = 4          # 20 px = 10%
    sem[9, 19] = 2            # 1 px = 0.5%
    presence, area = semantic_targets(sem, 21)
    assert area[4] == pytest.approx(0.1) and area[2] == pytest.approx(0.005)
    assert presence[4] and presence[2] and not presence[0]
    assert area.sum() == pytest.approx(0.105)


def test_egocentric_map_puts_an_obstacle_ahead_and_left():
    n, res = 200, 0.05
    half = n * res / 2
    obstacle = np.zeros((n, n), bool)
    explored = np.zeros((n, n), bool)
    # an obstacle at world (0.1, 2.1): with heading +90 deg it is 2.1 m ahead, 0.1 m right
    i, j = int((0.1 + half) / res), int((2.1 + half) / res)
    obstacle[i, j] = True
    ego = egocentric_map(obstacle, explored, res, half, (0.0, 0.0), math.pi / 2, cells=48, cell=0.25)
    rows, cols = np.nonzero(ego[0])
    assert list(rows) == [24 + 8] and list(cols) == [24 - 1]
    # heading 0: the same cell is 0.1 m ahead, 2.1 m to the left
    ego = egocentric_map(obstacle, explored, res, half, (0.0, 0.0), 0.0, cells=48, cell=0.25)
    rows, cols = np.nonzero(ego[0])
    assert list(rows) == [24] and list(cols) == [24 + 8]
    assert not ego[1].any()


# ----------------------------------------------------------------------------- demos

def test_demos_are_successful_compact_and_consistent(demo_dir):
    demos = DemoSet(demo_dir)
    assert len(demos) == 3
    for ep in demos.episodes:
        assert ep.meta["success"] == 1.0
        assert ep.action[-1] == Action.STOP and (ep.action[:-1] != Action.STOP).all()
        assert ep.rgb.shape == (len(ep), 16) and ep.rgb.dtype == np.float16
        maps = demos.map_target(ep, np.arange(len(ep)))
        assert maps.shape == (len(ep), 2, 48, 48)
        # the explored area only grows in a fixed world frame; egocentrically it is non-empty
        assert maps[:, 1].any(axis=(1, 2)).all()
        # gps is relative to the start: zero at step 0
        assert np.allclose(ep.gps[0], 0.0, atol=1e-5)
    stats = demos.stats()
    assert stats["success"] == 1.0 and stats["inflection_coefficient"] > 1.0
    manifest = json.loads((demo_dir / "manifest.json").read_text())
    assert manifest["stats"]["episodes"] == 3 and manifest["config"]["expert"] == "shortest"
    # each shard names the content of the house it was collected in
    from rimbench.scenes.house import load_house

    for shard in manifest["shards"]:
        assert shard["scene_hash"] == load_house(shard["seed"]).content_hash


def test_demo_collection_resumes_and_refuses_another_config(demo_dir, encoder_file):
    shard = next((demo_dir / "shards").glob("*.npz"))
    before = shard.stat().st_mtime_ns
    collect_demos(demo_dir, benchmark=BENCH, split="val", episodes=3, per_house=3, expert="shortest",
                  encoder=encoder_file, progress=False)
    assert shard.stat().st_mtime_ns == before          # nothing redone
    with pytest.raises(RimbenchError, match="another expert"):
        collect_demos(demo_dir, benchmark=BENCH, split="val", episodes=3, per_house=3,
                      expert="explore", encoder=encoder_file, progress=False)


def test_perturbed_demos_train_on_the_expert_labels(tmp_path, encoder_file):
    from rimbench.training.trainer import training_sequences

    out = tmp_path / "dart"
    demos = collect_demos(out, benchmark=BENCH, split="val", episodes=2, per_house=2, expert="shortest",
                          encoder=encoder_file, perturb=0.3, progress=False)
    assert demos.stats()["perturbed_steps"] > 0 and demos.stats()["success"] == 1.0
    seqs = training_sequences(demos, 2.0, 4, with_map=False)
    for ep, seq in zip(demos.episodes, seqs):
        keep = ep.keep()
        assert (seq.action == ep.label[keep]).all()                 # targets: the expert's choices
        assert (seq.prev_action[1:] == ep.action[keep][:-1]).all()  # inputs: what was executed
        assert (ep.label != ep.action).any()
    # "intended": the inputs are the expert's labels, so a perturbed step is fed as meant...
    intended = training_sequences(demos, 2.0, 4, with_map=False, prev_action="intended")
    for ep, seq, plain in zip(demos.episodes, intended, seqs):
        keep = ep.keep()
        assert (seq.prev_action[1:] == ep.label[keep][:-1]).all() and seq.prev_action[0] == 4
        assert (seq.prev_action != plain.prev_action).any()
        assert (seq.action == plain.action).all() and (seq.weight == plain.weight).all()
    # ...but a learner-driven (DAgger) episode is fed what ran: the learner meant its actions
    demos.episodes[0].meta["driven"] = True
    driven = training_sequences(demos, 2.0, 4, with_map=False, prev_action="intended")[0]
    assert (driven.prev_action == seqs[0].prev_action).all()
    with pytest.raises(RimbenchError, match="prev_action='label'"):
        training_sequences(demos, 2.0, 4, with_map=False, prev_action="label")
    with pytest.raises(RimbenchError, match="another perturb"):
        collect_demos(out, benchmark=BENCH, split="val", episodes=2, per_house=2, expert="shortest",
                      encoder=encoder_file, perturb=0.1, progress=False)
    with pytest.raises(RimbenchError, match="perturb=1.5"):
        collect_demos(tmp_path / "bad", benchmark=BENCH, split="val", episodes=2, expert="shortest",
                      encoder=encoder_file, perturb=1.5, progress=False)


def test_refeature_rerenders_the_recorded_steps(demo_dir, encoder_file, tmp_path):
    """Re-rendering at the recorded poses reproduces the recorded features; another encoder
    changes only the features."""
    same = refeature_demos(demo_dir, tmp_path / "same", encoder=encoder_file, progress=False)
    other_file = tmp_path / "other.safetensors"
    SmallCNNEncoder(SmallCNNConfig(rgb_channels=(8, 8, 16, 16, 16), depth_channels=(8, 8, 8, 16, 16),
                                   rgb_dim=16, depth_dim=16, input_size=(30, 40)), seed=4).save(other_file)
    other = refeature_demos(demo_dir, tmp_path / "other", encoder=str(other_file), progress=False)
    original = DemoSet(demo_dir)
    def relative(x, y):      # per-step mean |x - y| over the mean |x|
        return np.abs(x - y).mean(axis=1) / np.abs(x).mean(axis=1)

    for a, b, c in zip(original.episodes, same.episodes, other.episodes):
        ra, rb = a.rgb.astype(np.float32), b.rgb.astype(np.float32)
        # (a pixel on an edge may flip with the float32 poses: a few steps differ slightly)
        assert np.median(relative(ra, rb)) < 1e-3 and relative(ra, rb).max() < 0.1
        da, db = a.depth.astype(np.float32), b.depth.astype(np.float32)
        assert np.median(relative(da, db)) < 1e-3 and relative(da, db).max() < 0.1
        # one step off is far away: the poses, not the house alone, decide the features
        assert relative(ra[1:], rb[:-1]).mean() > 0.1
        assert not np.allclose(c.rgb.astype(np.float32), ra, atol=1e-4)
        for name in ("action", "label", "gps", "compass", "collided", "map_bits", "presence_bits",
                     "area", "position", "yaw"):
            assert np.array_equal(getattr(a, name), getattr(c, name)), name
        assert a.meta == c.meta
    manifest = json.loads((tmp_path / "other" / "manifest.json").read_text())
    assert manifest["config"]["encoder"] == str(other_file)
    assert manifest["config"]["encoder_fingerprint"] == SmallCNNEncoder.load(other_file).fingerprint
    assert manifest["refeatured_from"]["encoder"] == encoder_file
    assert manifest["stats"]["steps"] == original.stats()["steps"]
    shard = next((tmp_path / "other" / "shards").glob("*.npz"))
    before = shard.stat().st_mtime_ns
    refeature_demos(demo_dir, tmp_path / "other", encoder=str(other_file), progress=False)
    assert shard.stat().st_mtime_ns == before          # resumed: nothing redone
    with pytest.raises(RimbenchError, match="another source, encoder, camera or cell head"):
        refeature_demos(demo_dir, tmp_path / "other", encoder=encoder_file, progress=False)
    with pytest.raises(RimbenchError, match="source folder"):
        refeature_demos(demo_dir, demo_dir, encoder=encoder_file, progress=False)
    # a refeatured folder can grow by collection; it keeps saying where its first shards came from
    grown = collect_demos(tmp_path / "same", benchmark=BENCH, split="val", episodes=4, per_house=3,
                          expert="shortest", encoder=encoder_file, progress=False)
    assert len(grown) == 4 and len({e.meta["scene_id"] for e in grown.episodes}) == 2
    manifest = json.loads((tmp_path / "same" / "manifest.json").read_text())
    assert manifest["refeatured_from"]["demos"] == str(demo_dir)


def test_demo_set_errors(tmp_path):
    with pytest.raises(RimbenchError, match="not a demo folder"):
        DemoSet(tmp_path)
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(RimbenchError, match="manifest"):
        DemoSet(tmp_path)


# ----------------------------------------------------------------------------- trainer

@pytest.mark.slow
def test_tiny_rim_overfits_the_demos(demo_dir, tmp_path):
    best = train("rim", demo_dir, tmp_path / "rim", config="tiny", progress=False, epochs=80,
                 model_overrides={"dropout": 0.0})
    rows = (tmp_path / "rim" / "log.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,") and len(rows) == 81
    final = rows[-1].split(",")
    assert float(final[8]) >= 0.95              # training action accuracy
    info = json.loads((tmp_path / "rim" / "train.json").read_text())
    assert info["inflection_coefficient"] == DemoSet(demo_dir).inflection_coefficient()
    assert best.is_file() and any((tmp_path / "rim" / "tb").iterdir())


def test_resume_continues_where_it_stopped(demo_dir, tmp_path, monkeypatch):
    import rimbench.training.trainer as trainer

    full = train("gru", demo_dir, tmp_path / "full", config="tiny", progress=False, epochs=3)
    calls = {"n": 0}
    real = trainer._save_trainer_state

    def crash_after_first(*args, **kwargs):
        real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "_save_trainer_state", crash_after_first)
    with pytest.raises(KeyboardInterrupt):
        train("gru", demo_dir, tmp_path / "cut", config="tiny", progress=False, epochs=3)
    monkeypatch.setattr(trainer, "_save_trainer_state", real)
    with pytest.raises(RimbenchError, match="--resume"):
        train("gru", demo_dir, tmp_path / "cut", config="tiny", progress=False, epochs=3)
    train("gru", demo_dir, tmp_path / "cut", config="tiny", progress=False, epochs=3, resume=True)
    from safetensors.torch import load_file

    a = load_file(str(tmp_path / "full" / "last.safetensors"))
    b = load_file(str(tmp_path / "cut" / "last.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_another_architecture(demo_dir, tmp_path):
    train("rim", demo_dir, tmp_path / "r", config="tiny", progress=False, epochs=1)
    with pytest.raises(RimbenchError, match="model_config"):
        train("rim", demo_dir, tmp_path / "r", config="tiny", progress=False, epochs=1, resume=True,
              model_overrides={"map_h": 1, "map_w": 1})
    # another epoch count (a run begun under an older default) names the field and both values
    with pytest.raises(RimbenchError, match="train_config differs .*epochs: 1 in the run, 2 now"):
        train("rim", demo_dir, tmp_path / "r", config="tiny", progress=False, epochs=2, resume=True)
    # a run recorded before later options existed (their defaults are off) still resumes
    info_path = tmp_path / "r" / "train.json"
    info = json.loads(info_path.read_text())
    for key, field in (("train_config", "goal_swap"), ("model_config", "goal_detector"),
                       ("model_config", "goal_film")):
        del info[key][field]
    info_path.write_text(json.dumps(info))
    train("rim", demo_dir, tmp_path / "r", config="tiny", progress=False, epochs=1, resume=True)
    with pytest.raises(RimbenchError, match="model_config"):   # but not into the option turned on
        train("rim", demo_dir, tmp_path / "r", config="tiny", progress=False, epochs=1, resume=True,
              model_overrides={"goal_detector": True})


class _FixedActionModel(torch.nn.Module):
    """Predicts one action at every step (with a zero loss): a hand-countable stop record."""
    kind = "gru"

    def __init__(self, action: int):
        super().__init__()
        self.action = action

    def forward_window(self, batch, state, aux=True):
        logits = torch.zeros(*batch["action"].shape, 6)
        logits[..., self.action] = 1.0
        return {"logits": logits, "state": torch.zeros(1)}

    def loss(self, batch, out):
        return {"total": torch.zeros(())}


def test_stop_statistics_count_the_argmax_stops(demo_dir, tmp_path):
    from rimbench.training.trainer import _Logs, _means, run_batch, training_sequences

    demos = DemoSet(demo_dir)
    seqs = training_sequences(demos, demos.inflection_coefficient(), 6, with_map=False)
    steps = sum(len(s.action) for s in seqs)
    stops = sum(int((s.action == Action.STOP).sum()) for s in seqs)
    assert stops == len(seqs) == 3                 # every successful demo ends with one stop
    always_stop = _means(run_batch(_FixedActionModel(Action.STOP), seqs, window=4))
    assert always_stop["stop_recall"] == 1.0
    assert always_stop["false_stops"] == pytest.approx((steps - stops) / len(seqs))
    assert always_stop["accuracy"] == pytest.approx(stops / steps)
    never = _means(run_batch(_FixedActionModel(Action.MOVE_FORWARD), seqs, window=4))
    assert never["stop_recall"] == 0.0 and never["false_stops"] == 0.0

    # a log.csv begun by a version without these columns keeps its own header on resume
    old = "epoch,opt_step,split,total,action,visual,map,semantic,accuracy,lr,seconds\n"
    (tmp_path / "log.csv").write_text(old)
    logs = _Logs(tmp_path)
    logs.write(0, 1, "val", always_stop, 1e-4, 2.0)
    logs.close()
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0] + "\n" == old and len(rows[1].split(",")) == 11


class _GoalStopModel(_FixedActionModel):
    """Stops at every step when batch row b's goal is goals[b]; moves forward otherwise."""

    def __init__(self, goals):
        super().__init__(Action.STOP)
        self.goals = list(goals)

    def forward_window(self, batch, state, aux=True):
        logits = torch.zeros(*batch["action"].shape, 6)
        for b, g in enumerate(batch["objectgoal"].tolist()):
            logits[b, :, Action.STOP if g == self.goals[b] else Action.MOVE_FORWARD] = 1.0
        return {"logits": logits, "state": torch.zeros(1)}


def test_goal_swap_counts_stops_that_ignore_the_goal(demo_dir):
    """The swapped goal is another category absent from the stop frame; a stop that ignores
    the goal is still a stop under it (swap_stops = stop_recall), a goal-conditioned one is
    not; the swap loss is -log(1 - p(stop)) at the stop, weighted and normalised as L_AP."""
    import math

    from rimbench.training.trainer import _means, run_batch, swapped_goals, training_sequences

    demos = DemoSet(demo_dir)
    seqs = training_sequences(demos, demos.inflection_coefficient(), 6, with_map=False)
    rng = np.random.default_rng(0)
    for _ in range(20):
        for q, g in zip(seqs, swapped_goals(seqs, rng, seqs[0].presence.shape[1]).tolist()):
            assert g != q.goal and q.presence[-1, g] < 0.5
    blind = _means(run_batch(_FixedActionModel(Action.STOP), seqs, window=4, swap_rng=rng))
    assert blind["stop_recall"] == 1.0 and blind["swap_stops"] == 1.0
    assert blind["swap_changed"] == 0.0
    aware = _means(run_batch(_GoalStopModel([q.goal for q in seqs]), seqs, window=4,
                             swap_rng=rng))
    assert aware["stop_recall"] == 1.0 and aware["swap_stops"] == 0.0
    assert aware["swap_changed"] == 1.0              # it moves instead, at every step
    # one window holding every episode: the loss against hand-computed values
    sums = run_batch(_FixedActionModel(Action.STOP), seqs, window=10_000, goal_swap=0.5,
                     swap_rng=rng)
    p_stop = math.e / (math.e + 5)
    want = np.mean([q.weight[-1] * -math.log(1 - p_stop) / q.weight.sum() for q in seqs])
    assert sums["goal_swap"] / sums["n"] == pytest.approx(want, rel=1e-5)
    assert sums["total"] / sums["n"] == pytest.approx(0.5 * want, rel=1e-5)
    assert "goal_swap" not in run_batch(_FixedActionModel(Action.STOP), seqs, window=4)


def test_train_configs():
    paper = get_train_config("paper")
    assert (paper.lr, paper.betas, paper.weight_decay, paper.warmup, paper.clip, paper.batch,
            paper.epochs, paper.window) == (3e-4, (0.9, 0.98), 0.01, 2500, 5.0, 32, 25, 200)
    with pytest.raises(RimbenchError, match="unknown training config"):
        get_train_config("huge")


# ----------------------------------------------------------------------------- policies

@pytest.fixture(scope="module")
def checkpoints(demo_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    return {kind: train(kind, demo_dir, root / kind, config="tiny", progress=False, epochs=2)
            for kind in ("rim", "gru", "episodic")}


@pytest.mark.parametrize("kind", ["rim", "gru", "episodic"])
def test_learned_policy_runs_an_episode(kind, checkpoints):
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv(BENCH, split="val")
    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    policy = make_policy(kind, context, checkpoint=str(checkpoints[kind]))
    obs, _ = env.reset(options={"episode_index": 0})
    policy.reset(0, int(obs["objectgoal"][0]))
    for _ in range(12):
        batch = {k: v[None] for k, v in obs.items()}
        action = int(policy.act(batch)[0])
        assert 0 <= action < 6
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()


@pytest.mark.parametrize("kind", ["rim", "episodic"])
def test_policy_at_inference_sees_what_it_was_trained_on(kind, demo_dir, checkpoints):
    """Replaying a demo through the env and the LearnedPolicy gives the logits the trainer
    computes on that demo's stored features: same features, pose, goal, previous action and
    step counter, and the same memory carried from step to step."""
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext
    from rimbench.policies.layers import detach_state
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.env import ObjectNavEnv
    from rimbench.tasks.episodes import generate_episode_set
    from rimbench.training.trainer import make_batch, training_sequences, windows

    demos = DemoSet(demo_dir)
    shard = demos.manifest["shards"][0]
    index = next(i for i, e in enumerate(demos.episodes) if not e.collided.any())
    ep = demos.episodes[index]
    episodes = generate_episode_set(get_benchmark(BENCH), "val", seeds=[shard["seed"]], per_house=shard["requested"],
                                    progress=False)
    env = ObjectNavEnv(BENCH, split="val", episodes=episodes)
    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    policy = make_policy(kind, context, checkpoint=str(checkpoints[kind]))
    obs, _ = env.reset(options={"episode_index": index})
    policy.reset(0, int(obs["objectgoal"][0]))
    live = []
    for t in range(len(ep)):
        policy.act({k: v[None] for k, v in obs.items()})
        live.append(policy.slots.last_logits[0].numpy().copy())
        policy.executed(0, int(ep.action[t]))          # what the demo executed, as in training
        obs, *_ = env.step(int(ep.action[t]))
    env.close()

    seq = training_sequences(demos, demos.inflection_coefficient(), 6, with_map=False)[index]
    model, state, trained = policy.model, None, []
    with torch.no_grad():
        for start in windows([seq], 16):
            batch = make_batch([seq], start, 16)
            out = model.forward_window(batch, state, aux=False)
            state = detach_state(out["state"])
            trained.append(out["logits"][0][batch["mask"][0]].numpy())
    trained, live = np.concatenate(trained), np.stack(live)
    assert len(trained) == len(live) > 16                       # more than one TBPTT window
    # the replay renders the same frames (measured: 2e-7 of the logit scale apart)
    assert np.abs(trained - live).max() < 1e-3 * np.abs(trained).max()
    assert (trained.argmax(1) == live.argmax(1)).all()


def test_collision_rule_takes_the_next_best_from_the_same_logits(checkpoints):
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext

    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    policy = make_policy("rim", context, checkpoint=str(checkpoints["rim"]))
    policy.reset(0, 3)
    rng = np.random.default_rng(0)
    obs = {"rgb": rng.integers(0, 255, (1, 48, 64, 3), dtype=np.uint8),
           "depth": rng.uniform(0.5, 5, (1, 48, 64, 1)).astype(np.float32),
           "gps": np.zeros((1, 2), np.float32), "compass": np.zeros((1, 1), np.float32),
           "objectgoal": np.array([[3]])}
    # force "move_forward" as the best action so the collision case is the one tested
    calls = {"n": 0}
    real_step = policy.model.step

    def step(obs_t, state):
        calls["n"] += 1
        logits, new = real_step(obs_t, state)
        logits = torch.tensor([[0.0, 5.0, 4.0, 3.0, 2.0, 1.0]])
        return logits, new

    policy.model.step = step
    assert policy.act(obs)[0] == Action.MOVE_FORWARD
    # the pose did not change: blocked; next best from the same logits, model not re-run
    assert policy.act(obs)[0] == Action.TURN_LEFT and calls["n"] == 1
    assert policy.slots.step_index[0] == 1 and policy.slots.prev_action[0] == Action.MOVE_FORWARD
    # turn_left "failed" too (pose unchanged again): masks accumulate
    assert policy.act(obs)[0] == Action.TURN_RIGHT and calls["n"] == 1
    # the pose changes: masks reset, the model runs again
    obs["compass"] = np.full((1, 1), -0.5, np.float32)
    assert policy.act(obs)[0] == Action.MOVE_FORWARD and calls["n"] == 2
    assert policy.slots.step_index[0] == 2 and policy.slots.prev_action[0] == Action.MOVE_FORWARD


def _fixed_logits_policy(checkpoint, logits, **kwargs):
    """A gru policy whose model always returns `logits`, and one still observation."""
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext

    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    policy = make_policy("gru", context, checkpoint=str(checkpoint), **kwargs)
    policy.reset(0, 3)
    real_step = policy.model.step
    policy.model.step = lambda obs_t, state: (torch.tensor([logits]), real_step(obs_t, state)[1])
    rng = np.random.default_rng(1)
    obs = {"rgb": rng.integers(0, 255, (1, 48, 64, 3), dtype=np.uint8),
           "depth": rng.uniform(0.5, 5, (1, 48, 64, 1)).astype(np.float32),
           "gps": np.zeros((1, 2), np.float32), "compass": np.zeros((1, 1), np.float32),
           "objectgoal": np.array([[3]])}
    return policy, obs


def test_withheld_stop_takes_the_next_best_action(checkpoints):
    """own_stop=False (the evaluation's oracle stop): `stop` is never chosen, also not as the
    next best after a collision; by default the same logits give `stop`."""
    chosen = {}
    for own_stop in (True, False):
        policy, obs = _fixed_logits_policy(checkpoints["gru"], [5.0, 4.0, 1.0, 3.0, 2.0, 0.0],
                                           own_stop=own_stop)
        chosen[own_stop] = [int(policy.act(obs)[0]) for _ in range(3)]   # pose never changes
    assert chosen[True][0] == Action.STOP
    assert chosen[False] == [Action.MOVE_FORWARD, Action.TURN_RIGHT, Action.LOOK_UP]


def test_stop_threshold_takes_the_argmax_stop_only_when_likely_enough(checkpoints):
    """stop_threshold=tau: an argmax stop below tau gives the next best action; at or above
    tau it stops; 0 is plain argmax; a threshold outside [0, 1) is refused."""
    logits = [1.0, 0.5, 0.9, 0.0, 0.0, 0.0]   # stop is the argmax, at p = 0.28
    p_stop = float(torch.softmax(torch.tensor(logits), -1)[0])
    for tau, want in ((0.0, Action.STOP), (p_stop - 1e-3, Action.STOP),
                      (p_stop + 1e-3, Action.TURN_LEFT), (0.5, Action.TURN_LEFT)):
        policy, obs = _fixed_logits_policy(checkpoints["gru"], logits, stop_threshold=tau)
        assert policy.act(obs)[0] == want, tau
    with pytest.raises(RimbenchError, match="stop_threshold"):
        _fixed_logits_policy(checkpoints["gru"], logits, stop_threshold=1.0)


def test_stop_gate_stops_only_when_the_detector_sees_the_goal(checkpoints, tmp_path):
    """stop_gate=g: with the same stop-argmax logits, the policy stops when its goal
    detector says the goal (category 3 here) is in view and takes the next best action when
    it says it is not; a checkpoint without a detector is refused."""
    import dataclasses

    from rimbench.policies.checkpoint import load_checkpoint, save_checkpoint
    from rimbench.policies.registry import make_model

    plain = load_checkpoint(checkpoints["gru"])
    config = dataclasses.replace(plain.config, goal_detector=True)
    model = make_model("gru", config)
    model.load_state_dict(plain.state_dict(), strict=False)   # the detector stays new
    C = config.num_categories
    logits = [5.0, 4.0, 1.0, 3.0, 2.0, 0.0]
    for goal_logit, want in ((12.0, Action.STOP), (-12.0, Action.MOVE_FORWARD)):
        with torch.no_grad():
            last = model.encoder.detector.net[-1]
            last.weight.zero_()
            last.bias[:C] = -goal_logit          # every other category: the opposite
            last.bias[3] = goal_logit
        path = save_checkpoint(tmp_path / f"gru-det{goal_logit:+.0f}.safetensors", model, config,
                               plain.checkpoint_extra)
        policy, obs = _fixed_logits_policy(path, logits, stop_gate=0.5)
        assert policy.act(obs)[0] == want, goal_logit
        ungated, obs = _fixed_logits_policy(path, logits)
        assert ungated.act(obs)[0] == Action.STOP
    with pytest.raises(RimbenchError, match="no goal detector"):
        _fixed_logits_policy(checkpoints["gru"], logits, stop_gate=0.5)
    with pytest.raises(RimbenchError, match="stop_gate"):
        _fixed_logits_policy(path, logits, stop_gate=1.0)


def test_stop_area_stops_only_when_the_goal_fills_enough_of_the_frame(checkpoints, tmp_path):
    """stop_area=a: the detector sees the goal (category 3) either way; the policy stops
    when it puts the goal's pixel fraction at 0.10 (a near goal) and not at 0.005 (one seen
    from metres away), with the stop gate on or off; out-of-range values are refused."""
    import dataclasses
    import math

    from rimbench.policies.checkpoint import load_checkpoint, save_checkpoint
    from rimbench.policies.registry import make_model

    plain = load_checkpoint(checkpoints["gru"])
    config = dataclasses.replace(plain.config, goal_detector=True)
    model = make_model("gru", config)
    model.load_state_dict(plain.state_dict(), strict=False)
    C = config.num_categories
    logits = [5.0, 4.0, 1.0, 3.0, 2.0, 0.0]
    for area, want in ((0.10, Action.STOP), (0.005, Action.MOVE_FORWARD)):
        with torch.no_grad():
            last = model.encoder.detector.net[-1]
            last.weight.zero_()
            last.bias[:C] = 12.0                              # the goal is in view
            last.bias[C + 3] = math.log(area / (1 - area))    # sigmoid -> this pixel fraction
        path = save_checkpoint(tmp_path / f"gru-area{area}.safetensors", model, config,
                               plain.checkpoint_extra)
        for gate in (0.0, 0.5):
            policy, obs = _fixed_logits_policy(path, logits, stop_gate=gate, stop_area=0.02)
            assert policy.act(obs)[0] == want, (area, gate)
        ungated, obs = _fixed_logits_policy(path, logits, stop_gate=0.5)
        assert ungated.act(obs)[0] == Action.STOP
    with pytest.raises(RimbenchError, match="stop_area"):
        _fixed_logits_policy(path, logits, stop_area=1.5)
    with pytest.raises(RimbenchError, match="no goal detector"):
        _fixed_logits_policy(checkpoints["gru"], logits, stop_area=0.02)


def _test_gru_with(checkpoints, path, **config):
    """The test GRU's weights saved at `path` in a model with these ModelConfig changes (the
    parts they add stay as initialised)."""
    import dataclasses

    from rimbench.policies.checkpoint import load_checkpoint, save_checkpoint
    from rimbench.policies.registry import make_model

    plain = load_checkpoint(checkpoints["gru"])
    config = dataclasses.replace(plain.config, **config)
    model = make_model("gru", config)
    model.load_state_dict(plain.state_dict(), strict=False)
    return save_checkpoint(path, model, config, plain.checkpoint_extra)


def test_stop_near_stops_only_when_a_goal_cell_is_near(checkpoints, tmp_path):
    """stop_near=d on a goal-cells checkpoint (ground-truth cells, so the frame decides): the
    goal (category 3) fills the top-left cell either way; the policy stops when that cell's
    depth is 0.8 m and not at 3 m, nor when the goal is nowhere in view; a checkpoint without
    goal cells and a negative distance are refused."""
    path = _test_gru_with(checkpoints, tmp_path / "gru-cells-gt.safetensors", goal_cells=True,
                          cell_source="ground-truth")
    logits = [5.0, 4.0, 1.0, 3.0, 2.0, 0.0]
    for goal_depth, goal_id, want in ((0.8, 3, Action.STOP), (3.0, 3, Action.MOVE_FORWARD),
                                      (0.8, 5, Action.MOVE_FORWARD)):
        for near, rule_wants in ((1.5, want), (0.0, Action.STOP)):
            policy, obs = _fixed_logits_policy(path, logits, stop_near=near)
            obs["depth"][:] = 4.0
            obs["depth"][0, :12, :13] = goal_depth          # the top-left cell of the 4 x 5 grid
            obs["semantic"] = -np.ones((1, 48, 64, 1), np.int64)
            obs["semantic"][0, :12, :13] = goal_id
            assert policy.act(obs)[0] == rule_wants, (goal_depth, goal_id, near)
    with pytest.raises(RimbenchError, match="no goal cells"):
        _fixed_logits_policy(checkpoints["gru"], logits, stop_near=1.5)
    with pytest.raises(RimbenchError, match="stop_near"):
        _fixed_logits_policy(path, logits, stop_near=-1.0)


def test_ground_truth_detector_policy_reads_the_semantic_frame(checkpoints, tmp_path):
    """A checkpoint trained with detector_source="ground-truth" asks the runner for the
    semantic observation, and its stop gate passes exactly when the frame shows the goal
    (category 3) over the presence fraction; without the frame it is refused."""
    path = _test_gru_with(checkpoints, tmp_path / "gru-gt.safetensors", goal_detector=True,
                          detector_source="ground-truth")
    logits = [5.0, 4.0, 1.0, 3.0, 2.0, 0.0]
    for goal_pixels, want in ((True, Action.STOP), (False, Action.MOVE_FORWARD)):
        policy, obs = _fixed_logits_policy(path, logits, stop_gate=0.5)
        assert "semantic" in policy.needs
        semantic = np.full((1, 48, 64, 1), 5, np.int32)
        if goal_pixels:
            semantic[0, 10:30, 10:40] = 3
        assert policy.act(dict(obs, semantic=semantic))[0] == want, goal_pixels
    policy, obs = _fixed_logits_policy(path, logits)
    with pytest.raises(RimbenchError, match="semantic=True"):
        policy.act(obs)


def test_a_visit_map_model_sees_the_same_grids_in_training_and_in_an_episode(checkpoints, demo_dir,
                                                                            tmp_path):
    """visit_map: the trainer's grids are those of the demo's kept poses, and the policy
    builds its own from the poses of its model steps (not of collision re-choices), from
    scratch each episode."""
    import dataclasses

    from rimbench.policies.checkpoint import load_checkpoint, save_checkpoint
    from rimbench.policies.registry import make_model
    from rimbench.policies.visits import visit_features
    from rimbench.training.trainer import make_batch, training_sequences

    demos = DemoSet(demo_dir)
    seqs = training_sequences(demos, demos.inflection_coefficient(), 6, with_map=False, visits=True)
    for ep, seq in zip(demos.episodes, seqs):
        keep = ep.keep()
        np.testing.assert_array_equal(seq.visits, visit_features(ep.gps[keep], ep.compass[keep]))
    assert make_batch(seqs, 0, 8)["visits"].shape == (len(seqs), 8, 25)
    assert training_sequences(demos, 1.0, 6, with_map=False)[0].visits is None

    plain = load_checkpoint(checkpoints["gru"])
    config = dataclasses.replace(plain.config, visit_map=True)
    model = make_model("gru", config)
    model.load_state_dict(plain.state_dict(), strict=False)
    path = save_checkpoint(tmp_path / "gru-visits.safetensors", model, config, plain.checkpoint_extra)
    policy, obs = _fixed_logits_policy(path, [0.0, 5.0, 1.0, 3.0, 2.0, 0.0])   # forward
    seen = []
    real_step = policy.model.step
    policy.model.step = lambda obs_t, state: (seen.append(obs_t["visits"]), real_step(obs_t, state))[1]
    for k in range(3):                        # forward 0.25 m a step, then a blocked one
        policy.act(dict(obs, gps=np.array([[0.25 * k, 0.0]], np.float32)))
    policy.act(dict(obs, gps=np.array([[0.5, 0.0]], np.float32)))    # blocked: re-chosen, no model
    assert len(seen) == 3 and sum(policy.slots.visits[0].counts.values()) == 3
    want = visit_features(np.array([[0.0, 0.0], [0.25, 0.0], [0.5, 0.0]]), np.zeros(3))
    np.testing.assert_allclose(torch.cat(seen).numpy(), want)
    policy.reset(0, 3)
    assert not policy.slots.visits[0].counts


def test_checkpoint_of_another_kind_is_refused(checkpoints):
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext

    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    with pytest.raises(RimbenchError, match="holds a 'gru' model"):
        make_policy("rim", context, checkpoint=str(checkpoints["gru"]))


def test_default_checkpoints_are_per_benchmark(monkeypatch, tmp_path):
    from rimbench.policies import learned, make_policy
    from rimbench.policies.base import PolicyContext

    tiago = PolicyContext.from_benchmark("objectnav-tiago", measure_camera=False)
    habitat = PolicyContext.from_benchmark("objectnav-habitat", measure_camera=False)
    assert tiago.benchmark == "objectnav-tiago" and habitat.benchmark == "objectnav-habitat"
    # each benchmark's own folder; the first files in baselines/checkpoints/ only when named
    for kind in ("rim", "gru", "episodic"):
        assert learned.shipped_checkpoint(f"{kind}-cpu-small", "objectnav-tiago").parent.name == "objectnav-tiago"
    assert learned.shipped_checkpoint("rim-cpu-small") == learned.shipped_checkpoint("rim-cpu-small", "objectnav-tiago")
    assert learned.shipped_checkpoint("rim-cpu-small", "objectnav-habitat").parent.name == "objectnav-habitat"
    # a benchmark without its own checkpoints is refused, not run with another robot's
    monkeypatch.setattr(learned, "data_path", lambda *parts: tmp_path.joinpath(*parts))
    with pytest.raises(RimbenchError, match="no shipped rim checkpoint for benchmark objectnav-habitat"):
        make_policy("rim", habitat)


def test_exported_checkpoint_is_small_and_acts_the_same(checkpoints, tmp_path):
    from safetensors.torch import load_file

    from rimbench.policies.checkpoint import load_checkpoint
    from rimbench.training.trainer import export_checkpoint

    src = checkpoints["rim"]
    dst = export_checkpoint(src, tmp_path / "rim-half.safetensors")
    assert all(v.dtype == torch.float16 for v in load_file(str(dst)).values() if v.is_floating_point())
    assert dst.stat().st_size < 0.6 * src.stat().st_size
    a, b = load_checkpoint(src), load_checkpoint(dst)
    assert next(b.parameters()).dtype == torch.float32
    assert b.map_head is None and a.map_head is not None          # inference model only
    assert b.checkpoint_extra["trained_config"] == a.config.to_dict()
    g = torch.Generator().manual_seed(0)
    cfg = a.config
    obs = {"rgb": torch.randn(8, cfg.rgb_dim, generator=g), "depth": torch.randn(8, cfg.depth_dim, generator=g),
           "gps": torch.randn(8, 2, generator=g), "compass": torch.randn(8, 1, generator=g),
           "prev_action": torch.randint(0, 7, (8,), generator=g), "step": torch.arange(8),
           "objectgoal": torch.randint(0, 21, (8,), generator=g)}
    with torch.no_grad():
        la, _ = a.step(obs, a.initial_state(8))
        lb, _ = b.step(obs, b.initial_state(8))
    assert torch.allclose(la, lb, atol=2e-2)


def test_a_checkpoint_recommends_its_inference_rules_and_sampling_is_seeded(checkpoints, tmp_path):
    """set_inference_defaults rewrites only the metadata; the policy takes the recommended
    rules unless told otherwise, records them, and its sampled moves follow the episode seed."""
    import shutil

    from rimbench.policies.checkpoint import load_checkpoint
    from rimbench.policies.learned import set_inference_defaults

    path = tmp_path / "gru.safetensors"
    shutil.copy(checkpoints["gru"], path)
    before = load_checkpoint(path).state_dict()
    set_inference_defaults(path, sample=True, stop_threshold=0.9)
    after = load_checkpoint(path).state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    logits = [2.0, 2.5, 2.4, 2.3, 0.0, 0.0]          # stop is never the best: moves only
    policy, obs = _fixed_logits_policy(path, logits)
    assert policy.sample and policy.stop_threshold == 0.9
    assert policy.identity()["inference"] == {"sample": True, "stop_threshold": 0.9}

    def moves(seed, **kwargs):
        p, o = _fixed_logits_policy(path, logits, **kwargs)
        p.reset(0, 3, seed=seed)
        out = []
        for step in range(30):
            # a pose that every move or turn reached in full: no collision
            o["gps"] = np.array([[0.25 * step, 0.0]], np.float32)
            o["compass"] = np.full((1, 1), np.angle(np.exp(0.6j * step)), np.float32)
            out.append(int(p.act(o)[0]))
        return out

    assert moves(5) == moves(5) and moves(5) != moves(6)
    assert Action.STOP not in moves(5) and len(set(moves(5))) > 1
    assert set(moves(5, sample=False)) == {Action.MOVE_FORWARD}   # the caller's rule wins
    plain, _ = _fixed_logits_policy(path, logits, sample=False)
    assert plain.identity()["inference"] == {"stop_threshold": 0.9}
    set_inference_defaults(path)                      # none: back to the paper's argmax
    bare, _ = _fixed_logits_policy(path, logits)
    assert not bare.sample and "inference" not in bare.identity()
    with pytest.raises(RimbenchError, match="unknown inference rule"):
        set_inference_defaults(path, temperature=2.0)


def test_lidar_guard_vetoes_forward_and_keeps_turning_one_way(checkpoints):
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext

    angles = np.radians(np.linspace(-110, 110, 111))
    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False).replace(
        lidar_angles=tuple(angles), robot_radius=0.27)
    with np.errstate(divide="ignore"):
        wall = np.where(np.cos(angles) > 0.05, 0.3 / np.cos(angles), np.inf)   # 0.3 m ahead
    side = np.where(np.abs(angles - np.pi / 2) < 0.02, 0.3, np.inf)            # 0.3 m to the left
    clear = np.full(len(angles), np.inf)
    best = {"logits": None}

    def act(policy, ranges, step):
        obs = {"rgb": np.zeros((1, 48, 64, 3), np.uint8), "depth": np.ones((1, 48, 64, 1), np.float32),
               "gps": np.zeros((1, 2), np.float32),
               "compass": np.full((1, 1), 0.5 * step, np.float32),       # a new pose: no collision
               "objectgoal": np.array([[3]]), "lidar": ranges[None].astype(np.float32)}
        return int(policy.act(obs)[0])

    policy = make_policy("rim", context, checkpoint=str(checkpoints["rim"]))
    assert policy.needs == {"lidar"}
    real_step = policy.model.step
    policy.model.step = lambda o, s: (torch.tensor([best["logits"]]), real_step(o, s)[1])
    policy.reset(0, 3)
    best["logits"] = [0.0, 5.0, 3.0, 4.0, 1.0, 1.0]      # forward, then right, then left
    assert act(policy, wall, 0) == Action.TURN_RIGHT
    best["logits"] = [0.0, 5.0, 4.0, 3.0, 1.0, 1.0]      # now left is the next best ...
    assert act(policy, wall, 1) == Action.TURN_RIGHT     # ... but it keeps turning right
    assert act(policy, clear, 2) == Action.MOVE_FORWARD
    assert act(policy, wall, 3) == Action.TURN_LEFT      # a new veto takes the next best again
    assert act(policy, side, 4) == Action.MOVE_FORWARD   # beside the path: no veto
    off = make_policy("rim", context, checkpoint=str(checkpoints["rim"]), lidar_guard=0)
    assert off.needs == frozenset()
    off.model.step = policy.model.step
    off.reset(0, 3)
    assert act(off, wall, 0) == Action.MOVE_FORWARD
    with pytest.raises(RimbenchError, match="lidar_guard"):
        make_policy("rim", context, checkpoint=str(checkpoints["rim"]), lidar_guard=-1)


def test_blind_handovers_are_found_from_the_frames_and_masked_or_dropped(demo_dir):
    from rimbench.training.trainer import training_sequences

    demos = DemoSet(demo_dir)
    coefficient = demos.inflection_coefficient()
    assert all(demos.blind_handover(ep) is None for ep in demos.episodes)   # shortest: no handover
    blind, sighted = demos.episodes[0], demos.episodes[1]
    for ep, step in ((blind, 4), (sighted, 6)):
        ep.meta["switch_step"] = step
        goal = int(ep.meta["objectgoal"])
        bits = np.unpackbits(ep.presence_bits, axis=-1)
        bits[:, goal] = 0
        if ep is sighted:
            bits[3, goal] = 1          # the goal was in a frame before the handover
        ep.presence_bits = np.packbits(bits, axis=-1)
    assert demos.blind_handover(blind) == 4 and demos.blind_handover(sighted) is None
    kept = training_sequences(demos, coefficient, 6, with_map=False)
    masked = training_sequences(demos, coefficient, 6, with_map=False, blind="mask")
    dropped = training_sequences(demos, coefficient, 6, with_map=False, blind="drop")
    assert len(kept) == len(masked) == 3 and len(dropped) == 2
    original = blind.keep()
    assert (masked[0].weight[original >= 4] == 0).all()
    assert (masked[0].weight[original < 4] == kept[0].weight[original < 4]).all()
    assert (masked[1].weight == kept[1].weight).all()                   # it saw the goal first
    assert (dropped[0].action == kept[1].action).all()
    with pytest.raises(RimbenchError, match="blind"):
        training_sequences(demos, coefficient, 6, with_map=False, blind="hide")


@pytest.mark.slow
def test_dagger_round_the_learner_drives_and_the_expert_labels(demo_dir, checkpoints, encoder_file,
                                                               tmp_path):
    from rimbench.training.trainer import training_sequences

    out = tmp_path / "dagger"
    rounds = collect_demos(out, benchmark=BENCH, split="val", episodes=2, per_house=2,
                           expert="explore", encoder=encoder_file, progress=False,
                           learner=str(checkpoints["gru"]), expert_share=0.0, skip_houses=1)
    assert rounds.config.learner == str(checkpoints["gru"]) and len(rounds.config.learner_sha256) == 64
    assert {e.meta["scene_id"] for e in rounds.episodes}.isdisjoint(
        {e.meta["scene_id"] for e in DemoSet(demo_dir).episodes})     # skip_houses: another house
    for ep in rounds.episodes:
        assert ep.meta["driven"] and ep.trained
        executed_stop = ep.action == int(Action.STOP)
        assert (ep.label[executed_stop] == int(Action.STOP)).all()   # a false stop never runs
        assert (ep.label != ep.action).any()                          # the learner drove
    stats = rounds.stats()
    assert stats["driven_episodes"] == len(rounds)
    assert stats["false_stops"] == sum(ep.meta["false_stops"] for ep in rounds.episodes)
    assert "run by the learner off the label" in demo_summary(rounds)
    both = DemoSet(f"{demo_dir},{out}")
    assert len(both) == len(DemoSet(demo_dir)) + len(rounds)
    assert len(both.manifest["sources"]) == 2
    seqs = training_sequences(both, 2.0, 6, with_map=False)
    assert len(seqs) == len(both)        # failed learner-driven episodes train too
    with pytest.raises(RimbenchError, match="no --perturb"):
        collect_demos(tmp_path / "bad", benchmark=BENCH, split="val", episodes=2, per_house=2,
                      encoder=encoder_file, learner=str(checkpoints["gru"]), perturb=0.2,
                      progress=False)


def test_a_dagger_learner_drives_under_the_rules_it_is_given(demo_dir, checkpoints, encoder_file,
                                                             tmp_path):
    """learner_rules (a study's inference rules): the round's learner samples its moves as
    it is evaluated, the manifest records the rules, and an unknown rule is refused."""
    from rimbench.policies.base import PolicyContext
    from rimbench.training import demos

    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    assert not demos._Learner(str(checkpoints["gru"]), context).policy.sample
    assert demos._Learner(str(checkpoints["gru"]), context, {"sample": True}).policy.sample
    out = tmp_path / "sampled"
    rounds = collect_demos(out, benchmark=BENCH, split="val", episodes=1, per_house=1,
                           expert="explore", encoder=encoder_file, progress=False,
                           learner=str(checkpoints["gru"]), learner_rules={"sample": True},
                           expert_share=0.0, skip_houses=1)
    assert rounds.config.learner_rules == {"sample": True}
    assert DemoSet(out).config.learner_rules == {"sample": True}   # as read back
    with pytest.raises(RimbenchError, match=r"learner_rules \['temperature'\]: unknown"):
        collect_demos(tmp_path / "bad", benchmark=BENCH, split="val", episodes=1, per_house=1,
                      encoder=encoder_file, learner=str(checkpoints["gru"]),
                      learner_rules={"temperature": 0.5}, progress=False)


@pytest.mark.slow
def test_dagger_round_driven_by_a_lidar_guarded_learner(tmp_path):
    """The shipped objectnav-tiago GRU guards its forward moves with the TIAGo++'s lidar, so
    the env of a round it drives must give it the scan (it once failed with KeyError)."""
    from rimbench.policies.learned import shipped_checkpoint

    learner = str(shipped_checkpoint("gru-cpu-small", "objectnav-tiago"))
    rounds = collect_demos(tmp_path / "round", benchmark="objectnav-tiago", split="val", episodes=1,
                           per_house=1, expert="explore", progress=False, learner=learner,
                           expert_share=0.5)
    (ep,) = rounds.episodes
    assert ep.meta["driven"] and (ep.label != ep.action).any()


def _house_dies_once(job):
    """A demo worker for the pool test: house 1's first attempt kills its process (as a
    segfault inside Mesa would); every other call returns its seed."""
    import os
    from pathlib import Path

    marker = Path(job.folder) / f"tried-{job.seed}"
    if job.seed == 1 and not marker.exists():
        marker.write_text("")
        os._exit(11)
    return job.seed


def test_a_demo_worker_that_dies_costs_only_its_house(tmp_path):
    from types import SimpleNamespace

    from rimbench.training import demos

    jobs = [SimpleNamespace(seed=seed, folder=str(tmp_path)) for seed in range(4)]
    # the dead worker's house runs again in a new pool, where multiprocessing.Pool hung
    assert sorted(demos._run_house_jobs(_house_dies_once, jobs, workers=2)) == [0, 1, 2, 3]
    # houses whose workers always die are named after the last pool, not waited for
    with pytest.raises(RimbenchError, match=f"died {demos.POOL_STARTS} times on houses 1, 3;"):
        list(demos._run_house_jobs(_always_dies, jobs[1::2], workers=2))


def _always_dies(job):
    import os

    os._exit(11)


# ----------------------------------------------------------------------------- goal cells

@pytest.fixture(scope="module")
def cell_demos(demo_dir, tmp_path_factory):
    """demo_dir refeatured with goal cells, under a tiny encoder whose final map is the grid
    and a random cell head; -> (folder, encoder file, head file)."""
    from rimbench.policies.cells import CellDetector, CellHead
    from tests.policies.test_cells import CELL_ENCODER

    root = tmp_path_factory.mktemp("cells")
    encoder = SmallCNNEncoder(CELL_ENCODER, seed=2)
    enc_file, head_file = root / "enc.safetensors", root / "head.safetensors"
    encoder.save(enc_file)
    torch.manual_seed(2)
    CellDetector(encoder, CellHead(32, 21)).save(head_file)
    refeature_demos(demo_dir, root / "demos", encoder=str(enc_file), cells=str(head_file), progress=False)
    return root / "demos", str(enc_file), str(head_file)


def test_refeatured_goal_cells_agree_with_the_frames_targets(demo_dir, cell_demos):
    """The ground-truth cells of each step add up to its pixel fractions (equal cells), the
    predicted ones are the head's, and demos without cells are refused for a cells model."""
    from rimbench.policies.cells import CELLS

    folder, _, head_file = cell_demos
    demos = DemoSet(folder)
    assert demos.config.cell_head == head_file and demos.config.cell_head_fingerprint
    for ep in demos.episodes:
        assert ep.sem_cells.shape == ep.cells.shape == (len(ep), 21, CELLS)
        np.testing.assert_allclose(ep.sem_cells.mean(-1) / 255.0, ep.area.astype(np.float32), atol=2 / 255)
        assert ep.cell_depth.shape == (len(ep), CELLS) and ep.cell_depth.max() > ep.cell_depth.min()
        assert ep.cells.std() > 0
    with pytest.raises(RimbenchError, match="hold no goal cells.*--cells"):
        train("gru", demo_dir, folder.parent / "nocells", config="tiny", progress=False, epochs=1,
              model_overrides={"goal_cells": True})
    with pytest.raises(RimbenchError, match="another benchmark, encoder_fingerprint|another encoder"):
        DemoSet([folder, demo_dir])
    # re-rendered again without --cells, the old cells are not carried over
    again = refeature_demos(folder, folder.parent / "again", encoder=cell_demos[1], progress=False)
    assert not again.config.cell_head_fingerprint and all(ep.cells is None for ep in again.episodes)


@pytest.mark.slow
def test_collected_goal_cells_are_the_refeatured_ones_and_dagger_rounds_keep_them(demo_dir, cell_demos,
                                                                               tmp_path):
    """`collect_demos(cells=...)` stores the cells `refeature_demos` would (the same expert on
    the same episodes); a goal-cells learner's DAgger round holds them too, so it trains
    together with the first demos; a changed head file is refused on resume."""
    from rimbench.policies.cells import CellDetector, CellHead

    folder, enc_file, head_file = cell_demos
    out = tmp_path / "collected"
    collected = collect_demos(out, benchmark=BENCH, split="val", episodes=3, per_house=3,
                              expert="shortest", encoder=enc_file, cells=head_file, progress=False)
    refeatured = DemoSet(folder)
    assert collected.config.cell_head_fingerprint == refeatured.config.cell_head_fingerprint
    for a, b in zip(collected.episodes, refeatured.episodes, strict=True):
        assert np.array_equal(a.action, b.action)
        assert np.array_equal(a.sem_cells, b.sem_cells)      # the semantic frame has no noise
        assert np.abs(a.cell_depth.astype(int) - b.cell_depth).max() <= 1
        assert np.abs(a.cells.astype(int) - b.cells).max() <= 1   # the head, batched otherwise
    learner = train("gru", folder, tmp_path / "learner", config="tiny", progress=False, epochs=1,
                    model_overrides={"goal_cells": True})
    rounds = collect_demos(tmp_path / "dagger", benchmark=BENCH, split="val", episodes=1,
                           per_house=1, expert="explore", encoder=enc_file, cells=head_file,
                           learner=str(learner), skip_houses=1, progress=False)
    assert all(ep.meta["driven"] and ep.cells.shape[0] == len(ep) for ep in rounds.episodes)
    DemoSet([folder, tmp_path / "dagger"]).require_cells()    # one training set
    torch.manual_seed(3)
    CellDetector(SmallCNNEncoder.load(enc_file), CellHead(32, 21)).save(tmp_path / "head.safetensors")
    with pytest.raises(RimbenchError, match="another cell_head"):
        collect_demos(out, benchmark=BENCH, split="val", episodes=3, per_house=3, expert="shortest",
                      encoder=enc_file, cells=str(tmp_path / "head.safetensors"), progress=False)


@pytest.mark.parametrize("source", ["learned", "ground-truth"])
def test_a_goal_cells_policy_sees_in_an_episode_the_cells_it_was_trained_on(cell_demos, source, tmp_path):
    """Replaying a demo, the policy computes each step's cells (from its head, or from the
    semantic frame) as the demos stored them."""
    from rimbench.policies import make_policy
    from rimbench.policies.base import PolicyContext
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.env import ObjectNavEnv
    from rimbench.tasks.episodes import generate_episode_set

    folder, _, _ = cell_demos
    ckpt = train("gru", folder, tmp_path / source, config="tiny", progress=False, epochs=1,
                 model_overrides={"goal_cells": True, "cell_source": source})
    demos = DemoSet(folder)
    shard = demos.manifest["shards"][0]
    index = next(i for i, e in enumerate(demos.episodes) if not e.collided.any())
    ep = demos.episodes[index]
    episodes = generate_episode_set(get_benchmark(BENCH), "val", seeds=[shard["seed"]],
                                    per_house=shard["requested"], progress=False)
    env = ObjectNavEnv(BENCH, split="val", episodes=episodes, semantic=source == "ground-truth")
    context = PolicyContext.from_benchmark(BENCH, num_envs=1, measure_camera=False)
    policy = make_policy("gru", context, checkpoint=str(ckpt))
    assert ("semantic" in policy.needs) == (source == "ground-truth")
    seen = []
    real_step = policy.model.step
    policy.model.step = lambda obs_t, state: (seen.append((obs_t["cells"], obs_t["cell_depth"])),
                                              real_step(obs_t, state))[1]
    obs, _ = env.reset(options={"episode_index": index})
    policy.reset(0, int(obs["objectgoal"][0]))
    for t in range(len(ep)):
        policy.act({k: v[None] for k, v in obs.items()})
        policy.executed(0, int(ep.action[t]))
        obs, *_ = env.step(int(ep.action[t]))
    env.close()
    stored = (ep.sem_cells if source == "ground-truth" else ep.cells).astype(np.float32) / 255
    live = torch.cat([c for c, _ in seen]).numpy()
    depth = torch.cat([d for _, d in seen]).numpy()
    assert live.shape == stored.shape
    if source == "ground-truth":    # the semantic frame has no noise: the same cells
        np.testing.assert_allclose(live, stored, atol=1e-6)
    else:                           # the head on re-rendered frames (depth noise redrawn)
        assert np.median(np.abs(live - stored)) <= 2 / 255
    assert np.median(np.abs(depth - ep.cell_depth / 255)) <= 2 / 255


@pytest.mark.parametrize("levels", [("final",), ("final", "mid")])
def test_the_cell_head_learns_where_the_categories_are(tmp_path, levels):
    """Pretrained on a few frames of one train house, the head scores the cells that show
    a category above those that do not, and its file records how it was made."""
    from rimbench.policies.cells import load_cell_detector
    from rimbench.training.pretrain import collect_frames, pretrain_cell_head
    from tests.policies.test_cells import CELL_ENCODER

    enc_file = tmp_path / "enc.safetensors"
    SmallCNNEncoder(CELL_ENCODER, seed=5).save(enc_file)
    frames = collect_frames(BENCH, seeds=[1000], frames_per_house=24, progress=False)
    out = pretrain_cell_head(tmp_path / "head.safetensors", data=frames, encoder=str(enc_file),
                             epochs=60, batch=8, lr=3e-2, progress=False, log=lambda _: None,
                             levels=levels)
    detector = load_cell_detector(out, str(enc_file))
    assert detector.head.levels == levels
    _, _, cells = detector.detect(frames.rgb, frames.depth.astype(np.float32))
    present = frames.cells >= 0.05 * 255
    assert present.any() and cells[present].mean() > 2 * cells[~present].mean()
    record = detector.provenance
    assert record["frames"] == 24 and record["houses"] == [1000] and len(record["history"]) == 60
    assert record["history"][-1]["train_loss"] < record["history"][0]["train_loss"]
