"""A run folder's files: their names, reading run.json and episodes.jsonl, appending records.

episodes.jsonl holds one JSON object per finished episode, appended, flushed and fsynced as
each episode ends, so a killed run loses at most its last, half-written line.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from rimbench.errors import RimbenchError
from rimbench.tasks.metrics import metric_keys

RUN_FILE, EPISODES_FILE = "run.json", "episodes.jsonl"
SUMMARY_JSON, SUMMARY_MD = "summary.json", "summary.md"


def read_json(path: Path) -> dict:
    """A JSON object from a file; RimbenchError (one line) if missing, unreadable or not one."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RimbenchError(f"{path}: not found") from None
    except (OSError, ValueError) as exc:
        raise RimbenchError(f"{path}: unreadable JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RimbenchError(f"{path}: expected a JSON object")
    return data


def jsonable(value: Any) -> Any:
    """What the value reads back as from JSON (tuples become lists, paths strings)."""
    return json.loads(json.dumps(value, default=str))


def timestamp() -> str:
    """Now, in UTC, to the second (run.json's started_at, summary.json's summarized_at)."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def safe_name(text: str) -> str:
    """`text` as a file or folder name: anything but letters, digits and -_. becomes _."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text)) or "_"


def read_episode_results(path: str | Path, repair: bool = False) -> list[dict]:
    """The finished episodes of an episodes.jsonl, first record of each episode id kept.

    A last line without its newline (or not valid JSON) is what a killed run leaves: it is
    ignored, and with repair=True cut off the file so that appending goes on cleanly. A bad
    line anywhere else means the file was edited or damaged and raises RimbenchError.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise RimbenchError(f"{path}: cannot read ({exc.strerror or exc})") from None
    good_end = data.rfind(b"\n") + 1          # what follows the last newline is unfinished
    lines = data[:good_end].split(b"\n")[:-1]
    records: list[dict] = []
    seen: set[str] = set()
    offset = 0
    for number, line in enumerate(lines, start=1):
        line_start, offset = offset, offset + len(line) + 1
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            _check_record(record)
        except (ValueError, RecursionError) as exc:   # RecursionError: absurdly deep nesting
            if number == len(lines):          # a torn last line: redo that episode
                good_end = line_start
                break
            raise RimbenchError(f"{path}:{number}: corrupt episode record ({exc}); remove the "
                                f"line or use another --out") from None
        if str(record["episode_id"]) not in seen:
            seen.add(str(record["episode_id"]))
            records.append(record)
    if repair and good_end != len(data):
        with open(path, "r+b") as f:
            f.truncate(good_end)
            f.flush()
            os.fsync(f.fileno())
    return records


def _check_record(record) -> None:
    """ValueError unless `record` is an episode record: an episode id, and the fields that
    summaries and comparisons read, where present, of the right type."""
    if not isinstance(record, dict) or not isinstance(record.get("episode_id"), (str, int)):
        raise ValueError("not an episode record")
    for key in ("scene_id", "object_category"):
        if key in record and not isinstance(record[key], str):
            raise ValueError(f"{key} is {record[key]!r:.60}, not a string")
    for key in metric_keys():
        if key in record and (isinstance(record[key], bool)
                              or not isinstance(record[key], (int, float))):
            raise ValueError(f"{key} is {record[key]!r:.60}, not a number")


class ResultWriter:
    """Appends one JSON line per finished episode, flushed and fsynced before returning."""

    def __init__(self, path: Path):
        self.path = path
        self._file = open(path, "a", encoding="utf-8")

    def write(self, record: dict) -> None:
        self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()
