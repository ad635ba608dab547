"""One evaluation report: tables, p-values, figures and per-episode records in one directory.

`run_evaluation` is what `scripts/evaluate.py` runs (and the pipeline's last stage): the agents on
the same fixed episodes (`algos.study.episodes`), then `write_report`. Given the records of an
earlier evaluation instead, it only re-tabulates them. Files (each written atomically):

    table.md / table.csv / table.tex              per task + Mean (the paper's Table 2 layout)
    per_patient.md / per_patient.csv / per_patient.tex
    p_values.csv                                  every pair of agents, per task and per patient
    failures.md / failures.csv                    how episodes ended (envs.outcomes), per agent and task
    episodes.csv / episodes.json                  per-episode records (re-tabulate with records=...)
    success_rate_per_task.png, procedure_time_distribution.png
    report.json                                   what was evaluated, how, and the summaries
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from itertools import combinations
from pathlib import Path
from typing import Any

from algos.evaluation import summarise
from algos.study.episodes import evaluate_agents, evaluation_env_config, load_agent_sources
from algos.study.plots import plot_procedure_times, plot_success_by_task
from algos.study.records import read_records, write_records
from algos.study.stats import SIGNIFICANCE, paired_tests
from algos.study.tables import (
    failure_rows,
    failures_csv,
    failures_markdown,
    p_values_csv,
    result_table,
    summary_csv,
)
from envs.anatomy.patients import load_patient_spec, patient_label
from envs.io_utils import atomic_write_text
from envs.tasks import task_name

REPORT_FILES = (
    "table.md",
    "table.csv",
    "table.tex",
    "per_patient.md",
    "per_patient.csv",
    "per_patient.tex",
    "p_values.csv",
    "failures.md",
    "failures.csv",
    "episodes.csv",
    "episodes.json",
    "success_rate_per_task.png",
    "procedure_time_distribution.png",
    "report.json",
)


def _compared(agents: list[str], compare: Sequence[str] | None) -> tuple[str, str] | None:
    if compare is None:
        return (agents[0], agents[1]) if len(agents) >= 2 else None
    compare = tuple(str(c) for c in compare)
    if len(compare) != 2 or compare[0] == compare[1] or not set(compare) <= set(agents):
        raise ValueError(f"compare = {list(compare)} is invalid; must name two different agents of {agents}")
    return compare


def _notes(meta: dict[str, Any], compared: tuple[str, str] | None, episodes: int) -> list[str]:
    env = meta.get("env_config", {})
    patients = [patient_label(str(p)) for p in env.get("patients", [])]
    tasks = [task_name(t) for t in env.get("tasks", [])]
    held_out = list(meta.get("held_out") or [])
    if env.get("episode_schedule") == "balanced":
        drawn = (
            f"{episodes} episodes per agent, the same for every agent (seed {meta.get('seed')}, every patient x "
            "task pair in turn, no scale augmentation, deterministic mean action)."
        )
    else:
        drawn = (
            f"{episodes} episodes, drawn as in training (seed {meta.get('seed')}, random patient and task, scale "
            f"augmentation {'on' if env.get('augment') else 'off'}, deterministic mean action)."
        )
    notes = [
        drawn,
        f"Patients: {', '.join(patients)}. Tasks: {', '.join(tasks)}.",
        (
            f"Held-out patients (not seen in training): {', '.join(held_out)}."
            if held_out
            else "Held-out patients: none (evaluated on the training patients)."
        ),
        "SR: success rate. PT: procedure time of successful episodes. PR: path ratio (1 - remaining / initial "
        "path length). Forces: guidewire-tip contact force, per-episode mean and peak. Mean ± sample SD over "
        "episodes.",
    ]
    if "push" in meta:
        candidates = ", ".join(f"{name} {rate:.0%}" for name, rate in meta["push"]["candidates"].items())
        notes.append(
            f"push: the constant action {meta['push']['name']} (catheter, -, guidewire, -; no rotation), the best "
            f"on training episodes, not these ({candidates})."
        )
    privileged = [a["name"] for a in meta.get("agents", []) if a.get("algo") in ("scripted", "oracle")]
    if privileged:
        notes.append(
            f"{', '.join(privileged)}: privileged controllers that read the simulator's state (the scripted rules; "
            "the oracle, sampling MPC over the simulator itself): what can be reached, not what a policy should."
        )
    trained = [(a["name"], a["trained_env_steps"]) for a in meta.get("agents", []) if a.get("trained_env_steps")]
    if trained:
        listed = ", ".join(f"{name} {steps:,}" for name, steps in trained)
        notes.append(f"Exploration steps of training: {listed}.")
    if compared is not None:
        notes.append(
            f"p: two-tailed paired Student's t-test, {compared[0]} vs {compared[1]}, on the matched episodes (PT: "
            f"episodes both solved); bold: p < {SIGNIFICANCE}; n/a: fewer than two pairs or no variance."
        )
    return notes


def write_report(
    out_dir: str | Path,
    records_by_agent: dict[str, list[dict]],
    meta: dict[str, Any],
    compare: Sequence[str] | None = None,
) -> dict[str, Path]:
    """Write every report file of `records_by_agent` under `out_dir`; returns {file name: path}."""
    if not records_by_agent or any(not r for r in records_by_agent.values()):
        raise ValueError("write_report needs at least one agent with at least one episode record")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    agents = list(records_by_agent)
    compared = _compared(agents, compare)
    pairs = list(combinations(agents, 2))
    if compared is not None and compared not in pairs:
        pairs.insert(0, compared)
        pairs = [p for p in pairs if p != compared[::-1]]
    tests = {
        pair: {by: paired_tests(records_by_agent[pair[0]], records_by_agent[pair[1]], by) for by in ("task", "patient")}
        for pair in pairs
    }
    episodes = len(next(iter(records_by_agent.values())))
    notes = _notes(meta, compared, episodes)
    title = " vs ".join(agents)
    written: dict[str, Path] = {}

    def write(name: str, text: str) -> None:
        written[name] = out_dir / name
        atomic_write_text(written[name], text)

    for by, stem in (("task", "table"), ("patient", "per_patient")):
        table = result_table(
            records_by_agent,
            by,
            tests[compared][by] if compared else None,
            compared,
            notes,
            title=f"{title}: results per {by}",
        )
        write(f"{stem}.md", table.to_markdown())
        write(f"{stem}.tex", table.to_latex())
        write(f"{stem}.csv", summary_csv(records_by_agent, by))
    write("p_values.csv", p_values_csv(tests))
    failures = failure_rows(records_by_agent, _vessel_names(meta))
    write("failures.md", failures_markdown(failures, f"{title}: how the episodes ended"))
    write("failures.csv", failures_csv(failures))
    for path in write_records(out_dir, records_by_agent, meta):
        written[path.name] = path
    written["success_rate_per_task.png"] = plot_success_by_task(records_by_agent, out_dir / "success_rate_per_task.png")
    written["procedure_time_distribution.png"] = plot_procedure_times(
        records_by_agent, out_dir / "procedure_time_distribution.png"
    )
    summaries = {agent: {by: summarise(r, by) for by in ("task", "patient")} for agent, r in records_by_agent.items()}
    report = {"meta": meta, "compared": compared, "summaries": summaries}
    write("report.json", json.dumps(_finite(report), indent=1) + "\n")
    return written


def _vessel_names(meta: dict[str, Any]) -> dict[str, tuple[str, ...]]:
    """{patient label: vessel names} of the evaluated patients (for naming wrong branches)."""
    names = {}
    for patient in meta.get("env_config", {}).get("patients", []):
        try:
            names[patient_label(str(patient))] = load_patient_spec(str(patient)).vessel_names
        except (OSError, ValueError):  # a patient file moved since: its branches stay numbered
            continue
    return names


def _finite(value):
    """JSON-safe copy: NaN/Inf become null."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def run_evaluation(
    out: str | Path,
    agents: Sequence[str] = (),
    names: Sequence[str] | None = None,
    episodes: int = 250,
    num_envs: int = 16,
    device: str = "cpu",
    seed: int = 1_000_003,
    tasks: str | Sequence[str] = "trained",
    patients: str | Sequence[str] = "trained",
    held_out: Sequence[str] = (),
    env_options: dict[str, Any] | None = None,
    compare: Sequence[str] | None = None,
    records: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluate `agents` (checkpoints or baselines) on the same fixed episodes and write the report;
    with `records` (an earlier episodes.csv/json), re-tabulate those instead of running anything."""
    if records is not None:
        if agents:
            raise ValueError("give either agents to evaluate or records to re-tabulate, not both")
        records_by_agent, meta = read_records(records)
        meta = {**meta, "retabulated_from": str(records)}
    else:
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes = {episodes!r} is invalid; must be an int >= 1")
        sources = load_agent_sources(agents, names)
        env_config = evaluation_env_config(sources, tasks, patients, held_out, env_options)
        notes: dict[str, Any] = {}
        records_by_agent = evaluate_agents(sources, env_config, episodes, num_envs, device, seed, notes)
        meta = {
            **notes,
            "agents": [s.describe() for s in sources],
            "episodes": episodes,
            "num_envs": num_envs,
            "device": device,
            "seed": seed,
            "held_out": list(held_out or []),
            "env_config": _finite(asdict(env_config)),
        }
    paths = write_report(out, records_by_agent, meta, compare)
    return {"paths": paths, "records": records_by_agent, "meta": meta}
