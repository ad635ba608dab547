"""Results of a Hydra multirun of `scripts/train.py`, as one table of mean ± sd across seeds.

A sweep directory (`hydra.sweep.dir`, set in configs/config.yaml) holds one folder
per job, with Hydra's record of the job (`.hydra/overrides.yaml`: its overrides; `.hydra/config.yaml`:
the composed config; `.hydra/hydra.yaml`: its job number) and the run's `metrics.csv`
(algos/logging.py). Jobs whose overrides differ only in `seed` are repeats of one setting; each
setting's row gives the mean and the sample standard deviation (n - 1) across its seeds, the way
RL results over independent seeds are reported (Henderson et al. 2018, "Deep Reinforcement
Learning that Matters"; Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice").
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from algos.logging import read_csv_log
from envs.io_utils import atomic_write_text

#: Per-run results, from the run's metrics.csv: (column, label, number format). "final" is the
#: last evaluation, "best" the highest evaluation success rate (that of checkpoints/best.pt, and
#: the value scripts/train.py returns to an Optuna sweep).
RESULT_COLUMNS = (
    ("final_success_rate", "final success rate", ".3f"),
    ("best_success_rate", "best success rate", ".3f"),
    ("final_path_ratio", "final path ratio", ".3f"),
    ("final_procedure_time_s", "final procedure time (s)", ".2f"),
    ("final_peak_tip_force_n", "final peak tip force (N)", ".3f"),
    ("env_steps", "exploration steps", ".0f"),
    ("env_steps_per_s", "steps/s", ".1f"),
)
SUMMARY_NAME = "sweep_summary"


@dataclass(frozen=True)
class SweepJob:
    """One job of a sweep: where it ran, its overrides, its seed and its results (empty if none yet)."""

    path: Path
    name: str  # the job directory relative to the sweep directory (its number, by default)
    number: int
    overrides: tuple[str, ...]
    seed: int
    results: dict[str, float]


@dataclass(frozen=True)
class SweepRow:
    """One setting (the overrides other than the seed) and its results' mean and sd across seeds."""

    setting: dict[str, str]
    jobs: tuple[str, ...]
    seeds: tuple[int, ...]
    mean: dict[str, float]
    sd: dict[str, float]


def run_results(metrics_csv: str | Path) -> dict[str, float]:
    """The `RESULT_COLUMNS` of one run from its metrics.csv; {} if it has no evaluation yet."""
    series: dict[str, list[tuple[int, float]]] = defaultdict(list)
    rows = read_csv_log(metrics_csv)
    for row in rows:
        series[row["name"]].append((row["env_steps"], row["value"]))
    success = sorted(series["eval/all/success_rate"], key=lambda item: item[0])
    if not success:
        return {}

    def last(name: str) -> float:
        values = sorted(series[name], key=lambda item: item[0])
        return values[-1][1] if values else math.nan

    speeds = [value for _, value in series["speed/env_steps_per_s"]]
    return {
        "final_success_rate": success[-1][1],
        "best_success_rate": max(value for _, value in success),
        "final_path_ratio": last("eval/all/path_ratio"),
        "final_procedure_time_s": last("eval/all/procedure_time_s"),
        "final_peak_tip_force_n": last("eval/all/peak_tip_force_n"),
        "env_steps": float(max(row["env_steps"] for row in rows)),
        "env_steps_per_s": float(np.mean(speeds)) if speeds else math.nan,
    }


def load_sweep(sweep_dir: str | Path) -> list[SweepJob]:
    """Every job under `sweep_dir` (found by its `.hydra/overrides.yaml`), in job-number order."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise ValueError(f"sweep directory {sweep_dir} does not exist or is not a directory")
    records = sorted(sweep_dir.rglob(".hydra/overrides.yaml"))
    if not records:
        raise ValueError(
            f"no Hydra jobs under {sweep_dir}: expected <job dir>/.hydra/overrides.yaml, as written by "
            "`python scripts/train.py -m ...` (the sweep directory is hydra.sweep.dir, by default "
            "outputs/sweeps/<date>_<time>)"
        )
    jobs = []
    for record in records:
        job_dir = record.parent.parent
        overrides = OmegaConf.to_container(OmegaConf.load(record))
        if not isinstance(overrides, list) or not all(isinstance(item, str) for item in overrides):
            raise ValueError(f"{record} is not a list of override strings: {overrides!r}")
        config = OmegaConf.load(job_dir / ".hydra" / "config.yaml")
        if not isinstance(config.get("seed"), int):
            raise ValueError(f"{job_dir / '.hydra' / 'config.yaml'} has no integer `seed`: {config.get('seed')!r}")
        hydra_yaml = job_dir / ".hydra" / "hydra.yaml"
        number = OmegaConf.load(hydra_yaml).hydra.job.get("num") if hydra_yaml.is_file() else None
        metrics = job_dir / "metrics.csv"
        jobs.append(
            SweepJob(
                path=job_dir,
                name=job_dir.relative_to(sweep_dir).as_posix(),
                number=int(number) if isinstance(number, int) else len(jobs),
                overrides=tuple(overrides),
                seed=int(config.seed),
                results=run_results(metrics) if metrics.is_file() else {},
            )
        )
    return sorted(jobs, key=lambda job: (job.number, str(job.path)))


def setting_of(overrides: tuple[str, ...], ignore: tuple[str, ...] = ("seed",)) -> dict[str, str]:
    """{key: value} of `overrides` (Hydra syntax) without the keys in `ignore`."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return {o.get_key_element(): o.get_value_element_as_str() for o in parsed if o.key_or_group not in ignore}


def _mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample sd (n - 1) of the finite values (a run with no success has no procedure time)."""
    finite = np.array([v for v in values if math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return math.nan, math.nan
    return float(finite.mean()), (float(finite.std(ddof=1)) if finite.size > 1 else math.nan)


def summarise_sweep(jobs: list[SweepJob], ignore: tuple[str, ...] = ("seed",)) -> list[SweepRow]:
    """One row per setting of the finished jobs, in the order of each setting's first job."""
    groups: dict[tuple, list[SweepJob]] = {}
    for job in jobs:
        if job.results:
            setting = setting_of(job.overrides, ignore)
            groups.setdefault(tuple(sorted(setting.items())), []).append(job)
    if not groups:
        raise ValueError(
            f"none of the {len(jobs)} job(s) ({', '.join(str(job.path) for job in jobs[:3])}"
            f"{', ...' if len(jobs) > 3 else ''}) has an evaluation in its metrics.csv yet"
        )
    rows = []
    for setting, members in groups.items():
        stats = {name: _mean_sd([job.results[name] for job in members]) for name, _, _ in RESULT_COLUMNS}
        rows.append(
            SweepRow(
                setting=dict(setting),
                jobs=tuple(job.name for job in members),
                seeds=tuple(job.seed for job in members),
                mean={name: value[0] for name, value in stats.items()},
                sd={name: value[1] for name, value in stats.items()},
            )
        )
    return rows


def _setting_keys(rows: list[SweepRow]) -> list[str]:
    keys: list[str] = []
    for row in rows:
        keys += [key for key in row.setting if key not in keys]
    return keys


def sweep_csv(rows: list[SweepRow]) -> str:
    """Machine-readable table: every override key, the seeds, then <result>_mean and <result>_sd."""
    keys = _setting_keys(rows)
    stats = [(name, stat) for name, _, _ in RESULT_COLUMNS for stat in ("mean", "sd")]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow([*keys, "jobs", "num_seeds", "seeds"] + [f"{name}_{stat}" for name, stat in stats])
    number = lambda value: repr(value) if math.isfinite(value) else ""  # noqa: E731
    for row in rows:
        setting = [row.setting.get(key, "") for key in keys]
        seeds = [" ".join(row.jobs), len(row.seeds), " ".join(map(str, row.seeds))]
        writer.writerow(setting + seeds + [number(getattr(row, stat)[name]) for name, stat in stats])
    return buffer.getvalue()


def sweep_markdown(rows: list[SweepRow], jobs: list[SweepJob], title: str = "Sweep") -> str:
    """Readable table: the overrides that vary between settings as columns, each result as mean ± sd."""
    keys = _setting_keys(rows)
    values_of = {key: [row.setting.get(key) for row in rows] for key in keys}
    common = [key for key in keys if None not in values_of[key] and len(set(values_of[key])) == 1]
    varying = [key for key in keys if key not in common]

    def cell(row: SweepRow, name: str, fmt: str) -> str:
        mean, sd = row.mean[name], row.sd[name]
        if not math.isfinite(mean):
            return "-"
        return f"{mean:{fmt}}" if not math.isfinite(sd) else f"{mean:{fmt}} ± {sd:{fmt}}"

    lines = [f"# {title}", ""]
    if common:
        lines += ["Common to every job: " + ", ".join(f"`{key}={rows[0].setting[key]}`" for key in common), ""]
    lines += [
        "Mean ± sample sd across seeds (n - 1; a single seed shows its value only). Procedure time "
        "averages the runs with a successful episode.",
        "",
    ]
    columns = [*varying, "jobs", "seeds"] + [label for _, label, _ in RESULT_COLUMNS]
    lines += ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        values = [row.setting.get(key, "(default)") for key in varying]
        values += [" ".join(row.jobs), " ".join(map(str, row.seeds))]
        values += [cell(row, name, fmt) for name, _, fmt in RESULT_COLUMNS]
        lines.append("| " + " | ".join(values) + " |")
    unfinished = [job for job in jobs if not job.results]
    if unfinished:
        lines += ["", f"Jobs without an evaluation (running, failed or not started): {len(unfinished)}"]
        lines += [f"- `{job.name}`: {' '.join(job.overrides)}" for job in unfinished]
    return "\n".join(lines) + "\n"


def aggregate_sweep(
    sweep_dir: str | Path, out_dir: str | Path | None = None, ignore: tuple[str, ...] = ("seed",)
) -> dict[str, Any]:
    """Write `sweep_summary.md` and `.csv` (atomically) for the sweep in `sweep_dir`; returns rows, text, paths."""
    jobs = load_sweep(sweep_dir)
    rows = summarise_sweep(jobs, ignore)
    out_dir = Path(out_dir) if out_dir is not None else Path(sweep_dir)
    markdown = sweep_markdown(rows, jobs, title=f"Sweep {Path(sweep_dir).name}")
    optuna_results = Path(sweep_dir) / "optimization_results.yaml"  # written by the Optuna sweeper
    if optuna_results.is_file():
        best = OmegaConf.load(optuna_results)
        params = ", ".join(f"`{key}={value}`" for key, value in best.get("best_params", {}).items())
        markdown += f"\nOptuna: best objective {best.get('best_value')} with {params}\n"
    markdown_path, csv_path = out_dir / f"{SUMMARY_NAME}.md", out_dir / f"{SUMMARY_NAME}.csv"
    atomic_write_text(markdown_path, markdown)
    atomic_write_text(csv_path, sweep_csv(rows))
    return {"jobs": jobs, "rows": rows, "markdown": markdown, "markdown_path": markdown_path, "csv_path": csv_path}
