"""Deterministic evaluation on fixed episodes (`algos/evaluation.py`)."""

import math

import torch

from algos.evaluation import RandomPolicy, evaluate, flatten_metrics, run_episodes, summarise
from algos.registry import make_agent
from algos.training import make_env
from envs.config import EnvConfig

CONFIG = EnvConfig(tasks=("A3R", "A3L"), patients=("P01",), max_steps=6, max_start_target_path_mm=60.0)


def first_observations(transitions, records):
    lengths = [int(r["episode_steps"]) for r in records]
    starts = torch.tensor([0, *lengths[:-1]]).cumsum(0)
    return transitions["observation"][starts]


def test_same_episodes_for_every_policy_and_per_task_summary():
    agent = make_agent("sac", {"lstm_hidden_size": 8, "head_hidden_sizes": [16]}, obs_dim=30, action_dim=4, num_tasks=5)
    env = make_env(CONFIG, 2, "cpu", seed=0, agent=agent)
    rec_a, tr_a = run_episodes(env, agent.policy(explore=False), 5, seed=7, record_keys=["observation"])
    rec_b, tr_b = run_episodes(env, RandomPolicy(4, seed=3), 5, seed=7, record_keys=["observation"])
    order = [(r["env_id"], r["episode_number"]) for r in rec_a]
    assert order == [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2)], f"episode order {order}"
    assert [r["task_index"] for r in rec_a] == [r["task_index"] for r in rec_b], "tasks differ between policies"
    start_a, start_b = first_observations(tr_a, rec_a), first_observations(tr_b, rec_b)
    assert torch.equal(start_a[:, :26], start_b[:, :26]), "the two policies did not face the same episode starts"
    total = sum(int(r["episode_steps"]) for r in rec_a)
    assert tr_a.shape[0] == total, f"{tr_a.shape[0]} recorded transitions, expected {total}"
    again = evaluate(env, agent.policy(explore=False), 5, seed=7)
    first = summarise(rec_a)
    assert again["all"]["path_ratio"] == first["all"]["path_ratio"], "deterministic evaluation is not repeatable"
    assert set(again) <= {"all", "A3R", "A3L"} and "all" in again, sorted(again)
    sr = again["all"]["success_rate"]
    assert 0.0 <= sr <= 1.0 and again["all"]["episodes"] == 5, again["all"]
    if sr == 0.0:
        assert math.isnan(again["all"]["procedure_time_s"]), "procedure time without a success should be NaN"
    flat = flatten_metrics(again)
    assert "eval/all/success_rate" in flat and "eval/all/peak_tip_force_n" in flat, sorted(flat)


def test_planning_agent_evaluates_repeatably_and_leaves_the_global_rng_alone():
    # TD-MPC2's planner draws its candidate actions from torch's global generator.
    from algos.tdmpc2.agent import TdMpc2Agent
    from tests.algos.test_tdmpc2_agent import make_env as make_tdmpc2_env
    from tests.algos.test_tdmpc2_agent import small_config

    agent = TdMpc2Agent(small_config(), obs_dim=30, action_dim=4, num_tasks=5)
    env = make_tdmpc2_env(agent, 2, max_steps=5)
    torch.manual_seed(11)
    expected_next = torch.rand(3)
    torch.manual_seed(11)
    rec_a, tr_a = run_episodes(env, agent.policy(explore=False), 3, seed=5, record_keys=["action"])
    assert torch.equal(torch.rand(3), expected_next), "evaluation changed the caller's random stream"
    torch.manual_seed(99)  # a different global state before the second evaluation
    rec_b, tr_b = run_episodes(env, agent.policy(explore=False), 3, seed=5, record_keys=["action"])
    assert torch.equal(tr_a["action"], tr_b["action"]), "the planner's actions differ between two evaluations"
    assert [r["episode_path_ratio"] for r in rec_a] == [r["episode_path_ratio"] for r in rec_b]
