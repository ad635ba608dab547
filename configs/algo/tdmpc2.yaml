# TD-MPC2 (Hansen et al., ICLR 2024) with the paper's LSTM embedder: algos/tdmpc2/config.py::TdMpc2Config.
# The first keys are the loop's schedule for this algorithm (algos/training.py); `agent` is passed to
# algos.tdmpc2.agent.build_tdmpc2_agent. Replay capacity and pre-seeding are the global `replay.*` keys
# (the paper: replay.capacity=10000000 replay.storage=memmap replay.seed_from=[...]).
# `agent.*` are TdMpc2Config's fields (e.g. algo.agent.model_size=1M algo.agent.num_samples=256); their
# defaults and documentation are there (the schema is built from them: algos/config_schema.py).
# Size fields left null take the model_size preset (MODEL_SIZES in algos/tdmpc2/config.py):
#   1M: enc 256 / mlp 384 / latent 128 / enc_layers 2 / num_q 2
#   5M: enc 256 / mlp 512 / latent 512 / enc_layers 2 / num_q 5
#   19M: enc 1024 / mlp 1024 / latent 768 / enc_layers 3 / num_q 5
#   48M: enc 1792 / mlp 1792 / latent 768 / enc_layers 4 / num_q 5
defaults:
  - /schema/tdmpc2@_here_
  - _self_

name: tdmpc2
heatup_steps: 1000         # TD-MPC2 seed steps: max(1000, 5 * episode_length) random-action steps
updates_per_step: 1.0      # TD-MPC2: one update per exploration step (update-to-data ratio 1)
batch_size: 256            # sub-trajectories per update
