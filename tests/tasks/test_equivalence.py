"""Episode files written again with the same episodes keep committed runs comparable."""

import copy
import gzip
import hashlib
import importlib.util
import json
from pathlib import Path

import pytest

from rimbench.errors import RimbenchError
from rimbench.resources import data_root
from rimbench.tasks import equivalence
from rimbench.tasks.compare import compare
from rimbench.tasks.leaderboard import leaderboard

from .test_compare import _run
from .test_leaderboard import make_results

ROOT = Path(__file__).resolve().parents[2]      # the checkout: tools/ and studies/ are not package data
spec = importlib.util.spec_from_file_location("episode_equivalence", ROOT / "tools" / "episode_equivalence.py")
tool = importlib.util.module_from_spec(spec)
spec.loader.exec_module(tool)


@pytest.fixture
def table(tmp_path, monkeypatch):
    """An equivalence table in which the file of sha 'old' was replaced by the file 'new'."""
    path = tmp_path / "equivalent.json"
    path.write_text(json.dumps({"format": equivalence.FORMAT, "sets": [{"was": "old", "now": "new"}]}))
    monkeypatch.setattr(equivalence, "equivalence_path", lambda: path)
    equivalence._replaced_by.cache_clear()
    yield path
    equivalence._replaced_by.cache_clear()


def test_runs_on_a_replaced_file_compare_and_rank_with_runs_on_its_replacement(tmp_path, table):
    houses = [0, 0, 1, 1]
    before = _run(tmp_path, "before", [1, 0, 1, 0], houses, episode_set="old")
    after = _run(tmp_path, "after", [0, 0, 1, 0], houses, episode_set="new")
    assert "4 paired episodes in 2 houses" in compare([before], [after], n_boot=100)
    other = _run(tmp_path, "other", [0, 0, 0, 0], houses, episode_set="unrelated")
    with pytest.raises(RimbenchError, match="different episode_set_hash"):
        compare([before], [other])

    a = make_results(tmp_path / "a", "rim", [1, 0, 1, 0], [0.5, 0, 0.5, 0], episode_set_hash="old")
    b = make_results(tmp_path / "b", "gru", [1, 1, 0, 0], [0.5, 0.5, 0, 0], episode_set_hash="new")
    assert "rim" in leaderboard([a, b], out=tmp_path / "board")
    c = make_results(tmp_path / "c", "fbe", [1, 1, 0, 0], [0.5, 0.5, 0, 0], episode_set_hash="unrelated")
    with pytest.raises(RimbenchError, match="episode sets"):
        leaderboard([a, c], out=tmp_path / "board2")


def test_a_damaged_table_is_one_error(table):
    table.write_text("{not json")
    equivalence._replaced_by.cache_clear()
    with pytest.raises(RimbenchError, match="equivalent.json: unreadable"):
        equivalence.episode_set_identity("old")


def test_the_shipped_table_names_the_shipped_files():
    doc = json.loads(equivalence.equivalence_path().read_text())
    assert doc["format"] == equivalence.FORMAT and doc["sets"]
    for entry in doc["sets"]:
        path = ROOT / entry["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == entry["now"] != entry["was"]
        assert equivalence.episode_set_identity(entry["was"]) == entry["now"]


def _shipped(name="objectnav-tiago"):
    return json.loads(gzip.decompress((data_root() / "tasks" / "episodes" / name / "val.json.gz").read_bytes()))


def test_the_tool_allows_other_hashes_and_ious_but_not_other_episodes():
    old = _shipped()
    new = copy.deepcopy(old)
    new["scene_hashes"] = {k: "0" * 64 for k in new["scene_hashes"]}
    goal = next(iter(new["goals_by_category"].values()))[0]
    goal["view_points"][0]["iou"] = 0.5 if goal["view_points"][0]["iou"] != 0.5 else 0.25
    problems, counts = tool.differences(old, new)
    assert not problems
    assert counts["scene_hashes_changed"] == len(old["scene_hashes"]) and counts["view_point_ious_changed"] == 1

    moved = copy.deepcopy(new)
    moved["episodes"][7]["start_position"][0] += 0.05
    assert tool.differences(old, moved)[0] == ["1 of 300 episodes differ"]
    fewer = copy.deepcopy(new)
    for goals in list(fewer["goals_by_category"].values())[:5]:     # a few hundred view points
        goals[0]["view_points"] = goals[0]["view_points"][:1]
    assert "view points added or removed" in tool.differences(old, fewer)[0][0]
