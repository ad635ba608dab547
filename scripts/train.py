"""Train an agent: `python scripts/train.py algo=sac [task=A1|all] [experiment=smoke] [resume=true]`.

Thin Hydra entry point; the loop is `algos.training.train`. Writes checkpoints/, metrics.csv and
tensorboard/ under the Hydra run dir (`hydra.run.dir=...`). With `-m` it runs a sweep (one job per
combination, under `hydra.sweep.dir`; README "Sweeps"); the returned best evaluation success rate
is the objective of the Optuna sweeper (configs/hydra/sweeper/).

Data-parallel (README "Data-parallel training"): `torchrun --nproc_per_node=N scripts/train.py ...`,
or `python scripts/train.py distributed.nproc_per_node=N ...`, which starts the N ranks itself.
"""

import hydra
from omegaconf import DictConfig, OmegaConf

from algos.config_schema import register_schemas
from algos.distributed.launching import launch
from algos.training import train

register_schemas()  # configs/ pull the settings dataclasses' defaults from these (algos/config_schema.py)


@hydra.main(config_path="../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    # one process, or distributed.nproc_per_node local ranks; under torchrun/Slurm this process is one rank
    result = launch(train, OmegaConf.to_container(cfg, resolve=True))
    counters = result["counters"]
    print(
        f"\ndone: {counters['env_steps']} exploration steps, {counters['updates']} updates, "
        f"best eval success rate {counters['best_eval_success_rate']:.3f}; run dir {result['run_dir']}"
    )
    return float(counters["best_eval_success_rate"])


if __name__ == "__main__":
    main()
