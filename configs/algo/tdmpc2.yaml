# TD-MPC2 (Hansen et al., ICLR 2024) with the paper's LSTM embedder: algos/tdmpc2/config.py::TdMpc2Config.
# The first keys are the loop's schedule for this algorithm (algos/training.py); `agent` is passed to
# algos.tdmpc2.agent.build_tdmpc2_agent. Replay capacity and pre-seeding are the global `replay.*` keys
# (the paper: replay.capacity=10000000 replay.storage=memmap replay.seed_from=[...]).
# Size fields set to null take the model_size preset (MODEL_SIZES in algos/tdmpc2/config.py):
#   1M: enc 256 / mlp 384 / latent 128 / enc_layers 2 / num_q 2
#   5M: enc 256 / mlp 512 / latent 512 / enc_layers 2 / num_q 5
#   19M: enc 1024 / mlp 1024 / latent 768 / enc_layers 3 / num_q 5
#   48M: enc 1792 / mlp 1792 / latent 768 / enc_layers 4 / num_q 5
name: tdmpc2
heatup_steps: 1000         # TD-MPC2 seed steps: max(1000, 5 * episode_length) random-action steps
updates_per_step: 1.0      # TD-MPC2: one update per exploration step (update-to-data ratio 1)
batch_size: 256            # sub-trajectories per update
agent:
  # model
  model_size: 5M
  enc_dim: null
  mlp_dim: null
  latent_dim: null
  enc_layers: null
  num_q: null
  lstm_dim: null          # null: enc_dim
  task_dim: 96            # task embedding (max_norm 1), used when num_tasks > 1
  simnorm_dim: 8
  num_bins: 101
  vmin: -10.0
  vmax: 10.0
  q_dropout: 0.01
  log_std_min: -10.0
  log_std_max: 2.0
  episodic: true          # termination head
  action_masks: null      # [num_tasks][action_dim] of 0/1; null: every action valid for every task
  # losses
  horizon: 3
  burn_in: 8
  burn_in_grad: true
  rho: 0.5
  consistency_coef: 20.0
  reward_coef: 0.1
  value_coef: 0.1
  termination_coef: 1.0
  entropy_coef: 1.0e-4
  scale_tau: 0.01
  discount: null          # null: clip((L/5 - 1) / (L/5), discount_min, discount_max) with L = episode_length
  episode_length: 200
  discount_min: 0.95
  discount_max: 0.995
  # optimisation
  lr: 3.0e-4
  enc_lr_scale: 0.3
  pi_eps: 1.0e-5
  grad_clip_norm: 20.0
  tau: 0.01
  # planner (batched MPPI)
  mpc: true               # false: act with the policy prior only
  iterations: 6
  num_samples: 512
  num_elites: 64
  num_pi_trajs: 24
  min_std: 0.05
  max_std: 2.0
  temperature: 0.5
  max_plan_envs: 1024     # environments per batched planner call; more are planned in groups (GPU memory)
  # speed (algos/compiling.py): compile the update's loss and the acting step (planner) as graphs
  compile: false          # worth it on CUDA; inductor needs minutes to build on CPU
  compile_mode: default   # default | reduce-overhead (CUDA graphs) | max-autotune | max-autotune-no-cudagraphs
  compile_backend: inductor  # inductor | cudagraphs | aot_eager | eager (the last two: capture only, for tests)
