# experiment=gpu_study's settings for algo=sac (merged into `algo`; the command line still wins):
# gpu_short's (experiment=gpu_sac_a1's recipe); compiled in the multi-task stage (~150 updates/s at
# batch 128), 0.05 updates per step keeps it update-bound.
defaults:
  - /experiment_algo/gpu_short/sac@_here_
  - _self_
