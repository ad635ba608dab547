# Data-parallel training (algos/distributed.py): one process (rank) per GPU or CPU worker, each with
# env.num_envs environments and a replay shard; algo.batch_size and replay.capacity are totals split
# over the ranks, training.* step counts are totals over all ranks. README "Data-parallel training".
backend: auto        # auto (nccl for env.device=cuda, gloo for cpu) | gloo | nccl
nproc_per_node: 1    # > 1: scripts/train.py starts this many local ranks itself (as torchrun --standalone);
                     # ignored when launched by torchrun or by Slurm through the submitit launcher
timeout_s: 1800      # collective timeout (a checkpoint gathers every replay shard on rank 0)
