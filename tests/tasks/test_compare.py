"""`rimbench compare`: paired differences with a house-clustered bootstrap."""

import json

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.tasks.compare import compare, paired_difference


def _run(root, name, success, houses, episode_set="abc", oracle=None):
    """A run folder: episode i in house houses[i], with the given successes (and oracle
    successes, if given)."""
    folder = root / name
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"benchmark": "b", "split": "val",
                                                 "episode_set_hash": episode_set}))
    lines = [json.dumps({"episode_id": str(i), "scene_id": f"h{h}", "success": float(s), "spl": float(s) / 2,
                         "soft_spl": 0.5, "distance_to_goal": 1.0 - s}
                        | ({} if oracle is None else {"oracle_success": float(oracle[i])}))
                        for i, (s, h) in enumerate(zip(success, houses))]
    (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def _records(success, houses):
    return {str(i): {"scene_id": f"h{h}", "success": float(s), "spl": 0.0, "soft_spl": 0.0,
                     "distance_to_goal": 0.0} for i, (s, h) in enumerate(zip(success, houses))}


def test_difference_averages_seeds_per_episode_and_pairs_by_id():
    houses = [0, 0, 1, 1]
    a = [_records([1, 1, 0, 0], houses), _records([1, 0, 0, 0], houses)]     # mean .375
    b = [_records([0, 0, 0, 1], houses)]                                    # .25
    r = paired_difference(a, b, keys=("success",), n_boot=500)
    assert r["episodes"] == 4 and r["houses"] == 2
    assert r["success"]["a"] == pytest.approx(0.375) and r["success"]["diff"] == pytest.approx(0.125)
    # only the episodes every run holds are paired
    del b[0]["3"]
    assert paired_difference(a, b, keys=("success",))["episodes"] == 3


def test_the_bootstrap_resamples_houses_not_episodes():
    # 10 houses of 20 episodes: A beats B in every episode of 3 houses, ties elsewhere
    houses = np.repeat(np.arange(10), 20)
    wins = np.isin(houses, [0, 1, 2]).astype(float)
    r = paired_difference([_records(wins, houses)], [_records(np.zeros(200), houses)],
                          keys=("success",), n_boot=4000)["success"]
    assert r["diff"] == pytest.approx(0.3)
    # resampling houses: the share of winning houses varies a lot (binomial over 10 houses)
    width = r["ci_high"] - r["ci_low"]
    episode_level = 2 * 1.96 * np.sqrt(0.3 * 0.7 / 200)
    assert width > 2 * episode_level
    assert r["ci_low"] < 0.15 and r["ci_high"] > 0.45


def test_compare_prints_the_table_and_refuses_other_episode_sets(tmp_path):
    houses = [0, 0, 1, 1, 2, 2]
    a = _run(tmp_path, "a", [1, 1, 1, 0, 1, 0], houses)
    b = _run(tmp_path, "b", [0, 1, 0, 0, 0, 0], houses)
    text = compare([a], [b], n_boot=200)
    assert "6 paired episodes in 3 houses" in text
    assert "| SR | 0.667 | 0.167 | +0.500 |" in text
    assert "Not all runs" not in text
    # a run still going: said in the header, the table on the episodes both hold
    short = _run(tmp_path, "short", [0, 1, 0, 0], houses[:4])
    text = compare([a], [short], n_boot=200)
    assert "Not all runs hold the same episodes (a: 6, short: 4): only the 4 they all hold are paired." in text
    assert "4 paired episodes in 2 houses" in text and "| SR | 0.750 | 0.250 | +0.500 |" in text
    other = _run(tmp_path, "c", [0] * 6, houses, episode_set="xyz")
    with pytest.raises(RimbenchError, match="different episode_set_hash"):
        compare([a], [other])
    with pytest.raises(RimbenchError, match="not a run folder"):
        compare([a], [tmp_path / "missing"])


def test_compare_adds_the_measures_every_run_recorded(tmp_path):
    houses = [0, 0, 1, 1]
    a = _run(tmp_path, "a", [1, 0, 0, 0], houses, oracle=[1, 1, 1, 0])
    b = _run(tmp_path, "b", [0, 0, 0, 0], houses, oracle=[1, 0, 0, 0])
    assert "| Oracle SR | 0.750 | 0.250 | +0.500 |" in compare([a], [b], n_boot=200)
    old = _run(tmp_path, "old", [0, 0, 0, 0], houses)   # a record from before the measure
    assert "Oracle SR" not in compare([a], [old], n_boot=200)
