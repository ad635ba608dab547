# The batched environment (envs/thrombonav_env.py). `options.*` are the fields of envs.config.EnvConfig
# (but tasks and patients, which `task` and `patients` give), with `options.reward.*` (RewardConfig)
# and `options.rod.*` (kernels.rod_solver.RodSolverConfig); their defaults, the paper's, and their
# documentation are there (the schema is built from them: algos/config_schema.py),
# e.g. env.options.max_steps=20 env.options.rod.substeps=5
defaults:
  - /schema/env@_here_
  - _self_

num_envs: 16
device: cpu
patients: all            # all, or a list such as [P01, P02]
