"""A run's summary: every registered measure's mean and 95% bootstrap CI, overall and per
category (summary.json), and its Markdown table (summary.md). The leaderboard uses it too."""

from __future__ import annotations

import statistics

from rimbench.errors import RimbenchError
from rimbench.tasks.actions import Action
from rimbench.tasks.benchmark import recorded_camera
from rimbench.tasks.metrics import MEASURES, aggregate, headline_measures, metric_keys
from rimbench.tasks.results import timestamp


# How an episode ends, by whether it ever came within the success distance of a goal (oracle
# success) and whether the policy stopped: it tells a policy that does not explore (never
# near a goal) from one that does not recognise the goal (near one, but no stop there).
OUTCOMES = (("success", "success"),
            ("near_stopped_elsewhere", "near a goal, stopped elsewhere"),
            ("near_no_stop", "near a goal, never stopped"),
            ("false_stop", "never near one, stopped"),
            ("no_stop", "never near one, never stopped"))


# A failed stop this near a goal's view point (the success distance is 0.1 m) is a near miss:
# a step or two short, a stop decision that was nearly right.
NEAR_MISS_M = 0.5


def _stopped(record: dict) -> bool:
    return bool(record["actions"]) and int(record["actions"][-1]) == int(Action.STOP)


def episode_outcome(record: dict) -> str:
    """The OUTCOMES key of one episode record (its last action tells whether it stopped)."""
    if record["success"]:
        return "success"
    stopped = _stopped(record)
    if record["oracle_success"]:
        return "near_stopped_elsewhere" if stopped else "near_no_stop"
    return "false_stop" if stopped else "no_stop"


def episode_outcomes(records: list[dict]) -> dict[str, float] | None:
    """The share of episodes of each outcome, or None where a record lacks what it takes."""
    if not records or any("actions" not in r or "oracle_success" not in r for r in records):
        return None
    keys = [episode_outcome(r) for r in records]
    return {key: keys.count(key) / len(keys) for key, _ in OUTCOMES}


def own_stops(records: list[dict]) -> dict | None:
    """Where the policy's own stops were: their number, the median distance from them to the
    nearest goal view point, and the failed ones within NEAR_MISS_M; None where a record
    lacks what it takes."""
    if not records or any("actions" not in r or "distance_to_goal" not in r for r in records):
        return None
    stops = [r for r in records if _stopped(r)]
    median = statistics.median(float(r["distance_to_goal"]) for r in stops) if stops else None
    failed = [r for r in stops if not r["success"]]
    return {"stops": len(stops), "median_distance_m": median, "failed": len(failed),
            "near_misses": sum(float(r["distance_to_goal"]) <= NEAR_MISS_M for r in failed)}


def summarize(records: list[dict], run_info: dict, n_boot: int = 1000) -> dict:
    """summary.json's content: the run fields, counts, aggregate() with CIs and outcomes."""
    if not records:
        raise RimbenchError(f"no finished episodes to summarise for {run_info.get('benchmark')}")
    stats = aggregate(records, keys=metric_keys(), by="object_category", n_boot=n_boot, seed=0)
    counts: dict[str, int] = {}
    for r in records:
        counts[r["object_category"]] = counts.get(r["object_category"], 0) + 1
    outcomes, stops = episode_outcomes(records), own_stops(records)
    return {**run_info, "episodes": len(records),
            "counts": dict(sorted(counts.items())),
            "overall": stats["overall"], "per_category": stats["per_category"],
            **({"outcomes": outcomes} if outcomes else {}),
            **({"own_stops": stops} if stops else {}),
            "wall_time_s": float(sum(float(r.get("wall_time_s", 0.0)) for r in records)),
            "summarized_at": timestamp()}


def _ci(stat: dict, digits: int = 3) -> str:
    return f"{stat['mean']:.{digits}f} [{stat['ci_low']:.{digits}f}, {stat['ci_high']:.{digits}f}]"


def summary_markdown(summary: dict) -> str:
    """summary.md: what was run, every measure overall, the headline ones per category."""
    camera = recorded_camera(summary.get("camera"), summary.get("benchmark"))
    camera_line = f"{camera.name}, {camera.label()}" if camera is not None else "unknown"
    lines = [f"# {summary['benchmark']} / {summary['split']}: {summary.get('policy', '?')}", "",
             f"- policy: `{summary.get('policy_spec', summary.get('policy'))}`",
             f"- episodes: {summary['episodes']} (episode set v{summary.get('episode_set_version')}, "
             f"sha256 {str(summary.get('episode_set_hash', ''))[:12]})",
             f"- camera: {camera_line}",
             f"- seed: {summary.get('seed')}, rimbench {summary.get('rimbench_version')}, "
             f"started {summary.get('started_at')}",
             *(["- oracle stop: the policy's own stop withheld, `stop` sent the first step "
                "within the success region (a diagnostic of the navigation alone)"]
               if summary.get("oracle_stop") else []), "",
             "| Metric | Mean | 95% CI |", "|---|---:|---:|"]
    for measure in MEASURES.values():
        s, digits = summary["overall"][measure.name], measure.digits
        lines.append(f"| {measure.label} | {s['mean']:.{digits}f} | "
                     f"[{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}] |")
    headline = headline_measures()
    lines += ["", "## Per category", "",
              "| Category | Episodes | " + " | ".join(m.label for m in headline) + " |",
              "|---|---:|" + "---:|" * len(headline)]
    for category, stats in summary["per_category"].items():
        lines.append(f"| {category} | {stats['success']['n']} | "
                     + " | ".join(_ci(stats[m.name], m.digits) for m in headline) + " |")
    if summary.get("outcomes"):
        lines += ["", "## How episodes end", "", "| Outcome | Share |", "|---|---:|"]
        lines += [f"| {label} | {summary['outcomes'][key]:.3f} |" for key, label in OUTCOMES]
    stops = summary.get("own_stops")
    if stops and stops["stops"]:
        lines += ["", f"Own stops: {stops['stops']} of {summary['episodes']} episodes, a median "
                  f"{stops['median_distance_m']:.2f} m from the nearest goal view point; "
                  f"{stops['near_misses']} of the {stops['failed']} failed ones within "
                  f"{NEAR_MISS_M:g} m."]
    return "\n".join(lines) + "\n"
