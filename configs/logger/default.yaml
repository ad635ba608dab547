# algos/logging.py: metrics.csv is always written; TensorBoard under run_dir/tensorboard.
tensorboard: true
console: true
