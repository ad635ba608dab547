"""Paired comparison of two agents on the same evaluation episodes.

The paper (Robertshaw et al. 2025, "Training and evaluation") compares SAC and TD-MPC2 with
two-tailed paired Student's t-tests at a significance threshold of p = 0.05. Pairing needs the two
agents to have faced the same episodes; `match_episodes` checks that they did (same index, task,
patient, initial path length and start tip), so a test is never run on mismatched data. Procedure
time exists only for successful episodes, so it is paired over the episodes both agents solved.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.stats import ttest_rel

from algos.evaluation import group_records
from algos.study.records import START_COLUMNS

SIGNIFICANCE = 0.05

#: Tested metric -> (episode record key, pair only the episodes both agents solved).
TESTED_METRICS: dict[str, tuple[str, bool]] = {
    "success_rate": ("episode_success", False),
    "procedure_time_s": ("episode_procedure_time_s", True),
    "path_ratio": ("episode_path_ratio", False),
    "mean_tip_force_n": ("episode_mean_tip_force_n", False),
    "peak_tip_force_n": ("episode_peak_tip_force_n", False),
}

#: Largest difference, mm, in initial path length or start tip allowed between "the same" episode.
START_TOLERANCE_MM = 1e-2


def match_episodes(records_a: list[dict], records_b: list[dict]) -> list[tuple[dict, dict]]:
    """The (a, b) record pairs of each episode, by "episode_index"; ValueError if they differ."""
    by_index_a = {r["episode_index"]: r for r in records_a}
    by_index_b = {r["episode_index"]: r for r in records_b}
    if by_index_a.keys() != by_index_b.keys():
        only_a = sorted(set(by_index_a) - set(by_index_b))[:5]
        only_b = sorted(set(by_index_b) - set(by_index_a))[:5]
        raise ValueError(
            f"the agents ran different episodes ({len(by_index_a)} vs {len(by_index_b)}; "
            f"only in the first: {only_a}, only in the second: {only_b}); evaluate both with the same "
            "episodes, seed and environment options"
        )
    pairs = []
    for index in sorted(by_index_a):
        a, b = by_index_a[index], by_index_b[index]
        if (a["task"], a["patient"]) != (b["task"], b["patient"]):
            raise ValueError(
                f"episode {index} is {a['task']}/{a['patient']} for one agent and {b['task']}/{b['patient']} "
                "for the other: not the same episodes"
            )
        gap = max(abs(a[key] - b[key]) for key in START_COLUMNS)
        if not gap <= START_TOLERANCE_MM:
            raise ValueError(
                f"episode {index} started {gap:.4g} mm apart for the two agents (tolerance {START_TOLERANCE_MM} mm): "
                "not the same episodes (different seed or environment options?)"
            )
        pairs.append((a, b))
    return pairs


def paired_t_test(values_a, values_b) -> dict[str, float]:
    """Two-tailed paired Student's t-test (scipy.stats.ttest_rel) of a - b.

    p is NaN when it is undefined: fewer than two pairs, or every pair differs by the same amount
    (zero variance; scipy's own result for identical samples).
    """
    a, b = np.asarray(values_a, dtype=np.float64), np.asarray(values_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired samples differ in length: {a.shape} vs {b.shape}")
    out = {"pairs": float(a.size), "mean_difference": float((a - b).mean()) if a.size else math.nan}
    if a.size < 2:
        return {**out, "t_statistic": math.nan, "p_value": math.nan}
    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # zero-variance differences: scipy returns NaN
        result = ttest_rel(a, b, alternative="two-sided")
    return {**out, "t_statistic": float(result.statistic), "p_value": float(result.pvalue)}


def paired_tests(records_a: list[dict], records_b: list[dict], by: str = "task") -> dict[str, dict[str, dict]]:
    """{group: {metric: paired_t_test result}} for "all" and each task (or patient) of the episodes."""
    pairs = match_episodes(records_a, records_b)
    groups = group_records([a for a, _ in pairs], by)
    partner = {a["episode_index"]: b for a, b in pairs}
    out: dict[str, dict[str, dict]] = {}
    for group, members in groups.items():
        matched = [(a, partner[a["episode_index"]]) for a in members]
        solved = [(a, b) for a, b in matched if a["episode_success"] > 0.5 and b["episode_success"] > 0.5]
        out[group] = {}
        for metric, (key, solved_only) in TESTED_METRICS.items():
            chosen = solved if solved_only else matched
            out[group][metric] = paired_t_test([a[key] for a, _ in chosen], [b[key] for _, b in chosen])
    return out
