# @package _global_
# A few-minute CPU run of the whole pipeline: one patient, a short task started near its target,
# small networks. Success looks like: checkpoints/latest.pt, best.pt and metrics.csv in run_dir.
task: A3R
env:
  num_envs: 4
  patients: [P01]
  options:
    max_steps: 30
    max_start_target_path_mm: 40.0
algo:
  heatup_steps: 100
  updates_per_step: 0.1
  batch_size: 8
algo_overrides:  # only the chosen algorithm's entry is merged into `algo`
  sac:
    agent:
      lstm_hidden_size: 32
      head_hidden_sizes: [64, 64]
      burn_in: 2
      horizon: 6
  tdmpc2:
    agent:
      model_size: 1M
      enc_dim: 64
      mlp_dim: 64
      latent_dim: 32
      lstm_dim: 32
      num_q: 2
      task_dim: 16
      burn_in: 2
      num_samples: 64
      num_elites: 8
      num_pi_trajs: 4
      iterations: 2
training:
  total_steps: 400
  steps_per_collect: 25
  eval_every_steps: 200
  eval_episodes: 8
  eval_num_envs: 4
  checkpoint_every_steps: 200
  log_every_steps: 100
replay:
  capacity: 20000
