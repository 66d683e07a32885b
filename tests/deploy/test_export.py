"""The TorchScript export: its logits are the torch model's over a real episode, and the
reference runner of docs/robot-interface.md (torch + numpy, run in a process that never
imports rimbench) takes the in-process policy's actions, collisions and lidar vetoes
included, for an argmax checkpoint and for a shipped default that samples its moves and
gates its stop on its goal detector; a goal-cells default computes its cells in the archive."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rimbench.deploy.export import EXTRA_FILE, export_policy
from rimbench.errors import RimbenchError
from rimbench.policies.base import PolicyContext, make_policy
from rimbench.policies.learned import set_inference_defaults
from rimbench.resources import data_path
from rimbench.tasks.actions import Action

DOC = Path(__file__).parents[2] / "docs" / "robot-interface.md"
# objectnav-tiago's paper-recipe RIM, an argmax policy, and its default RIM (the detector
# recipe: moves sampled, stop gated at P(goal in view) >= 0.5)
RIM_ARGMAX = str(data_path("baselines", "checkpoints", "rim-cpu-small.safetensors"))
RIM_SAMPLED = str(data_path("baselines", "checkpoints", "objectnav-tiago", "rim-cpu-small.safetensors"))
SEED = 11
KEYS = ("rgb", "depth", "gps", "compass", "lidar")


def reference_code() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    (code,) = [b for b in blocks if b.startswith("# rimbench reference runner")]
    return code


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "rim.pt"
    meta = export_policy("rim", out, checkpoint=RIM_ARGMAX)
    return out, meta


@pytest.fixture(scope="module")
def sampled_archive(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "rim-sampled.pt"
    return out, export_policy("rim", out)          # the benchmark's default checkpoint


def perturbed(observations: list[dict]) -> list[dict]:
    """The episode's observations with blocked moves (the pose of the step before, on two
    steps in five) and an obstacle 0.3 m in front of the lidar on steps 16-27: both
    post-processing rules get exercised."""
    out = []
    for k, obs in enumerate(observations):
        obs = {key: np.array(obs[key]) for key in KEYS}
        if k % 5 in (3, 4) and out:
            obs["gps"], obs["compass"] = out[-1]["gps"].copy(), out[-1]["compass"].copy()
        if 16 <= k < 28:
            obs["lidar"][50:61] = 0.3
        out.append(obs)
    return out


@pytest.fixture(scope="module")
def episode():
    """A rim episode on objectnav-tiago (episode 3, up to 40 steps), its observations
    perturbed, and what rim does on them in-process: goal, observations, actions and the
    logits of every model step."""
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv("objectnav-tiago", "val", lidar=True)
    context = PolicyContext.from_benchmark("objectnav-tiago")
    obs, _ = env.reset(seed=3, options={"episode_index": 3})
    goal = int(obs["objectgoal"][0])
    live = make_policy("rim", context, checkpoint=RIM_ARGMAX)
    live.reset(0, goal)
    raw = [obs]
    for _ in range(40):
        obs, _, terminated, _, _ = env.step(int(live.act({k: v[None] for k, v in obs.items()})[0]))
        if terminated:
            break
        raw.append(obs)
    env.close()
    observations = perturbed(raw)
    actions, logits, vetoes = in_process(RIM_ARGMAX, goal, observations)
    assert vetoes > 0, "the perturbed episode no longer exercises the lidar guard"
    return goal, observations, actions, logits


def in_process(checkpoint, goal, observations, seed=None):
    """What rimbench's rim policy does on these observations: its actions, the logits of
    every model step, and how many steps the lidar guard turned instead."""
    policy = make_policy("rim", PolicyContext.from_benchmark("objectnav-tiago"), checkpoint=checkpoint)
    policy.reset(0, goal, seed=seed)
    actions, logits, vetoes = [], [], 0
    for obs in observations:
        before = policy.slots.step_index[0]
        actions.append(int(policy.act({k: v[None] for k, v in obs.items()})[0]))
        if policy.slots.step_index[0] > before:             # the model ran this step
            logits.append(policy.slots.last_logits[0].numpy())
        vetoes += policy.guard.turn[0] is not None           # the lidar guard turned instead
    return actions, np.stack(logits), vetoes


def test_the_archive_carries_its_contract(archive):
    path, meta = archive
    extra = {EXTRA_FILE: ""}
    net = torch.jit.load(str(path), _extra_files=extra)
    stored = json.loads(extra[EXTRA_FILE])
    assert stored == json.loads(json.dumps(meta))
    assert list(net.initial_memory.shape) == meta["memory_shape"] == [1, 9, 128]
    assert meta["none_action"] == 6 and meta["lidar_guard_m"] == 0.5
    assert meta["contract"]["x-camera"]["width"] == 160 and len(meta["lidar_angles"]) == 111


def test_exported_logits_match_the_torch_model(archive, episode):
    path, meta = archive
    goal, observations, actions, want = episode
    net = torch.jit.load(str(path))
    policy = make_policy("rim", PolicyContext.from_benchmark("objectnav-tiago"), checkpoint=RIM_ARGMAX)
    model, encoder = policy.model, policy.encoder
    memory, ref_memory = net.initial_memory.clone(), model.initial_state(1)
    for k, obs in enumerate(observations[:8]):                 # the model alone, step by step
        tensors = [torch.from_numpy(obs[key])[None] for key in KEYS[:4]]
        goal_t, prev, step = torch.tensor([goal]), torch.tensor([k % 6]), torch.tensor([k])
        with torch.no_grad():
            logits, memory, _, _ = net(*tensors, goal_t, prev, step, memory)
            rgb, depth = encoder.encode(obs["rgb"][None], obs["depth"][None])
            ref, ref_memory = model.step({"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth),
                                          "gps": tensors[2], "compass": tensors[3], "objectgoal": goal_t,
                                          "prev_action": prev, "step": step}, ref_memory)
        np.testing.assert_allclose(logits.numpy(), ref.numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(memory.numpy(), ref_memory.numpy(), rtol=1e-4, atol=1e-5)


def detector_probabilities(checkpoint, goal, observations, column: int = 0) -> list[float]:
    """The rim checkpoint's goal detector on each observation: P(goal in view), or with
    column=1 the goal's pixel fraction."""
    policy = make_policy("rim", PolicyContext.from_benchmark("objectnav-tiago"), checkpoint=checkpoint)
    out = []
    for obs in observations:
        rgb, depth = policy.encoder.encode(obs["rgb"][None], obs["depth"][None])
        with torch.no_grad():
            score = policy.model.encoder.goal_scores(
                {"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth)}, torch.tensor([goal]))[0, column]
        out.append(float(score if column == 0 else score ** 2))   # squared in float32, as the policy
    return out


def run_reference(path, goal, observations, tmp_path, seed=None) -> dict:
    """The reference runner of docs/robot-interface.md on these observations, in a process
    that must not import rimbench: its actions, the logits and goal outputs of each model
    step, the steps whose best action was a stop it refused, and a fit_to_camera frame."""
    np.savez(tmp_path / "episode.npz", goal=goal,
             **{key: np.stack([o[key] for o in observations]) for key in KEYS})
    script = reference_code() + f"""
import sys
data = np.load({str(tmp_path / 'episode.npz')!r})
policy = ExportedPolicy({str(path)!r})
policy.reset(int(data["goal"]), seed={seed!r})
actions, logits, goals, refused, last = [], [], [], 0, None
net = policy.net
def spy(*args):
    out = net(*args)
    goals.append(float(out[2][0]))
    return out
policy.net = spy
for k in range(len(data["rgb"])):
    actions.append(policy.act({{key: data[key][k] for key in {KEYS!r}}}))
    if policy.logits is not last:
        logits.append(policy.logits)
        last = policy.logits
        refused += best(policy.logits, set()) == STOP and STOP in policy.no_stop
assert not [m for m in sys.modules if m.startswith("rimbench")], "imported rimbench"
frame = fit_to_camera(np.arange(360 * 640).reshape(360, 640), (69.0, 42.0), (55.0, 42.0), (160, 120))
np.savez({str(tmp_path / 'out.npz')!r}, actions=np.array(actions), logits=np.stack(logits),
         goals=np.array(goals), refused=refused, frame=frame)
"""
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return dict(np.load(tmp_path / "out.npz"))


def test_reference_runner_needs_only_torch_and_takes_the_policys_actions(archive, episode, tmp_path):
    path, _ = archive
    goal, observations, actions, logits = episode
    assert Action.TURN_LEFT in actions or Action.TURN_RIGHT in actions
    out = run_reference(path, goal, observations, tmp_path)
    assert out["actions"].tolist() == actions
    np.testing.assert_allclose(out["logits"], logits, rtol=1e-4, atol=1e-5)
    assert len(logits) < len(actions)            # collision steps re-chose without the model
    assert (out["goals"] == 1.0).all()           # no goal detector: the gate never closes
    frame = out["frame"]   # 69 -> 55 deg keeps tan(27.5)/tan(34.5) = 76% of the width: 485 of 640
    assert frame.shape == (120, 160)
    cols = frame[0] % 640
    assert (cols[0], cols[-1]) == (77 + 1, 77 + 483) and frame[0, 0] // 640 == 1   # rows: all 360


def test_a_sampled_stop_gated_default_exports_and_runs_as_evaluated(sampled_archive, episode, tmp_path):
    """The shipped default draws its moves and takes a stop only while its detector sees the
    goal: with the same seed the reference runner draws the same actions, and its goal
    output is the detector's P(goal in view)."""
    path, meta = sampled_archive
    assert (meta["sample"], meta["stop_gate"], meta["stop_threshold"]) == (True, 0.5, 0.0)
    assert meta["outputs"] == ["logits", "memory", "goal", "goal_area"] and meta["stop_area"] == 0.0
    goal, observations, argmax_actions, _ = episode
    actions, logits, _ = in_process(RIM_SAMPLED, goal, observations, seed=SEED)
    out = run_reference(path, goal, observations, tmp_path, seed=SEED)
    assert out["actions"].tolist() == actions
    np.testing.assert_allclose(out["logits"], logits, rtol=1e-4, atol=1e-5)
    # the moves are drawn: another seed draws another episode
    assert in_process(RIM_SAMPLED, goal, observations, seed=SEED + 1)[0] != actions
    p = detector_probabilities(RIM_SAMPLED, goal, observations[:1])[0]
    assert 0.0 < out["goals"][0] < 1.0 and abs(out["goals"][0] - p) < 1e-5


@pytest.mark.parametrize("rule", ["stop_gate", "stop_area"])
def test_the_archive_gates_the_stop_as_the_policy_does(episode, tmp_path, rule):
    """A copy of the default whose stop logit is raised by 20 (so stop is always the best
    action) and whose gate (or area rule) sits at the median of its detector's P(goal in
    view) (or goal pixel fraction) over the episode: half of its stops are refused, and the
    reference runner refuses the same ones."""
    from safetensors.torch import load_file, save_file
    from safetensors import safe_open

    goal, observations, _, _ = episode
    keen = tmp_path / "rim-stop-keen.safetensors"
    tensors = load_file(RIM_SAMPLED)
    tensors["action_head.bias"][Action.STOP] += 20.0
    with safe_open(RIM_SAMPLED, "pt") as f:
        save_file(tensors, keen, metadata=f.metadata())
    scores = detector_probabilities(str(keen), goal, observations, column=int(rule == "stop_area"))
    rules = {"stop_gate": 0.0, rule: float(np.median(scores))}
    set_inference_defaults(keen, sample=True, **rules)
    actions, _, _ = in_process(str(keen), goal, observations, seed=SEED)
    export_policy("rim", tmp_path / "keen.pt", checkpoint=str(keen))
    out = run_reference(tmp_path / "keen.pt", goal, observations, tmp_path, seed=SEED)
    assert out["actions"].tolist() == actions
    assert actions.count(Action.STOP) > 0 and out["refused"] > 0


def test_the_archive_draws_stops_and_keeps_turning_as_the_policy_does(episode, tmp_path):
    """A copy of the default that recommends sample_stop and no_reversal: the reference
    runner takes the policy's actions, and no turn is undone before a forward move."""
    import shutil

    goal, observations, _, _ = episode
    both = tmp_path / "rim-rules.safetensors"
    shutil.copyfile(RIM_SAMPLED, both)
    set_inference_defaults(both, sample=True, stop_gate=0.5, sample_stop=True, no_reversal=True)
    actions, _, _ = in_process(str(both), goal, observations, seed=SEED)
    assert actions != in_process(RIM_SAMPLED, goal, observations, seed=SEED)[0]
    meta = export_policy("rim", tmp_path / "rules.pt", checkpoint=str(both))
    assert meta["sample_stop"] and meta["no_reversal"]
    out = run_reference(tmp_path / "rules.pt", goal, observations, tmp_path, seed=SEED)
    assert out["actions"].tolist() == actions
    turns = [a for a in actions if a in (Action.TURN_LEFT, Action.TURN_RIGHT, Action.MOVE_FORWARD)]
    assert Action.TURN_LEFT in turns or Action.TURN_RIGHT in turns
    # between two forward moves the turns all go one way
    run = []
    for a in turns + [Action.MOVE_FORWARD]:
        if a == Action.MOVE_FORWARD:
            assert len(set(run)) <= 1, run
            run = []
        else:
            run.append(a)


def test_a_goal_cells_default_exports_with_its_cell_head(tmp_path):
    """objectnav-habitat's default GRU reads goal cells: the archive computes them (the cell
    head on the encoder's maps, each cell's median depth, quantised as the demos store them)
    and its logits, memory and detector outputs are the in-process policy's over an episode."""
    from rimbench.tasks.env import ObjectNavEnv

    out = tmp_path / "gru-cells.pt"
    meta = export_policy("gru", out, benchmark="objectnav-habitat")
    policy = make_policy("gru", PolicyContext.from_benchmark("objectnav-habitat"))
    assert policy.model.config.goal_cells and meta["cell_head_fingerprint"] == policy.cell_detector.fingerprint
    net = torch.jit.load(str(out))
    seen = []
    real_step = policy.model.step
    policy.model.step = lambda obs_t, state: seen.append(obs_t) or real_step(obs_t, state)
    env = ObjectNavEnv("objectnav-habitat", "val")
    obs, _ = env.reset(seed=5, options={"episode_index": 5})
    goal = int(obs["objectgoal"][0])
    policy.reset(0, goal, seed=SEED)
    memory = net.initial_memory.clone()
    for k in range(24):
        before = policy.slots.step_index[0]
        action = int(policy.act({key: v[None] for key, v in obs.items()})[0])
        if policy.slots.step_index[0] > before:            # the model ran: the archive too
            o = seen[-1]
            with torch.no_grad():
                logits, memory, p_goal, area = net(torch.from_numpy(obs["rgb"])[None],
                                                   torch.from_numpy(obs["depth"])[None], o["gps"],
                                                   o["compass"], o["objectgoal"], o["prev_action"],
                                                   o["step"], memory)
                scores = policy.model.encoder.goal_scores(o, o["objectgoal"])
            np.testing.assert_allclose(logits.numpy()[0], policy.slots.last_logits[0].numpy(),
                                       rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose([float(p_goal), float(area)],
                                       [float(scores[0, 0]), float(scores[0, 1] ** 2)], rtol=1e-4, atol=1e-5)
        obs, _, terminated, _, _ = env.step(action)
        if terminated:
            break
    env.close()
    # the goal fills most of a cell on some step: the cells entered the logits compared
    assert len(seen) >= 10 and max(float(o["cells"][0, goal].max()) for o in seen) > 0.5


def test_unexportable_requests_are_refused(tmp_path):
    with pytest.raises(RimbenchError, match="onnxruntime"):
        export_policy("rim", tmp_path / "x.onnx", fmt="onnx")
    with pytest.raises(RimbenchError, match="episodic"):
        export_policy("episodic", tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
