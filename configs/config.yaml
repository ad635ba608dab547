# ThromboNav training (scripts/train.py -> algos/training.py). Groups mirror the code:
#   algo/  -> algos/<name>/ (+ the loop's schedule keys), env/ -> envs/config.py EnvConfig,
#   logger/ -> algos/logging.py, experiment/ -> overrides for a named run (e.g. smoke),
#   experiment_algo/<experiment>/ -> that run's settings per algorithm.
# Every default of `training:`, `replay:`, `algo.agent:` and `env.options:` is its dataclass's
# (algos/config_schema.py builds the schemas from them); these files hold only what differs.
# The schemas come first, then _self_, so that the groups, and an experiment last of all, override these values.
defaults:
  - schema/training@training   # algos.training.TrainSettings (but the schedule keys, which are algo.*)
  - schema/replay@replay       # replay.capacity etc.: TrainSettings' replay_* fields
  - _self_
  - algo: sac
  - env: default
  - logger: default
  - distributed: default   # data-parallel launch (configs/distributed/)
  - experiment: null
  # An experiment's settings for the chosen algorithm, if it has any: experiment_algo/<experiment>/<algo>.yaml,
  # merged into `algo` after the experiment (overrides on the command line, sweeps too, still win).
  - optional experiment_algo@algo: ${experiment}/${algo}

# "all" trains one multi-task agent on the five tasks; A1, A2L, A2R, A3L or A3R a single-task agent.
task: all
seed: 0
# Continue the run in run_dir from checkpoints/latest.pt (counters, agent, optimisers, replay, RNGs).
resume: false
# Where everything is written; defaults to Hydra's run dir (override with hydra.run.dir=...).
run_dir: ${hydra:runtime.output_dir}

# training.*: the loop's schedule (algos.training.TrainSettings, where the defaults and their
# documentation are), e.g. training.eval_every_steps=50000 training.time_limit_s=600
training:
  total_steps: 10000000          # exploration steps (transitions over all environments); paper: 1e7

# replay.*: capacity, storage (memory | memmap), device (auto | cpu | cuda[:N]), store_recurrent_state
# (TrainSettings' replay_* fields) and seed_from (datasets written by scripts/collect.py), e.g.
# replay.capacity=10000000 replay.storage=memmap replay.seed_from=[DATA]

hydra:
  job:
    chdir: false
  # `-m` (multirun): one directory per sweep, and in it one per job, numbered in launch order; a job's
  # overrides are in <job>/.hydra/overrides.yaml. scripts/aggregate_sweep.py tabulates a sweep.
  sweep:
    dir: outputs/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
