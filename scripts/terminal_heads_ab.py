"""A/B of TD-MPC2's reward and termination heads on rare successes (BENCHMARKS.md, "Where the
success signal was lost").

    python scripts/terminal_heads_ab.py --seeds 1 2 --updates 1500
    python scripts/terminal_heads_ab.py --variants "{}" '{"spread_episode_ends": true, "ground_heads": true}'

The data and readout are `tests/algos/test_tdmpc2_sparse_success.py`'s: real episodes of A3R in P01
from 40 mm under a noisy push (about 4% terminal successes), a small TD-MPC2 trained on them, its
heads read along held-out episodes as the planner reads them. First it prints how separable the
success is without a world model: the wire tip's image-plane distance to the target, and a plain
MLP on (observation, action). Then one row per variant (`TdMpc2Config` overrides, JSON) and seed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.algos.test_tdmpc2_sparse_success import auroc, episodes, trained_heads  # noqa: E402

DEFAULT_VARIANTS = [
    "{}",
    '{"balance_terminals": true}',
    '{"spread_episode_ends": true}',
    '{"ground_heads": true}',
    '{"spread_episode_ends": true, "ground_heads": true}',
    '{"balance_terminals": true, "ground_heads": true}',
    '{"balance_terminals": true, "spread_episode_ends": true, "ground_heads": true}',
]


def separability(train_steps, test_steps, iterations: int = 6000) -> dict[str, float]:
    """AUROC of the success from the tip-target distance, and of an MLP on (observation, action)."""
    test_obs = test_steps["observation"].float()
    terminal = test_steps["next", "terminated"].reshape(-1).numpy() > 0.5
    distance = -torch.linalg.norm(test_obs[:, 6:8] - test_obs[:, 24:26], dim=1).numpy()  # wire tip - target
    inputs = torch.cat([train_steps["observation"].float(), train_steps["action"].float()], 1)
    labels = train_steps["next", "terminated"].reshape(-1).float()
    torch.manual_seed(0)
    width = 128
    net = torch.nn.Sequential(
        torch.nn.Linear(inputs.shape[1], width), torch.nn.Mish(), torch.nn.Linear(width, width), torch.nn.Mish(),
        torch.nn.Linear(width, 1),
    )  # fmt: skip
    optimiser = torch.optim.Adam(net.parameters(), 1e-3)
    pos_weight = (1 - labels.mean()) / labels.mean()
    for _ in range(iterations):
        batch = torch.randint(0, len(inputs), (256,))
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            net(inputs[batch]).squeeze(-1), labels[batch], pos_weight=pos_weight
        )
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        score = net(torch.cat([test_obs, test_steps["action"].float()], 1)).squeeze(-1).numpy()
    return {
        "tip_target_distance_auroc": auroc(distance[terminal], distance[~terminal]),
        "mlp_obs_action_auroc": auroc(score[terminal], score[~terminal]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, help="TdMpc2Config overrides, JSON")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--updates", type=int, default=1500)
    parser.add_argument("--width", type=int, default=32)
    parser.add_argument("--skip-separability", action="store_true")
    args = parser.parse_args(argv)
    try:
        variants = [json.loads(v) for v in args.variants]
    except json.JSONDecodeError as err:
        parser.error(f"--variants: {err}; each must be a JSON object such as '{{\"ground_heads\": true}}'")
    if args.updates < 1 or args.width < 8:
        parser.error(f"--updates {args.updates} must be >= 1 and --width {args.width} >= 8")
    torch.set_num_threads(1)
    data = (episodes(160, 11), episodes(64, 12))
    if not args.skip_separability:
        print(json.dumps({k: round(v, 3) for k, v in separability(data[0][1], data[1][1]).items()}), flush=True)
    for variant in variants:
        for seed in args.seeds:
            start = time.monotonic()
            heads = trained_heads(data, width=args.width, updates=args.updates, seed=seed, **variant)
            row = {**variant, "seed": seed, **{k: round(v, 3) for k, v in heads.items()}}
            print(json.dumps({**row, "seconds": round(time.monotonic() - start)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
