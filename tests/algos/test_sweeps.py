"""Sweeps (`algos/sweeps.py`, `scripts/aggregate_sweep.py`, configs/hydra/): a real multirun of
`scripts/train.py -m`, its table against a hand computation, the Optuna sweeper on the value train.py
returns, the Slurm launcher config down to its sbatch header, and clear errors for bad sweep dirs."""

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from algos.checkpoint import load_checkpoint
from algos.config_schema import register_schemas
from algos.logging import read_csv_log
from algos.sweeps import aggregate_sweep, load_sweep

REPO = Path(__file__).resolve().parents[2]
TRAIN = [sys.executable, str(REPO / "scripts" / "train.py"), "-m"]
# experiment=smoke, smaller still: 4 envs x 10 steps per collect, 15-step episodes, evaluations at 40 and 80
TINY = [
    "algo=sac",
    "experiment=smoke",
    "env.options.max_steps=15",
    "training.total_steps=80",
    "training.steps_per_collect=10",
    "algo.heatup_steps=40",
    "training.eval_every_steps=40",
    "training.eval_episodes=4",
    "training.checkpoint_every_steps=1000",
    "logger.tensorboard=false",
    "logger.console=false",
]


def run(command, timeout=300):
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(command[1:3])} failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """Two settings (batch size 8 and 16) x two seeds, with the default (basic, local) launcher."""
    sweep = tmp_path_factory.mktemp("sweep")
    run([*TRAIN, *TINY, "seed=0,1", "algo.batch_size=8,16", f"hydra.sweep.dir={sweep}"])
    return sweep


def last_value(rows, name):
    return [r["value"] for r in rows if r["name"] == name][-1]


def composed(overrides):
    register_schemas()  # what scripts/train.py does before Hydra composes
    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=True)


def test_multirun_jobs_have_their_own_dirs_and_configs(sweep_dir):
    jobs = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    assert [p.name for p in jobs] == ["0", "1", "2", "3"], f"job dirs: {[p.name for p in jobs]}"
    launched = [(seed, batch) for seed in (0, 1) for batch in (8, 16)]  # Hydra's order: last override fastest
    for job, (seed, batch) in zip(jobs, launched, strict=True):
        config = OmegaConf.load(job / ".hydra" / "config.yaml")
        overrides = OmegaConf.load(job / ".hydra" / "overrides.yaml")
        assert f"seed={seed}" in overrides and f"algo.batch_size={batch}" in overrides, f"{job.name}: {overrides}"
        assert config.seed == seed, f"{job.name}: config seed {config.seed}, expected {seed}"
        latest = load_checkpoint(job / "checkpoints" / "latest.pt")
        settings = latest["settings"]
        trained = (settings["seed"], settings["batch_size"])
        assert trained == (seed, batch), f"{job.name}: trained with (seed, batch) {trained}, expected {(seed, batch)}"
        # experiment=smoke's per-algorithm settings (experiment_algo/smoke/sac.yaml) applied in each job
        assert latest["algo_config"]["lstm_hidden_size"] == 32, f"{job.name}: {latest['algo_config']}"
        assert latest["counters"]["env_steps"] == 80, f"{job.name}: {latest['counters']['env_steps']} steps"
        evals = [r["env_steps"] for r in read_csv_log(job / "metrics.csv") if r["name"] == "eval/all/success_rate"]
        assert evals == [40, 80], f"{job.name}: evaluations at {evals}, expected [40, 80]"


def test_aggregate_matches_hand_computation(sweep_dir, tmp_path):
    aggregate = REPO / "scripts" / "aggregate_sweep.py"
    proc = run([sys.executable, str(aggregate), str(sweep_dir), "--out-dir", str(tmp_path)])
    with open(tmp_path / "sweep_summary.csv", newline="") as handle:
        table = {row["algo.batch_size"]: row for row in csv.DictReader(handle)}
    assert sorted(table) == ["16", "8"], f"settings in the table: {sorted(table)}"

    # by hand: each job's last evaluation (metrics.csv) and best success rate (its checkpoint's counters)
    by_batch = {"8": [], "16": []}
    for job in sorted(p for p in sweep_dir.iterdir() if p.is_dir()):
        rows = read_csv_log(job / "metrics.csv")
        overrides = OmegaConf.load(job / ".hydra" / "overrides.yaml")
        batch = next(o for o in overrides if o.startswith("algo.batch_size=")).split("=")[1]
        counters = load_checkpoint(job / "checkpoints" / "latest.pt")["counters"]
        by_batch[batch].append(
            {
                "seed": OmegaConf.load(job / ".hydra" / "config.yaml").seed,
                "final_success_rate": last_value(rows, "eval/all/success_rate"),
                "final_path_ratio": last_value(rows, "eval/all/path_ratio"),
                "best_success_rate": counters["best_eval_success_rate"],
            }
        )
    for batch, runs in by_batch.items():
        row = table[batch]
        assert row["seeds"] == "0 1" and row["num_seeds"] == "2", f"batch {batch}: seeds {row['seeds']!r}"
        expected_jobs = "0 2" if batch == "8" else "1 3"
        assert row["jobs"] == expected_jobs, f"batch {batch}: jobs {row['jobs']!r}, expected {expected_jobs!r}"
        for name in ("final_success_rate", "final_path_ratio", "best_success_rate"):
            values = np.array([r[name] for r in runs])
            expected = (values.mean(), values.std(ddof=1))
            measured = (float(row[f"{name}_mean"]), float(row[f"{name}_sd"]))
            assert np.allclose(measured, expected, rtol=0, atol=1e-12), f"{batch} {name}: {measured} vs {expected}"
        mean, sd = float(row["final_path_ratio_mean"]), float(row["final_path_ratio_sd"])
        assert f"{mean:.3f} ± {sd:.3f}" in proc.stdout, f"'{mean:.3f} ± {sd:.3f}' not in the printed table"
    markdown = (tmp_path / "sweep_summary.md").read_text()
    assert "| algo.batch_size | jobs | seeds |" in markdown, f"varying override not a column:\n{markdown}"
    assert "`experiment=smoke`" in markdown, f"common overrides not listed:\n{markdown}"


def test_aggregate_rejects_bad_sweep_dirs(sweep_dir, tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_sweep(tmp_path / "missing")
    with pytest.raises(ValueError, match="no Hydra jobs under"):
        load_sweep(tmp_path)
    job = next(p for p in sweep_dir.iterdir() if p.is_dir())
    copy = tmp_path / "unfinished" / job.name
    shutil.copytree(job / ".hydra", copy / ".hydra")
    with pytest.raises(ValueError, match="none of the 1 job"):
        aggregate_sweep(copy.parent)
    (copy / ".hydra" / "overrides.yaml").write_text("seed: 0\n")
    with pytest.raises(ValueError, match="is not a list of override strings"):
        load_sweep(copy.parent)
    failed = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "aggregate_sweep.py"), str(tmp_path / "missing")],
        capture_output=True,
        text=True,
    )
    assert failed.returncode == 2 and "does not exist" in failed.stderr, f"{failed.returncode}: {failed.stderr}"


def test_slurm_launcher_config_reaches_sbatch(tmp_path, monkeypatch):
    import submitit
    from hydra.utils import instantiate
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher

    cfg = composed(
        ["hydra/launcher=slurm", "hydra.launcher.partition=gpu", f"hydra.sweep.dir={tmp_path}", "algo=tdmpc2"]
    )
    launcher = instantiate(cfg.hydra.launcher)
    # (by name: Hydra's plugin discovery imports the plugin module a second time)
    assert type(launcher).__qualname__ == SlurmLauncher.__qualname__, f"hydra/launcher=slurm built {type(launcher)}"
    params = launcher.params
    assert params["submitit_folder"] == f"{tmp_path}/.submitit/%j", f"submitit folder {params['submitit_folder']}"
    # the launcher's own translation of its keys to submitit's (submitit_launcher.py: launch); submitit
    # only checks that an `srun` exists, and nothing is submitted
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir()
    (fake_bin / "srun").write_text("#!/bin/sh\nexit 1\n")
    (fake_bin / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake_bin}:{os.environ['PATH']}")
    base_keys = set(OmegaConf.structured(BaseQueueConf).keys())
    executor = submitit.AutoExecutor(folder=tmp_path, cluster="slurm", slurm_max_num_timeout=params["max_num_timeout"])
    executor.update_parameters(
        **{
            (key if key in base_keys else f"slurm_{key}"): value
            for key, value in params.items()
            if key not in ("submitit_folder", "max_num_timeout")
        }
    )
    sbatch = executor._executor._make_submission_file_text("python scripts/train.py", "uid")
    for line in ("--partition=gpu", "--gpus-per-node=1", "--time=1440", "--cpus-per-task=8", "--mem=64GB"):
        assert f"#SBATCH {line}" in sbatch, f"'#SBATCH {line}' missing from:\n{sbatch}"


def test_optuna_sweeper_config_composes():
    from hydra_plugins.hydra_optuna_sweeper._impl import create_params_from_overrides
    from optuna.distributions import CategoricalDistribution, LogUniformDistribution

    cfg = composed(["hydra/sweeper=optuna_sac", "algo=sac"])
    sweeper = cfg.hydra.sweeper
    assert sweeper._target_.endswith("OptunaSweeper") and sweeper.direction == "maximize", f"{sweeper}"
    space, fixed = create_params_from_overrides([f"{key}={value}" for key, value in sweeper.params.items()])
    assert not fixed, f"fixed values in the search space: {fixed}"
    for key, distribution in space.items():
        assert OmegaConf.select(cfg, key) is not None, f"{key} is not a key of the algo=sac config"
        expected = LogUniformDistribution if key.endswith(("_lr", "updates_per_step")) else CategoricalDistribution
        assert isinstance(distribution, expected), f"{key}: {distribution}, expected {expected.__name__}"


def test_optuna_sweep_maximises_the_returned_success_rate(tmp_path):
    sweep = tmp_path / "optuna"
    run(
        [
            *TRAIN,
            *TINY,
            "hydra/sweeper=optuna_sac",
            "hydra.sweeper.n_trials=2",
            "hydra.sweeper.sampler.n_startup_trials=2",
            # small values on the command line replace those parts of the space (the rest is sampled)
            "algo.agent.lstm_hidden_size=choice(16, 24)",
            "algo.batch_size=8",
            "algo.updates_per_step=0.1",
            f"hydra.sweep.dir={sweep}",
        ]
    )
    results = OmegaConf.load(sweep / "optimization_results.yaml")
    summary = aggregate_sweep(sweep)
    assert f"Optuna: best objective {results.best_value}" in summary["markdown"], summary["markdown"]
    jobs = summary["jobs"]
    assert [job.path.name for job in jobs] == ["0", "1"], f"trial dirs: {[job.path.name for job in jobs]}"
    best = [job.results["best_success_rate"] for job in jobs]
    assert results.best_value == pytest.approx(max(best), abs=1e-12), f"{results.best_value} vs trials {best}"
    for job in jobs:
        sampled = dict(o.split("=", 1) for o in job.overrides if o.startswith("algo.agent."))
        used = load_checkpoint(job.path / "checkpoints" / "latest.pt")["algo_config"]
        # the sampled LSTM size (16 or 24) wins over experiment=smoke's per-algorithm 32
        assert used["lstm_hidden_size"] == int(sampled["algo.agent.lstm_hidden_size"]), f"{sampled} vs {used}"
        assert used["actor_lr"] == pytest.approx(float(sampled["algo.agent.actor_lr"])), f"{sampled} vs {used}"
