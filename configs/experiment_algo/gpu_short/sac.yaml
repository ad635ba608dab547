# experiment=gpu_short's settings for algo=sac (merged into `algo`; the command line still wins).
# experiment=gpu_sac_a1's recipe (93% on A1 on an H200) at a shorter heat-up.
heatup_steps: 5000
updates_per_step: 0.05
batch_size: 128
agent:
  alpha_init: 0.1   # from 1.0 the entropy coefficient would not fall within the stage's updates
