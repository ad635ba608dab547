"""Paired t-tests on matched episodes (`algos/study/stats.py`) against hand and scipy computations."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from algos.study.stats import match_episodes, paired_t_test, paired_tests
from tests.algos.study_synthetic import synthetic_records

SAC = {"A1": 0.9, "A2L": 0.3, "A2R": 0.2, "A3L": 0.4, "A3R": 0.6}
TDMPC2 = {"A1": 0.95, "A2L": 0.6, "A2R": 0.7, "A3L": 0.6, "A3R": 0.9}


def hand_paired_p(a, b):
    """Two-tailed p of the paired t statistic mean(d) / (sd(d) / sqrt(n)), n - 1 degrees of freedom."""
    d = np.asarray(a, float) - np.asarray(b, float)
    t = d.mean() / (d.std(ddof=1) / math.sqrt(d.size))
    return 2.0 * scipy_stats.t.sf(abs(t), d.size - 1), t


def test_paired_t_test_matches_the_hand_formula():
    a = [0.1, 0.5, 0.9, 0.4, 0.7, 0.3]
    b = [0.2, 0.2, 0.6, 0.5, 0.1, 0.0]
    result = paired_t_test(a, b)
    p, t = hand_paired_p(a, b)
    assert result["pairs"] == 6 and math.isclose(result["mean_difference"], np.mean(np.subtract(a, b))), result
    assert math.isclose(result["t_statistic"], t, rel_tol=1e-12), f"t {result['t_statistic']} vs hand {t}"
    assert math.isclose(result["p_value"], p, rel_tol=1e-9), f"p {result['p_value']} vs hand {p}"


def test_undefined_tests_are_nan():
    assert math.isnan(paired_t_test([1.0], [0.0])["p_value"]), "one pair should give no p-value"
    assert math.isnan(paired_t_test([1.0, 0.0, 1.0], [1.0, 0.0, 1.0])["p_value"]), "identical samples: NaN"
    with pytest.raises(ValueError, match="differ in length"):
        paired_t_test([1.0, 2.0], [1.0])


def test_per_task_and_overall_p_values_equal_scipy_on_the_matched_episodes():
    a = synthetic_records(SAC, per_pair=6, seed=1)
    b = synthetic_records(TDMPC2, per_pair=6, seed=2, time_offset_s=2.0)
    tests = paired_tests(a, b, by="task")
    assert list(tests) == ["all", "A1", "A2L", "A2R", "A3L", "A3R"], list(tests)
    for group, results in tests.items():
        members = [i for i, r in enumerate(a) if group == "all" or r["task"] == group]
        for metric, key in (("success_rate", "episode_success"), ("path_ratio", "episode_path_ratio")):
            x, y = [a[i][key] for i in members], [b[i][key] for i in members]
            expected = scipy_stats.ttest_rel(x, y).pvalue
            got = results[metric]["p_value"]
            assert (math.isnan(got) and math.isnan(expected)) or math.isclose(got, expected, rel_tol=1e-12), (
                f"{group} {metric}: p {got}, scipy {expected}"
            )
        solved = [i for i in members if a[i]["episode_success"] and b[i]["episode_success"]]
        result = results["procedure_time_s"]
        assert result["pairs"] == len(solved), f"{group}: {result['pairs']} time pairs, expected {len(solved)}"
        if len(solved) >= 2:
            x = [a[i]["episode_procedure_time_s"] for i in solved]
            y = [b[i]["episode_procedure_time_s"] for i in solved]
            expected = scipy_stats.ttest_rel(x, y).pvalue
            got = result["p_value"]
            assert math.isclose(got, expected, rel_tol=1e-12), f"{group} PT: p {got}, scipy {expected}"
    overall = tests["all"]["procedure_time_s"]
    assert overall["p_value"] < 0.001 and overall["mean_difference"] < 0, f"a 2 s slower agent not detected: {overall}"
    by_patient = paired_tests(a, b, by="patient")
    assert list(by_patient) == ["all", "P01", "P02"], list(by_patient)


def test_mismatched_episodes_are_refused():
    a = synthetic_records(SAC, per_pair=2, seed=1)
    b = synthetic_records(TDMPC2, per_pair=2, seed=2)
    assert len(match_episodes(a, b)) == len(a)
    with pytest.raises(ValueError, match="different episodes"):
        match_episodes(a, b[:-1])
    moved = [dict(r) for r in b]
    moved[3]["start_tip_x_mm"] += 1.0
    with pytest.raises(ValueError, match="episode 3 started 1 mm apart"):
        paired_tests(a, moved)
    swapped = [dict(r) for r in b]
    swapped[0]["patient"] = "P07"
    with pytest.raises(ValueError, match="episode 0 is A1/P01 for one agent and A1/P07"):
        match_episodes(a, swapped)
