"""Rank evaluation results: `rimbench leaderboard DIR...` -> leaderboard.md, .csv and .html.

Each directory is an `evaluate` output: its summary.json is read (or, when it is missing,
recomputed from run.json and episodes.jsonl). Entries are ranked by SPL, then SR. Only
results on the same episodes are ranked together: same benchmark (and task settings), same
split, same episode-set version and content hash, and the same number of episodes;
anything else is refused with a one-line RimbenchError naming both directories. Cameras,
policies and seeds may differ (that is what a leaderboard compares): the camera column shows
each run's whole camera on one line (CameraSpec.label: "1.20 m 55x42 160x120 tilt -20
d435"), with the training camera after it where a checkpoint was run under another one.
The weights column is the checkpoint's content hash (and the encoder's fingerprint), never
its path. The HTML page sorts by any column on a click (an inline script: no network) and,
like the CSV, gives each category's SR and SPL with their 95% CIs; the Markdown keeps the
per-category means, to stay readable.
"""

from __future__ import annotations

import csv
import html
import io
import math
from pathlib import Path

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable
from rimbench.policies.registry import model_kinds
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.benchmark import recorded_camera
from rimbench.tasks.equivalence import same_recorded
from rimbench.tasks.metrics import headline_measures
from rimbench.tasks.results import (EPISODES_FILE, RUN_FILE, SUMMARY_JSON, read_episode_results,
                                    read_json)
from rimbench.tasks.summary import NEAR_MISS_M, OUTCOMES, episode_outcomes, own_stops, summarize

# (summary field, what differs) that must agree between ranked results, in the order checked
MUST_MATCH = (("benchmark", "benchmarks"), ("task", "task settings"), ("split", "splits"),
              ("episode_set_version", "episode-set versions"),
              ("episode_set_hash", "episode sets"), ("episodes", "episode subsets"))


def load_summary(directory: str | Path, first: int | None = None) -> dict:
    """A result directory's summary.json, or the summary recomputed from its episodes.jsonl.

    With `first`, the summary of the split's first `first` episodes only (recomputed; every
    one of them must be in the directory): runs of different lengths compared on a common
    prefix of the episode set.
    """
    directory = Path(directory)
    if first is None and (directory / SUMMARY_JSON).is_file():
        summary = read_json(directory / SUMMARY_JSON)
    elif (directory / EPISODES_FILE).is_file():
        if not (directory / RUN_FILE).is_file():
            raise RimbenchError(f"{directory}: {EPISODES_FILE} without {RUN_FILE}; not an "
                                f"evaluate output directory")
        run_info = read_json(directory / RUN_FILE)
        records = read_episode_results(directory / EPISODES_FILE)
        if first is not None:
            records = [r for r in records if r.get("episode_index", math.inf) < first]
            if len({r["episode_index"] for r in records}) < first:
                raise RimbenchError(f"{directory}: holds {len(records)} of the first {first} "
                                    f"episodes; run it on at least --episodes {first}")
        if not records:
            raise RimbenchError(f"{directory}: no finished episodes in {EPISODES_FILE}")
        records.sort(key=lambda r: (r.get("episode_index", math.inf), str(r["episode_id"])))
        summary = summarize(records, run_info)
    else:
        raise RimbenchError(f"{directory}: no {SUMMARY_JSON} or {EPISODES_FILE} (not an evaluate "
                            f"output directory)")
    for field in ("benchmark", "episodes", "overall"):
        if field not in summary:
            raise RimbenchError(f"{directory}/{SUMMARY_JSON}: no '{field}' field")
    _refuse_partial(directory, summary)
    if not {"outcomes", "own_stops"} <= summary.keys() and (directory / EPISODES_FILE).is_file():
        # a summary.json from before outcomes and stops were summarised: they are in its records
        records = read_episode_results(directory / EPISODES_FILE)
        outcomes, stops = episode_outcomes(records), own_stops(records)
        summary = (summary | ({"outcomes": outcomes} if outcomes else {})
                   | ({"own_stops": stops} if stops else {}))
    return summary


def _refuse_partial(directory: Path, summary: dict) -> None:
    """A bare shard (`run --shard`) or a merge with shards missing is part of a run, not an
    entry: ranking it beside whole runs would compare other episodes."""
    shard = summary.get("shard")
    if isinstance(shard, dict):
        raise RimbenchError(f"{directory}: shard {shard.get('index')}/{shard.get('count')} of "
                            f"{shard.get('episodes')} episodes, not a leaderboard entry; join "
                            f"the shards with `rimbench merge OUT SHARD_DIR...`")
    if summary.get("partial"):
        raise RimbenchError(f"{directory}: a partial merge (shards or episodes missing), not a "
                            f"leaderboard entry; finish the shards and merge again")


def _short(field: str, value) -> str:
    if field == "episode_set_hash":
        return str(value)[:12]
    if isinstance(value, dict):
        return ", ".join(f"{k}={v}" for k, v in sorted(value.items()))
    return str(value)


def _check_comparable(entries: list[tuple[Path, dict]]) -> None:
    first_dir, first = entries[0]
    for directory, summary in entries[1:]:
        for field, what in MUST_MATCH:
            a, b = first.get(field), summary.get(field)
            if field == "task" and (a is None or b is None):
                continue
            if not same_recorded(field, a, b):
                raise RimbenchError(f"cannot rank {first_dir} with {directory}: different {what} "
                                    f"({_short(field, a)} vs {_short(field, b)})")


def _camera(summary: dict) -> str:
    """The run's camera on one line (none recorded: its benchmark's camera of that time),
    and its training camera where the run recorded a mismatch (--camera-mismatch warn)."""
    try:
        camera = recorded_camera(summary.get("camera"), summary.get("benchmark"))
        label = camera.label() if camera is not None else ""
        trained = summary.get("training_camera")
        if summary.get("camera_mismatch") and trained:
            label += f" (trained on {CameraSpec.from_dict(trained).label()})"
    except RimbenchError:   # a camera this version cannot read: its name, as recorded
        return str((summary.get("camera") or {}).get("name", "?"))
    return label


def _cell(stat: dict | None, digits: int) -> str:
    if not stat:
        return "-"
    return f"{stat['mean']:.{digits}f} [{stat['ci_low']:.{digits}f}, {stat['ci_high']:.{digits}f}]"


def _ci_text(stat: dict) -> str:
    """'0.750 [0.250, 1.000]' (the mean alone where a summary has no interval)."""
    if "ci_low" not in stat:
        return f"{stat['mean']:.3f}"
    return f"{stat['mean']:.3f} [{stat['ci_low']:.3f}, {stat['ci_high']:.3f}]"


def _md(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def leaderboard(result_dirs: list[str | Path], out: str | Path | None = None,
                first: int | None = None) -> str:
    """Rank result directories by SPL then SR; write leaderboard.{md,csv,html} into `out`
    (default: the current directory). Returns the Markdown. With `first`, every run is
    ranked on the split's first `first` episodes (see load_summary)."""
    if not result_dirs:
        raise RimbenchError("leaderboard needs at least one result directory")
    if first is not None and (int(first) != first or first < 1):
        raise RimbenchError(f"leaderboard: first={first!r} must be a positive number of episodes")
    check_writable(out if out is not None else Path.cwd(), what="leaderboard folder")
    entries = [(Path(d), load_summary(d, first)) for d in result_dirs]
    _check_comparable(entries)
    entries.sort(key=lambda e: (-e[1]["overall"]["spl"]["mean"],
                                -e[1]["overall"]["success"]["mean"],
                                str(e[1].get("policy", "")), str(e[0])))
    categories = sorted({c for _, s in entries for c in (s.get("per_category") or {})})
    rows = []
    for rank, (directory, s) in enumerate(entries, start=1):
        name = str(s.get("policy") or s.get("policy_spec") or "?")
        rows.append({"rank": rank, "policy": name + (" + oracle stop" if s.get("oracle_stop") else ""),
                     "run": directory.name or str(directory), "path": str(directory),
                     "camera": _camera(s), "weights": _weights(s), "seed": s.get("seed"),
                     "episodes": s["episodes"], "summary": s})
    first = entries[0][1]
    title = (f"{first['benchmark']} / {first.get('split', '?')}: {first['episodes']} episodes "
             f"(episode set v{first.get('episode_set_version', '?')}, "
             f"sha256 {str(first.get('episode_set_hash', ''))[:12]})")

    markdown = _markdown(title, rows, categories)
    out = Path(out) if out is not None else Path.cwd()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "leaderboard.md", markdown)
    atomic_write_text(out / "leaderboard.csv", _csv(rows, categories))
    atomic_write_text(out / "leaderboard.html", _html(title, rows, categories))
    return markdown


def _weights(summary: dict) -> str:
    """The model's content identity: checkpoint sha256 and encoder fingerprint, shortened
    ('-' for policies without weights, 'unrecorded' for learned runs from before they were
    recorded)."""
    weights = summary.get("weights")
    if not weights:
        kwargs = summary.get("policy_kwargs") or {}
        learned = "checkpoint" in kwargs or summary.get("policy") in model_kinds()
        return "unrecorded" if learned else "-"
    return (f"{str(weights.get('checkpoint_sha256', ''))[:12]}"
            f"/{str(weights.get('encoder_fingerprint', ''))[:8]}")


def _label(row: dict) -> str:
    return f"{row['policy']} ({row['run']})"


def _markdown(title: str, rows: list[dict], categories: list[str]) -> str:
    columns = headline_measures()
    lines = [f"# Leaderboard: {_md(title)}", "",
             "Ranked by SPL, then SR; 95% bootstrap confidence intervals in brackets.", "",
             "| Rank | Policy | Run | Camera | Weights | Episodes | "
             + " | ".join(m.label for m in columns) + " |",
             "|---:|---|---|---|---|---:|" + "---:|" * len(columns)]
    for r in rows:
        o = r["summary"]["overall"]
        lines.append(f"| {r['rank']} | {_md(r['policy'])} | {_md(r['run'])} | {_md(r['camera'])} | "
                     f"{_md(r['weights'])} | {r['episodes']} | "
                     + " | ".join(_cell(o.get(m.name), m.digits) for m in columns) + " |")
    lines += ["", "## Per category (SR / SPL)", "",
              "| Category | Episodes | " + " | ".join(_md(_label(r)) for r in rows) + " |",
              "|---|---:|" + "---:|" * len(rows)]
    for category in categories:
        cells, count = [], None
        for r in rows:
            stats = (r["summary"].get("per_category") or {}).get(category)
            if stats is None:
                cells.append("-")
                continue
            count = stats["success"].get("n", count)
            cells.append(f"{stats['success']['mean']:.3f} / {stats['spl']['mean']:.3f}")
        lines.append(f"| {_md(category)} | {count if count is not None else '-'} | "
                     + " | ".join(cells) + " |")
    ended = [r for r in rows if r["summary"].get("outcomes")]
    if ended:
        lines += ["", "## How episodes end (share of episodes; near: within the success "
                  "distance of a goal at some step)", "",
                  "| Policy | Run | " + " | ".join(label for _, label in OUTCOMES)
                  + f" | median own-stop distance (m) | failed stops within {NEAR_MISS_M:g} m |",
                  "|---|---|" + "---:|" * (len(OUTCOMES) + 2)]
        lines += [f"| {_md(r['policy'])} | {_md(r['run'])} | "
                  + " | ".join(f"{r['summary']['outcomes'][key]:.3f}" for key, _ in OUTCOMES)
                  + " | " + _stop_cells(r["summary"].get("own_stops")) + " |" for r in ended]
    return "\n".join(lines) + "\n"


def _stop_cells(stops: dict | None) -> str:
    """The median own-stop distance and the near misses of a summary's `own_stops`."""
    if not stops or not stops["stops"]:
        return "- | -"
    return f"{stops['median_distance_m']:.2f} | {stops['near_misses']} of {stops['failed']}"


def _csv(rows: list[dict], categories: list[str]) -> str:
    header = ["rank", "policy", "run", "path", "camera", "checkpoint_sha256",
              "encoder_fingerprint", "seed", "episodes"]
    columns = headline_measures()
    for m in columns:
        header += [m.csv_name, f"{m.csv_name}_ci_low", f"{m.csv_name}_ci_high"]
    for category in categories:
        header += [f"{category}_n"] + [f"{category}_{m}{x}" for m in ("sr", "spl")
                                        for x in ("", "_ci_low", "_ci_high")]
    header += [f"outcome_{key}" for key, _ in OUTCOMES]
    header += ["own_stops", "median_own_stop_distance_m", "near_miss_stops"]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for r in rows:
        o = r["summary"]["overall"]
        weights = r["summary"].get("weights") or {}
        line = [r["rank"], r["policy"], r["run"], r["path"], r["camera"],
                weights.get("checkpoint_sha256", ""), weights.get("encoder_fingerprint", ""),
                r["seed"], r["episodes"]]
        for m in columns:
            stat = o.get(m.name) or {}
            line += [stat.get("mean", ""), stat.get("ci_low", ""), stat.get("ci_high", "")]
        for category in categories:
            stats = (r["summary"].get("per_category") or {}).get(category)
            if stats is None:
                line += [""] * 7
            else:
                line.append(stats["success"].get("n", ""))
                for key in ("success", "spl"):
                    line += [stats[key].get(x, "") for x in ("mean", "ci_low", "ci_high")]
        outcomes = r["summary"].get("outcomes") or {}
        line += [outcomes.get(key, "") for key, _ in OUTCOMES]
        stops = r["summary"].get("own_stops") or {}
        line += [stops.get(key, "") for key in ("stops", "median_distance_m", "near_misses")]
        writer.writerow(line)
    return buffer.getvalue()


_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:4px 8px}
th{background:#f0f0f0;cursor:pointer}td.n{text-align:right;font-variant-numeric:tabular-nums}
tr:nth-child(even) td{background:#fafafa}small{color:#666}"""

# Click a header to sort its table by that column (again: the other way). Cells sort by their
# data-v value where they have one (the mean of a statistic), else by their text; inline, so
# the page works offline and from a file.
_SORT_SCRIPT = """document.querySelectorAll("table.sortable th").forEach((th, col) => {
  th.addEventListener("click", () => {
    const body = th.closest("table").tBodies[0];
    const key = td => td.dataset.v !== undefined ? parseFloat(td.dataset.v) : td.textContent.trim();
    const down = th.dataset.dir !== "down";
    th.dataset.dir = down ? "down" : "up";
    const rows = Array.from(body.rows);
    rows.sort((a, b) => {
      const x = key(a.cells[col]), y = key(b.cells[col]);
      const c = typeof x === "number" && typeof y === "number" ? x - y : String(x).localeCompare(String(y));
      return down ? -c : c;
    });
    rows.forEach(r => body.appendChild(r));
  });
});"""


def _html(title: str, rows: list[dict], categories: list[str]) -> str:
    e = html.escape
    columns = headline_measures()

    def stat_cell(stat, digits):
        if not stat:
            return '<td class="n" data-v="-Infinity">-</td>'
        return (f'<td class="n" data-v="{stat["mean"]!r}">{stat["mean"]:.{digits}f} '
                f'<small>[{stat["ci_low"]:.{digits}f}, {stat["ci_high"]:.{digits}f}]</small></td>')

    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>Leaderboard: {e(title)}</title><style>{_STYLE}</style></head><body>",
             f"<h1>Leaderboard</h1><p>{e(title)}. Ranked by SPL, then SR; 95% bootstrap "
             f"confidence intervals in brackets.</p>",
             '<table class="sortable"><thead><tr><th>Rank</th><th>Policy</th><th>Run</th><th>Camera</th>'
             "<th>Weights</th><th>Episodes</th>" + "".join(f"<th>{e(m.label)}</th>" for m in columns)
             + "</tr></thead><tbody>"]
    for r in rows:
        o = r["summary"]["overall"]
        parts.append(f'<tr><td class="n" data-v="{r["rank"]}">{r["rank"]}</td><td>{e(r["policy"])}</td>'
                     f'<td title="{e(r["path"])}">{e(r["run"])}</td><td>{e(r["camera"])}</td>'
                     f'<td>{e(r["weights"])}</td><td class="n" data-v="{r["episodes"]}">{r["episodes"]}</td>'
                     + "".join(stat_cell(o.get(m.name), m.digits) for m in columns) + "</tr>")
    parts.append("</tbody></table><h2>Per category (SR and SPL, 95% CIs)</h2>"
                 '<table class="sortable"><thead><tr><th>Category</th>'
                 + "".join(f"<th>{e(_label(r))}</th>" for r in rows) + "</tr></thead><tbody>")
    for category in categories:
        cells = []
        for r in rows:
            stats = (r["summary"].get("per_category") or {}).get(category)
            cells.append('<td class="n" data-v="-Infinity">-</td>' if stats is None else
                         f'<td class="n" data-v="{stats["success"]["mean"]!r}">'
                         f'{_ci_text(stats["success"])} / {_ci_text(stats["spl"])} '
                         f'<small>(n={stats["success"].get("n", "?")})</small></td>')
        parts.append(f"<tr><td>{e(category)}</td>{''.join(cells)}</tr>")
    parts.append("</tbody></table>")
    ended = [r for r in rows if r["summary"].get("outcomes")]
    if ended:
        parts.append("<h2>How episodes end (share of episodes)</h2>"
                     '<table class="sortable"><thead><tr><th>Policy</th><th>Run</th>'
                     + "".join(f"<th>{e(label)}</th>" for _, label in OUTCOMES) + "</tr></thead><tbody>")
        for r in ended:
            shares = r["summary"]["outcomes"]
            parts.append(f"<tr><td>{e(r['policy'])}</td><td>{e(r['run'])}</td>"
                         + "".join(f'<td class="n" data-v="{shares[key]!r}">{shares[key]:.3f}</td>'
                                   for key, _ in OUTCOMES) + "</tr>")
        parts.append("</tbody></table>")
    parts.append(f"<script>{_SORT_SCRIPT}</script></body></html>")
    return "\n".join(parts) + "\n"
