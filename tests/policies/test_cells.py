"""Goal cells: per-cell category fractions and depth, the cell head and what the model reads."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import torch

from rimbench.errors import RimbenchError
from rimbench.policies.cells import (CELLS, GRID, CellDetector, CellHead, depth_cells, from_uint8,
                                     goal_cell_features, goal_nearest, load_cell_detector, semantic_cells, to_uint8)
from rimbench.policies.encoders import SmallCNNConfig, SmallCNNEncoder

# a tiny encoder whose final map is the 4 x 5 grid: 60 x 80 input, strides 4, 2, 2, 1, 1
CELL_ENCODER = SmallCNNConfig(rgb_channels=(8, 8, 16, 16, 16), depth_channels=(8, 8, 8, 16, 16),
                              strides=(4, 2, 2, 1, 1), rgb_dim=16, depth_dim=16, input_size=(60, 80))


def cell_detector(seed: int = 0, categories: int = 21) -> CellDetector:
    torch.manual_seed(seed)
    return CellDetector(SmallCNNEncoder(CELL_ENCODER, seed=seed), CellHead(32, categories))


def test_semantic_cells_count_each_cells_pixels():
    sem = -np.ones((2, 120, 160), int)
    sem[0, :30, :32] = 3                    # exactly the top-left cell
    sem[0, 90:, 144:] = 7                   # half of the bottom-right cell
    sem[1, :, :] = 2                        # everywhere
    cells = semantic_cells(sem[..., None], 21)
    assert cells.shape == (2, 21, CELLS)
    assert cells[0, 3, 0] == 1.0 and cells[0, 3, 1:].sum() == 0
    assert cells[0, 7, CELLS - 1] == pytest.approx(0.5) and cells[0, 7, :-1].sum() == 0
    np.testing.assert_allclose(cells[1, 2], 1.0)
    # equal cells: their mean fraction is the frame's
    np.testing.assert_allclose(cells[0].mean(-1)[[3, 7]], [960 / 19200, 480 / 19200])


def test_depth_cells_read_the_median_distance_of_each_cell():
    depth = np.full((120, 160), 3.0, np.float32)
    depth[:30, :32] = 1.0                   # a near surface fills the top-left cell
    depth[:10, 32:64] = 0.6                 # a third of the next cell: the median stays 3 m
    depth[90:, 128:] = np.nan               # no return: read as the far clip
    got = depth_cells(depth, far=5.0)
    assert got.shape == (CELLS,)
    assert got[0] == pytest.approx(0.2) and got[1] == pytest.approx(0.6)
    assert got[-1] == 1.0 and got[5] == pytest.approx(0.6)
    np.testing.assert_array_equal(from_uint8(to_uint8(got)), np.round(got * 255) / 255)


def test_goal_cell_features_pick_the_goal_and_scale_by_depth():
    cells = torch.zeros(2, 21, CELLS)
    cells[0, 4, 6] = 0.25
    cells[1, 9, 2] = 1.0
    depth = torch.full((2, CELLS), 0.5)
    feats = goal_cell_features(cells, depth, torch.tensor([4, 4]))
    assert feats.shape == (2, 2 * CELLS)
    assert feats[0, 6] == pytest.approx(0.5) and feats[0, CELLS + 6] == pytest.approx(0.25)
    assert feats[1].abs().sum() == 0        # the other row's goal (4) is not in view; 9 is
    # over a time axis too
    assert goal_cell_features(cells[None], depth[None], torch.tensor([[4, 9]])).shape == (1, 2, 2 * CELLS)


def test_cell_detector_gives_the_encoders_own_features_and_saves(tmp_path):
    detector = cell_detector(seed=1)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (5, 60, 80, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4.0, (5, 60, 80, 1)).astype(np.float32)
    r, d, cells = detector.detect(rgb, depth)
    er, ed = detector.encoder.encode(rgb, depth)
    np.testing.assert_allclose(r, er, atol=1e-6)
    np.testing.assert_allclose(d, ed, atol=1e-6)
    assert cells.shape == (5, 21, CELLS) and ((cells > 0) & (cells < 1)).all()
    enc_file, head_file = tmp_path / "enc.safetensors", tmp_path / "head.safetensors"
    detector.encoder.save(enc_file)
    detector.save(head_file)
    again = load_cell_detector(head_file, str(enc_file), expect=(detector.fingerprint, "checkpoint c"))
    assert again.fingerprint == detector.fingerprint
    with pytest.raises(RimbenchError, match="checkpoint c was made with goal cells of head 0{16}, but .*head.safetensors"):
        load_cell_detector(head_file, str(enc_file), expect=("0" * 16, "checkpoint c"))
    np.testing.assert_allclose(again.detect(rgb, depth)[2], cells, atol=1e-6)
    # a head on another encoder's maps is refused, naming the file
    other = tmp_path / "other.safetensors"
    SmallCNNEncoder(CELL_ENCODER, seed=9).save(other)
    with pytest.raises(RimbenchError, match="head.safetensors was trained on encoder"):
        load_cell_detector(head_file, str(other))
    with pytest.raises(RimbenchError, match="cell head file .*missing.safetensors: file not found"):
        load_cell_detector(tmp_path / "missing.safetensors", str(enc_file))
    (tmp_path / "bad.safetensors").write_bytes(b"not a file")
    with pytest.raises(RimbenchError, match="bad.safetensors"):
        load_cell_detector(tmp_path / "bad.safetensors", str(enc_file))


def test_a_mid_level_head_reads_the_maps_at_twice_the_grid(tmp_path):
    """levels final + mid: the towers' 8 x 10 maps, space to depth, after the final ones; the
    pooled features stay the encoder's, the level list is in the file and the fingerprint,
    and the shipped final-only head keeps its fingerprint."""
    from rimbench.policies.cells import encoder_maps

    encoder = SmallCNNEncoder(CELL_ENCODER, seed=1)
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.integers(0, 255, (3, 60, 80, 3), dtype=np.uint8))
    depth = torch.from_numpy(rng.uniform(0.5, 4.0, (3, 60, 80)).astype(np.float32))
    encoder._eval()
    with torch.no_grad():
        *_, final = encoder_maps(encoder, rgb, depth)
        r, d, both = encoder_maps(encoder, rgb, depth, ("final", "mid"))
    assert final.shape == (3, 32, *GRID) and both.shape == (3, 32 + 4 * (8 + 8), *GRID)
    assert torch.equal(both[:, :32], final)
    np.testing.assert_allclose(r.numpy(), encoder.encode(rgb.numpy(), depth.numpy()[..., None])[0], atol=1e-6)
    torch.manual_seed(0)
    mid = CellDetector(encoder, CellHead(96, 21, levels=("final", "mid")))
    assert mid.detect(rgb.numpy(), depth.numpy()[..., None])[2].shape == (3, 21, CELLS)
    enc_file, head_file = tmp_path / "enc.safetensors", tmp_path / "mid.safetensors"
    encoder.save(enc_file)
    mid.save(head_file)
    again = load_cell_detector(head_file, str(enc_file))
    assert again.head.levels == ("final", "mid") and again.fingerprint == mid.fingerprint
    with pytest.raises(RimbenchError, match="reads 32 channels, encoder .* gives 96"):
        CellDetector(encoder, CellHead(32, 21, levels=("final", "mid")))
    with pytest.raises(RimbenchError, match="levels \\['mid'\\]"):
        CellHead(64, 21, levels=("mid",))
    assert load_cell_detector().fingerprint == "892565a2df229647"   # the shipped head


def test_an_encoder_whose_map_is_not_the_grid_is_refused():
    small = SmallCNNConfig(rgb_channels=(8, 8, 16, 16, 16), depth_channels=(8, 8, 8, 16, 16),
                           rgb_dim=16, depth_dim=16, input_size=(30, 40))
    with pytest.raises(RimbenchError, match=re.escape(f"goal cells need {GRID}")):
        CellDetector(SmallCNNEncoder(small), CellHead(32, 21))


def test_goal_nearest_reads_the_nearest_cell_showing_the_goal():
    """The smallest depth over the goal's cells at or above the share, in metres; another
    category's nearer cell does not count; no goal cell: inf."""
    cells = torch.zeros(3, 21, CELLS)
    depth = torch.full((3, CELLS), 0.8)
    cells[0, 4, [2, 7]] = torch.tensor([0.3, 0.1])
    depth[0, [2, 7]] = torch.tensor([0.6, 0.2])    # 3 m and 1 m
    cells[0, 9, 11], depth[0, 11] = 1.0, 0.1        # another category, nearer
    cells[1, 4, 3], depth[1, 3] = 0.05, 0.1         # under the share
    cells[2, 4, 5] = 1.0
    got = goal_nearest(cells, depth, torch.tensor([4, 4, 4]), far=5.0, share=0.1)
    np.testing.assert_allclose(got.numpy(), [1.0, np.inf, 4.0], rtol=1e-6)


def test_a_house_without_episodes_gives_empty_cell_shards():
    """A demo house that yields no episode (a DAgger round's, with goal cells) writes empty
    columns of the right widths; it once failed on the detector's feature size."""
    from rimbench.training.demos import _ShardColumns

    detector = cell_detector(seed=1)
    arrays = _ShardColumns(cells=True).arrays([], detector, map_cells=48, num_categories=21)
    assert arrays["rgb"].shape == (0, detector.encoder.rgb_dim)
    assert arrays["depth"].shape == (0, detector.encoder.depth_dim)
    assert arrays["cells"].shape == (0, 21, CELLS) and arrays["offsets"].tolist() == [0]


def test_the_goal_cells_reach_the_action_logits():
    """A goal_cells model's logits move with the goal's cells and not with another
    category's: the signal enters through the goal, as the detector's does."""
    from rimbench.policies.config import get_config
    from rimbench.policies.registry import make_model

    torch.manual_seed(0)
    config = dataclasses.replace(get_config("tiny"), goal_cells=True)
    model = make_model("gru", config).eval()
    goal = 5
    obs = {"rgb": torch.randn(1, 16), "depth": torch.randn(1, 16), "gps": torch.zeros(1, 2),
           "compass": torch.zeros(1, 1), "prev_action": torch.tensor([6]), "step": torch.tensor([0]),
           "objectgoal": torch.tensor([goal]), "cells": torch.zeros(1, 21, CELLS),
           "cell_depth": torch.full((1, CELLS), 0.4)}

    def logits(**change):
        with torch.no_grad():
            return model.step({**obs, **change}, model.initial_state(1))[0]

    base = logits()
    other = obs["cells"].clone()
    other[0, goal + 1, 3] = 1.0
    assert torch.equal(logits(cells=other), base)
    seen = obs["cells"].clone()
    seen[0, goal, 3] = 1.0
    assert not torch.allclose(logits(cells=seen), base)
    near, far = (torch.full((1, CELLS), v) for v in (0.1, 0.9))
    assert not torch.allclose(logits(cells=seen, cell_depth=near), logits(cells=seen, cell_depth=far))
    with pytest.raises(RimbenchError, match="needs `cells` and `cell_depth`"):
        model.step({k: v for k, v in obs.items() if k != "cells"}, model.initial_state(1))


def test_a_shipped_head_named_as_records_name_it_loads_from_any_folder(tmp_path, monkeypatch):
    """Demos record a shipped head by its checkout path (baselines/encoders/...): a policy
    trained on them finds it from another working directory too; a path that is nowhere
    is refused naming it."""
    from rimbench.policies.cells import shipped_cell_head

    monkeypatch.chdir(tmp_path)
    recorded = "baselines/encoders/small-cnn-cells.safetensors"
    assert load_cell_detector(recorded).fingerprint == load_cell_detector("").fingerprint
    assert load_cell_detector(recorded).source == load_cell_detector(shipped_cell_head()).source
    with pytest.raises(RimbenchError, match="cell head file baselines/encoders/none.safetensors: file not found"):
        load_cell_detector("baselines/encoders/none.safetensors")
