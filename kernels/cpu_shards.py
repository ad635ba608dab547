"""Splitting a batch over CPU threads: shard bounds, per-shard views of batch arrays, a worker pool.

Warp runs a CPU kernel's threads one after another on the launching thread, so one launch uses
one core. `wp.launch` on the CPU releases the GIL while the kernel runs, however, so kernels
launched from several Python threads on disjoint arrays run on several cores at once. The rod
solver (`kernels/rod_solver.py`) uses this: its environments are independent, so it steps
contiguous ranges of them from separate threads, each through views of the batch's arrays.
"""

from __future__ import annotations

import dataclasses
import os
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import warp as wp

#: Upper bound of the automatic thread count (`cpu_threads = 0`): beyond it the launches' Python
#: side, which holds the GIL, dominates the kernels of a shard anyway.
MAX_AUTO_THREADS = 8


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def local_processes() -> int:
    """Processes sharing this machine's cores: a launcher's LOCAL_WORLD_SIZE (torchrun sets it), else 1."""
    try:
        return max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    except ValueError:
        return 1


def resolve_threads(requested: int) -> int:
    """Thread count for a `cpu_threads` setting: 0 = automatic, this process's share of the
    available cores (data-parallel ranks on one machine split them), capped."""
    if requested == 0:
        return max(1, min(available_cores() // local_processes(), MAX_AUTO_THREADS))
    return requested


def shard_bounds(num_envs: int, num_shards: int) -> list[tuple[int, int]]:
    """Contiguous [start, stop) ranges covering 0..num_envs, sizes differing by at most one."""
    if not 1 <= num_shards <= num_envs:
        raise ValueError(f"num_shards = {num_shards} is invalid for {num_envs} environments; must be in [1, num_envs]")
    cuts = [k * num_envs // num_shards for k in range(num_shards + 1)]
    return list(zip(cuts[:-1], cuts[1:], strict=True))


def slice_envs(obj, start: int, stop: int, num_envs: int):
    """A copy of dataclass `obj` whose Warp arrays are views of environments [start, stop).

    Every `wp.array` field must be per environment (first dimension `num_envs`); other fields
    (a wall field, a dict, None) are shared, not copied. The views alias the batch's memory, so
    kernels launched on them write into the batch.
    """
    values = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, wp.array):
            if value.ndim < 1 or value.shape[0] != num_envs:
                raise ValueError(
                    f"{type(obj).__name__}.{f.name} has shape {value.shape}; a per-environment array of a "
                    f"{num_envs}-environment batch must have first dimension {num_envs}"
                )
            value = value[start:stop]
        values[f.name] = value
    return type(obj)(**values)


class ShardPool:
    """Runs one function per shard, shard 0 on the calling thread and the others on persistent workers."""

    def __init__(self, num_shards: int, name: str = "cpu-shard") -> None:
        self.num_shards = num_shards
        self._pool = ThreadPoolExecutor(max_workers=max(1, num_shards - 1), thread_name_prefix=name)
        weakref.finalize(self, self._pool.shutdown, wait=False)

    def run(self, fn: Callable[[int], None]) -> None:
        """Call `fn(k)` for every shard k and wait for all; the first error is re-raised after all finished."""
        futures = [self._pool.submit(fn, k) for k in range(1, self.num_shards)]
        errors: list[BaseException] = []
        try:
            fn(0)
        except BaseException as exc:  # noqa: BLE001 - re-raised below, after the workers finished
            errors.append(exc)
        for future in futures:
            exc = future.exception()
            if exc is not None:
                errors.append(exc)
        if errors:
            raise errors[0]


def split_by_counts(items: Sequence, counts: Sequence[int]) -> list:
    """Consecutive pieces of `items` with the given lengths (a per-shard split of env-ordered data)."""
    pieces, start = [], 0
    for count in counts:
        pieces.append(items[start : start + count])
        start += count
    if start != len(items):
        raise ValueError(f"split_by_counts: counts {list(counts)} sum to {start}, but {len(items)} items given")
    return pieces
