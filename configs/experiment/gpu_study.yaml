# @package _global_
# The paper's protocol on one H100/H200 in about 25 minutes of GPU time (three 10-minute commands
# on one warm machine, each resuming the pipeline's stage cache; a stage's time limit counts over
# resumptions). Sized from the rates in BENCHMARKS.md ("The study in 25 minutes of one GPU"):
# - the demonstrations that pre-fill the multi-task replay are the privileged oracle's (96% success,
#   50 episodes per task), not single-task SAC agents': those reach ~4% in the minutes a GPU session
#   has (the single-task stages still run, for 10 s each, and give the stages their settings);
# - multi-task TD-MPC2 and SAC get the same wall-clock, with compiled updates (CUDA graphs) and
#   more updates per environment step than gpu_short, so that updates, not waiting, fill the stage;
# - the final table on gpu_short's 100 evaluation episodes, beside random actions and the push.
#   python scripts/pipeline.py experiment=gpu_study hydra.run.dir=outputs/gpu_study
#   bash scripts/gpu_session.sh gpu_study        # on the GPU machine, three times in a row
env:
  num_envs: 256
  device: cuda
  patients: all
  options:
    max_steps: 200
training:
  total_steps: 5000000           # the time limits end the stages
  steps_per_collect: 10
  eval_every_steps: 100000000    # only the evaluation at the end of each stage
  eval_episodes: 50
  eval_num_envs: 50
  checkpoint_every_steps: 25600  # a killed stage loses at most ~1 min
  log_every_steps: 10240
replay:
  capacity: 1000000
logger:
  tensorboard: false
  console: true
hydra:
  run:
    dir: outputs/gpu_study
pipeline:
  tasks: [A1, A2L, A2R, A3L, A3R]
  held_out_patients: []
  single_task: {algo: sac, total_steps: 150000, time_limit_s: 10, overrides: []}
  collect: {episodes: 50, num_envs: 50, seed: 2024, checkpoint: best, demonstrator: oracle}
  multi_task:
    algos: [tdmpc2, sac]
    total_steps: 5000000
    time_limit_s: 360
    store_recurrent_state: false
    overrides:  # compiled only here: the 10-second single-task stages would spend it all compiling
      sac: [algo.agent.compile=true, algo.agent.compile_mode=reduce-overhead]
      tdmpc2: [algo.agent.compile=true, algo.agent.compile_mode=reduce-overhead]
  evaluate: {episodes: 100, num_envs: 100, seed: 1000003, checkpoint: best, baselines: [random, push]}
