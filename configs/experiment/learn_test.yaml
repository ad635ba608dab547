# @package _global_
# The CI learning check (tests/algos/test_learning.py): one patient, task A3R started within
# 40 mm of the target, 20-step episodes, small networks and many updates per step, so that a few
# thousand exploration steps suffice for SAC to beat random actions clearly. Measured (CPU, seed 0):
# 32 fixed episodes, success 0.41 (trained, 2000 steps) vs 0.03 (random actions).
task: A3R
env:
  num_envs: 8
  patients: [P01]
  options:
    max_steps: 20
    max_start_target_path_mm: 40.0
algo:
  heatup_steps: 240
  updates_per_step: 0.3
  batch_size: 16
  agent:
    lstm_hidden_size: 32
    head_hidden_sizes: [64, 64]
    actor_lr: 1.0e-3
    critic_lr: 1.0e-3
    alpha_lr: 1.0e-3
    alpha_init: 0.02
    burn_in: 2
    horizon: 8
    gamma: 0.95
training:
  total_steps: 2000
  steps_per_collect: 10
  eval_every_steps: 100000
  eval_episodes: 32
  eval_num_envs: 8
  checkpoint_every_steps: 100000
  log_every_steps: 400
replay:
  capacity: 20000
logger:
  tensorboard: false
  console: true
