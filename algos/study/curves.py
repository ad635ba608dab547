"""Learning curves: evaluation metrics against exploration steps, from runs' metrics.csv.

The paper's headline comparison (Robertshaw et al. 2025) is the success rate of TD-MPC2 and SAC
as training proceeds, evaluated every 2.5e5 exploration steps. The training loop logs each
evaluation as "eval/<all|task>/<metric>" against the exploration-step counter (algos/logging.py);
here those rows become one long CSV (agent, env_steps, group, metric columns) and one figure.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from algos.logging import read_csv_log
from algos.study.plots import plot_learning_curves
from envs.io_utils import atomic_write_text

CURVE_METRICS = ("success_rate", "path_ratio", "procedure_time_s")
CURVE_FIELDS = ("agent", "env_steps", "group", *CURVE_METRICS)


def read_curves(metrics_csv: str | Path) -> dict[str, dict[int, dict[str, float]]]:
    """{group ("all", "A1", ...): {env_steps: {metric: value}}} of a run's evaluations."""
    path = Path(metrics_csv)
    if not path.is_file():
        raise ValueError(f"no metrics log at {path} (written by scripts/train.py)")
    out: dict[str, dict[int, dict[str, float]]] = {}
    for row in read_csv_log(path):
        parts = row["name"].split("/")
        if len(parts) == 3 and parts[0] == "eval" and parts[2] in CURVE_METRICS:
            out.setdefault(parts[1], {}).setdefault(row["env_steps"], {})[parts[2]] = row["value"]
    return out


def write_learning_curves(runs: dict[str, str | Path], out_dir: str | Path) -> dict[str, Path]:
    """learning_curves.csv (every evaluation of every run) and learning_curves.png (success over all tasks)."""
    out_dir = Path(out_dir)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(CURVE_FIELDS)
    overall: dict[str, list[tuple[int, float]]] = {}
    for agent, metrics_csv in runs.items():
        curves = read_curves(metrics_csv)
        if "all" not in curves:
            raise ValueError(f"{metrics_csv}: no evaluation logged (eval/all/success_rate); did the run evaluate?")
        for group in ["all", *sorted(g for g in curves if g != "all")]:
            for steps in sorted(curves[group]):
                values = curves[group][steps]
                writer.writerow([agent, steps, group, *(repr(values.get(m, math.nan)) for m in CURVE_METRICS)])
        overall[agent] = [(s, curves["all"][s]["success_rate"]) for s in sorted(curves["all"])]
    csv_path = out_dir / "learning_curves.csv"
    atomic_write_text(csv_path, text.getvalue())
    png_path = plot_learning_curves(overall, out_dir / "learning_curves.png", "Evaluation success rate, all tasks")
    return {"learning_curves.csv": csv_path, "learning_curves.png": png_path}
