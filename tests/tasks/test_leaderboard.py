"""leaderboard(): ranking, the three output files, refusing results that do not compare."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rimbench.errors import RimbenchError
from rimbench.tasks.leaderboard import leaderboard, load_summary
from rimbench.tasks.summary import summarize, summary_markdown

HASH = "ab" * 32
CATEGORIES = ("bed", "chair")


def run_info(policy: str, **changes) -> dict:
    info = {"benchmark": "objectnav-habitat", "task": {"max_steps": 500}, "split": "val",
            "episode_set_version": "1", "episode_set_hash": HASH, "policy": policy,
            "policy_spec": policy, "camera": {"name": "habitat", "width": 160, "height": 120,
                                              "hfov_deg": 79.0, "tilt_deg": 0.0},
            "seed": 0, "rimbench_version": "0.1.0", "started_at": "2026-01-01T00:00:00+00:00"}
    info.update(changes)
    return info


def make_results(directory: Path, policy: str, success, spl, summary: bool = True,
                 **changes) -> Path:
    """A result directory as evaluate() leaves it; without summary.json if summary=False."""
    directory.mkdir(parents=True)
    info = run_info(policy, **changes)
    records = []
    for i, (s, p) in enumerate(zip(success, spl)):
        records.append({"episode_id": str(i), "episode_index": i, "scene_id": "scene",
                        "object_category": CATEGORIES[i % 2], "success": float(s),
                        "spl": float(p), "soft_spl": float(p) / 2 + 0.2,
                        "distance_to_goal": 0.05 if s else 2.0 + i,
                        "oracle_success": float(s), "path_length": 5.0, "steps": 40.0,
                        "collisions": 1.0, "geodesic_distance": 4.0, "trajectory": [[0, 0]],
                        "actions": [0], "wall_time_s": 0.1})
    (directory / "run.json").write_text(json.dumps(info))
    (directory / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    if summary:
        s = summarize(records, info)
        (directory / "summary.json").write_text(json.dumps(s))
        (directory / "summary.md").write_text(summary_markdown(s))
    return directory


@pytest.fixture
def three(tmp_path):
    # SPL 0.5 / SR 0.5, SPL 0.7 / SR 0.75, SPL 0.5 / SR 0.75: ranked b, c, a
    a = make_results(tmp_path / "a", "random", [1, 0, 1, 0], [0.6, 0, 1.4, 0])
    b = make_results(tmp_path / "b", "rim", [1, 1, 1, 0], [0.7, 0.7, 1.4, 0.0])
    c = make_results(tmp_path / "c", "oracle", [1, 1, 1, 0], [0.5, 0.5, 1.0, 0.0],
                     summary=False)
    return a, b, c


def test_ranks_by_spl_then_sr_and_writes_md_csv_html(tmp_path, three):
    a, b, c = three
    out = tmp_path / "board"
    markdown = leaderboard([a, b, c], out=out)
    assert (out / "leaderboard.md").read_text() == markdown
    table = [line for line in markdown.splitlines() if line.startswith("| ") and
             line.split("|")[1].strip().isdigit()]
    assert [line.split("|")[2].strip() for line in table] == ["rim", "oracle", "random"]
    assert "[" in table[0] and "SoftSPL" in markdown and "DTG (m)" in markdown
    assert "| bed |" in markdown and "| chair |" in markdown

    rows = list(csv.DictReader((out / "leaderboard.csv").read_text().splitlines()))
    assert [r["policy"] for r in rows] == ["rim", "oracle", "random"]
    assert [int(r["rank"]) for r in rows] == [1, 2, 3]
    assert float(rows[0]["spl"]) == pytest.approx(0.7)
    assert float(rows[1]["sr"]) == pytest.approx(0.75)
    for r in rows:
        assert float(r["spl_ci_low"]) <= float(r["spl"]) <= float(r["spl_ci_high"])
        assert r["episodes"] == "4" and r["bed_n"] == "2"
    assert float(rows[2]["chair_sr"]) == 0.0 and float(rows[2]["bed_spl"]) == pytest.approx(1.0)

    page = (out / "leaderboard.html").read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert page.index("rim") < page.index("oracle") < page.index("random")
    assert "http" not in page and "src=" not in page      # self-contained, works offline
    assert page.count('<table class="sortable">') == 3 and page.count("<script>") == 1   # + outcomes
    assert 'data-v="0.7"' in page                          # SPL cells sort by their means
    assert float(rows[0]["bed_sr_ci_low"]) <= float(rows[0]["bed_sr"]) <= float(rows[0]["bed_sr_ci_high"])
    assert "] / " in page.split("Per category")[1]         # per-category intervals


def test_summary_recomputed_from_episodes_when_missing(three):
    a, b, c = three
    assert not (c / "summary.json").exists()
    summary = load_summary(c)
    assert summary["episodes"] == 4
    assert summary["overall"]["spl"]["mean"] == pytest.approx(0.5)
    assert set(summary["per_category"]) == set(CATEGORIES) and summary["policy"] == "oracle"
    assert summary["overall"]["success"]["ci_low"] <= 0.75 <= summary["overall"]["success"]["ci_high"]


def test_default_out_is_the_current_directory(tmp_path, three, monkeypatch):
    monkeypatch.chdir(tmp_path)
    leaderboard([three[0]])
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.html"):
        assert (tmp_path / name).is_file()


@pytest.mark.parametrize("changes, what", [
    ({"benchmark": "objectnav-tiago"}, "benchmarks"),
    ({"episode_set_version": "2"}, "episode-set versions"),
    ({"episode_set_hash": "cd" * 32}, "episode sets"),
    ({"split": "test"}, "splits"),
])
def test_refuses_results_that_do_not_compare(tmp_path, three, changes, what):
    a = three[0]
    other = make_results(tmp_path / "other", "rim", [1, 0, 0, 1], [0.2, 0, 0, 0.3], **changes)
    with pytest.raises(RimbenchError) as err:
        leaderboard([a, other], out=tmp_path / "board")
    message = str(err.value)
    assert "\n" not in message and str(a) in message and str(other) in message
    assert what in message
    assert not (tmp_path / "board" / "leaderboard.md").exists()


def test_refuses_a_different_episode_subset(tmp_path, three):
    a = three[0]
    fewer = make_results(tmp_path / "fewer", "rim", [1, 0, 1], [0.5, 0, 0.5])
    with pytest.raises(RimbenchError, match=r"episode subsets \(4 vs 3\)"):
        leaderboard([a, fewer], out=tmp_path)


def test_first_n_ranks_runs_of_different_lengths_on_their_common_prefix(tmp_path, three):
    a = three[0]                                   # 4 episodes: success 1, 0, 1, 0
    fewer = make_results(tmp_path / "fewer", "rim", [0, 1, 1], [0.0, 0.5, 0.5])
    md = leaderboard([a, fewer], out=tmp_path, first=2)
    assert "2 episodes" in md
    assert load_summary(a, first=2)["overall"]["success"]["mean"] == pytest.approx(0.5)
    assert load_summary(fewer, first=2)["overall"]["spl"]["mean"] == pytest.approx(0.25)
    with pytest.raises(RimbenchError, match="holds 3 of the first 4 episodes"):
        leaderboard([a, fewer], out=tmp_path, first=4)


def test_not_a_result_directory(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(RimbenchError, match="not an evaluate output directory"):
        leaderboard([tmp_path / "empty"], out=tmp_path)
    with pytest.raises(RimbenchError, match="at least one"):
        leaderboard([], out=tmp_path)


def test_outcomes_tell_exploring_from_stopping(tmp_path):
    """Each episode ends one of five ways; summary.md and the leaderboard give their shares,
    for a run summarised before outcomes existed too (read from its episodes.jsonl)."""
    from rimbench.tasks.summary import episode_outcome, episode_outcomes

    def record(success, oracle, actions):
        return {"success": float(success), "oracle_success": float(oracle), "actions": actions}

    forward = [1, 1, 2]
    cases = {"success": record(1, 1, [*forward, 0]),
             "near_stopped_elsewhere": record(0, 1, [*forward, 0]),
             "near_no_stop": record(0, 1, forward),
             "false_stop": record(0, 0, [0]),
             "no_stop": record(0, 0, forward)}
    for key, r in cases.items():
        assert episode_outcome(r) == key
    shares = episode_outcomes([*cases.values(), cases["no_stop"]])
    assert shares["no_stop"] == pytest.approx(2 / 6) and sum(shares.values()) == pytest.approx(1)
    assert episode_outcomes([{"success": 0.0, "oracle_success": 0.0}]) is None   # no actions

    # make_results' episodes are successes or stops far from any goal
    run = make_results(tmp_path / "a", "rim", [1, 0, 0, 1], [0.5] * 4)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["outcomes"]["success"] == 0.5 and summary["outcomes"]["false_stop"] == 0.5
    assert "| never near one, stopped | 0.500 |" in (run / "summary.md").read_text()
    assert "Own stops: 4 of 4 episodes" in (run / "summary.md").read_text()
    del summary["outcomes"], summary["own_stops"]   # as written before either was summarised
    (run / "summary.json").write_text(json.dumps(summary))
    text = leaderboard([run], out=tmp_path / "board")
    # the false stops are 3.0 and 4.0 m out (make_results: 2 + index), the successes 0.05 m
    assert "## How episodes end" in text
    assert "| rim | a | 0.500 | 0.000 | 0.000 | 0.500 | 0.000 | 1.52 | 0 of 2 |" in text
    rows = list(csv.DictReader(open(tmp_path / "board" / "leaderboard.csv")))
    assert float(rows[0]["outcome_false_stop"]) == 0.5 and rows[0]["near_miss_stops"] == "0"


def test_own_stops_say_how_far_from_a_goal_the_policy_stopped():
    """The median distance at the policy's own stops (not at episodes that ran out of steps)
    and the failed stops a step or two short of the success distance."""
    from rimbench.tasks.summary import own_stops

    def record(success, distance, stopped=True):
        return {"success": float(success), "distance_to_goal": distance,
                "actions": [1, 1, 0] if stopped else [1, 1, 2]}

    stops = own_stops([record(1, 0.05), record(0, 0.3), record(0, 0.5), record(0, 2.0),
                       record(0, 0.2, stopped=False), record(0, 9.0, stopped=False)])
    assert stops == {"stops": 4, "median_distance_m": pytest.approx(0.4), "failed": 3,
                     "near_misses": 2}
    assert own_stops([record(0, 3.0, stopped=False)])["median_distance_m"] is None
    assert own_stops([{"success": 0.0, "actions": [0]}]) is None   # no distance recorded
