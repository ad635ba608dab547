# Slurm through submitit (hydra-submitit-launcher; pip install -e ".[sweeps]"): each job of a
# multirun becomes one task of a Slurm job array, submitted from (and run in) the current directory:
#   python scripts/train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu env.device=cuda \
#       resume=true algo=sac,tdmpc2 seed=0,1,2
# The keys below are the ones a cluster usually needs; every other key of the plugin's
# SlurmQueueConf (hydra_plugins/hydra_submitit_launcher/config.py) keeps its default and can be set
# the same way (hydra.launcher.<key>=...). Sizes are per job, i.e. per trained agent.
defaults:
  - submitit_slurm
  - _self_

partition: null            # sbatch --partition; null: the cluster's default partition
account: null              # sbatch --account
qos: null                  # sbatch --qos
constraint: null           # sbatch --constraint, e.g. h100
nodes: 1
tasks_per_node: 1          # one training process per job
gpus_per_node: 1           # one GPU per agent (train with env.device=cuda)
cpus_per_task: 8
mem_gb: 64                 # host memory per job (GB); replay.storage=memmap keeps large buffers on disk
timeout_min: 1440          # wall-clock limit per job (minutes)
# Requeues after a timeout or preemption. A requeued job reruns the same command in the same job
# directory, so pass resume=true to make it continue from checkpoints/latest.pt.
max_num_timeout: 3
array_parallelism: 64      # jobs of the sweep running at once
setup: []                  # shell lines run before the job, e.g. ["source .venv/bin/activate"]
additional_parameters: {}  # other sbatch options, e.g. {mail-type: END, mail-user: me@example.org}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # submitit's pickles and the Slurm logs
