"""The paper's protocol as one command: five single-task SAC agents, their recorded episodes,
multi-task SAC and TD-MPC2 pre-filled with them, then the comparison table and learning curves.

    python scripts/pipeline.py experiment=pipeline_smoke                  # ~1 minute on CPU
    python scripts/pipeline.py experiment=gpu_short hydra.run.dir=DIR     # one 10-minute command on one GPU
    python scripts/pipeline.py experiment=paper hydra.run.dir=DIR         # the paper's budget (1e7 steps each)

Re-running with the same run dir skips finished stages and resumes an interrupted one. Thin Hydra
entry point (configs/config.yaml + an experiment's `pipeline:` section); the work is
`algos.study.pipeline.run_pipeline`.
"""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from algos.config_schema import register_schemas
from algos.study.pipeline import run_pipeline

register_schemas()  # configs/ pull the settings dataclasses' defaults from these (algos/config_schema.py)


@hydra.main(config_path="../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    summary = run_pipeline(run_dir, list(HydraConfig.get().overrides.task))
    print((run_dir / "report" / "single_task" / "table.md").read_text())
    print((run_dir / "report" / "table.md").read_text())
    for stage in summary["stages"]:
        print(f"{stage['stage']:<22} {stage['status']:<7} {stage['seconds']:9.1f} s")
    print(f"pipeline finished in {summary['seconds']:.1f} s; report in {run_dir / 'report'}")


if __name__ == "__main__":
    main()
