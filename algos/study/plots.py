"""The study's figures (matplotlib, Agg backend, PNG written atomically).

- success rate per task as grouped bars, one bar per agent (the paper's Table 2 success column);
- the distribution of procedure times of successful episodes per task and agent;
- learning curves: evaluation success rate against exploration steps, one line per agent (the
  paper's headline comparison of TD-MPC2 and SAC, Robertshaw et al. 2025).
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from algos.evaluation import group_records  # noqa: E402
from envs.io_utils import atomic_write_bytes  # noqa: E402


def _save(figure, path: str | Path) -> Path:
    data = io.BytesIO()
    figure.savefig(data, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    atomic_write_bytes(Path(path), data.getvalue())
    return Path(path)


def _task_groups(records_by_agent: dict[str, list[dict]]) -> list[str]:
    names: list[str] = []
    for records in records_by_agent.values():
        names += [g for g in group_records(records, "task") if g != "all" and g not in names]
    return names


def _success_pct(records: list[dict]) -> float:
    return 100.0 * float(np.mean([r["episode_success"] for r in records])) if records else 0.0


def plot_success_by_task(records_by_agent: dict[str, list[dict]], path: str | Path, title: str = "") -> Path:
    """Grouped bars: success rate (%) of each agent on each task, and over all episodes ("Mean")."""
    tasks = _task_groups(records_by_agent)
    labels = [*tasks, "Mean"]
    width = 0.8 / len(records_by_agent)
    figure, axes = plt.subplots(figsize=(1.6 + 1.3 * len(labels), 3.6))
    for number, (agent, records) in enumerate(records_by_agent.items()):
        groups = group_records(records, "task")
        rates = [_success_pct(groups.get(t, [])) for t in tasks] + [_success_pct(records)]
        positions = np.arange(len(labels)) + (number - (len(records_by_agent) - 1) / 2) * width
        bars = axes.bar(positions, rates, width, label=agent)
        axes.bar_label(bars, fmt="%.0f", fontsize=7)
    axes.set_xticks(np.arange(len(labels)), labels)
    axes.set_ylabel("success rate (%)")
    axes.set_ylim(0, 110)
    axes.set_title(title or "Success rate per task")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(figure, path)


def plot_procedure_times(records_by_agent: dict[str, list[dict]], path: str | Path, title: str = "") -> Path:
    """Box plots of the procedure time (s) of successful episodes, per task and agent."""
    tasks = _task_groups(records_by_agent)
    width = 0.8 / len(records_by_agent)
    figure, axes = plt.subplots(figsize=(1.6 + 1.3 * len(tasks), 3.6))
    for number, (agent, records) in enumerate(records_by_agent.items()):
        groups = group_records(records, "task")
        solved = {t: [r for r in groups.get(t, []) if r["episode_success"] > 0.5] for t in tasks}
        times = [[r["episode_procedure_time_s"] for r in solved[t]] for t in tasks]
        positions = np.arange(len(tasks)) + (number - (len(records_by_agent) - 1) / 2) * width
        kept = [(p, t) for p, t in zip(positions, times, strict=True) if t]
        colour = f"C{number}"
        if kept:
            axes.boxplot(
                [t for _, t in kept],
                positions=[p for p, _ in kept],
                widths=width * 0.9,
                patch_artist=True,
                boxprops={"facecolor": colour, "alpha": 0.6},
                medianprops={"color": "black"},
            )
        solved = sum(len(t) for t in times)
        axes.plot([], [], "s", color=colour, label=f"{agent} ({solved} successful episodes)")
    axes.set_xticks(np.arange(len(tasks)), tasks)
    axes.set_xlim(-0.6, len(tasks) - 0.4)
    axes.set_ylabel("procedure time (s)")
    axes.set_title(title or "Procedure time of successful episodes")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(figure, path)


def plot_learning_curves(curves: dict[str, list[tuple[int, float]]], path: str | Path, title: str = "") -> Path:
    """Evaluation success rate (%) against exploration steps, one line per agent."""
    figure, axes = plt.subplots(figsize=(6.0, 3.6))
    for agent, points in curves.items():
        steps, rates = zip(*points, strict=True) if points else ((), ())
        axes.plot(steps, [100 * r for r in rates], marker="o", markersize=3, label=agent)
    axes.set_xlabel("exploration steps")
    axes.set_ylabel("evaluation success rate (%)")
    axes.set_ylim(-5, 105)
    axes.set_title(title or "Learning curves")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes.grid(alpha=0.3)
    return _save(figure, path)
