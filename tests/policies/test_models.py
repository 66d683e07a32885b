"""RIM and baselines: masks, map recursion, losses, step/window equivalence, checkpoints."""

import dataclasses

import pytest
import torch

from rimbench.errors import RimbenchError
from rimbench.policies.episodic import EpisodicTransformer
from rimbench.policies.checkpoint import count_parameters, load_checkpoint, save_checkpoint
from rimbench.policies.config import CONFIGS
from rimbench.policies.inference import CollisionMask, masked_argmax, masked_sample
from rimbench.policies.losses import action_accuracy, inflection_coefficient, inflection_weights
from rimbench.policies.registry import make_model
from rimbench.policies.recurrent import GRUPolicyNet
from rimbench.policies.rim import RIM

TINY = CONFIGS["tiny"]
KINDS = ("rim", "gru", "episodic")


def make_batch(cfg, B=2, T=6, seed=0, actions=None):
    g = torch.Generator().manual_seed(seed)
    if actions is None:
        actions = torch.randint(0, cfg.num_actions, (B, T), generator=g)
    prev = torch.cat([torch.full((B, 1), cfg.num_actions), actions[:, :-1]], 1)
    M, C = cfg.map_cells, cfg.num_categories
    return {
        "rgb": torch.randn(B, T, cfg.rgb_dim, generator=g),
        "depth": torch.randn(B, T, cfg.depth_dim, generator=g),
        "gps": torch.randn(B, T, 2, generator=g),
        "compass": torch.rand(B, T, 1, generator=g) * 6.28 - 3.14,
        "objectgoal": torch.randint(0, C, (B,), generator=g),
        "prev_action": prev,
        "step": torch.arange(T).expand(B, T).clone(),
        "action": actions,
        "weight": inflection_weights(actions, 2.0),
        "mask": torch.ones(B, T, dtype=torch.bool),
        "map_target": torch.rand(B, T, 2, M, M, generator=g),
        "sem_presence": (torch.rand(B, T, C, generator=g) > 0.5).float(),
        "sem_area": torch.rand(B, T, C, generator=g) * 0.1,
    }


def step_obs(batch, t):
    keys = ("rgb", "depth", "gps", "compass", "prev_action", "step")
    obs = {k: batch[k][:, t] for k in keys}
    obs["objectgoal"] = batch["objectgoal"]
    return obs


def rim_layer_inputs(model, B=2, seed=0):
    """Tokens/positions/mask of one RIM update with a query: (x, pos, mask)."""
    g = torch.Generator().manual_seed(seed)
    n, d = model.cells, model.config.d_model
    x = torch.randn(B, n + 2, d, generator=g)
    pos = torch.randn(B, n + 2, d, generator=g)
    return x, pos, model._attention_mask(True, x.device)


# --------------------------------------------------------------------------- attention mask

@pytest.mark.parametrize("layers", [1, 2])
def test_query_cannot_influence_map_and_observation(layers):
    torch.manual_seed(0)
    model = RIM(dataclasses.replace(TINY, layers=layers)).eval()
    x, pos, mask = rim_layer_inputs(model)
    n = model.cells
    y = model.transformer(x, pos, mask)
    x2, pos2 = x.clone(), pos.clone()
    x2[:, n + 1] += 5.0 * torch.randn_like(x2[:, n + 1])
    pos2[:, n + 1] -= 3.0
    y2 = model.transformer(x2, pos2, mask)
    assert torch.equal(y[:, : n + 1], y2[:, : n + 1])
    assert not torch.equal(y[:, n + 1], y2[:, n + 1])


def test_query_reads_map_not_current_observation():
    torch.manual_seed(0)
    model = RIM(TINY).eval()   # one layer: the query sees exactly M_{t-1} and itself
    x, pos, mask = rim_layer_inputs(model)
    n = model.cells
    y = model.transformer(x, pos, mask)
    x_obs = x.clone()
    x_obs[:, n] += torch.randn_like(x_obs[:, n])
    y_obs = model.transformer(x_obs, pos, mask)
    assert torch.equal(y[:, n + 1], y_obs[:, n + 1])
    assert not torch.equal(y[:, :n], y_obs[:, :n])      # the map did read the observation
    x_map = x.clone()
    x_map[:, 0] += torch.randn_like(x_map[:, 0])
    y_map = model.transformer(x_map, pos, mask)
    assert not torch.allclose(y[:, n + 1], y_map[:, n + 1])


def test_vp_query_does_not_change_logits_or_map():
    torch.manual_seed(0)
    model = RIM(TINY).eval()
    batch = make_batch(TINY)
    with_q = model.forward_window(batch, aux=True)
    without = model.forward_window(batch, aux=False)
    # different token counts -> different matmul shapes: equal up to rounding
    assert torch.allclose(with_q["logits"], without["logits"], atol=1e-6)
    assert torch.allclose(with_q["state"], without["state"], atol=1e-6)
    assert with_q["vp_pred"].shape == (2, 6, TINY.rgb_dim)
    assert torch.allclose(with_q["vp_pred"].norm(dim=-1), torch.ones(2, 6), atol=1e-5)
    t = torch.arange(6)
    assert bool((with_q["vp_target"] >= 0).all())
    assert bool((with_q["vp_target"] < torch.clamp(t + TINY.vp_horizon, max=6)).all())


# --------------------------------------------------------------------------- map recursion

def test_map_is_carried_across_steps():
    torch.manual_seed(0)
    model = RIM(TINY).eval()
    batch = make_batch(TINY, T=5)
    with torch.no_grad():
        out = model.forward_window({k: (v[:, :4] if v.dim() > 1 else v) for k, v in batch.items()})
        carried, _ = model.step(step_obs(batch, 4), out["state"])
        reset, _ = model.step(step_obs(batch, 4), model.initial_state(2))
    assert not torch.allclose(torch.softmax(carried, -1), torch.softmax(reset, -1), atol=1e-4)
    init = model.initial_state(1)[0]
    assert init.shape == (9, TINY.d_model)
    assert not torch.allclose(init[0], init[4])   # cells differ by their coordinates
    s = model.reset_state(out["state"], 1)
    assert torch.equal(s[1], init) and torch.equal(s[0], out["state"][0])


def test_padded_steps_keep_the_map():
    torch.manual_seed(0)
    model = RIM(TINY).eval()
    batch = make_batch(TINY, T=6)
    short = {k: (v[:, :4] if v.dim() > 1 else v) for k, v in batch.items()}
    padded = dict(batch)
    padded["mask"] = torch.tensor([[True] * 4 + [False] * 2] * 2)
    with torch.no_grad():
        a = model.forward_window(short)["state"]
        b = model.forward_window(padded)["state"]
    assert torch.allclose(a, b, atol=1e-6)


# --------------------------------------------------------------------------- inflection weights

def test_inflection_weights_hand_count():
    acts = [1, 1, 2, 2, 2, 1, 0]
    # step 0 compares with stop(0): 1 != 0 -> inflection; then 2 (t=2), 1 (t=5), 0 (t=6)
    w = inflection_weights(acts, 3.5)
    assert w.tolist() == [3.5, 1.0, 3.5, 1.0, 1.0, 3.5, 3.5]
    assert inflection_weights([0, 0, 3], 2.0).tolist() == [1.0, 1.0, 2.0]
    batched = inflection_weights(torch.tensor([acts, acts]), 3.5)
    assert batched.shape == (2, 7) and batched[1].tolist() == w.tolist()
    # coefficient = total actions / inflections: (7 + 3) / (4 + 1)
    assert inflection_coefficient([acts, [0, 0, 3]]) == pytest.approx(10 / 5)
    with pytest.raises(RimbenchError):
        inflection_coefficient([[0, 0]])


def test_loss_terms_and_weighting():
    torch.manual_seed(0)
    model = RIM(TINY)
    batch = make_batch(TINY)
    out = model.forward_window(batch)
    losses = model.loss(batch, out)
    assert set(losses) == {"total", "action", "visual", "map", "semantic", "detector"}
    for k in ("visual", "map", "semantic"):
        assert float(losses[k].detach()) > 0
    expect = losses["action"] + TINY.aux_weight * (losses["visual"] + losses["map"] + losses["semantic"])
    assert torch.allclose(losses["total"], expect)
    losses["total"].backward()
    # aux terms off: total == action
    cfg = dataclasses.replace(TINY, aux_visual=False, aux_map=False, aux_semantic=False)
    m2 = RIM(cfg)
    l2 = m2.loss(batch, m2.forward_window(batch))
    assert torch.equal(l2["total"], l2["action"]) and float(l2["visual"]) == 0.0
    # per-episode weighted mean: hand computation
    logits = torch.randn(1, 3, 6)
    acts = torch.tensor([[1, 2, 3]])
    w = torch.tensor([[1.0, 3.0, 1.0]])
    m = torch.tensor([[True, True, False]])
    from rimbench.policies.losses import action_loss
    ce = torch.nn.functional.cross_entropy(logits[0], acts[0], reduction="none")
    assert torch.allclose(action_loss(logits, acts, w, m), (ce[0] + 3 * ce[1]) / 4)


# --------------------------------------------------------------------------- overfitting

def synthetic_demos(cfg, n=4, T=10, seed=1):
    batch = make_batch(cfg, B=n, T=T, seed=seed,
                       actions=torch.zeros(n, T, dtype=torch.long))
    # actions depend on the features and the goal
    score = batch["rgb"][..., :6] + batch["depth"][..., :6] + torch.nn.functional.one_hot(
        batch["objectgoal"] % 6, 6).unsqueeze(1).float()
    actions = score.argmax(-1)
    batch["action"] = actions
    batch["prev_action"] = torch.cat([torch.full((n, 1), cfg.num_actions), actions[:, :-1]], 1)
    batch["weight"] = inflection_weights(actions, inflection_coefficient(actions.tolist()))
    return batch


@pytest.mark.parametrize("kind", KINDS)
def test_tiny_model_overfits_demos(kind):
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, dropout=0.0)
    model = make_model(kind, cfg)
    batch = synthetic_demos(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.01)
    for i in range(300):
        out = model.forward_window(batch)
        loss = model.loss(batch, out)["total"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        if i % 50 == 49:
            model.eval()
            with torch.no_grad():
                acc = action_accuracy(model.forward_window(batch, aux=False)["logits"],
                                      batch["action"], batch["mask"])
            model.train()
            if acc == 1.0:
                break
    assert acc >= 0.975, acc


# --------------------------------------------------------------------------- step == window

@pytest.mark.parametrize("kind", KINDS)
def test_window_matches_stepping(kind):
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, layers=2)
    model = make_model(kind, cfg).eval()
    batch = make_batch(cfg, T=7)
    with torch.no_grad():
        win = model.forward_window(batch)
        state = model.initial_state(2)
        steps = []
        for t in range(7):
            logits, state = model.step(step_obs(batch, t), state)
            steps.append(logits)
    assert torch.allclose(win["logits"], torch.stack(steps, 1), atol=1e-5)
    # the window can continue from a state
    with torch.no_grad():
        first = {k: (v[:, :3] if v.dim() > 1 else v) for k, v in batch.items()}
        rest = {k: (v[:, 3:] if v.dim() > 1 else v) for k, v in batch.items()}
        a = model.forward_window(first)
        b = model.forward_window(rest, a["state"])
    assert torch.allclose(b["logits"], win["logits"][:, 3:], atol=1e-5)


def test_episodic_is_causal():
    torch.manual_seed(0)
    model = EpisodicTransformer(dataclasses.replace(TINY, layers=2)).eval()
    batch = make_batch(TINY, T=8)
    changed = {k: v.clone() for k, v in batch.items()}
    for k in ("rgb", "depth", "gps", "compass"):
        changed[k][:, 5:] = torch.randn_like(changed[k][:, 5:])
    with torch.no_grad():
        a = model.forward_window(batch)["logits"]
        b = model.forward_window(changed)["logits"]
    assert torch.allclose(a[:, :5], b[:, :5], atol=1e-6)
    assert not torch.allclose(a[:, 5:], b[:, 5:])
    # history grows with the steps
    state = model.initial_state(2)
    with torch.no_grad():
        for t in range(3):
            _, state = model.step(step_obs(batch, t), state)
    assert state[0].shape == (2, 3, TINY.d_model)


def test_agent_pose_ablation_zeroes_pose_slots():
    model = RIM(dataclasses.replace(TINY, agent_pose=False)).eval()
    batch = make_batch(TINY)
    token, pose = model.encoder(batch)
    assert torch.equal(pose, torch.zeros_like(pose))
    assert torch.equal(token[..., model.encoder.pose_slice], torch.zeros_like(token[..., model.encoder.pose_slice]))


def test_prev_action_ablation_makes_logits_blind_to_the_previous_action():
    batch = make_batch(TINY)
    other = dict(batch, prev_action=(batch["prev_action"] + 1) % TINY.num_actions)
    for on in (True, False):
        torch.manual_seed(0)
        model = GRUPolicyNet(dataclasses.replace(TINY, prev_action_input=on)).eval()
        same = torch.allclose(model.forward_window(batch, None)["logits"],
                              model.forward_window(other, None)["logits"])
        assert same is (not on)


def test_goal_film_makes_the_visual_slots_depend_on_the_goal():
    """Without goal_film the [depth | rgb] slots ignore the goal; with it they are scaled and
    shifted per goal, starting as the identity (zero-initialised)."""
    batch = make_batch(TINY)
    other = dict(batch, objectgoal=(batch["objectgoal"] + 1) % TINY.num_categories)
    for film in (False, True):
        torch.manual_seed(0)
        enc = RIM(dataclasses.replace(TINY, goal_film=film)).eval().encoder
        visual = enc.visual_slice
        a, b = enc(batch)[0][..., visual], enc(other)[0][..., visual]
        assert torch.equal(a, b)                      # no goal effect yet (FiLM starts at zero)
        if film:
            with torch.no_grad():
                enc.film.weight.normal_()
            a, b = enc(batch)[0][..., visual], enc(other)[0][..., visual]
            assert not torch.allclose(a, b)
            g = batch["objectgoal"]
            scale, shift = enc.film(g).chunk(2, -1)
            plain = torch.cat([enc.depth(batch["depth"]), enc.rgb(batch["rgb"])], -1)
            torch.testing.assert_close(a, plain * (1 + scale[:, None]) + shift[:, None])


@pytest.mark.parametrize("kind", KINDS)
def test_goal_detector_feeds_only_the_goal_category_into_the_goal_slot(kind):
    """With goal_detector the goal slot moves with the detector's scores for the goal
    category and for no other category, and the other slots do not move at all."""
    batch = make_batch(TINY)
    torch.manual_seed(0)
    model = make_model(kind, dataclasses.replace(TINY, goal_detector=True)).eval()
    enc = model.encoder
    goal_slot = slice(enc.pose_slice.stop, enc.pose_slice.stop + TINY.small_width)
    base = enc(batch)[0]
    last = enc.detector.net[-1]
    C, g = TINY.num_categories, int(batch["objectgoal"][0])
    for category, moves in ((g, True), ((g + 1) % C, False)):
        with torch.no_grad():
            saved = last.bias.clone()
            last.bias[category] += 5.0           # presence logit of one category
            last.bias[C + category] += 5.0       # and its area
            token = enc(batch)[0]
            last.bias.copy_(saved)
        others = torch.ones(TINY.d_model, dtype=torch.bool)
        others[goal_slot] = False
        assert torch.equal(token[0][..., others], base[0][..., others])
        assert torch.equal(token[0][..., goal_slot], base[0][..., goal_slot]) != moves


@pytest.mark.parametrize("kind", KINDS)
def test_ground_truth_detector_reads_the_goal_categorys_semantic_targets(kind):
    """detector_source="ground-truth" puts the goal category's true presence and area into
    the goal slot: the token follows sem_presence/sem_area of the goal, ignores the other
    categories' and the detector's weights, and is refused without the semantic targets."""
    batch = make_batch(TINY)
    cfg = dataclasses.replace(TINY, goal_detector=True, detector_source="ground-truth")
    torch.manual_seed(0)
    enc = make_model(kind, cfg).eval().encoder
    goal_slot = slice(enc.pose_slice.stop, enc.pose_slice.stop + TINY.small_width)
    base = enc(batch)[0]
    g = batch["objectgoal"]
    rows = torch.arange(len(g))
    for category, moves in ((g, True), ((g + 1) % TINY.num_categories, False)):
        other = {k: v.clone() for k, v in batch.items()}
        other["sem_presence"][rows, :, category] = 1 - other["sem_presence"][rows, :, category]
        other["sem_area"][rows, :, category] += 0.5
        token = enc(other)[0]
        assert torch.equal(token[..., goal_slot], base[..., goal_slot]) != moves
    with torch.no_grad():
        enc.detector.net[-1].bias += 5.0
    assert torch.equal(enc(batch)[0], base)
    with pytest.raises(RimbenchError, match="sem_presence"):
        enc({k: v for k, v in batch.items() if k != "sem_presence"})
    with pytest.raises(RimbenchError, match="detector_source"):
        dataclasses.replace(TINY, detector_source="oracle")


@pytest.mark.parametrize("kind", KINDS)
def test_goal_detector_is_trained_by_its_own_loss_only(kind):
    """The detector's loss is the demos' semantic targets on its outputs; the action loss
    sends no gradient into it (its scores enter o_t detached)."""
    batch = make_batch(TINY)
    torch.manual_seed(0)
    model = make_model(kind, dataclasses.replace(TINY, goal_detector=True)).train()
    out = model.forward_window(batch)
    losses = model.loss(batch, out)
    assert losses["detector"] > 0
    det = list(model.encoder.detector.parameters())
    losses["action"].backward(retain_graph=True)
    assert all(p.grad is None or not p.grad.any() for p in det)
    losses["detector"].backward()
    assert all(p.grad is not None and p.grad.any() for p in det)
    # without the switch there is no detector and no detector loss
    plain = make_model(kind, TINY).train()
    assert plain.encoder.detector is None
    assert plain.loss(batch, plain.forward_window(batch))["detector"] == 0


# --------------------------------------------------------------------------- checkpoints

@pytest.mark.parametrize("kind", KINDS)
def test_checkpoint_round_trip(tmp_path, kind):
    torch.manual_seed(0)
    model = make_model(kind, TINY).eval()
    path = tmp_path / f"{kind}.safetensors"
    save_checkpoint(path, model, TINY, {"epoch": 3})
    loaded = load_checkpoint(path, kind)
    assert loaded.checkpoint_extra == {"epoch": 3}
    batch = make_batch(TINY)
    with torch.no_grad():
        assert torch.equal(model.forward_window(batch, aux=False)["logits"],
                           loaded.forward_window(batch, aux=False)["logits"])


def test_checkpoint_errors(tmp_path):
    model = RIM(TINY)
    path = tmp_path / "rim.safetensors"
    save_checkpoint(path, model, TINY, {})
    cases = []
    with pytest.raises(RimbenchError) as e:
        load_checkpoint(path, "gru")
    cases.append(e)
    with pytest.raises(RimbenchError) as e:
        load_checkpoint(path, "rim", expected_config=dataclasses.replace(TINY, map_h=5))
    cases.append(e)
    with pytest.raises(RimbenchError) as e:   # missing/unexpected keys
        load_checkpoint(path, into=RIM(dataclasses.replace(TINY, aux_map=False)))
    cases.append(e)
    with pytest.raises(RimbenchError) as e:   # shape mismatch
        load_checkpoint(path, into=RIM(dataclasses.replace(TINY, map_cells=4)))
    cases.append(e)
    with pytest.raises(RimbenchError) as e:
        load_checkpoint(path, into=GRUPolicyNet(TINY))
    cases.append(e)
    raw = path.read_bytes()
    for i, bad in enumerate([raw[: len(raw) // 2], b"garbage" * 10, b""]):
        p = tmp_path / f"bad{i}.safetensors"
        p.write_bytes(bad)
        with pytest.raises(RimbenchError) as e:
            load_checkpoint(p, "rim")
        cases.append(e)
    with pytest.raises(RimbenchError) as e:
        load_checkpoint(tmp_path / "missing.safetensors", "rim")
    cases.append(e)
    for e in cases:
        msg = str(e.value)
        assert msg and "\n" not in msg, msg


# --------------------------------------------------------------------------- inference helpers

def test_masked_argmax():
    logits = torch.tensor([0.1, 3.0, 2.0, 1.0, -1.0, -2.0])
    assert masked_argmax(logits, set()) == 1
    assert masked_argmax(logits, {1}) == 2
    assert masked_argmax(logits, {1, 2}) == 3
    assert masked_argmax(logits, set(range(6))) == 1     # everything blocked: plain argmax
    batch = torch.stack([logits, logits.flip(0)])
    assert masked_argmax(batch, {1}).tolist() == [2, 4]
    assert masked_argmax(batch, [{1}, {0}]).tolist() == [2, 4]


def test_collision_mask_rule():
    logits = torch.tensor([0.0, 3.0, 2.0, 1.0, -1.0, -2.0])
    cm = CollisionMask(2)
    assert cm.choose(0, logits) == 1
    assert cm.record(0, moved=False) is True             # blocked forward -> next best
    assert cm.choose(0, logits) == 2
    assert cm.record(0, moved=False) is True             # masks accumulate
    assert cm.choose(0, logits) == 3
    assert cm.blocked[0] == {1, 2}
    assert cm.record(0, moved=True) is False             # a successful move resets
    assert cm.blocked[0] == set() and cm.choose(0, logits) == 1
    assert cm.blocked[1] == set()                        # slots are independent
    stop_first = torch.tensor([5.0, 1, 0, 0, 0, 0])
    assert cm.choose(1, stop_first) == 0
    assert cm.record(1, moved=False) is False            # stop never collides
    cm.record(0, moved=False)
    cm.reset(0)
    assert cm.blocked[0] == set()
    # blocked: under half the command; headings compared on the circle
    assert CollisionMask.blocked_move(1, (0, 0, 0), (0, 0, 0)) is True
    assert CollisionMask.blocked_move(1, (0, 0, 0), (0.25, 0, 0)) is False
    assert CollisionMask.blocked_move(2, (0, 0, 3.14159), (0, 0, -3.14159)) is True
    assert CollisionMask.blocked_move(2, (0, 0, 3.0), (0, 0, -2.76)) is False   # 30 deg across pi


def test_sampled_actions_follow_the_softmax_and_the_masks():
    import numpy as np
    logits = torch.log(torch.tensor([0.05, 0.5, 0.3, 0.15, 1e-9, 1e-9]))
    draws = [masked_sample(logits, set(), np.random.default_rng(k)) for k in range(4000)]
    share = np.bincount(draws, minlength=6) / len(draws)
    assert abs(share[1] - 0.5) < 0.03 and abs(share[2] - 0.3) < 0.03 and share[4] == 0
    draws = {masked_sample(logits, {1, 2}, np.random.default_rng(k)) for k in range(200)}
    assert draws <= {0, 3, 4, 5} and 3 in draws      # the blocked ones are never drawn
    rng = lambda: np.random.default_rng([3, 7])      # the same seed, the same actions
    assert ([masked_sample(logits, set(), g) for g in [rng()] for _ in range(20)]
            == [masked_sample(logits, set(), g) for g in [rng()] for _ in range(20)])
    cm = CollisionMask(1)
    cm.rngs[0] = np.random.default_rng(0)
    picks = [cm.choose(0, logits) for _ in range(300)]
    assert 0 not in picks and len(set(picks)) > 1    # moves are drawn, stop is not
    stop_best = torch.tensor([4.0, 3.5, 0, 0, 0, 0])
    assert {cm.choose(0, stop_best) for _ in range(50)} == {0}   # stop is taken where it is best
    assert cm.choose(0, stop_best, also=frozenset({0})) in {1, 2, 3, 4, 5}
    cm.choose(0, torch.tensor([0.0, 9.0, 0, 0, 0, 0]))
    assert cm.record(0, moved=False) and 1 not in {cm.choose(0, logits) for _ in range(50)}
    # sample_stop: the stop is drawn at its probability too, unless the caller withholds it
    eager = CollisionMask(1, sample_stop=True)
    eager.rngs[0] = np.random.default_rng(1)
    picks = np.array([eager.choose(0, logits) for _ in range(4000)])
    assert abs((picks == 0).mean() - 0.05) < 0.015
    drawn = {eager.choose(0, stop_best) for _ in range(100)}
    assert 0 in drawn and 1 in drawn                     # where stop is the argmax, a move too
    assert 0 not in {eager.choose(0, stop_best, also=frozenset({0})) for _ in range(100)}


def test_no_reversal_never_undoes_a_turn_until_a_forward_move():
    import numpy as np

    from rimbench.tasks.actions import Action
    left, right, forward = int(Action.TURN_LEFT), int(Action.TURN_RIGHT), int(Action.MOVE_FORWARD)
    prefers_right = torch.tensor([0.0, 1.0, 2.0, 3.0, -9.0, -9.0])      # right > left > forward
    cm, plain = CollisionMask(1, no_reversal=True), CollisionMask(1)
    for mask in (cm, plain):
        mask.last_action[0] = left                  # the episode began with a left turn
        mask.record(0, moved=True)
    assert plain.choose(0, prefers_right) == right  # without the rule: turn back
    assert cm.choose(0, prefers_right) == left      # with it: the next best, left again
    cm.record(0, moved=True)
    assert cm.choose(0, prefers_right) == left      # still masked while turning on the spot
    cm.record(0, moved=True)
    cm.last_action[0] = int(Action.LOOK_UP)         # a tilt does not lift it either
    cm.record(0, moved=True)
    assert cm.choose(0, prefers_right) == left
    cm.last_action[0] = forward                     # a forward move does
    cm.record(0, moved=True)
    assert cm.choose(0, prefers_right) == right
    cm.record(0, moved=True)                        # now turned right
    cm.last_action[0] = forward                     # a blocked forward does not lift it
    cm.record(0, moved=False)
    prefers_left = torch.tensor([0.0, 3.0, 4.0, 2.0, -9.0, -9.0])     # left > forward > right
    assert cm.choose(0, prefers_left) == right
    cm.reset(0)
    assert cm.turned[0] is None and cm.choose(0, prefers_right) == right
    # sampled: the masked turn is never drawn
    cm.reset(0)
    cm.last_action[0] = right
    cm.record(0, moved=True)
    cm.rngs[0] = np.random.default_rng(0)
    flat = torch.tensor([-9.0, 0.0, 0.0, 0.0, -9.0, -9.0])
    assert {cm.choose(0, flat) for _ in range(100)} == {forward, right}


# --------------------------------------------------------------------------- registry

def test_model_registry():
    from rimbench.policies.registry import kind_of, model_class, model_kinds, register_model

    assert model_kinds() == KINDS
    assert [model_class(k) for k in KINDS] == [RIM, GRUPolicyNet, EpisodicTransformer]
    assert kind_of(make_model("gru", TINY)) == "gru"
    with pytest.raises(RimbenchError, match="unknown model kind"):
        make_model("transformer-xl", TINY)
    with pytest.raises(RimbenchError, match="already registered"):
        register_model("rim")(type("OtherRIM", (RIM,), {}))
    with pytest.raises(RimbenchError, match="not a registered"):
        kind_of(torch.nn.Linear(2, 2))


def test_listing_model_kinds_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys; from rimbench.policies.registry import model_kinds; model_kinds(); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_policies_have_no_import_cycles():
    """Module-level imports among rimbench.policies.* form no cycle (the registry finds the
    model modules at run time, not through an import)."""
    import ast
    from pathlib import Path

    import rimbench.policies as package

    root = Path(package.__file__).parent
    graph = {}
    for path in root.glob("*.py"):
        name = f"rimbench.policies.{path.stem}"
        tree = ast.parse(path.read_text())
        graph[name] = {node.module for node in tree.body if isinstance(node, ast.ImportFrom)
                       and (node.module or "").startswith("rimbench.policies.")}
    done, stack = set(), []

    def visit(node):
        assert node not in stack, f"import cycle: {' -> '.join(stack[stack.index(node):] + [node])}"
        if node in done or node not in graph:
            return
        stack.append(node)
        for dep in graph[node]:
            visit(dep)
        stack.pop()
        done.add(node)

    for node in graph:
        visit(node)


@pytest.mark.parametrize("kind", KINDS)
def test_shipped_checkpoints_load(kind):
    from rimbench.resources import data_path

    model = load_checkpoint(data_path("baselines", "checkpoints", f"{kind}-cpu-small.safetensors"), kind)
    assert type(model) is dict(zip(KINDS, (RIM, GRUPolicyNet, EpisodicTransformer)))[kind]


# the benchmarks' default models, all retrained with the learned goal detector
DETECTOR_MODELS = [(benchmark, kind) for benchmark in ("objectnav-habitat", "objectnav-tiago")
                   for kind in KINDS]
# the rules each was chosen with (docs/finding-objects.md): objectnav-habitat's GRU and RIM
# also stop only while the goal fills 3% of the frame
AREA_RULE = {("objectnav-habitat", "gru"): 0.03, ("objectnav-habitat", "rim"): 0.03}
# those that read the learned goal cells too (docs/finding-objects.md, "Goal cells")
GOAL_CELLS = {("objectnav-habitat", "gru"), ("objectnav-habitat", "rim")}


@pytest.mark.parametrize("benchmark,kind", DETECTOR_MODELS)
def test_the_shipped_detector_models_run_with_the_rules_they_were_chosen_with(benchmark, kind):
    from rimbench.policies.base import PolicyContext, make_policy
    from rimbench.tasks.benchmark import get_benchmark

    context = PolicyContext.from_benchmark(get_benchmark(benchmark), num_envs=1,
                                           measure_camera=False)
    policy = make_policy(kind, context)        # the benchmark's default checkpoint
    assert policy.checkpoint.endswith(f"{benchmark}/{kind}-cpu-small.safetensors")
    assert policy.model.config.goal_detector and policy.model.encoder.detector is not None
    cells = (benchmark, kind) in GOAL_CELLS   # from the shipped cell head, not the semantic frame
    assert policy.model.config.goal_cells == cells and (policy.cell_detector is not None) == cells
    assert "semantic" not in policy.needs
    area = AREA_RULE.get((benchmark, kind))
    assert policy.sample and policy.stop_gate == 0.5 and policy.stop_area == (area or 0.0)
    assert policy.identity()["inference"] == {"sample": True, "stop_gate": 0.5,
                                              **({"stop_area": area} if area else {})}
    assert not make_policy(kind, context, sample=False).sample
    # trained under the benchmark's own camera, so `run` takes it without a warning
    assert policy.training_camera.differences(get_benchmark(benchmark).camera()) == []


# --------------------------------------------------------------------------- configs

def test_paper_config_and_parameter_counts():
    p = CONFIGS["paper"]
    assert (p.d_model, p.layers, p.heads, p.ffn, p.map_h, p.map_w) == (512, 4, 8, 2048, 3, 3)
    assert (p.depth_width, p.rgb_width, p.small_width) == (128, 256, 32)
    model = RIM(p)
    n = count_parameters(model)
    assert len(model.transformer.layers) == 4
    assert model.transformer.layers[0].ff[0].out_features == 2048
    assert model.transformer.layers[0].heads == 8
    print(f"RIM paper parameters: {n}")
    assert 10_000_000 < n < 30_000_000
    with pytest.raises(RimbenchError):
        dataclasses.replace(p, d_model=500)


def test_episodic_history_does_not_outlive_its_episodes():
    from rimbench.policies.episodic import EpisodicTransformer

    torch.manual_seed(0)
    model = EpisodicTransformer(TINY).eval()
    batch = make_batch(TINY, T=5)
    with torch.no_grad():
        state = model.forward_window(batch)["state"]            # 2 slots, 5 steps each
        state = model.reset_state(state, 0)
        assert state[0].shape[1] == 5                          # slot 1 still needs them
        logits_1, _ = model.step(step_obs(batch, 4), state)
        state = model.reset_state(state, 1)
        assert state[0].shape[1] == 0                          # nobody can attend to them
        fresh, _ = model.step(step_obs(batch, 4), model.initial_state(2))
        again, _ = model.step(step_obs(batch, 4), state)
    assert torch.allclose(fresh, again, atol=1e-6)
