"""Paired comparison of two policies on the same episodes: `rimbench compare A B`.

Each side is one run folder or several (training seeds) of one policy. Per episode, a side's
value is its mean over its runs; the difference A - B is taken per episode, on the episodes
every run holds. The 95% CI is a cluster bootstrap over houses: houses are resampled with
replacement and carry all their episodes, since episodes of one house share its layout and
are not independent. With 300 val episodes in 20 houses a paired SR difference has a CI of
several points, wider than many gaps papers report; the CI says which differences the data
can tell apart.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.tasks.equivalence import same_recorded
from rimbench.tasks.metrics import MEASURES, headline_measures
from rimbench.tasks.results import EPISODES_FILE, RUN_FILE, read_episode_results, read_json

# run.json fields that must agree between every run compared
SAME = ("benchmark", "split", "episode_set_hash")


def _load(directory: Path) -> tuple[dict, dict[str, dict]]:
    if not (directory / RUN_FILE).is_file() or not (directory / EPISODES_FILE).is_file():
        raise RimbenchError(f"{directory}: no {RUN_FILE} and {EPISODES_FILE} (not a run folder)")
    records = read_episode_results(directory / EPISODES_FILE)
    return read_json(directory / RUN_FILE), {str(r["episode_id"]): r for r in records}


def paired_difference(side_a: list[dict[str, dict]], side_b: list[dict[str, dict]],
                      keys=None, n_boot: int = 2000, seed: int = 0) -> dict:
    """side_a, side_b: runs as {episode_id: record}. Returns {"episodes", "houses", key:
    {"a", "b", "diff", "ci_low", "ci_high"}} on the episodes every run holds, for each of
    `keys` (default: the headline measures)."""
    if keys is None:
        keys = [m.name for m in headline_measures()]
    common = set.intersection(*(set(run) for run in side_a + side_b))
    if not common:
        raise RimbenchError("the runs compared share no episodes")
    ids = sorted(common, key=lambda e: (len(e), e))
    first = side_a[0]
    houses = {scene: h for h, scene in enumerate(sorted({first[e]["scene_id"] for e in ids}))}
    house_of = np.array([houses[first[e]["scene_id"]] for e in ids])
    members = [np.flatnonzero(house_of == h) for h in range(len(houses))]

    def side(runs, key):
        return np.mean([[float(run[e][key]) for e in ids] for run in runs], axis=0)

    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(houses), size=(n_boot, len(houses)))
    out: dict = {"episodes": len(ids), "houses": len(houses)}
    for key in keys:
        a, b = side(side_a, key), side(side_b, key)
        d = a - b
        sums = np.array([d[m].sum() for m in members])
        counts = np.array([len(m) for m in members])
        boot = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
        low, high = np.percentile(boot, [2.5, 97.5])
        out[key] = {"a": float(a.mean()), "b": float(b.mean()), "diff": float(d.mean()),
                    "ci_low": float(low), "ci_high": float(high)}
    return out


def compare(side_a: list[str | Path], side_b: list[str | Path], n_boot: int = 2000, seed: int = 0) -> str:
    """The paired difference of two sides (lists of run folders) as a Markdown table."""
    loaded = {}
    for directory in [*side_a, *side_b]:
        loaded[Path(directory)] = _load(Path(directory))
    (first_dir, (first_info, _)), *rest = loaded.items()
    for directory, (info, _) in rest:
        for field in SAME:
            a, b = info.get(field), first_info.get(field)
            if not same_recorded(field, a, b):
                raise RimbenchError(f"cannot compare {first_dir} with {directory}: different "
                                    f"{field} ({str(first_info.get(field))[:12]} vs "
                                    f"{str(info.get(field))[:12]})")
    runs_a = [loaded[Path(d)][1] for d in side_a]
    runs_b = [loaded[Path(d)][1] for d in side_b]
    # the headline measures, then every other one that all runs recorded (oracle SR: how
    # often the policy passed a goal, whether or not it stopped there)
    shown = [*headline_measures(), *(m for m in MEASURES.values() if not m.headline and all(
        m.name in record for run in runs_a + runs_b for record in run.values()))]
    result = paired_difference(runs_a, runs_b, keys=[m.name for m in shown], n_boot=n_boot, seed=seed)

    def name(dirs):
        return ", ".join(Path(d).name for d in dirs)

    lines = [f"{first_info.get('benchmark')}/{first_info.get('split')}: A = {name(side_a)} "
             f"({len(side_a)} run{'s' * (len(side_a) > 1)}), B = {name(side_b)} "
             f"({len(side_b)} run{'s' * (len(side_b) > 1)}); {result['episodes']} paired episodes "
             f"in {result['houses']} houses, 95% CI by house-cluster bootstrap",
             "", "| Metric | A | B | A - B | 95% CI |", "|---|---:|---:|---:|---:|"]
    held = {Path(d).name: len(records) for d, (_, records) in loaded.items()}
    if any(n != result["episodes"] for n in held.values()):   # e.g. a run still going
        lines[1:1] = ["", f"Not all runs hold the same episodes ({', '.join(f'{k}: {n}' for k, n in held.items())}): "
                          f"only the {result['episodes']} they all hold are paired."]
    for measure in shown:
        r = result[measure.name]
        lines.append(f"| {measure.label} | {r['a']:.3f} | {r['b']:.3f} | {r['diff']:+.3f} | "
                     f"[{r['ci_low']:+.3f}, {r['ci_high']:+.3f}] |")
    return "\n".join(lines)
