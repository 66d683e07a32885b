"""Metrics on hand-computed episodes, dependency ordering, the measure registry, aggregation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.tasks.compare import compare
from rimbench.tasks.leaderboard import leaderboard
from rimbench.tasks.metrics import (
    MEASURES,
    SPL,
    Collisions,
    DistanceToGoal,
    Measure,
    MeasureSet,
    OracleSuccess,
    PathLength,
    SoftSPL,
    Steps,
    StepState,
    Success,
    aggregate,
    default_measures,
    headline_measures,
    metric_keys,
    register_measure,
)
from rimbench.tasks.summary import summarize, summary_markdown


def run_episode(steps, start=(0.0, 0.0), d0=None, success_distance=0.1):
    """Reset at `start` with distance d0, then apply steps.

    Each step is a dict with `pos`, `d` and optionally `stop`, `collided`.
    Returns the final values.
    """
    ms = default_measures(success_distance)
    ms.reset(StepState(np.array(start), d0, False, False, 0))
    for t, s in enumerate(steps, start=1):
        ms.update(
            StepState(
                np.array(s["pos"], dtype=float),
                s["d"],
                s.get("stop", False),
                s.get("collided", False),
                t,
            )
        )
    return ms.values()


def straight_walk(n, step_m=0.25, d0=4.0, direction=(1.0, 0.0)):
    """n moves of step_m straight toward a goal d0 away along `direction`."""
    u = np.array(direction)
    return [{"pos": u * step_m * k, "d": d0 - step_m * k} for k in range(1, n + 1)]


def stop_at(last):
    return {"pos": last["pos"], "d": last["d"], "stop": True}


# ---------------------------------------------------------------- hand-computed episodes


def test_values_at_reset():
    ms = default_measures()
    ms.reset(StepState(np.array([1.0, 2.0]), 5.0, False, False, 0))
    v = ms.values()
    assert v["distance_to_goal"] == 5.0
    assert v["path_length"] == 0.0
    assert v["steps"] == 0.0 and v["collisions"] == 0.0
    assert v["success"] == 0.0 and v["spl"] == 0.0
    assert v["soft_spl"] == 0.0  # d_T == d_0: no progress yet
    assert v["oracle_success"] == 0.0


def test_detour_spl_is_d0_over_path_length():
    # Shortest path 5 m; the agent goes up 1.5 m, across 5 m, down 1.5 m: 8 m, to the goal.
    pos = np.zeros(2)
    steps = []
    for direction, n in [((0, 1), 6), ((1, 0), 20), ((0, -1), 6)]:
        for _ in range(n):
            pos = pos + 0.25 * np.array(direction)
            steps.append({"pos": pos.copy(), "d": float(abs(5 - pos[0]) + pos[1])})
    assert steps[-1]["d"] == 0.0
    v = run_episode(steps + [stop_at(steps[-1])], d0=5.0)
    assert v["path_length"] == 8.0
    assert v["success"] == 1.0
    assert v["spl"] == 5.0 / 8.0
    assert v["soft_spl"] == 5.0 / 8.0
    assert v["steps"] == 33.0


@pytest.mark.parametrize(
    "d_final, success",
    [(0.05, 1.0), (0.0999, 1.0), (0.1, 0.0), (0.15, 0.0)],
)
def test_stop_near_view_point(d_final, success):
    d0 = 2.0
    walked = d0 - d_final
    v = run_episode([{"pos": (walked, 0.0), "d": d_final, "stop": True}], d0=d0)
    assert v["success"] == success
    assert v["spl"] == pytest.approx(success * d0 / max(d0, walked))
    assert v["soft_spl"] == pytest.approx((1 - d_final / d0) * 1.0)
    assert v["soft_spl"] > 0.0


def test_stop_015_fails_with_zero_spl_but_positive_soft_spl():
    v = run_episode([{"pos": (1.85, 0.0), "d": 0.15, "stop": True}], d0=2.0)
    assert v["success"] == 0.0
    assert v["spl"] == 0.0
    assert v["soft_spl"] == pytest.approx(1 - 0.15 / 2.0)


def test_soft_spl_half_way_stop():
    walk = straight_walk(8, d0=4.0)  # 2 m toward a goal 4 m away
    v = run_episode(walk + [stop_at(walk[-1])], d0=4.0)
    assert v["path_length"] == 2.0
    assert v["distance_to_goal"] == 2.0
    assert v["success"] == 0.0 and v["spl"] == 0.0
    assert v["soft_spl"] == 0.5 * 4.0 / max(4.0, 2.0) == 0.5


def test_soft_spl_clipped_at_zero_when_farther_than_start():
    v = run_episode([{"pos": (0.0, -3.0), "d": 7.0, "stop": True}], d0=4.0)
    assert v["soft_spl"] == 0.0


def test_no_stop_within_budget_is_no_success_even_at_the_goal():
    walk = straight_walk(16, d0=4.0)  # reaches d = 0 and keeps doing nothing useful
    walk += [{"pos": walk[-1]["pos"], "d": 0.0, "collided": True}] * 10
    v = run_episode(walk, d0=4.0)
    assert v["distance_to_goal"] == 0.0
    assert v["success"] == 0.0
    assert v["spl"] == 0.0
    assert v["oracle_success"] == 1.0
    # habitat's soft_spl does not look at stop: full progress, optimal path.
    assert v["soft_spl"] == 1.0


def test_oracle_success_if_ever_within_threshold():
    walk = straight_walk(16, d0=4.0)
    near = {"pos": (3.95, 0.0), "d": 0.05}
    away = {"pos": (2.0, 0.0), "d": 2.0}
    v = run_episode(walk[:15] + [near, away, stop_at(away)], d0=4.0)
    assert v["oracle_success"] == 1.0
    assert v["success"] == 0.0

    at_threshold = {"pos": (3.9, 0.0), "d": 0.1}
    never = run_episode([at_threshold, stop_at(at_threshold)], d0=4.0)
    assert never["oracle_success"] == 0.0  # strict: 0.1 is not < 0.1


def test_collisions_counted_and_blocked_steps_add_no_path():
    steps = [
        {"pos": (0.25, 0.0), "d": 3.75},
        {"pos": (0.25, 0.0), "d": 3.75, "collided": True},
        {"pos": (0.25, 0.0), "d": 3.75, "collided": True},
        {"pos": (0.50, 0.0), "d": 3.50},
        {"pos": (0.50, 0.0), "d": 3.50, "collided": True},
    ]
    v = run_episode(steps, d0=4.0)
    assert v["collisions"] == 3.0
    assert v["path_length"] == 0.5
    assert v["steps"] == 5.0


def test_path_length_is_euclidean_sum_not_displacement():
    steps = [{"pos": (3.0, 4.0), "d": 1.0}, {"pos": (0.0, 0.0), "d": 4.0}]
    v = run_episode(steps, d0=4.0)
    assert v["path_length"] == 10.0


# ---------------------------------------------------------------- d_0 == 0 and bad distances


def test_d0_zero_stop_immediately_scores_one():
    v = run_episode([{"pos": (0.0, 0.0), "d": 0.0, "stop": True}], d0=0.0)
    assert v["success"] == 1.0 and v["spl"] == 1.0 and v["soft_spl"] == 1.0


def test_d0_zero_after_wandering_scores_zero_efficiency():
    steps = [{"pos": (1.0, 0.0), "d": 1.0}, {"pos": (0.0, 0.0), "d": 0.0, "stop": True}]
    v = run_episode(steps, d0=0.0)
    assert v["success"] == 1.0
    assert v["spl"] == 0.0  # 0 / max(0, 2)
    assert v["soft_spl"] == 0.0
    away = run_episode([{"pos": (1.0, 0.0), "d": 1.0, "stop": True}], d0=0.0)
    assert away["soft_spl"] == 0.0 and away["success"] == 0.0


def test_unreachable_or_nan_distance_raises():
    ms = default_measures()
    with pytest.raises(RimbenchError, match="infinite"):
        ms.reset(StepState(np.zeros(2), float("inf"), False, False, 0))
    ms.reset(StepState(np.zeros(2), 3.0, False, False, 0))
    with pytest.raises(RimbenchError, match="distance_to_goal"):
        ms.update(StepState(np.zeros(2), float("nan"), False, False, 1))


def test_update_before_reset_raises():
    with pytest.raises(RuntimeError):
        default_measures().update(StepState(np.zeros(2), 1.0, False, False, 1))


def test_success_distance_must_be_positive():
    with pytest.raises(RimbenchError):
        Success(0.0)
    with pytest.raises(RimbenchError):
        default_measures(-1.0)


def test_custom_success_distance():
    v = run_episode([{"pos": (1.5, 0.0), "d": 0.5, "stop": True}], d0=2.0, success_distance=1.0)
    assert v["success"] == 1.0 and v["oracle_success"] == 1.0


# ---------------------------------------------------------------- measures read their inputs


def test_success_and_spl_read_dependencies_from_measures():
    state = StepState(np.zeros(2), 9.0, True, False, 1)  # the state's own distance is ignored
    s = Success()
    s.update(state, {"distance_to_goal": 0.05})
    assert s.value == 1.0

    spl = SPL()
    spl.reset(state, {"distance_to_goal": 5.0, "success": 0.0, "path_length": 0.0})
    spl.update(state, {"distance_to_goal": 0.0, "success": 1.0, "path_length": 8.0})
    assert spl.value == 5.0 / 8.0

    soft = SoftSPL()
    soft.reset(state, {"distance_to_goal": 4.0, "path_length": 0.0})
    soft.update(state, {"distance_to_goal": 2.0, "path_length": 2.0})
    assert soft.value == 0.5


# ---------------------------------------------------------------- dependency order


def test_measure_set_orders_by_dependencies_regardless_of_list_order():
    shuffled = [
        SPL(), SoftSPL(), Success(), OracleSuccess(),
        PathLength(), Collisions(), DistanceToGoal(), Steps(),
    ]
    ms = MeasureSet(shuffled)
    order = ms.names
    assert sorted(order) == sorted(m.name for m in shuffled)
    for m in shuffled:
        for dep in m.depends_on:
            assert order.index(dep) < order.index(m.name), (dep, m.name, order)
    assert order.index("spl") > order.index("success")


def test_measure_set_keeps_given_order_where_free():
    ms = MeasureSet([Steps(), Collisions(), PathLength()])
    assert ms.names == ("steps", "collisions", "path_length")


def test_shuffled_set_gives_the_same_values_as_the_default():
    walk = straight_walk(8, d0=4.0)
    steps = walk + [stop_at(walk[-1])]
    a = default_measures()
    b = MeasureSet([
        SoftSPL(), SPL(), Steps(), Success(),
        OracleSuccess(), Collisions(), PathLength(), DistanceToGoal(),
    ])
    for ms in (a, b):
        ms.reset(StepState(np.zeros(2), 4.0, False, False, 0))
        for t, s in enumerate(steps, 1):
            ms.update(StepState(np.array(s["pos"]), s["d"], s.get("stop", False), False, t))
    assert a.values() == b.values()


class _A(Measure):
    name = "a"
    depends_on = ("b",)

    def reset(self, state, measures):
        self.value = 0.0

    update = reset


class _B(_A):
    name = "b"
    depends_on = ("a",)


class _Self(_A):
    name = "self_loop"
    depends_on = ("self_loop",)


def test_cycle_detection():
    with pytest.raises(RimbenchError, match="cyclic.*a -> b -> a|cyclic.*b -> a -> b"):
        MeasureSet([_A(), _B(), Steps()])
    with pytest.raises(RimbenchError, match="cyclic"):
        MeasureSet([_Self()])


def test_unknown_dependency_and_duplicates_raise():
    with pytest.raises(RimbenchError, match="'spl' depends on 'success'"):
        MeasureSet([DistanceToGoal(), PathLength(), SPL()])
    with pytest.raises(RimbenchError, match="more than once"):
        MeasureSet([Steps(), Steps()])


# ---------------------------------------------------------------- the registry


def test_registry_holds_the_builtin_measures_in_reporting_order():
    assert metric_keys() == (
        "success", "spl", "soft_spl", "distance_to_goal",
        "oracle_success", "path_length", "steps", "collisions",
    )
    assert [(m.name, m.label, m.digits, m.csv_name) for m in headline_measures()] == [
        ("success", "SR", 3, "sr"), ("spl", "SPL", 3, "spl"),
        ("soft_spl", "SoftSPL", 3, "soft_spl"), ("distance_to_goal", "DTG (m)", 2, "dtg"),
    ]
    assert set(default_measures().names) == set(metric_keys())
    with pytest.raises(RimbenchError, match="registered twice"):
        register_measure("SPL again")(SPL)


@pytest.fixture
def turns_measure():
    """A measure registered for one test: counts the steps that did not move the agent."""

    @register_measure("Turns", digits=1, headline=True)
    class Turns(Measure):
        name = "turns"
        depends_on = ("path_length",)

        def reset(self, state, measures):
            self.value, self._last = 0.0, 0.0

        def update(self, state, measures):
            self.value += float(measures["path_length"] == self._last)
            self._last = measures["path_length"]

    yield Turns
    del MEASURES["turns"]


def test_one_registration_reaches_measures_summaries_leaderboard_and_compare(
    turns_measure, tmp_path
):
    values = run_episode([{"pos": (0.0, 0.0), "d": 1.0}, {"pos": (1.0, 0.0), "d": 0.0}], d0=1.0)
    assert values["turns"] == 1.0
    records = [{"episode_id": str(i), "scene_id": "h", "object_category": "bed", **values}
               for i in range(3)]
    info = {"benchmark": "b", "split": "val", "episode_set_hash": "x", "policy": "p"}
    summary = summarize(records, info)
    assert summary["overall"]["turns"]["mean"] == 1.0
    assert "| Turns | 1.0 | [1.0, 1.0] |" in summary_markdown(summary)
    assert "| Category | Episodes | SR | SPL | SoftSPL | DTG (m) | Turns |" in summary_markdown(
        summary
    )
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "run.json").write_text(json.dumps(info))
        (tmp_path / name / "episodes.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in records)
        )
    board = leaderboard([tmp_path / "a", tmp_path / "b"], out=tmp_path / "board")
    assert "| Turns |" in board
    assert "turns_ci_low" in (tmp_path / "board" / "leaderboard.csv").read_text()
    assert "| Turns | 1.000 | 1.000 | +0.000 |" in compare([tmp_path / "a"], [tmp_path / "b"])


# ---------------------------------------------------------------- aggregation


def _results(n, rng, categories=("chair", "bed")):
    out = []
    for i in range(n):
        s = float(rng.random() < 0.4)
        out.append(
            {
                "episode_id": str(i),
                "object_category": categories[i % len(categories)],
                "success": s,
                "spl": s * rng.uniform(0.2, 1.0),
                "soft_spl": rng.uniform(0.0, 1.0),
                "distance_to_goal": rng.uniform(0.0, 10.0),
            }
        )
    return out


KEYS = ("success", "spl", "soft_spl", "distance_to_goal")


def test_aggregate_ci_contains_mean():
    res = _results(50, np.random.default_rng(1))
    agg = aggregate(res, keys=KEYS)
    groups = [agg["overall"], *agg["per_category"].values()]
    for g in groups:
        for key in KEYS:
            s = g[key]
            assert s["ci_low"] <= s["mean"] <= s["ci_high"]
            assert s["ci_low"] < s["ci_high"]
    assert agg["overall"]["success"]["mean"] == pytest.approx(np.mean([r["success"] for r in res]))


def test_aggregate_ci_shrinks_with_more_episodes():
    rng = np.random.default_rng(2)
    small = aggregate(_results(30, rng), keys=KEYS, by=None)["overall"]
    large = aggregate(_results(3000, rng), keys=KEYS, by=None)["overall"]
    for key in KEYS:
        w_small = small[key]["ci_high"] - small[key]["ci_low"]
        w_large = large[key]["ci_high"] - large[key]["ci_low"]
        assert w_large < w_small / 3  # ~ 1/sqrt(100) = 1/10 expected


def test_aggregate_per_category_counts_and_means():
    res = [
        {"object_category": "chair", "success": 1.0},
        {"object_category": "bed", "success": 0.0},
        {"object_category": "chair", "success": 0.0},
        {"object_category": "chair", "success": 1.0},
        {"object_category": "toilet", "success": 1.0},
    ]
    agg = aggregate(res, keys=("success",))
    assert list(agg["per_category"]) == ["bed", "chair", "toilet"]
    assert agg["overall"]["success"]["n"] == 5
    assert agg["overall"]["success"]["mean"] == pytest.approx(0.6)
    chair = agg["per_category"]["chair"]["success"]
    assert chair["n"] == 3 and chair["mean"] == pytest.approx(2 / 3)
    bed = agg["per_category"]["bed"]["success"]
    assert bed == {"mean": 0.0, "ci_low": 0.0, "ci_high": 0.0, "n": 1}
    toilet = agg["per_category"]["toilet"]["success"]
    assert toilet["ci_low"] == toilet["ci_high"] == 1.0


def test_aggregate_is_deterministic_for_a_seed():
    res = _results(40, np.random.default_rng(3))
    assert aggregate(res, keys=KEYS, seed=7) == aggregate(res, keys=KEYS, seed=7)
    assert aggregate(res, keys=KEYS, seed=7) != aggregate(res, keys=KEYS, seed=8)


def test_aggregate_matches_plain_percentile_bootstrap():
    res = _results(25, np.random.default_rng(4))
    agg = aggregate(res, keys=("spl",), by=None, n_boot=500, seed=11)["overall"]["spl"]
    values = np.array([r["spl"] for r in res])
    idx = np.random.default_rng(11).integers(0, len(values), size=(500, len(values)))
    lo, hi = np.percentile(values[idx].mean(axis=1), [2.5, 97.5])
    assert agg["ci_low"] == pytest.approx(lo) and agg["ci_high"] == pytest.approx(hi)


def test_aggregate_default_keys_cover_default_measures():
    ms = default_measures()
    ms.reset(StepState(np.zeros(2), 1.0, False, False, 0))
    ms.update(StepState(np.array([1.0, 0.0]), 0.0, True, False, 1))
    row = {"object_category": "sofa", **ms.values()}
    agg = aggregate([row, row])
    assert set(agg["overall"]) == set(ms.names)
    assert agg["overall"]["spl"]["mean"] == 1.0


def test_aggregate_errors():
    with pytest.raises(RimbenchError, match="empty"):
        aggregate([])
    with pytest.raises(RimbenchError, match="'spl'"):
        aggregate([{"object_category": "chair", "success": 1.0}], keys=("success", "spl"))
    with pytest.raises(RimbenchError, match="object_category"):
        aggregate([{"success": 1.0}], keys=("success",))
    with pytest.raises(RimbenchError, match="not a number"):
        aggregate([{"object_category": "chair", "success": "yes"}], keys=("success",))
    with pytest.raises(RimbenchError, match="n_boot"):
        aggregate([{"object_category": "chair", "success": 1.0}], keys=("success",), n_boot=0)
