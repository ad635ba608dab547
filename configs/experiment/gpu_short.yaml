# @package _global_
# The paper's protocol, sized to finish in two 10-minute commands on one H100/H200: all ten patients,
# 256 environments on the GPU, a wall-clock limit per training stage (training.time_limit_s) and one
# evaluation at the end of each stage instead of periodic ones. The sizing follows the rates measured
# on an H200 (BENCHMARKS.md, "One GPU session for the study and the goals"): the stages are
# update-bound (SAC ~30, TD-MPC2 1M ~14 updates/s), so fewer environments and more updates per
# step. A short run, not the paper's budget: expect low success rates. Every stage budget is a key,
# e.g. pipeline.multi_task.time_limit_s=60.
#   python scripts/pipeline.py experiment=gpu_short hydra.run.dir=outputs/pipeline_gpu_short
env:
  num_envs: 256
  device: cuda
  patients: all
  options:
    max_steps: 200
training:
  total_steps: 300000
  steps_per_collect: 20
  eval_every_steps: 100000000   # only the evaluation at the end of each stage
  eval_episodes: 50
  eval_num_envs: 50
  checkpoint_every_steps: 20000
  log_every_steps: 10240
replay:
  capacity: 1000000
logger:
  tensorboard: false
  console: true
hydra:
  run:
    dir: outputs/pipeline_gpu_short
pipeline:
  tasks: [A1, A2L, A2R, A3L, A3R]
  held_out_patients: []
  single_task: {algo: sac, total_steps: 150000, time_limit_s: 50, overrides: []}
  collect: {episodes: 50, num_envs: 50, seed: 2024, checkpoint: best}
  multi_task: {algos: [sac, tdmpc2], total_steps: 300000, time_limit_s: 200, store_recurrent_state: false}
  evaluate: {episodes: 100, num_envs: 100, seed: 1000003, checkpoint: best, baselines: [random, push, oracle]}
