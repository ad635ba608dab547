"""Train an agent: `python scripts/train.py algo=sac [task=A1|all] [experiment=smoke] [resume=true]`.

Thin Hydra entry point; the loop is `algos.training.train`. Writes checkpoints/, metrics.csv and
tensorboard/ under the Hydra run dir (`hydra.run.dir=...`).
"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from algos.training import train  # noqa: E402


@hydra.main(config_path="../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    result = train(OmegaConf.to_container(cfg, resolve=True))
    counters = result["counters"]
    print(
        f"\ndone: {counters['env_steps']} exploration steps, {counters['updates']} updates, "
        f"best eval success rate {counters['best_eval_success_rate']:.3f}; run dir {result['run_dir']}"
    )


if __name__ == "__main__":
    main()
