# Recurrent SAC (algos/sac/). The first keys are the loop's schedule for this algorithm
# (algos/training.py); `agent` is passed to algos.sac.agent.build_sac. Defaults follow stEVE.
name: sac
heatup_steps: 500000       # random-action steps before learning (stEVE: 5e5)
updates_per_step: 0.05     # gradient updates per exploration step (stEVE: 1 per 20)
batch_size: 32             # sub-trajectories per update (stEVE: 32 episodes)
agent:
  lstm_hidden_size: 512    # stEVE: 500-900 units
  lstm_num_layers: 1
  head_hidden_sizes: [400, 400, 400]   # stEVE: 3-4 layers x 400-900
  task_encoding: onehot    # onehot | embedding (learned, task_embedding_dim)
  task_embedding_dim: 16
  actor_lr: 3.0e-4         # stEVE: 2.2e-4 to 3.2e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  gamma: 0.99
  tau: 0.005
  alpha_init: 1.0
  burn_in: 10              # steps that only refresh the stored LSTM state
  horizon: 20              # trained steps per sub-trajectory
  max_grad_norm: null
  # speed (algos/compiling.py): compile the update's loss (forward + backward) as one graph
  compile: false           # worth it on CUDA; inductor needs minutes to build on CPU
  compile_mode: default    # default | reduce-overhead (CUDA graphs) | max-autotune | max-autotune-no-cudagraphs
  compile_backend: inductor  # inductor | cudagraphs | aot_eager | eager (the last two: capture only, for tests)
