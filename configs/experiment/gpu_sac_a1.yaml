# @package _global_
# Single-task SAC on A1 across all ten patients, sized for one 10-minute command on one H100
# (scripts/gpu_session.sh sac_a1). The paper's single-task SAC reached 100% on A1 after 2.5e5
# exploration steps; this profile gives it up to 5e5 (or 7 minutes), with many parallel environments, a short heat-up
# and stEVE's update-to-data ratio (1 update per 20 exploration steps) on larger batches.
task: A1
env:
  num_envs: 512
  device: cuda
  patients: all
training:
  total_steps: 500000
  time_limit_s: 330            # leaves room for start-up and the final evaluation in 10 minutes
  steps_per_collect: 20
  eval_every_steps: 100000
  eval_episodes: 250
  eval_num_envs: 250
  checkpoint_every_steps: 50000
  log_every_steps: 10000
replay:
  capacity: 1000000
logger:
  tensorboard: true
  console: true
