"""The visit map (rimbench.policies.visits): counts per cell, in the agent's own frame."""

import math

import numpy as np
import pytest
import torch

from rimbench.errors import RimbenchError
from rimbench.policies.visits import CAP, FEATURES, SIZE, VisitGrid, visit_features


def cell(grid: np.ndarray, forward: int, left: int) -> float:
    """The value `forward` cells ahead and `left` cells to the left of the agent."""
    return float(grid.reshape(SIZE, SIZE)[forward + SIZE // 2, left + SIZE // 2])


def value(visits: int) -> float:
    return min(1.0, math.log1p(visits) / math.log1p(CAP))


def test_the_grid_counts_visits_around_the_agent_turned_with_its_heading():
    g = VisitGrid()
    for _ in range(2):
        out = g.step((0.1, 0.1), 0.0)
    assert cell(out, 0, 0) == pytest.approx(value(2)) and np.count_nonzero(out) == 1
    g.step((0.6, 0.1), 0.0)                      # one cell forward (+x at the start heading)
    out = g.step((1.1, 0.1), 0.0)                # two
    assert cell(out, 0, 0) == pytest.approx(value(1))
    assert cell(out, -1, 0) == pytest.approx(value(1))        # behind: where it came from
    assert cell(out, -2, 0) == pytest.approx(value(2))
    assert cell(out, 1, 0) == 0 and np.count_nonzero(out) == 3
    # a quarter turn counter-clockwise (facing +y), the way back (-x) is on its left
    out = g.step((1.1, 0.1), math.pi / 2)
    assert cell(out, 0, 1) == pytest.approx(value(1)) and cell(out, 0, 2) == pytest.approx(value(2))
    assert cell(out, 0, 0) == pytest.approx(value(2)) and cell(out, -1, 0) == 0
    for _ in range(3 * CAP):
        out = g.step((1.1, 0.1), 0.0)
    assert cell(out, 0, 0) == 1.0                 # capped
    g.reset()
    assert np.count_nonzero(g.step((5.25, 5.25), 0.0)) == 1     # forgotten


def test_a_sequence_gets_the_grids_an_episode_sees_step_by_step():
    rng = np.random.default_rng(0)
    gps = np.cumsum(rng.normal(0, 0.25, (40, 2)), axis=0).astype(np.float32)
    compass = rng.uniform(-np.pi, np.pi, (40, 1)).astype(np.float32)
    grid = VisitGrid()
    want = np.stack([grid.step(gps[t], compass[t, 0]) for t in range(40)])
    got = visit_features(gps, compass)
    assert got.shape == (40, FEATURES) and got.dtype == np.float32
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("kind", ["gru", "rim", "episodic"])
def test_a_visit_map_model_reads_the_grid(kind):
    import dataclasses

    from rimbench.policies.config import CONFIGS
    from rimbench.policies.registry import make_model

    cfg = dataclasses.replace(CONFIGS["tiny"], visit_map=True)
    torch.manual_seed(0)
    model = make_model(kind, cfg).eval()
    T = 3
    batch = {"rgb": torch.randn(1, T, cfg.rgb_dim), "depth": torch.randn(1, T, cfg.depth_dim),
             "gps": torch.zeros(1, T, 2), "compass": torch.zeros(1, T, 1),
             "prev_action": torch.zeros(1, T, dtype=torch.long), "step": torch.arange(T)[None],
             "objectgoal": torch.tensor([2]), "mask": torch.ones(1, T, dtype=torch.bool)}
    with pytest.raises(RimbenchError, match="visits"):
        model.forward_window(batch, model.initial_state(1), aux=False)
    with torch.no_grad():
        empty = model.forward_window(dict(batch, visits=torch.zeros(1, T, FEATURES)),
                                     model.initial_state(1), aux=False)["logits"]
        seen = model.forward_window(dict(batch, visits=torch.ones(1, T, FEATURES)),
                                    model.initial_state(1), aux=False)["logits"]
    assert not torch.allclose(empty, seen)
