# experiment=gpu_sac_a1's settings for algo=sac (merged into `algo`; the command line still wins).
heatup_steps: 20000
updates_per_step: 0.05
batch_size: 128
agent:
  # About 1e4 updates fit the budget. From alpha = 1 (stEVE's start) at lr 3e-4, the entropy
  # coefficient needs ~1.5e4 updates to fall to 0.01, so the policy would stay near-random for the
  # whole run: start at 0.1. A faster alpha_lr (1e-3) let alpha collapse and success dip mid-run
  # (BENCHMARKS.md, "Single-task SAC on A1"); hence stEVE's rate.
  alpha_init: 0.1
  alpha_lr: 3.0e-4
