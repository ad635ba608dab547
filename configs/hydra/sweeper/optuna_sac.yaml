# Optuna hyperparameter search for SAC (hydra-optuna-sweeper; pip install -e ".[sweeps]"):
#   python scripts/train.py -m hydra/sweeper=optuna_sac algo=sac task=A1 [hydra.sweeper.n_trials=64]
# Each trial is one training run (one job directory, numbered like any sweep job); its objective is
# the value scripts/train.py returns: the run's best evaluation success rate (that of its best.pt),
# maximised by TPE (Bergstra et al. 2011). The space spans stEVE's SAC settings (configs/algo/sac.yaml:
# learning rates 2.2e-4 to 3.2e-4, LSTM 500-900 units, 32-episode batches, 1 update per 20 steps)
# with margin. The best trial is written to optimization_results.yaml in the sweep directory.
# With a launcher that runs jobs in parallel (hydra/launcher=slurm), hydra.sweeper.n_jobs trials
# run at once. hydra.sweeper.storage=sqlite:///outputs/sweeps/sac.db keeps the study on disk, and
# rerunning with the same study_name continues it (with another sampler.seed: the same seed proposes
# the same random start-up trials again).
defaults:
  - optuna
  - _self_

direction: maximize
study_name: sac
storage: null              # in memory; or an RDB URL such as sqlite:///outputs/sweeps/sac.db
n_trials: 32
n_jobs: 1                  # trials launched together (in parallel only with a parallel launcher)
max_failure_rate: 0.0      # a failed trial stops the search
sampler:
  seed: 0                  # TPE
  n_startup_trials: 8      # random trials before TPE models the space
params:
  algo.agent.actor_lr: tag(log, interval(3.0e-5, 1.0e-3))
  algo.agent.critic_lr: tag(log, interval(3.0e-5, 1.0e-3))
  algo.agent.alpha_lr: tag(log, interval(3.0e-5, 1.0e-3))
  algo.agent.lstm_hidden_size: choice(256, 512, 768, 900)
  algo.agent.gamma: choice(0.98, 0.99, 0.995)
  algo.batch_size: choice(16, 32, 64)
  algo.updates_per_step: tag(log, interval(0.02, 0.2))
