# @package _global_
# The paper's protocol at its full budget (Robertshaw et al. 2025, "Training and evaluation"):
# five single-task SAC agents, 250 recorded episodes each, multi-task SAC and TD-MPC2 pre-filled
# with them and trained for 1e7 exploration steps with evaluations of 250 episodes every 2.5e5
# steps, a replay of 1e7 transitions (memory-mapped) for the multi-task agents, all ten patients,
# 200-step episodes, scale augmentation 0.7-1.3. Days of GPU time; run it where it can resume:
#   python scripts/pipeline.py experiment=paper env.device=cuda hydra.run.dir=outputs/pipeline_paper
env:
  num_envs: 64
  patients: all
  options:
    max_steps: 200
    augment: true
# The loop's schedule per algorithm is the algorithms' own (configs/algo/sac.yaml: stEVE's;
# configs/algo/tdmpc2.yaml: TD-MPC2's seed steps, one update per step, batch 256).
training:
  total_steps: 10000000
  eval_every_steps: 250000
  eval_episodes: 250
  eval_num_envs: 50
  checkpoint_every_steps: 250000
  log_every_steps: 10000
hydra:
  run:
    dir: outputs/pipeline_paper
pipeline:
  tasks: [A1, A2L, A2R, A3L, A3R]
  held_out_patients: []         # e.g. [P09, P10]: train on eight patients, also report on these two
  single_task:
    algo: sac
    total_steps: 10000000
    time_limit_s: null
    overrides: [replay.capacity=1000000, replay.storage=memory]
  collect: {episodes: 250, num_envs: 50, seed: 2024, checkpoint: best}
  multi_task:
    algos: [sac, tdmpc2]
    total_steps: 10000000
    time_limit_s: null
    store_recurrent_state: false
    overrides:  # the paper: TD-MPC2's replay raised from 1e6 to 1e7 transitions
      sac: [replay.capacity=10000000, replay.storage=memmap]
      tdmpc2: [replay.capacity=10000000, replay.storage=memmap]
  evaluate: {episodes: 250, num_envs: 50, seed: 1000003, checkpoint: best, baselines: [random, push, oracle]}
