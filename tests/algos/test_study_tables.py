"""Result tables, records and report files (`algos/study/{tables,records,report,episodes}.py`) on synthetic records."""

import csv
import io
import math
from dataclasses import asdict

import numpy as np
import pytest

from algos.study.episodes import AgentSource, evaluation_env_config
from algos.study.records import read_records, write_records
from algos.study.report import REPORT_FILES, write_report
from algos.study.stats import paired_tests
from algos.study.tables import format_p, result_table, summary_csv
from envs.config import EnvConfig
from tests.algos.study_synthetic import synthetic_records

SAC = {"A1": 0.9, "A2L": 0.3, "A3R": 0.6}
TDMPC2 = {"A1": 0.95, "A2L": 0.7, "A3R": 0.9}


@pytest.fixture(scope="module")
def records():
    return {
        "sac_multi": synthetic_records(SAC, per_pair=5, seed=1),
        "tdmpc2": synthetic_records(TDMPC2, per_pair=5, seed=2, time_offset_s=3.0),
    }


def markdown_rows(text):
    lines = [line for line in text.splitlines() if line.startswith("|")]
    split = [[cell.strip() for cell in line.strip("|").split("|")] for line in lines]
    return split[0], split[2:]


def test_task_table_layout_and_values_match_the_records(records):
    tests = paired_tests(records["sac_multi"], records["tdmpc2"])
    table = result_table(records, "task", tests, ("sac_multi", "tdmpc2"), ["note one"])
    header, rows = markdown_rows(table.to_markdown())
    assert [row[0] for row in rows] == ["A1", "A2L", "A3R", "Mean"], [row[0] for row in rows]
    assert header[:3] == ["Task", "sac_multi: SR (%)", "sac_multi: PT (s)"], header[:3]
    assert header[11:] == ["p: SR", "p: PT", "p: PR", "p: Mean force", "p: Peak force"], header[11:]
    assert len(header) == 1 + 2 * 5 + 5 and all(len(row) == len(header) for row in rows), [len(r) for r in rows]
    for row_number, task in enumerate(["A1", "A2L", "A3R", None]):
        for agent_number, agent in enumerate(records):
            chosen = [r for r in records[agent] if task is None or r["task"] == task]
            success = np.array([r["episode_success"] for r in chosen])
            times = np.array([r["episode_procedure_time_s"] for r in chosen])[success > 0.5]
            ratio = np.array([r["episode_path_ratio"] for r in chosen])
            cells = rows[row_number][1 + 5 * agent_number : 6 + 5 * agent_number]
            expected_sr = f"{100 * success.mean():.0f} ± {100 * success.std(ddof=1):.0f}"
            expected_pt = f"{times.mean():.1f} ± {times.std(ddof=1):.1f}" if times.size > 1 else None
            expected_pr = f"{100 * ratio.mean():.0f} ± {100 * ratio.std(ddof=1):.0f}"
            assert cells[0] == expected_sr, f"{agent} {task} SR cell {cells[0]!r}, expected {expected_sr!r}"
            assert expected_pt is None or cells[1] == expected_pt, f"{agent} {task} PT {cells[1]!r} vs {expected_pt!r}"
            assert cells[2] == expected_pr, f"{agent} {task} PR cell {cells[2]!r}, expected {expected_pr!r}"
        group = task or "all"
        expected_p = format_p(tests[group]["success_rate"]["p_value"])
        assert rows[row_number][11] == expected_p, f"{group}: p SR {rows[row_number][11]!r} vs {expected_p!r}"
    latex = table.to_latex()
    body = [line for line in latex.splitlines() if line.startswith(("A1", "A2L", "A3R", "Mean"))]
    assert len(body) == 4 and all(line.count(" & ") == 15 for line in body), body
    assert body[2].endswith("\\hline\\hline") and "sac\\_multi" in latex, "LaTeX rules or escaping wrong"
    assert "\\multicolumn{5}{c}{\\textbf{tdmpc2}}" in latex and latex.count("\\begin{tabular}") == 1, latex[:400]


def test_csv_holds_the_unrounded_numbers_and_patients_get_their_own_table(records):
    rows = list(csv.DictReader(io.StringIO(summary_csv(records, "task"))))
    assert [(r["task"], r["agent"]) for r in rows[:4]] == [(t, "sac_multi") for t in ("A1", "A2L", "A3R", "Mean")]
    mean_row = rows[3]
    success = np.array([r["episode_success"] for r in records["sac_multi"]])
    assert math.isclose(float(mean_row["success_rate_pct"]), 100 * success.mean()), mean_row
    assert int(float(mean_row["episodes"])) == len(success) == 30, mean_row
    peaks = [r["episode_peak_tip_force_n"] for r in records["sac_multi"]]
    assert math.isclose(float(mean_row["peak_tip_force_n_max"]), max(peaks)), mean_row
    assert math.isclose(float(mean_row["peak_tip_force_n_mean"]), np.mean(peaks)), mean_row
    by_patient = list(csv.DictReader(io.StringIO(summary_csv(records, "patient"))))
    assert [r["patient"] for r in by_patient[:3]] == ["P01", "P02", "Mean"], [r["patient"] for r in by_patient]


def test_records_round_trip_through_csv_and_json(tmp_path, records):
    write_records(tmp_path, records, {"seed": 3})
    for name in ("episodes.csv", "episodes.json"):
        back, meta = read_records(tmp_path / name)
        assert list(back) == list(records), f"{name}: agents {list(back)}"
        for agent in records:
            for got, want in zip(back[agent], records[agent], strict=True):
                for key, value in want.items():
                    same = got[key] == value or (isinstance(value, float) and math.isclose(got[key], value))
                    assert same, f"{name} {agent} episode {want['episode_index']} {key}: {got[key]!r} vs {value!r}"
    assert read_records(tmp_path / "episodes.json")[1] == {"seed": 3}
    with pytest.raises(ValueError, match="no episode records"):
        read_records(tmp_path / "missing.csv")


def test_report_writes_every_file_and_names_the_held_out_patients(tmp_path, records):
    meta = {"seed": 3, "held_out": ["P09", "P10"], "env_config": {"patients": ["P09", "P10"], "tasks": list(SAC)}}
    paths = write_report(tmp_path, records, meta, compare=["tdmpc2", "sac_multi"])
    assert sorted(paths) == sorted(REPORT_FILES), sorted(paths)
    for name in REPORT_FILES:
        assert (tmp_path / name).stat().st_size > 0, f"{name} is empty"
    for png in ("success_rate_per_task.png", "procedure_time_distribution.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{png} is not a PNG"
    text = (tmp_path / "table.md").read_text()
    assert "Held-out patients (not seen in training): P09, P10." in text, text[:600]
    assert "tdmpc2 vs sac_multi" in text, "the compared pair is not named"
    p_rows = list(csv.DictReader(io.StringIO((tmp_path / "p_values.csv").read_text())))
    assert {(r["agent_a"], r["agent_b"]) for r in p_rows} == {("tdmpc2", "sac_multi")}, p_rows[:2]
    assert {r["grouping"] for r in p_rows} == {"task", "patient"}, {r["grouping"] for r in p_rows}
    with pytest.raises(ValueError, match="compare = \\['sac_multi', 'ppo'\\] is invalid"):
        write_report(tmp_path / "bad", records, meta, compare=["sac_multi", "ppo"])


def fake_source(name, patients, tasks=("A1", "A3R")):
    env = asdict(EnvConfig(patients=tuple(patients), tasks=tuple(tasks), max_steps=17))
    return AgentSource(name, checkpoint=f"{name}.pt", payload={"algo": "sac", "env_config": env})


def test_evaluation_env_config_fixes_the_episodes_and_guards_held_out_patients():
    training = [f"P{i:02d}" for i in range(1, 9)]
    config = evaluation_env_config([fake_source("a", training)], held_out=["P09", "P10"])
    assert config.patients == ("P09", "P10") and config.tasks == ("A1", "A3R"), (config.patients, config.tasks)
    assert config.episode_schedule == "balanced" and config.augment is False and config.max_steps == 17, config
    every = evaluation_env_config([fake_source("a", training)], tasks="all", patients="trained")
    assert len(every.tasks) == 5 and every.patients == tuple(training), (every.tasks, every.patients)
    with pytest.raises(ValueError, match=r"agent 'b' trained on held-out patient\(s\) \['P09'\]"):
        evaluation_env_config([fake_source("a", training), fake_source("b", ["P09"])], held_out=["P09", "P10"])
    with pytest.raises(ValueError, match="not both"):
        evaluation_env_config([fake_source("a", training)], patients=["P01"], held_out=["P09"])
    with pytest.raises(ValueError, match="fixed by the evaluation"):
        evaluation_env_config([fake_source("a", training)], options={"augment": True})
    with pytest.raises(ValueError, match="unknown task 'A9'; valid tasks are A1, A2L"):
        evaluation_env_config([fake_source("a", training)], tasks=["A9"])
