# @package _global_
# The paper's protocol (scripts/pipeline.py) scaled down for a 2-core CPU (run time per seed and the
# three seeds' results: BENCHMARKS.md, "The study at CPU scale"): all five tasks on two
# patients, every start moved to at most 40 mm of path before its target
# (env.options.start_within_path_mm; A1's real start is 200+ mm away), 20-step episodes, the CI
# learning checks' per-algorithm settings (learn_test.yaml, each checked to beat random actions on
# one task). Both multi-task agents get the same exploration steps and the same pre-fill data, and
# every agent runs the same evaluation episodes.
#   python scripts/pipeline.py experiment=cpu_study seed=0        # -> outputs/cpu_study/seed0
#   python scripts/aggregate_study.py outputs/cpu_study/seed{0,1,2} --out outputs/cpu_study/summary
defaults:
  - learn_test
  - _self_
env:
  patients: [P01, P02]
  options:
    max_start_target_path_mm: null
    start_within_path_mm: 40.0
training:
  eval_every_steps: 1500
  eval_episodes: 40
  checkpoint_every_steps: 1500
hydra:
  run:
    dir: outputs/cpu_study/seed${seed}
pipeline:
  tasks: [A1, A2L, A2R, A3L, A3R]
  held_out_patients: []
  single_task: {algo: sac, total_steps: 2000, time_limit_s: null, overrides: []}
  collect: {episodes: 40, num_envs: 8, seed: 2024, checkpoint: best}
  multi_task: {algos: [sac, tdmpc2], total_steps: 6000, time_limit_s: null, store_recurrent_state: false}
  evaluate: {episodes: 200, num_envs: 10, seed: 1000003, checkpoint: best, baselines: [random, push, oracle]}
