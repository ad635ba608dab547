"""Benchmark our TD-MPC2 against torchrl 0.15's port at the same model size (5M) on this machine.

Measures planning latency vs. number of environments (one planner call for all E), update steps/s
on [256, T] batches, and end-to-end training env steps/s (plan + step a dummy env + 1 update per
env step, UTD 1). Prints a table; `--json PATH` writes the numbers. Speed is never asserted in tests.
Usage: python scripts/bench_tdmpc2.py --num-envs 1 4 16 64 256 --json bench_tdmpc2.json
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict import TensorDict

from algos.tdmpc2.agent import TdMpc2Agent
from algos.tdmpc2.config import TdMpc2Config
from envs.io_utils import atomic_write_text

OBS_DIM, ACTION_DIM, NUM_TASKS = 30, 4, 5


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (and compilation)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def ours(cfg: TdMpc2Config, device: str):
    agent = TdMpc2Agent(cfg, OBS_DIM, ACTION_DIM, NUM_TASKS, device)
    policy = agent.policy(explore=True)

    def plan(num_envs):
        td = TensorDict(
            {
                "observation": torch.randn(num_envs, OBS_DIM, device=device),
                "task_index": torch.randint(0, NUM_TASKS, (num_envs,), device=device),
                "is_init": torch.zeros(num_envs, 1, dtype=torch.bool, device=device),
            },
            [num_envs],
        )
        return lambda: policy(td)

    batch_rows = cfg.sequence_length
    batch = TensorDict(
        {
            "observation": torch.randn(256, batch_rows, OBS_DIM),
            "action": torch.rand(256, batch_rows, ACTION_DIM) * 2 - 1,
            "task_index": torch.randint(0, NUM_TASKS, (256, batch_rows)),
            "is_init": torch.zeros(256, batch_rows, 1, dtype=torch.bool),
            "next": {
                "observation": torch.randn(256, batch_rows, OBS_DIM),
                "reward": torch.randn(256, batch_rows, 1) * 0.01,
                "terminated": torch.zeros(256, batch_rows, 1, dtype=torch.bool),
                "done": torch.zeros(256, batch_rows, 1, dtype=torch.bool),
            },
        },
        [256, batch_rows],
    ).to(device)
    return plan, lambda: agent.update(batch)


def torchrl_port(cfg: TdMpc2Config, device: str):
    from torchrl.modules import TdMpc2Planner
    from torchrl.objectives import TdMpc2Loss
    from torchrl.trainers.algorithms.configs.modules import (
        _make_tdmpc2_policy_prior,
        _make_tdmpc2_q_ensemble,
        _make_tdmpc2_world_model,
    )

    world = _make_tdmpc2_world_model(
        observation_dim=OBS_DIM,
        action_dim=ACTION_DIM,
        latent_dim=cfg.latent_dim,
        encoder_dim=cfg.enc_dim,
        encoder_depth=cfg.enc_layers - 1,
        mlp_dim=cfg.mlp_dim,
        device=device,
    )
    prior = _make_tdmpc2_policy_prior(
        latent_dim=cfg.latent_dim, action_dim=ACTION_DIM, mlp_dim=cfg.mlp_dim, device=device
    )
    q_ens = _make_tdmpc2_q_ensemble(
        latent_dim=cfg.latent_dim, action_dim=ACTION_DIM, mlp_dim=cfg.mlp_dim, num_q=cfg.num_q, device=device
    )
    planner = TdMpc2Planner(
        world,
        prior,
        q_ens,
        horizon=cfg.horizon,
        num_samples=cfg.num_samples,
        num_elites=cfg.num_elites,
        num_pi_trajs=cfg.num_pi_trajs,
        iterations=cfg.iterations,
    )
    loss = TdMpc2Loss(world, prior, q_ens, horizon=cfg.horizon)
    model_params = [*world.parameters(), *q_ens.q_params.values(True, True)]
    optim_model = torch.optim.Adam(model_params, lr=cfg.lr)
    optim_pi = torch.optim.Adam(prior.parameters(), lr=cfg.lr, eps=1e-5)

    def plan(num_envs):
        td = TensorDict(
            {
                "observation": torch.randn(num_envs, OBS_DIM, device=device),
                "is_init": torch.zeros(num_envs, 1, dtype=torch.bool, device=device),
            },
            [num_envs],
        )
        return lambda: planner(td)

    h = cfg.horizon
    batch = TensorDict(
        {
            "observation": torch.randn(256, h, OBS_DIM),
            "action": torch.rand(256, h, ACTION_DIM) * 2 - 1,
            "next": {
                "observation": torch.randn(256, h, OBS_DIM),
                "reward": torch.randn(256, h, 1) * 0.01,
                "terminated": torch.zeros(256, h, 1, dtype=torch.bool),
            },
        },
        [256, h],
    ).to(device)

    def update():
        model_loss, meta = loss.model_loss(batch)
        optim_model.zero_grad()
        model_loss.backward()
        torch.nn.utils.clip_grad_norm_(model_params, 20.0)
        optim_model.step()
        actor_loss, _ = loss.actor_loss_from_latents(meta["actor_latents"])
        optim_pi.zero_grad()
        actor_loss.backward()
        optim_pi.step()
        q_ens.soft_update_target(0.01)

    return plan, update


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--model-size", default="5M")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compile", action="store_true", help="torch.compile our planner")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    cfg = TdMpc2Config(model_size=args.model_size, compile=args.compile)
    results = {
        "device": args.device,
        "model_size": args.model_size,
        "planning_s": {},
        "updates_per_s": {},
        "train_env_steps_per_s": {},
    }
    for name, build in (("ours", ours), ("torchrl", torchrl_port)):
        plan, update = build(cfg, args.device)
        results["planning_s"][name] = {}
        for num_envs in args.num_envs:
            results["planning_s"][name][num_envs] = timed(plan(num_envs), args.repeats)
        update_s = timed(update, args.repeats)
        results["updates_per_s"][name] = 1.0 / update_s
        results["train_env_steps_per_s"][name] = {
            e: e / (results["planning_s"][name][e] + e * update_s)
            for e in args.num_envs  # UTD 1, env cost excluded
        }
    plan_s, steps_s, ups = results["planning_s"], results["train_env_steps_per_s"], results["updates_per_s"]
    header = ("E", "ours plan s", "torchrl plan s", "ours steps/s", "torchrl steps/s")
    print(" | ".join(f"{h:>15}" for h in header))
    for e in args.num_envs:
        row = (plan_s["ours"][e], plan_s["torchrl"][e], steps_s["ours"][e], steps_s["torchrl"][e])
        print(f"{e:>15} | " + " | ".join(f"{v:>15.4f}" for v in row))
    print(f"updates/s (batch 256): ours {ups['ours']:.2f}, torchrl {ups['torchrl']:.2f}")
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
