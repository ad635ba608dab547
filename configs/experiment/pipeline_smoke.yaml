# @package _global_
# The whole paper protocol (scripts/pipeline.py) in about a minute on CPU: one patient, 10-step
# episodes, 80 exploration steps per training stage, tiny networks. Nothing learns at this size;
# success looks like every artefact of algos/study/pipeline.py under the run dir (report/table.md,
# plots, learning curves, done markers), and a second run that skips every stage.
#   python scripts/pipeline.py experiment=pipeline_smoke             # -> outputs/pipeline_smoke
env:
  num_envs: 4
  patients: [P01]
  options:
    max_steps: 10
algo:
  heatup_steps: 40
  updates_per_step: 0.1
  batch_size: 8
training:
  total_steps: 80
  steps_per_collect: 10
  eval_every_steps: 40
  eval_episodes: 2
  eval_num_envs: 2
  checkpoint_every_steps: 40
  log_every_steps: 40
replay:
  capacity: 4000
logger:
  tensorboard: false
  console: false
hydra:
  run:
    dir: outputs/pipeline_smoke
pipeline:
  tasks: [A1, A2L, A2R, A3L, A3R]
  held_out_patients: []
  single_task: {algo: sac, total_steps: 80, time_limit_s: null, overrides: []}
  collect: {episodes: 3, num_envs: 3, seed: 2024, checkpoint: best}
  multi_task: {algos: [sac, tdmpc2], total_steps: 80, time_limit_s: null, store_recurrent_state: false}
  evaluate: {episodes: 10, num_envs: 10, seed: 1000003, checkpoint: best, baselines: [random, push]}
