# experiment=gpu_short's settings for algo=tdmpc2 (merged into `algo`; the command line still wins).
heatup_steps: 5000
updates_per_step: 0.02
batch_size: 256
agent:
  model_size: 1M
  num_samples: 256
  num_elites: 32
  num_pi_trajs: 12
  iterations: 4
