"""ObjectNav episode metrics, written after habitat-lab's measures, plus their aggregation.

Each metric is a small `Measure` that names the measures it reads (`depends_on`), is reset
once when an episode starts and updated once after every action. A `MeasureSet` orders them
so that every measure runs after the ones it depends on, and hands each one the values
computed so far this step: Success, SPL and SoftSPL read `distance_to_goal` and
`path_length` from there instead of recomputing them (habitat-lab's pattern; its
`check_measure_dependencies` only checks the order, here the set sorts it).

`@register_measure` makes a measure part of the benchmark (habitat's measure registry): the
env computes every registered measure, episode records and summaries carry it, and with
`headline=True` leaderboards and comparisons show it as a column. Registration order is the
order results report them in.

Definitions (habitat-lab `habitat/tasks/nav/nav.py`; d_t, p_t in metres):

- distance_to_goal  d_t = geodesic distance from the agent to the nearest view point of any
  goal instance, as the env computes it. d_0 is its value at reset.
- path_length       p_t = sum of Euclidean distances between successive agent positions,
  accumulated from the position at reset (habitat's SPL `_previous_position` bookkeeping).
  A blocked move leaves the position unchanged and so adds nothing.
- success           1 if `stop` was called on this step and d_t < success_distance
                    (strict, default 0.1 m), else 0. Never 1 without `stop`.
- spl               success * d_0 / max(d_0, p_t)
- soft_spl          max(0, 1 - d_t / d_0) * d_0 / max(d_0, p_t). Like habitat it does not
                    look at `stop`: an episode that times out still gets its progress credit.
- oracle_success    1 if d_t < success_distance at any step so far, reset included (the RIM
                    code's diagnostic; not a habitat measure).
- steps             number of actions taken (updates since reset), `stop` included
                    (habitat's NumStepsMeasure counts the same way).
- collisions        number of steps whose action collided (habitat's Collisions "count"):
                    with the teleported base a blocked move; with the velocity base a step
                    in which the base's hull came into contact with an obstacle (a bump,
                    whether or not the move was then blocked; sim/base.py).

d_0 == 0 (the agent starts on a view point). Habitat has no guard: `d_0 / max(d_0, p)`
divides 0.0 by 0.0 and raises ZeroDivisionError on the first update (at reset), and SoftSPL
divides by d_0 too. Habitat never meets the case because its episode generator keeps
start-to-goal geodesic distances at 1 m or more. rimbench's generator may not, so the two
divisions are given their limits instead of crashing:
  - the efficiency d_0 / max(d_0, p) is 1 when d_0 == p == 0 (the optimal path has length 0
    and the agent walked exactly that), and 0 / p = 0 once the agent has moved (no guard
    needed there);
  - the soft success max(0, 1 - d_t / d_0) is 1 when d_t == 0 and 0 otherwise (its limit as
    d_0 -> 0+).
So standing still and calling `stop` on a view point scores success = spl = soft_spl = 1.
A non-finite d_0 (goal unreachable from the start) is a broken episode and raises
RimbenchError at reset, as a NaN distance does at any step.

`aggregate` turns a list of per-episode result dicts into means with 95% percentile
bootstrap confidence intervals, overall and per object category.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rimbench.errors import RimbenchError

DEFAULT_SUCCESS_DISTANCE = 0.1  # metres, Habitat ObjectNav's success_distance


# --------------------------------------------------------------------------------------
# What the env hands the measures
# --------------------------------------------------------------------------------------


@dataclass
class StepState:
    """The agent's situation right after reset or after one action."""

    position: np.ndarray  # agent (x, y) in world, metres (floor plane)
    distance_to_goal: float  # geodesic distance to the nearest view point (m), from the env
    called_stop: bool  # the action of this step was `stop`
    collided: bool  # the action of this step was blocked
    step: int  # actions taken so far
    # the base touched an obstacle during this step (the velocity base's contacts); None: the
    # base has no contacts (teleported) and a blocked action is the collision
    contact: bool | None = None


class Measure:
    """One metric. `reset` at episode start, `update` after every action; read `value`.

    `measures` holds the values already computed this step (every name in `depends_on` is
    there and current); a measure reads its inputs from it and never writes to it.
    """

    name: ClassVar[str]
    depends_on: ClassVar[tuple[str, ...]] = ()

    def __init__(self) -> None:
        self.value: float = math.nan

    @classmethod
    def for_task(cls, success_distance: float) -> Measure:
        """The measure for a task with this success distance (most measures ignore it)."""
        return cls()

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        raise NotImplementedError

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(value={self.value!r})"


def _checked_distance(d: float, *, at_reset: bool) -> float:
    d = float(d)
    if math.isnan(d) or d < 0.0:
        raise RimbenchError(f"distance_to_goal must be a distance >= 0 m, got {d!r}")
    if at_reset and math.isinf(d):
        raise RimbenchError(
            "distance_to_goal at reset is infinite: no goal view point is reachable from the "
            "start position (broken episode)"
        )
    return d


def _efficiency(d0: float, path_length: float) -> float:
    """d0 / max(d0, p); 1 when both are 0 (see the module docstring)."""
    denominator = max(d0, path_length)
    if denominator == 0.0:
        return 1.0
    return d0 / denominator


def _soft_success(d: float, d0: float) -> float:
    """max(0, 1 - d / d0); its limit 1 if d == 0 else 0 when d0 == 0."""
    if d0 == 0.0:
        return 1.0 if d == 0.0 else 0.0
    return max(0.0, 1.0 - d / d0)


# --------------------------------------------------------------------------------------
# The registry: which measures the benchmark has, and how results show them
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeasureInfo:
    """A registered measure and how results show it."""

    name: str  # its key in env info, episode records and summaries
    label: str  # its heading in summaries, leaderboards and comparisons
    digits: int  # decimals shown in tables
    headline: bool  # a column of leaderboards, comparisons and per-category tables
    csv_name: str  # its column stem in leaderboard.csv
    measure: type[Measure]


MEASURES: dict[str, MeasureInfo] = {}  # in registration order, the order results report


def register_measure(
    label: str, *, digits: int = 3, headline: bool = False, csv_name: str | None = None
):
    """Class decorator: add a Measure to the benchmark (see the module docstring)."""

    def register(cls: type[Measure]) -> type[Measure]:
        if cls.name in MEASURES:
            raise RimbenchError(f"measure {cls.name!r} is registered twice")
        MEASURES[cls.name] = MeasureInfo(
            cls.name, label, digits, headline, csv_name or cls.name, cls
        )
        return cls

    return register


def metric_keys() -> tuple[str, ...]:
    """The registered measures' names, in reporting order."""
    return tuple(MEASURES)


def headline_measures() -> tuple[MeasureInfo, ...]:
    """The registered measures that leaderboards and comparisons show, in reporting order."""
    return tuple(m for m in MEASURES.values() if m.headline)


# --------------------------------------------------------------------------------------
# The measures
# --------------------------------------------------------------------------------------


class _WithinDistance(Measure):
    """A measure judged against the success distance (to the nearest view point)."""

    def __init__(self, success_distance: float = DEFAULT_SUCCESS_DISTANCE) -> None:
        super().__init__()
        if not success_distance > 0.0:
            raise RimbenchError(f"success_distance must be > 0 m, got {success_distance!r}")
        self.success_distance = float(success_distance)

    @classmethod
    def for_task(cls, success_distance: float) -> Measure:
        return cls(success_distance)


@register_measure("SR", headline=True, csv_name="sr")
class Success(_WithinDistance):
    """1 if `stop` was called on this step with d_t < success_distance, else 0."""

    name = "success"
    depends_on = ("distance_to_goal",)

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self.update(state, measures)

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        reached = measures["distance_to_goal"] < self.success_distance
        self.value = 1.0 if (state.called_stop and reached) else 0.0


@register_measure("SPL", headline=True)
class SPL(Measure):
    """success * d_0 / max(d_0, p_t) (Anderson et al. 2018; habitat's SPL)."""

    name = "spl"
    depends_on = ("distance_to_goal", "success", "path_length")

    def __init__(self) -> None:
        super().__init__()
        self._d0 = math.nan

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self._d0 = measures["distance_to_goal"]
        self.update(state, measures)

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = measures["success"] * _efficiency(self._d0, measures["path_length"])


@register_measure("SoftSPL", headline=True)
class SoftSPL(Measure):
    """max(0, 1 - d_t / d_0) * d_0 / max(d_0, p_t) (habitat's soft_spl; ignores `stop`)."""

    name = "soft_spl"
    depends_on = ("distance_to_goal", "path_length")

    def __init__(self) -> None:
        super().__init__()
        self._d0 = math.nan

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self._d0 = measures["distance_to_goal"]
        self.update(state, measures)

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        soft = _soft_success(measures["distance_to_goal"], self._d0)
        self.value = soft * _efficiency(self._d0, measures["path_length"])


@register_measure("DTG (m)", digits=2, headline=True, csv_name="dtg")
class DistanceToGoal(Measure):
    """d_t: geodesic distance to the nearest goal view point, as computed by the env."""

    name = "distance_to_goal"

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = _checked_distance(state.distance_to_goal, at_reset=True)

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = _checked_distance(state.distance_to_goal, at_reset=False)


@register_measure("Oracle SR")
class OracleSuccess(_WithinDistance):
    """1 once d_t < success_distance at any step (reset included), whether or not it stops."""

    name = "oracle_success"
    depends_on = ("distance_to_goal",)

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = 0.0
        self.update(state, measures)

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        if measures["distance_to_goal"] < self.success_distance:
            self.value = 1.0


@register_measure("Path length (m)", digits=2)
class PathLength(Measure):
    """p_t: sum of Euclidean distances between successive positions since reset."""

    name = "path_length"

    def __init__(self) -> None:
        super().__init__()
        self._previous_position: np.ndarray | None = None

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self._previous_position = np.array(state.position, dtype=np.float64)
        self.value = 0.0

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        position = np.array(state.position, dtype=np.float64)
        self.value += float(np.linalg.norm(position - self._previous_position))
        self._previous_position = position


@register_measure("Steps", digits=2)
class Steps(Measure):
    """Number of actions taken since reset (`stop` included)."""

    name = "steps"

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = 0.0

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        self.value += 1.0


@register_measure("Collisions", digits=2)
class Collisions(Measure):
    """Number of actions that collided since reset: blocked (teleported base) or in contact
    with an obstacle (velocity base, `StepState.contact`)."""

    name = "collisions"

    def reset(self, state: StepState, measures: dict[str, float]) -> None:
        self.value = 0.0

    def update(self, state: StepState, measures: dict[str, float]) -> None:
        if state.collided if state.contact is None else state.contact:
            self.value += 1.0


DEFAULT_KEYS = metric_keys()  # the built-in measures, registered above


# --------------------------------------------------------------------------------------
# A set of measures, run in dependency order
# --------------------------------------------------------------------------------------


def _dependency_order(measures: Sequence[Measure]) -> list[Measure]:
    """Topological order by `depends_on`, keeping the given order wherever it is free."""
    names = [m.name for m in measures]
    for name in names:
        if names.count(name) > 1:
            raise RimbenchError(f"measure {name!r} appears more than once in the measure set")
    for m in measures:
        for dep in m.depends_on:
            if dep not in names:
                raise RimbenchError(
                    f"measure {m.name!r} depends on {dep!r}, which is not in the measure set "
                    f"(have: {', '.join(names)})"
                )

    ordered: list[Measure] = []
    placed: set[str] = set()
    remaining = list(measures)
    while remaining:
        ready = next((m for m in remaining if all(d in placed for d in m.depends_on)), None)
        if ready is None:
            raise RimbenchError(f"cyclic measure dependencies: {_find_cycle(remaining, placed)}")
        remaining.remove(ready)
        ordered.append(ready)
        placed.add(ready.name)
    return ordered


def _find_cycle(remaining: list[Measure], placed: set[str]) -> str:
    """Every remaining measure waits on another remaining one, so walking deps must loop."""
    by_name = {m.name: m for m in remaining}
    path = [remaining[0].name]
    while True:
        waiting_on = next(d for d in by_name[path[-1]].depends_on if d not in placed)
        if waiting_on in path:
            cycle = path[path.index(waiting_on) :] + [waiting_on]
            return " -> ".join(cycle)
        path.append(waiting_on)


class MeasureSet:
    """Runs measures in dependency order and collects their values by name."""

    def __init__(self, measures: list[Measure]) -> None:
        self._measures = _dependency_order(list(measures))
        self._values: dict[str, float] = {}
        self._started = False

    @property
    def names(self) -> tuple[str, ...]:
        """Measure names in the order they run."""
        return tuple(m.name for m in self._measures)

    def __getitem__(self, name: str) -> Measure:
        for m in self._measures:
            if m.name == name:
                return m
        raise KeyError(name)

    def reset(self, state: StepState) -> None:
        self._values = {}
        for m in self._measures:
            m.reset(state, self._values)
            self._values[m.name] = float(m.value)
        self._started = True

    def update(self, state: StepState) -> None:
        if not self._started:
            raise RuntimeError("MeasureSet.update called before reset")
        for m in self._measures:
            m.update(state, self._values)
            self._values[m.name] = float(m.value)

    def values(self) -> dict[str, float]:
        return dict(self._values)


def default_measures(success_distance: float = DEFAULT_SUCCESS_DISTANCE) -> MeasureSet:
    """The benchmark's measures: every registered one (habitat's ObjectNav set plus path,
    steps, collisions and the oracle success)."""
    return MeasureSet([m.measure.for_task(success_distance) for m in MEASURES.values()])


# --------------------------------------------------------------------------------------
# Aggregation over episodes
# --------------------------------------------------------------------------------------

_BOOTSTRAP_BLOCK_ELEMENTS = 4_000_000  # resampled values held in memory at once


def aggregate(
    results: Sequence[Mapping[str, Any]],
    keys: Sequence[str] | None = None,
    by: str | None = "object_category",
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """Mean and 95% percentile-bootstrap CI of each key (default: every registered measure),
    overall and per `by` value.

    Returns
        {"overall": {key: {"mean", "ci_low", "ci_high", "n"}},
         "per_category": {category: {key: {...}}}}    (categories sorted; absent if by=None)

    The bootstrap resamples episodes with replacement n_boot times; the CI is the 2.5th and
    97.5th percentile of the resampled means. Each group (overall, every category) draws
    from its own `numpy.random.default_rng(seed)`, so a group's CI depends only on its own
    episodes and the seed, and all keys of a group share the same resamples.
    """
    results = list(results)
    if not results:
        raise RimbenchError("cannot aggregate metrics: the list of episode results is empty")
    if keys is None:
        keys = metric_keys()
    if isinstance(keys, str):
        keys = (keys,)
    keys = tuple(keys)
    if not keys:
        raise RimbenchError("cannot aggregate metrics: no keys given")
    if int(n_boot) != n_boot or n_boot < 1:
        raise RimbenchError(f"n_boot must be a positive integer, got {n_boot!r}")

    table = np.empty((len(results), len(keys)), dtype=np.float64)
    for i, row in enumerate(results):
        for j, key in enumerate(keys):
            table[i, j] = _number(row, key, i)

    out: dict[str, Any] = {"overall": _summarise(table, keys, int(n_boot), seed)}
    if by is not None:
        groups: dict[Any, list[int]] = {}
        for i, row in enumerate(results):
            if not isinstance(row, Mapping) or by not in row:
                raise RimbenchError(f"episode result {_where(row, i)} has no {by!r} field")
            groups.setdefault(row[by], []).append(i)
        out["per_category"] = {
            cat: _summarise(table[groups[cat]], keys, int(n_boot), seed)
            for cat in sorted(groups, key=str)
        }
    return out


def _where(row: Any, i: int) -> str:
    if isinstance(row, Mapping) and "episode_id" in row:
        return f"#{i} (episode_id {row['episode_id']!r})"
    return f"#{i}"


def _number(row: Any, key: str, i: int) -> float:
    if not isinstance(row, Mapping):
        raise RimbenchError(f"episode result #{i} is a {type(row).__name__}, not a dict")
    if key not in row:
        raise RimbenchError(f"episode result {_where(row, i)} has no {key!r} value")
    try:
        value = float(row[key])
    except (TypeError, ValueError):
        raise RimbenchError(
            f"episode result {_where(row, i)}: {key!r} is {row[key]!r}, not a number"
        ) from None
    if not math.isfinite(value):
        raise RimbenchError(f"episode result {_where(row, i)}: {key!r} is {value!r}")
    return value


def _summarise(
    table: np.ndarray, keys: tuple[str, ...], n_boot: int, seed: int
) -> dict[str, dict[str, float]]:
    """table: (n episodes, n keys). Percentile bootstrap over rows, one rng per call."""
    n = table.shape[0]
    rng = np.random.default_rng(seed)
    boot_means = np.empty((n_boot, table.shape[1]), dtype=np.float64)
    block = max(1, _BOOTSTRAP_BLOCK_ELEMENTS // (n * table.shape[1]))
    for start in range(0, n_boot, block):
        stop = min(n_boot, start + block)
        idx = rng.integers(0, n, size=(stop - start, n))
        boot_means[start:stop] = table[idx].mean(axis=1)
    low, high = np.percentile(boot_means, [2.5, 97.5], axis=0)
    means = table.mean(axis=0)
    return {
        key: {
            "mean": float(means[j]),
            "ci_low": float(low[j]),
            "ci_high": float(high[j]),
            "n": n,
        }
        for j, key in enumerate(keys)
    }
