"""Record a trained agent's trajectories as a dataset.

    python scripts/collect.py checkpoint=RUN/checkpoints/best.pt episodes=250 out=DATA
    python scripts/collect.py checkpoint=... demonstrator=oracle out=DATA   # privileged demonstrations


Thin Hydra entry point (configs/collect.yaml); the work is `algos.collection.collect_dataset`.
Load the result with `algos.replay.load_trajectory_dataset`, or train with `replay.seed_from=[DATA]`.
"""

import hydra
from omegaconf import DictConfig

from algos.collection import collect_dataset


@hydra.main(config_path="../configs", config_name="collect", version_base="1.3")
def main(cfg: DictConfig) -> None:
    result = collect_dataset(
        cfg.checkpoint,
        cfg.out,
        int(cfg.episodes),
        num_envs=int(cfg.num_envs),
        seed=int(cfg.seed),
        explore=bool(cfg.explore),
        device=str(cfg.device),
        demonstrator=str(cfg.demonstrator),
    )
    overall = result["summary"]["all"]
    print(
        f"wrote {result['transitions']} transitions of {int(overall['episodes'])} episodes"
        f" to {result['out']} "
        f"(success rate {overall['success_rate']:.3f}, path ratio {overall['path_ratio']:.3f})"
    )


if __name__ == "__main__":
    main()
