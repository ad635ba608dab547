"""The paper's protocol end to end (`algos/study/pipeline.py`, `scripts/pipeline.py`, experiment=pipeline_smoke).

One CPU run of the smoke profile that crashes in stage 4 (TD-MPC2, after its first checkpoint),
a second run that must skip stages 1-3 and multi-task SAC and resume TD-MPC2 from its checkpoint,
then the command-line entry point, which must find every stage finished.
"""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from algos.checkpoint import CheckpointManager
from algos.logging import read_csv_log
from algos.replay import DATASET_META
from algos.study.cache import MARKER, StageChangedError, completed, mark_done
from algos.study.pipeline import PipelineSettings, run_pipeline, training_patients
from algos.study.report import REPORT_FILES
from algos.training import compose_config, env_config_from_config, settings_from_config
from envs.tasks import TASK_NAMES

REPO = Path(__file__).resolve().parents[2]
PROFILE = ["experiment=pipeline_smoke"]
STAGES = [
    *(f"single_task/{t}" for t in TASK_NAMES),
    *(f"collect/{t}" for t in TASK_NAMES),
    "report/single_task",
    "multi_task/sac",
    "multi_task/tdmpc2",
    "report",
]
PNG = b"\x89PNG\r\n\x1a\n"


def stage_dirs(run_dir):
    return [
        *(run_dir / "single_task" / t for t in TASK_NAMES),
        *(run_dir / "datasets" / t for t in TASK_NAMES),
        run_dir / "report" / "single_task",
        run_dir / "multi_task" / "sac",
        run_dir / "multi_task" / "tdmpc2",
        run_dir / "report",
    ]


def rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def check_report(directory, agents):
    for name in REPORT_FILES:
        assert (directory / name).is_file() and (directory / name).stat().st_size > 0, f"{directory / name} missing"
    for png in ("success_rate_per_task.png", "procedure_time_distribution.png"):
        assert (directory / png).read_bytes()[:8] == PNG, f"{directory / png} is not a PNG"
    table = rows(directory / "table.csv")
    groups = [r["task"] for r in table if r["agent"] == agents[0]]
    assert groups == [*TASK_NAMES, "Mean"], f"{directory}/table.csv groups {groups}"
    assert sorted({r["agent"] for r in table}) == sorted(agents), {r["agent"] for r in table}
    for row in table:
        assert 0.0 <= float(row["success_rate_pct"]) <= 100.0 and float(row["episodes"]) >= 1, row
    markdown = (directory / "table.md").read_text()
    assert markdown.count("\n| ") == len(TASK_NAMES) + 2 and "| Mean |" in markdown, markdown[-800:]
    latex = (directory / "table.tex").read_text()
    assert latex.count("\\begin{tabular}") == 1 and latex.rstrip().endswith("\\end{tabular}"), latex[-300:]
    json.loads((directory / "report.json").read_text())


def crash_in_tdmpc2_after_its_first_checkpoint(monkeypatch):
    original = CheckpointManager.save_latest
    saved = []

    def save_latest(self, payload, buffer, env_steps):
        if "tdmpc2" in str(self.directory):
            if saved:
                raise RuntimeError("simulated crash in stage 4")
            saved.append(env_steps)
        return original(self, payload, buffer, env_steps)

    monkeypatch.setattr(CheckpointManager, "save_latest", save_latest)
    return saved


def test_smoke_pipeline_crash_resume_and_cached_rerun(tmp_path, monkeypatch):
    run_dir = tmp_path / "pipeline"
    saved = crash_in_tdmpc2_after_its_first_checkpoint(monkeypatch)
    with pytest.raises(RuntimeError, match="simulated crash in stage 4"):
        run_pipeline(run_dir, PROFILE, log=lambda line: None)
    assert saved == [40], f"TD-MPC2 checkpoints before the crash: {saved}"
    assert not (run_dir / "multi_task" / "tdmpc2" / MARKER).exists(), "the crashed stage was marked done"
    finished = [d for d in stage_dirs(run_dir) if (d / MARKER).is_file()]
    assert finished == stage_dirs(run_dir)[:12], f"finished before the crash: {finished}"
    monkeypatch.undo()

    # second run: stages 1-3 and multi-task SAC are skipped, TD-MPC2 resumes from its checkpoint
    summary = run_pipeline(run_dir, PROFILE, log=lambda line: None)
    status = {s["stage"]: s["status"] for s in summary["stages"]}
    assert list(status) == STAGES, list(status)
    expected = {name: "cached" for name in STAGES[:12]} | {"multi_task/tdmpc2": "done", "report": "done"}
    assert status == expected, f"stage status {status}"
    log = read_csv_log(run_dir / "multi_task" / "tdmpc2" / "metrics.csv")
    resumed = [r["value"] for r in log if r["name"] == "run/resumed_from_env_steps"]
    assert resumed == [40.0], f"TD-MPC2 resumed from {resumed}, expected [40]"
    marker = json.loads((run_dir / "multi_task" / "tdmpc2" / MARKER).read_text())
    assert marker["env_steps"] == 80, marker

    # every artefact, well formed
    for task in TASK_NAMES:
        assert (run_dir / "single_task" / task / "checkpoints" / "best.pt").is_file(), f"no {task} checkpoint"
        assert (run_dir / "datasets" / task / "dataset" / DATASET_META).is_file(), f"no {task} dataset"
    report = run_dir / "report"
    check_report(report, ["sac", "tdmpc2", "random", "push"])
    check_report(report / "single_task", ["sac (single-task)"])
    p_rows = rows(report / "p_values.csv")
    pairs = {(r["agent_a"], r["agent_b"]) for r in p_rows}
    agents = ("sac", "tdmpc2", "random", "push")
    assert pairs == {(a, b) for i, a in enumerate(agents) for b in agents[i + 1 :]}, pairs
    curves = rows(report / "learning_curves.csv")
    for agent in ("sac", "tdmpc2"):
        steps = [int(r["env_steps"]) for r in curves if r["agent"] == agent and r["group"] == "all"]
        assert steps == [40, 80], f"{agent} learning-curve steps {steps}, expected [40, 80]"
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in curves), curves[:3]
    assert (report / "learning_curves.png").read_bytes()[:8] == PNG, "learning_curves.png is not a PNG"
    markers = {d: (d / MARKER).read_bytes() for d in stage_dirs(run_dir)}
    table_time = (report / "table.md").stat().st_mtime_ns

    # the command line finds every stage finished and changes nothing
    command = [sys.executable, str(REPO / "scripts" / "pipeline.py"), *PROFILE, f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"pipeline.py failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    cached = [line for line in proc.stdout.splitlines() if line.split()[1:2] == ["cached"]]
    assert len(cached) == len(STAGES), f"{len(cached)} of {len(STAGES)} stages cached:\n{proc.stdout[-2500:]}"
    assert "| Mean |" in proc.stdout, "the final table was not printed"
    changed = [str(d) for d, data in markers.items() if (d / MARKER).read_bytes() != data]
    assert not changed and (report / "table.md").stat().st_mtime_ns == table_time, f"re-run rewrote {changed}"


def test_changed_settings_are_refused_by_name(tmp_path):
    mark_done(tmp_path, "single_task/A1", {"config": {"training": {"total_steps": 80}}}, 1.0)
    assert completed(tmp_path, {"config": {"training": {"total_steps": 80}}})["stage"] == "single_task/A1"
    with pytest.raises(StageChangedError, match=r"changed: config\.training\.total_steps\); delete"):
        completed(tmp_path, {"config": {"training": {"total_steps": 90}}})
    assert completed(tmp_path / "elsewhere", {"a": 1}) is None, "a directory without a marker is unfinished"
    newer = {"config": {"training": {"total_steps": 80, "time_limit_s": None}}}
    assert completed(tmp_path, newer) is not None, "an option added since the stage ran should not redo it"
    with pytest.raises(StageChangedError, match=r"changed: config\.training\.total_steps\)"):
        completed(tmp_path, {"config": {"training": {}}})


def test_pipeline_settings_are_validated_and_patients_can_be_held_out():
    settings = PipelineSettings.from_dict({"held_out_patients": ["P09", "P10"], "evaluate": {"episodes": 50}})
    assert settings.evaluate.episodes == 50 and settings.multi_task.algos == ("sac", "tdmpc2"), settings
    patients = training_patients("all", settings.held_out_patients)
    assert patients == tuple(f"P{i:02d}" for i in range(1, 9)), patients
    with pytest.raises(ValueError, match="leave no training patient"):
        training_patients(["P09"], ("P09",))
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['episdoes'\] in pipeline.collect"):
        PipelineSettings.from_dict({"collect": {"episdoes": 3}})
    with pytest.raises(ValueError, match=r"pipeline.multi_task.algos = \('sac', 'ppo'\) is invalid"):
        PipelineSettings.from_dict({"multi_task": {"algos": ["sac", "ppo"]}})
    with pytest.raises(ValueError, match="pipeline.held_out_patients"):
        PipelineSettings.from_dict({"held_out_patients": ["P11"]})
    with pytest.raises(ValueError, match=r"remove \['algo=tdmpc2'\]"):
        run_pipeline(Path("unused"), ["algo=tdmpc2"])


@pytest.mark.parametrize("experiment", ["pipeline_smoke", "gpu_short", "paper"])
def test_every_pipeline_profile_composes_valid_stage_configs(tmp_path, experiment):
    base = [f"experiment={experiment}", f"run_dir={tmp_path}"]
    settings = PipelineSettings.from_dict(compose_config(base)["pipeline"])
    stages = [(settings.single_task.algo, "A1", settings.single_task)]
    stages += [(algo, "all", settings.multi_task) for algo in settings.multi_task.algos]
    for algo, task, stage in stages:
        extra = stage.overrides if task != "all" else stage.overrides.get(algo, ())
        cfg = compose_config([*base, f"algo={algo}", f"task={task}", *extra])
        cfg["training"]["total_steps"] = stage.total_steps
        if stage.time_limit_s is not None:
            cfg["training"]["time_limit_s"] = stage.time_limit_s
        train_settings = settings_from_config(cfg)
        env_config_from_config(cfg)
        assert train_settings.total_steps == stage.total_steps, (experiment, algo, train_settings)
    if experiment == "paper":
        assert settings.multi_task.total_steps == 10**7 and settings.evaluate.episodes == 250, settings
        assert train_settings.eval_every_steps == 250_000 and train_settings.replay_capacity == 10**7, train_settings
