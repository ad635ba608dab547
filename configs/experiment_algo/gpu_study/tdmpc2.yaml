# experiment=gpu_study's settings for algo=tdmpc2 (merged into `algo`; the command line still wins).
# 0.2 updates per step: compiled 1M updates (~170/s at batch 256) then take about three quarters of
# the stage beside planning (~0.1 s per step of 256 environments); gpu_short's 0.02 left the card idle.
heatup_steps: 5000
updates_per_step: 0.2
batch_size: 256
agent:
  model_size: 1M
  num_samples: 256
  num_elites: 32
  num_pi_trajs: 12
  iterations: 4
