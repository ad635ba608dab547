# Recurrent SAC (algos/sac/). The first keys are the loop's schedule for this algorithm
# (algos/training.py); `agent` is passed to algos.sac.agent.build_sac. Defaults follow stEVE.
# `agent.*` are the fields of algos.sac.networks.NetworkSizes and algos.sac.agent.SACConfig, flat
# (e.g. algo.agent.lstm_hidden_size=64 algo.agent.head_hidden_sizes=[256,256]); their defaults and
# documentation are there (the schema is built from them: algos/config_schema.py).
defaults:
  - /schema/sac@_here_
  - _self_

name: sac
heatup_steps: 500000       # random-action steps before learning (stEVE: 5e5)
updates_per_step: 0.05     # gradient updates per exploration step (stEVE: 1 per 20)
batch_size: 32             # sub-trajectories per update (stEVE: 32 episodes)
