"""Per-episode evaluation records on disk (CSV and JSON), so results can be re-tabulated.

A record is what `algos.evaluation.run_episodes` returns for one episode (its metrics, index,
task, patient and start), plus the name of the agent that ran it. The CSV is long-form (one row
per agent and episode); the JSON holds the same rows and the evaluation's metadata. Both are
written atomically; either can be read back with `read_records`.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from envs.io_utils import atomic_write_text
from envs.thrombonav_env import EPISODE_KEYS

#: Record columns that fix where an episode started (with its index, task and patient).
START_COLUMNS = ("initial_path_length_mm", "start_tip_x_mm", "start_tip_y_mm", "start_tip_z_mm")
#: Columns of the records CSV, in order, with their types.
RECORD_FIELDS: dict[str, type] = {
    "agent": str,
    "episode_index": int,
    "env_id": int,
    "episode_number": int,
    "task": str,
    "task_index": int,
    "patient": str,
    **dict.fromkeys(START_COLUMNS, float),
    **dict.fromkeys(EPISODE_KEYS, float),
}
#: Columns that records written before the outcome classes (envs.outcomes) lack; read back without them.
LATER_COLUMNS = ("episode_outcome", "episode_end_vessel", "episode_slack_mm")


def _rows(records_by_agent: dict[str, list[dict]]) -> list[dict[str, Any]]:
    rows = []
    for agent, records in records_by_agent.items():
        for record in records:
            missing = [key for key in RECORD_FIELDS if key not in ("agent", *LATER_COLUMNS) and key not in record]
            if missing:
                raise ValueError(f"record of agent {agent!r} lacks {missing} (not from algos.evaluation.run_episodes?)")
            values = {key: record.get(key, math.nan) for key in RECORD_FIELDS if key != "agent"}
            rows.append({"agent": agent, **values})
    return rows


def write_records(directory: str | Path, records_by_agent: dict[str, list[dict]], meta: dict[str, Any]) -> list[Path]:
    """Write `episodes.csv` and `episodes.json` (rows + `meta`) under `directory`; returns the paths."""
    directory = Path(directory)
    rows = _rows(records_by_agent)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(RECORD_FIELDS), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    csv_path, json_path = directory / "episodes.csv", directory / "episodes.json"
    atomic_write_text(csv_path, text.getvalue())
    jsonable = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()} for row in rows]
    atomic_write_text(json_path, json.dumps({"meta": meta, "episodes": jsonable}, indent=1) + "\n")
    return [csv_path, json_path]


def read_records(path: str | Path) -> tuple[dict[str, list[dict]], dict[str, Any]]:
    """({agent: records}, meta) from an `episodes.csv` or `episodes.json` (meta is {} for a CSV)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no episode records at {path}")
    if path.suffix == ".json":
        payload = json.loads(path.read_text())
        rows, meta = payload.get("episodes", []), payload.get("meta", {})
    elif path.suffix == ".csv":
        with open(path, newline="") as handle:
            rows, meta = list(csv.DictReader(handle)), {}
    else:
        raise ValueError(f"{path}: episode records must be a .csv or .json file written by write_records")
    out: dict[str, list[dict]] = {}
    for number, row in enumerate(rows):
        missing = [key for key in RECORD_FIELDS if key not in row and key not in LATER_COLUMNS]
        if missing:
            raise ValueError(f"{path}: row {number} lacks column(s) {missing}")
        record = {key: _parse(kind, row[key]) for key, kind in RECORD_FIELDS.items() if key in row}
        out.setdefault(record.pop("agent"), []).append(record)
    if not out:
        raise ValueError(f"{path} holds no episode records")
    return out, meta


def _parse(kind: type, value: Any) -> Any:
    if kind is float:
        return math.nan if value in (None, "", "nan") else float(value)
    return kind(value)
