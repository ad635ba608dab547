"""Data-parallel simulation and training over `torch.distributed`: one process (rank) per GPU or CPU worker.

Synchronous data parallelism with PyTorch's DistributedDataParallel (Li et al. 2020, "PyTorch
Distributed: Experiences on Accelerating Data Parallel Training", VLDB): every rank holds the same
agent, steps its own `env.num_envs` environments into its own replay shard, samples its share of
each batch from that shard, and DDP averages the gradients over ranks (bucketed all-reduce during
backward) before the optimisers step, so the ranks' parameters stay identical. Ranks are started
by `torchrun`, by `distributed.nproc_per_node=N` (the same machinery, one node) or by Slurm through
the submitit launcher; NCCL on GPUs, gloo on CPUs. `NCCL_NVLS_ENABLE` is set to 0 for NCCL (NVLink
multicast off) unless the caller set it.

What is global and what is per rank (`algos/training.py` reads the same config either way):
- `training.*` step counts (total, heat-up, evaluation, checkpoint and log intervals) count
  transitions over all ranks, and `algo.updates_per_step` is per global exploration step, so every
  rank makes the same updates in lock-step.
- `algo.batch_size` and `replay.capacity` are totals, split evenly over the ranks; `env.num_envs` and
  `training.eval_num_envs` are per rank. Each rank's loss is a mean over its own batch and DDP
  averages the ranks' gradients: the full-batch gradient when the ranks' batches hold equally many
  trained transitions (full slices; masked padding can make them differ a little).
- Seeds: rank 0 keeps the run's seeds, so one process behaves as without this module; rank r > 0
  gets seeds derived from (seed, r) for its environments' episodes, replay sampling, exploration
  noise and heat-up actions. The agent is built from the run's seed on every rank, and DDP
  broadcasts rank 0's parameters and buffers when it wraps the loss.
- Evaluation: each rank runs its share of `eval_episodes` (on its own evaluation seed); the
  records are gathered so that every rank holds the same summary and the same "best" decision,
  and rank 0 logs it. With one rank the episodes are exactly those of a one-process run.
- Logs (metrics.csv, TensorBoard, console) come from rank 0; "update/*" scalars are rank 0's batch.
- Checkpoints are written by rank 0 alone. The agent's state (the plain modules, not the DDP
  wrapper) and its optimisers are the same on every rank. The replay shards are gathered to rank 0
  and stored as one buffer whose columns are the ranks' environments in rank order, the layout a
  single process with all those environments would have, so a one-process run resumes from it
  directly. Resuming works at any world size and `env.num_envs`: with the same total number of
  environments each rank takes its own columns back (every step, in order); otherwise the stored
  steps (column after column) are cut into one contiguous part per rank and each part into that
  rank's columns, with a segment end at every cut, so no sampled slice joins steps that did not
  follow each other. Episode counters go back to the same global environment index, RNG states to
  the same rank; a rank that did not exist before is seeded from (seed, rank, env_steps).
"""

from __future__ import annotations

import datetime
import os
import random
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torchrl.data import TensorDictReplayBuffer

from algos.agent import Agent
from algos.checkpoint import CheckpointManager
from algos.evaluation import run_episodes, summarise
from algos.replay import SEGMENT_END_KEY, add_trajectories, make_replay_buffer, rows_written
from envs.thrombonav_env import EPISODE_KEYS

BACKENDS = ("auto", "gloo", "nccl")


# ------------------------------------------------------------------------------------------ options
@dataclass(frozen=True)
class DistributedOptions:
    """The `distributed:` config group (configs/distributed/default.yaml)."""

    backend: str = "auto"
    nproc_per_node: int = 1
    timeout_s: float = 1800.0

    def __post_init__(self) -> None:
        checks = [
            ("backend", self.backend in BACKENDS, f"one of {BACKENDS}"),
            (
                "nproc_per_node",
                isinstance(self.nproc_per_node, int) and not isinstance(self.nproc_per_node, bool)
                and 1 <= self.nproc_per_node <= 1024,
                "an int in [1, 1024]",
            ),
            ("timeout_s", isinstance(self.timeout_s, int | float) and self.timeout_s > 0, "a number > 0"),
        ]
        for name, ok, valid in checks:
            if not ok:
                raise ValueError(f"distributed option {name} = {getattr(self, name)!r} is invalid; must be {valid}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> DistributedOptions:
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown distributed option(s) {unknown}; valid options are {sorted(known)}")
        return cls(**values)


def resolve_backend(backend: str, device: str) -> str:
    """"auto" -> NCCL for CUDA devices, gloo for CPU; NCCL on a CPU device is refused."""
    if backend not in BACKENDS:
        raise ValueError(f"distributed backend = {backend!r} is invalid; must be one of {BACKENDS}")
    is_cuda = torch.device(device).type == "cuda"
    if backend == "auto":
        return "nccl" if is_cuda else "gloo"
    if backend == "nccl" and not is_cuda:
        raise ValueError(f"distributed backend 'nccl' needs env.device = cuda, got {device!r}; use gloo on CPU")
    return backend


def rank_seed(seed: int, rank: int) -> int:
    """Rank 0 keeps `seed`; rank r > 0 gets an independent 32-bit seed drawn from (seed, r)."""
    if rank == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(rank)]).generate_state(1)[0])


def fresh_rng_states(seed: int, rank: int, env_steps: int) -> dict[str, Any]:
    """RNG states (as `training.rng_state` and the random policy's generator keep them) seeded from
    (seed, rank, env_steps): for a rank that a resumed checkpoint did not have."""
    first, second = (int(s) for s in np.random.SeedSequence([int(seed), int(rank), int(env_steps)]).generate_state(2))
    return {
        "rng": {
            "torch": torch.Generator().manual_seed(first).get_state(),
            "numpy": np.random.RandomState(first).get_state(),  # noqa: NPY002 (the legacy global state's format)
            "python": random.Random(first).getstate(),
        },
        "random_policy_rng": torch.Generator().manual_seed(second).get_state(),
    }


def _rank_device(device: str, local_rank: int) -> str:
    """A CUDA device becomes this rank's GPU (local rank modulo the visible GPUs); CPU stays CPU."""
    if torch.device(device).type != "cuda":
        return device
    count = torch.cuda.device_count()
    if count == 0:
        raise ValueError(f"env.device = {device!r} but no CUDA device is visible to rank {local_rank}")
    return f"cuda:{local_rank % count}"


def _launched_by_submitit() -> bool:
    """Inside a Slurm job of the submitit launcher with several tasks: each task is one rank."""
    return os.environ.get("SUBMITIT_EXECUTOR") == "slurm" and int(os.environ.get("SLURM_NTASKS", "1")) > 1


def already_launched() -> bool:
    """True where a launcher (torchrun, elastic, Slurm/submitit) started this process as one rank."""
    return "WORLD_SIZE" in os.environ or _launched_by_submitit()


# ------------------------------------------------------------------------------------------ the group
@dataclass
class DataParallel:
    """This process's place in the data-parallel group (a single process: rank 0 of 1, no group)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: str = "cpu"
    backend: str | None = None
    owns_group: bool = False
    object_group: Any = None  # gloo group for Python objects (CPU) when the main backend is NCCL

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def seed(self, seed: int) -> int:
        return rank_seed(seed, self.rank)

    def share(self, total: int) -> int:
        """How many of `total` items (episodes) this rank takes, ranks 0.. taking the remainder."""
        return total // self.world_size + int(self.rank < total % self.world_size)

    def split(self, name: str, total: int, exact: bool = True) -> int:
        """This rank's part of a total (`exact`: the total must divide evenly, else ValueError)."""
        if exact and total % self.world_size:
            raise ValueError(
                f"{name} = {total} does not split evenly over {self.world_size} ranks; "
                f"use a multiple of {self.world_size} (it is the total over all ranks)"
            )
        return total // self.world_size

    # --------------------------------------------------------------------------- collectives
    def all_gather_object(self, obj: Any) -> list[Any]:
        if self.world_size == 1:
            return [obj]
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj, group=self.object_group)
        return out

    def gather_object(self, obj: Any) -> list[Any] | None:
        """Every rank's `obj` on rank 0 (None elsewhere)."""
        if self.world_size == 1:
            return [obj]
        out: list[Any] | None = [None] * self.world_size if self.is_main else None
        dist.gather_object(obj, out, dst=0, group=self.object_group)
        return out

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's `obj` on every rank."""
        if self.world_size == 1:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0, group=self.object_group)
        return box[0]

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier(group=self.object_group)

    def close(self) -> None:
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()
            self.owns_group = False

    # --------------------------------------------------------------------------- training
    def wrap(self, agent: Agent) -> None:
        """Route the agent's loss through DistributedDataParallel, so `update` all-reduces gradients.

        Every parameter that needs a gradient must get one in each update (DDP's default; both
        agents' losses reach all their trainable parameters). Embeddings with `max_norm` (the task
        embeddings) renormalise the rows they look up in place, outside autograd; ranks looking up
        different tasks would drift apart, so each lookup first renormalises every row, the same
        way on every rank (a row is still renormalised before it is used, as in one process).
        """
        if self.world_size == 1:
            return
        device = torch.device(self.device)
        device_ids = [device.index] if device.type == "cuda" else None
        # TorchRL stacks the twin critics' parameters with a size-1 dimension whose stride DDP's
        # buckets lay out differently; the gradients are copied correctly, DDP only warns.
        warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")

        def ddp(module: nn.Module) -> nn.Module:
            return DistributedDataParallel(module, device_ids=device_ids)

        agent.distribute(ddp)
        for module in agent.modules():
            if isinstance(module, nn.Embedding) and module.max_norm is not None:
                module.register_forward_pre_hook(_renormalise_every_row)

    def finished_episodes(self, batch: TensorDictBase) -> TensorDictBase:
        """The episodes that ended in this collector batch, over all ranks (the batch itself for one rank).

        Returned as {"next": {"done", "episode_*"}} [N], which `training.episode_scalars` reads.
        """
        if self.world_size == 1:
            return batch
        nxt = batch["next"]
        done = nxt["done"].reshape(-1)
        local = nxt.select("done", *EPISODE_KEYS).reshape(-1)[done].cpu()
        merged = torch.cat(self.all_gather_object(local), dim=0)
        return TensorDict({"next": merged}, batch_size=merged.shape)

    def evaluate(self, env, policy, num_episodes: int, seed: int) -> dict[str, dict[str, float]]:
        """`evaluation.evaluate` with the episodes shared over ranks and the records gathered on all."""
        share = self.share(num_episodes)
        records = run_episodes(env, policy, share, self.seed(seed))[0] if share else []
        gathered = [record for part in self.all_gather_object(records) for record in part]
        return summarise(gathered)

    # --------------------------------------------------------------------------- checkpoints
    def merged_payload(self, payload: dict[str, Any]) -> dict[str, Any] | None:
        """On rank 0, `payload` with every rank's episode counters and RNG states (None elsewhere)."""
        if self.world_size == 1:
            return payload
        local = {
            "env_episode_count": payload["env_episode_count"],
            "rng": {"rng": payload["rng"], "random_policy_rng": payload["random_policy_rng"]},
        }
        parts = self.gather_object(local)
        if not self.is_main:
            return None
        return {
            **payload,
            "world_size": self.world_size,
            "num_envs": int(payload["num_envs"]) * self.world_size,
            "env_episode_count": np.concatenate([p["env_episode_count"] for p in parts]),
            "rank_rng": [p["rng"] for p in parts],
        }

    def save_latest(
        self, checkpoints: CheckpointManager, payload: dict[str, Any], buffer: TensorDictReplayBuffer, env_steps: int
    ) -> None:
        """Rank 0 writes `latest.pt` with every rank's replay shard as one buffer (module docstring)."""
        if self.world_size == 1:
            checkpoints.save_latest(payload, buffer, env_steps)
            return
        merged = self.merged_payload(payload)
        columns = self.gather_object(stored_columns(buffer))
        if self.is_main:
            combined = None
            if all(part is not None for part in columns):
                combined = columns_buffer(torch.cat(columns, dim=0), replay_rows(buffer), buffer.sampler.slice_len)
            checkpoints.save_latest(merged, combined, env_steps)
        self.barrier()  # no rank runs on (or ends the job) before the checkpoint is on disk

    def save_best(self, checkpoints: CheckpointManager, payload: dict[str, Any]) -> None:
        merged = self.merged_payload(payload)
        if self.is_main:
            checkpoints.save_best(merged)
        self.barrier()

    def load_latest(
        self, checkpoints: CheckpointManager, buffer: TensorDictReplayBuffer, num_envs: int, seed: int
    ) -> dict[str, Any]:
        """Read `latest.pt`, fill `buffer` with this rank's shard, and return the payload as this rank's
        view (its episode counters, RNG states and `num_envs`) for `training.restore`."""
        payload = checkpoints.load_latest(None)
        saved_columns = int(payload["num_envs"])
        if self.world_size == 1 and saved_columns == num_envs:
            checkpoints.load_replay(payload, buffer)  # the one-process layout: exactly as stored
        elif payload.get("replay_dir"):
            rows = int(payload["settings"]["replay_capacity"]) // saved_columns
            saved = make_replay_buffer(rows * saved_columns, saved_columns, buffer.sampler.slice_len, 1)
            checkpoints.load_replay(payload, saved)
            columns = stored_columns(saved)
            del saved
            if columns is not None:
                fill_shard(buffer, columns, self.rank, self.world_size, num_envs)
        return rank_view(payload, self.rank, num_envs, seed)


def _renormalise_every_row(module: nn.Embedding, args: tuple) -> None:
    """Forward pre-hook: `max_norm` applied to all rows (not just the looked-up ones), identically on all ranks."""
    del args
    with torch.no_grad():
        rows = torch.arange(module.num_embeddings, device=module.weight.device)
        torch.embedding_renorm_(module.weight, rows, module.max_norm, module.norm_type)


def init_data_parallel(options: dict[str, Any] | None, device: str) -> DataParallel:
    """Join the process group that a launcher (torchrun, elastic, submitit) describes in the environment.

    Without one (no WORLD_SIZE, or 1) this is a single process and no group is made. A group set
    up by the caller beforehand is used as it is.
    """
    opts = DistributedOptions.from_dict(options)
    if dist.is_available() and dist.is_initialized():
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        backend = dist.get_backend()
        return DataParallel(
            rank=dist.get_rank(),
            world_size=dist.get_world_size(),
            local_rank=local_rank,
            device=_rank_device(device, local_rank),
            backend=backend,
            object_group=dist.new_group(backend="gloo") if backend == "nccl" else None,
        )
    if "WORLD_SIZE" not in os.environ and _launched_by_submitit():
        from submitit.helpers import TorchDistributedEnvironment  # hydra-submitit-launcher's dependency

        TorchDistributedEnvironment().export(set_cuda_visible_devices=False)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DataParallel(device=device)
    backend = resolve_backend(opts.backend, device)
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = _rank_device(device, local_rank)
    if backend == "nccl":
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")  # NVLink multicast off (see README)
        torch.cuda.set_device(torch.device(device))
    dist.init_process_group(backend, timeout=datetime.timedelta(seconds=opts.timeout_s))
    return DataParallel(
        rank=dist.get_rank(),
        world_size=dist.get_world_size(),
        local_rank=local_rank,
        device=device,
        backend=backend,
        owns_group=True,
        object_group=dist.new_group(backend="gloo") if backend == "nccl" else None,
    )


# ------------------------------------------------------------------------------------------ replay shards
def replay_rows(buffer: TensorDictReplayBuffer) -> int:
    """Time rows the buffer's storage can hold (its capacity over its columns)."""
    storage = buffer.storage
    columns = int(storage.shape[1]) if len(buffer) else None
    if columns is None:
        raise ValueError("replay_rows needs a buffer that holds data (its column count comes from the data)")
    return int(storage.max_size) // columns


def stored_columns(buffer: TensorDictReplayBuffer) -> TensorDictBase | None:
    """The stored steps of every column, oldest first: [columns, rows] (None for an empty buffer)."""
    if len(buffer) == 0:
        return None
    data = buffer.storage[:]  # [rows, columns], in storage order
    rows = data.shape[0]
    written = rows_written(buffer)
    if written > rows:  # the ring has wrapped: the oldest row is the next one to be overwritten
        order = (torch.arange(rows) + written % rows) % rows
        data = data[order]
    return data.transpose(0, 1).contiguous().to("cpu")  # checkpoints and object gathers go through the host


def columns_buffer(columns: TensorDictBase, rows: int, sequence_length: int) -> TensorDictReplayBuffer:
    """An in-memory replay buffer holding `columns` [C, R] as its C columns (for saving or reading)."""
    buffer = make_replay_buffer(rows * columns.shape[0], columns.shape[0], sequence_length, 1)
    buffer.extend(columns[:, -rows:])
    return buffer


def fill_shard(
    buffer: TensorDictReplayBuffer, columns: TensorDictBase, rank: int, world_size: int, num_envs: int
) -> None:
    """Put rank `rank`'s part of stored `columns` [C, R] into its empty `buffer` of `num_envs` columns.

    C = world_size * num_envs: the rank's own columns, every step. Otherwise the columns, one after
    another (each ending a segment), are cut into world_size contiguous parts and the rank's part
    into num_envs columns (`replay.add_trajectories`); the newest steps are kept where the rank's
    capacity is smaller.
    """
    capacity = int(buffer.storage.max_size)
    if columns.shape[0] == world_size * num_envs:
        mine = columns[rank * num_envs : (rank + 1) * num_envs]
        buffer.extend(mine[:, -(capacity // num_envs) :].to(buffer.storage.device))
        return
    columns = columns.clone()
    columns[SEGMENT_END_KEY][:, -1] = True
    stream = columns.reshape(-1)
    total = stream.shape[0]
    part = stream[total * rank // world_size : total * (rank + 1) // world_size]
    part = part[-(capacity // num_envs) * num_envs :]
    if part.shape[0] >= num_envs:
        add_trajectories(buffer, part, num_columns=num_envs)


def rank_view(payload: dict[str, Any], rank: int, num_envs: int, seed: int) -> dict[str, Any]:
    """`payload` as rank `rank` of a run with `num_envs` environments per rank restores it.

    Episode counters of global environments rank * num_envs ... that the checkpoint had are kept
    (others start at 0); RNG states are the same rank's, or fresh (`fresh_rng_states`).
    """
    saved_counts = np.asarray(payload["env_episode_count"], dtype=np.int64)
    ids = np.arange(rank * num_envs, (rank + 1) * num_envs)
    counts = np.zeros(num_envs, dtype=np.int64)
    known = ids < saved_counts.size
    counts[known] = saved_counts[ids[known]]
    states = payload.get("rank_rng") or [{"rng": payload["rng"], "random_policy_rng": payload["random_policy_rng"]}]
    mine = states[rank] if rank < len(states) else fresh_rng_states(seed, rank, payload["counters"]["env_steps"])
    return {**payload, "num_envs": num_envs, "env_episode_count": counts, **mine}


# ------------------------------------------------------------------------------------------ launching
def launch_local(fn: Callable[..., Any], nproc: int, *args: Any) -> list[Any]:
    """Run `fn(*args)` in `nproc` new local processes as one group; returns their results by rank.

    The machinery of `torchrun --standalone --nproc_per_node=nproc` (torch.distributed.elastic),
    on the loopback interface. `fn` must be importable (module level) for the spawned processes.
    """
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    if not isinstance(nproc, int) or nproc < 1:
        raise ValueError(f"nproc = {nproc!r} is invalid; must be an int >= 1")
    config = LaunchConfig(
        min_nodes=1,
        max_nodes=1,
        nproc_per_node=nproc,
        run_id=f"thrombonav-{uuid.uuid4().hex[:12]}",
        rdzv_backend="c10d",
        rdzv_endpoint="127.0.0.1:0",
        local_addr="127.0.0.1",
        max_restarts=0,
        start_method="spawn",
    )
    results = elastic_launch(config, fn)(*args)
    return [results[rank] for rank in range(nproc)]


def launch(fn: Callable[[dict[str, Any]], Any], cfg: dict[str, Any]) -> Any:
    """`fn(cfg)` in this process, or, for `distributed.nproc_per_node` N > 1 outside a launcher, in N
    local ranks (`launch_local`); returns rank 0's result."""
    nproc = DistributedOptions.from_dict(cfg.get("distributed")).nproc_per_node
    if nproc == 1 or already_launched():
        return fn(cfg)
    return launch_local(fn, nproc, cfg)[0]


class QuietLogger:
    """The logger of ranks other than 0 (rank 0 alone writes metrics.csv, TensorBoard and the console)."""

    def log(self, scalars: dict[str, float], env_steps: int) -> None:
        del scalars, env_steps

    def progress(self, env_steps: int, updates: int, steps_per_s: float, updates_per_s: float) -> None:
        del env_steps, updates, steps_per_s, updates_per_s

    def close(self) -> None:
        pass
