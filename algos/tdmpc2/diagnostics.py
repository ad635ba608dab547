"""How well a trained TD-MPC2 world model predicts real episodes: the checks for "why does it lose".

On recorded episodes (`algos.evaluation.run_episodes` with transitions), the agent's own model is
run as the loss and the planner use it, and each prediction is set against what happened:

- reward: the reward head at (z_t, a_t) against the observed reward (mean absolute error, and at
  the steps that reached the target, where the +1 is);
- consistency: the dynamics' next latent against the encoding of the next observation (the
  consistency loss's squared error, per latent unit), one step and `horizon` steps open loop;
- termination: the termination head at the predicted next latent against the observed
  termination (binary cross-entropy, its mean probability at real terminations and elsewhere);
- value: Q(z_t, a_t) (mean of two heads) against the discounted return that followed, exact on
  episodes that terminated and a lower bound on truncated ones (their tail is cut), with the
  mean error and the correlation.

Latents z_t come from the LSTM run from each episode's first observation (zero state) and the
encoder, with the episode's task embedding; all tensors are on the CPU.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import torch
from tensordict import TensorDictBase

from algos.evaluation import task_order


def split_episodes(records: list[dict], transitions: TensorDictBase) -> list[tuple[dict, TensorDictBase]]:
    """(record, transitions [T]) per episode, from `run_episodes`' records and flat transitions."""
    lengths = [int(round(r["episode_steps"])) for r in records]
    if sum(lengths) != transitions.shape[0]:
        raise ValueError(f"{sum(lengths)} steps in the records but {transitions.shape[0]} transitions")
    out, start = [], 0
    for record, length in zip(records, lengths, strict=True):
        out.append((record, transitions[start : start + length]))
        start += length
    return out


@torch.no_grad()
def episode_predictions(agent, steps: TensorDictBase) -> dict[str, np.ndarray]:
    """Per-step predictions and observations [T] of one episode (see the module docstring)."""
    model, cfg = agent.model, agent.cfg
    model.eval()
    obs, next_obs = steps["observation"].float(), steps["next", "observation"].float()
    action = steps["action"].float()
    num_steps = obs.shape[0]
    task = steps["task_index"].reshape(-1)[:1].long().expand(num_steps)
    task_vec = model.task_vector(task)
    state = model.initial_state(1, obs.device)
    hiddens, next_hiddens = [], []
    for t in range(num_steps):
        state = model.embed_step(obs[t : t + 1], state)
        hiddens.append(state[0])
        next_hiddens.append(model.embedder(next_obs[t : t + 1], state)[0])
    z = model.encode(torch.cat(hiddens), task_vec)
    z_next = model.encode(torch.cat(next_hiddens), task_vec)
    predicted_next = model.next(z, action, task_vec)
    rollout = z
    for k in range(min(cfg.horizon, num_steps)):  # open loop from every start t: after k+1 steps, z_next[t + k]
        rollout = model.next(rollout[: num_steps - k], action[k:], None if task_vec is None else task_vec[k:])
    terminal = model.predict_termination(predicted_next, task_vec)
    discount = float(agent.loss_module.discounts[task[0]])
    reward = steps["next", "reward"].float().reshape(-1)
    returns = torch.zeros(num_steps)
    running = 0.0
    for t in reversed(range(num_steps)):
        running = float(reward[t]) + discount * running
        returns[t] = running
    return {
        "reward": reward.numpy(),
        "predicted_reward": model.predict_reward(z, action, task_vec).reshape(-1).numpy(),
        "consistency": (predicted_next - z_next).pow(2).mean(-1).numpy(),
        # episodes shorter than the horizon have no open-loop prediction of that length
        "consistency_horizon": (
            (rollout - z_next[cfg.horizon - 1 :]).pow(2).mean(-1).numpy() if num_steps >= cfg.horizon else np.zeros(0)
        ),
        "terminated": steps["next", "terminated"].float().reshape(-1).numpy(),
        "termination_probability": (
            np.full(num_steps, math.nan) if terminal is None else terminal.reshape(-1).numpy()
        ),
        "q": model.q_value(z, action, task_vec, reduction="avg").reshape(-1).numpy(),
        "return": returns.numpy(),
    }


def _bce(probability: np.ndarray, label: np.ndarray) -> float:
    p = np.clip(probability, 1e-6, 1 - 1e-6)
    return float(-(label * np.log(p) + (1 - label) * np.log(1 - p)).mean())


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else math.nan


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 2 or a.std() == 0 or b.std() == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def summarise_predictions(per_episode: list[tuple[dict, dict[str, np.ndarray]]]) -> dict[str, dict[str, float]]:
    """{"all": metrics, task: metrics, ...} over the episodes' steps."""
    groups: dict[str, list] = defaultdict(list)
    for record, predictions in per_episode:
        groups["all"].append((record, predictions))
        groups[record["task"]].append((record, predictions))
    out = {}
    for group in ["all", *task_order(t for t in groups if t != "all")]:
        members = groups[group]
        cat = {key: np.concatenate([p[key] for _, p in members]) for key in members[0][1]}
        exact = [p for r, p in members if r["episode_success"] > 0.5 or p["terminated"][-1] > 0.5]
        q_exact = np.concatenate([p["q"] for p in exact]) if exact else np.zeros(0)
        g_exact = np.concatenate([p["return"] for p in exact]) if exact else np.zeros(0)
        terminal = cat["terminated"] > 0.5
        reward_error = np.abs(cat["predicted_reward"] - cat["reward"])
        termination = cat["termination_probability"]
        out[group] = {
            "episodes": float(len(members)),
            "steps": float(cat["reward"].size),
            "reward_mae": _mean(reward_error),
            "reward_mae_at_termination": _mean(reward_error[terminal]),
            "consistency_1_step": _mean(cat["consistency"]),
            "consistency_horizon": _mean(cat["consistency_horizon"]),
            "termination_bce": _bce(termination, cat["terminated"]) if np.isfinite(termination).all() else math.nan,
            "termination_p_at_terminations": _mean(termination[terminal]),
            "termination_p_elsewhere": _mean(termination[~terminal]),
            "q_mean": _mean(cat["q"]),
            "return_mean": _mean(cat["return"]),
            "q_minus_return_terminated": _mean(q_exact - g_exact),
            "q_return_correlation_terminated": _correlation(q_exact, g_exact),
            "q_minus_return_all": _mean(cat["q"] - cat["return"]),
        }
    return out


def world_model_diagnostics(agent, records: list[dict], transitions: TensorDictBase) -> dict[str, dict[str, float]]:
    """The module docstring's checks for `run_episodes`' records and transitions."""
    was_training = agent.model.training
    try:
        per_episode = [(r, episode_predictions(agent, steps)) for r, steps in split_episodes(records, transitions)]
    finally:
        agent.model.train(was_training)
    return summarise_predictions(per_episode)
