# @package _global_
# The CI learning check (tests/algos/test_learning.py): one patient, task A3R started within
# 40 mm of the target, 20-step episodes, small networks and many updates per step, so that 2000
# exploration steps suffice for SAC to beat random actions clearly.
# What limited learning at this budget, and the fixes: with the paper's path term (-0.001/mm,
# i.e. ~0.005 per good step) the shaping is smaller than the critic's noise after ~500 updates,
# and the actor drifted to arbitrary actions (runs ranged from 0.0 to 0.47 success); a 10x path
# term (-0.01/mm), a small initial entropy coefficient and 0.5 updates per step made it learn.
# Measured (2-core CPU, seed 0, 32 fixed episodes): success 0.375 trained vs 0.031 random actions,
# path ratio 0.35 vs -0.13 (a scripted "push forward" policy: 0.84).
# Learning here is bimodal across seeds, so round-off changes in the simulator move a given seed
# between the modes. Re-measured 2026-12-17 over seeds 0-6 (success of the final agent): at 0.5
# updates per step and lr 1e-3, 0.00 0.84 0.91 0.47 0.94 0.50 0.00 (2 of 7 below the test's
# margin); at 1 update per step and lr 5e-4 (below), 0.91 0.84 0.50 0.91 0.25 0.03 0.81 (1 of 7).
task: A3R
env:
  num_envs: 8
  patients: [P01]
  options:
    max_steps: 20
    max_start_target_path_mm: 40.0
    reward: {step: -0.00015, path: -0.01, target: 1.0}
algo:
  heatup_steps: 240
  updates_per_step: 1.0
  batch_size: 16
  agent:
    lstm_hidden_size: 32
    head_hidden_sizes: [64, 64]
    actor_lr: 5.0e-4
    critic_lr: 5.0e-4
    alpha_lr: 1.0e-3
    alpha_init: 0.005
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
