"""End to end: a tiny `experiment=smoke` checkpoint and random actions through `scripts/evaluate.py`."""

import csv
import json
import subprocess
import sys
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import pytest

from algos.registry import checkpoint_task_names
from algos.study.episodes import AgentSource
from algos.study.records import START_COLUMNS
from algos.study.report import REPORT_FILES, run_evaluation
from algos.training import compose_config, train
from envs.config import EnvConfig

REPO = Path(__file__).resolve().parents[2]


def test_an_agent_sees_its_own_task_indices_and_untrained_tasks_are_refused_by_name():
    trained = EnvConfig(tasks=("A1", "A3R"), patients=("P01",))
    source = AgentSource("sac", Path("best.pt"), {"algo": "sac", "env_config": asdict(trained)})
    only_a3r = source.env_config(EnvConfig(tasks=("A3R",), patients=("P01",)))
    assert [t.index for t in only_a3r.task_list] == [1] and only_a3r.task_names == ("A1", "A3R")
    with pytest.raises(ValueError, match=r"task\(s\) \['A2L'\] are not in task_space \['A1', 'A3R'\]"):
        source.env_config(EnvConfig(tasks=("A2L", "A3R"), patients=("P01",)))
    old_payload = {"algo": "sac", "env_config": {"tasks": ["A3R"], "patients": ["P01"]}}
    legacy = AgentSource("sac", Path("old.pt"), old_payload)
    # the task names come from the stored config alone: a patient file moved since training does not matter
    moved = {"algo": "sac", "env_config": {**asdict(trained), "patients": ["gone/p1.json"]}}
    assert checkpoint_task_names(moved) == ("A1", "A3R")
    with pytest.raises(ValueError, match=r"task_space \['A1', 'A1'\] is invalid; must be distinct task names"):
        EnvConfig(tasks=("A1",), task_space=("A1", "A1"))
    # a checkpoint from before per-run task indices used the five shipped tasks' indices
    assert legacy.env_config(EnvConfig(tasks=("A3R",), patients=("P01",))).task_list[0].index == 4


def test_evaluate_script_runs_a_checkpoint_random_and_the_push_on_identical_episodes(tmp_path):
    run_dir = tmp_path / "run"
    overrides = ["algo=sac", "experiment=smoke", f"run_dir={run_dir}", "training.total_steps=40"]
    overrides += ["training.steps_per_collect=10", "task=[A3L,A3R]"]
    overrides += ["training.eval_episodes=2", "logger.tensorboard=false", "logger.console=false"]
    train(compose_config(overrides))
    checkpoint = run_dir / "checkpoints" / "best.pt"
    out = tmp_path / "eval"
    command = [sys.executable, str(REPO / "scripts" / "evaluate.py"), f"agents=[{checkpoint},random,push]"]
    command += ["episodes=6", "num_envs=4", "tasks=[A3L,A3R]", f"out={out}"]
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, f"evaluate.py failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    assert "| A3L |" in proc.stdout and "| Mean |" in proc.stdout, f"no table printed:\n{proc.stdout[-2000:]}"
    for name in REPORT_FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, f"{name} missing or empty"

    with open(out / "episodes.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    by_agent = {agent: [r for r in rows if r["agent"] == agent] for agent in ("sac", "random", "push")}
    assert [len(v) for v in by_agent.values()] == [6, 6, 6], {k: len(v) for k, v in by_agent.items()}
    identity = ["episode_index", "task", "patient", *START_COLUMNS]
    sac = [[r[k] for k in identity] for r in by_agent["sac"]]
    rand = [[r[k] for k in identity] for r in by_agent["random"]]
    assert sac == rand, f"the agents faced different episodes:\n{sac}\n{rand}"
    assert sac == [[r[k] for k in identity] for r in by_agent["push"]], "the push faced other episodes"
    assert {r["episode_outcome"] for r in rows} <= {str(float(c)) for c in range(6)}, "outcome codes missing"
    assert Counter(r["task"] for r in by_agent["sac"]) == {"A3L": 3, "A3R": 3}, "episodes not balanced over tasks"
    assert len({r["initial_path_length_mm"] for r in by_agent["sac"]}) == 6, "episodes repeat a start"

    report = json.loads((out / "report.json").read_text())
    assert report["compared"] == ["sac", "random"], report["compared"]
    agents = {a["name"]: a for a in report["meta"]["agents"]}
    assert agents["sac"]["trained_env_steps"] == 40 and agents["random"]["checkpoint"] is None, agents
    push = report["meta"]["push"]  # chosen on training episodes, each candidate's success recorded
    assert len(push["candidates"]) == 8 and push["name"] in push["candidates"], push
    assert push["candidates"][push["name"]] == max(push["candidates"].values()), push
    assert f"push: the constant action {push['name']}" in (out / "table.md").read_text()
    with open(out / "p_values.csv", newline="") as handle:
        p_rows = list(csv.DictReader(handle))
    overall = [r for r in p_rows if r["grouping"] == "task" and r["group"] == "Mean" and r["metric"] == "path_ratio"]
    overall = [r for r in overall if (r["agent_a"], r["agent_b"]) == ("sac", "random")]
    assert len(overall) == 1 and float(overall[0]["pairs"]) == 6, overall

    again = run_evaluation(tmp_path / "retab", records=out / "episodes.json")
    assert (tmp_path / "retab" / "table.csv").read_text() == (out / "table.csv").read_text(), "re-tabulation differs"
    assert again["meta"]["retabulated_from"].endswith("episodes.json"), again["meta"]

    # generalisation: the agent (trained on P01 only) on a held-out patient
    held = run_evaluation(tmp_path / "held", [str(checkpoint)], episodes=2, num_envs=2, held_out=["P02"])
    patients = {r["patient"] for records in held["records"].values() for r in records}
    assert patients == {"P02"}, f"held-out evaluation ran on {patients}"
    note = "Held-out patients (not seen in training): P02."
    assert note in (tmp_path / "held" / "table.md").read_text(), "the table does not name the held-out patient"
