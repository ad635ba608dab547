# scripts/collect.py: run a trained agent and write its trajectories as a dataset
# (algos/replay.py save_trajectory_dataset), e.g. to seed a replay buffer (replay.seed_from=[...]).
checkpoint: ???        # a best.pt or latest.pt written by scripts/train.py
episodes: 250          # paper: 250 episodes per single-task SAC agent
out: ???               # dataset directory to create
num_envs: 16
seed: 2024             # episode seed (fixed episodes; not the training seed)
explore: false         # false: the policy's mean action (as in evaluation); true: sampled actions
device: cpu
demonstrator: agent    # agent | oracle | scripted: who records, on the checkpoint's tasks and patients
hydra:
  run:
    dir: ${out}/.hydra_run
  job:
    chdir: false
