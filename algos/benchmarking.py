"""Timing a learner's phases for the benchmark scripts: collection with the exploring policy, storing, updates.

`scripts/bench_train.py`, `bench_distributed.py` and `bench_tdmpc2.py` measure the same loop as
`algos/training.py` runs it: a TorchRL `Collector` steps the batched env with the agent's exploring
policy, the steps go into the sequence replay (`algos/replay.py`), and the agent makes its updates
on sampled sub-trajectories. The first batch (allocation, kernel and graph compilation) is kept out
of the rates. Every reading of the clock follows a CUDA synchronisation; a data-parallel run passes
a clock that also waits for every rank (`barrier_clock`). Nothing here is asserted by tests: the
rates are machine facts and go to BENCHMARKS.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torchrl.collectors import Collector

from algos.replay import sample_sequences, transitions_for_replay

#: Seconds a piece of work took (the clock brackets it with whatever waiting it needs).
Clock = Callable[[Callable[[], Any]], float]


def sync(device: torch.device | str) -> None:
    """Wait for queued CUDA work on `device`; nothing on the CPU."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def wall_clock(device: torch.device | str) -> Clock:
    """Wall time of `work()`, CUDA synchronised before and after."""

    def clock(work: Callable[[], Any]) -> float:
        sync(device)
        start = time.perf_counter()
        work()
        sync(device)
        return time.perf_counter() - start

    return clock


def barrier_clock(group, device: torch.device | str) -> Clock:
    """Wall time from a barrier before `work()` to a barrier after it: the slowest rank's time.

    `group` is an `algos.distributed.group.DataParallel` (anything with `barrier()`)."""
    inner = wall_clock(device)

    def clock(work: Callable[[], Any]) -> float:
        group.barrier()

        def bracketed() -> None:
            work()
            sync(device)
            group.barrier()

        return inner(bracketed)

    return clock


def timed_calls(fn: Callable[[], Any], repeats: int, warmup: int, device: torch.device | str) -> tuple[float, float]:
    """(seconds of the first call, mean seconds per call over `repeats` after `warmup` calls in all)."""
    clock = wall_clock(device)
    first = clock(fn)
    for _ in range(warmup - 1):
        fn()
    return first, clock(lambda: [fn() for _ in range(repeats)]) / repeats


@dataclass(frozen=True)
class PhaseTimes:
    """Seconds spent in each phase over the timed batches (the first batch excluded)."""

    env_steps: int
    updates: int
    collect_s: float
    store_s: float
    update_s: float
    first_batch_s: float

    @property
    def collect_steps_per_s(self) -> float:
        """Exploration steps/s of the collector alone (simulation and acting)."""
        return self.env_steps / self.collect_s

    @property
    def updates_per_s(self) -> float:
        return self.updates / self.update_s if self.updates else float("nan")

    @property
    def loop_steps_per_s(self) -> float:
        """Exploration steps/s of the whole loop: collect, store and the updates between batches."""
        return self.env_steps / (self.collect_s + self.store_s + self.update_s)


def time_training_phases(
    env,
    policy,
    buffer,
    update: Callable[[Any], Any],
    *,
    sequence_length: int,
    replay_keys: Sequence[str],
    steps_per_env: int,
    updates_per_batch: int,
    batches: int = 1,
    warmup_updates: int | None = None,
    fill_to: int = 0,
    replay_device: torch.device | str | None = None,
    clock: Clock,
) -> PhaseTimes:
    """Run collect -> store -> updates for one warm-up batch and `batches` timed ones.

    Each batch is `steps_per_env` collector steps of every environment; after it come
    `updates_per_batch` updates, each on a fresh sample of `sequence_length`-step sub-trajectories
    (`update(sample)`). The warm-up batch makes `warmup_updates` updates (default: as many as a
    timed batch). With `fill_to`, the replay is then filled to that many transitions by repeating
    the warm-up batch, so sampling gathers from a buffer of a real run's size. The env stays open.
    """
    num_envs = env.batch_size[0]
    collector = Collector(env, policy, frames_per_batch=num_envs * steps_per_env, total_frames=-1)
    batches_iter = iter(collector)
    place = (lambda data: data.to(replay_device)) if replay_device is not None else (lambda data: data)

    def store(data) -> Any:
        stored = place(transitions_for_replay(data, replay_keys))
        buffer.extend(stored)
        return stored

    def updates(count: int) -> None:
        for _ in range(count):
            update(sample_sequences(buffer, sequence_length))

    def warm_up() -> None:
        warm = store(next(batches_iter))
        while fill_to and len(buffer) + warm.numel() <= fill_to:
            buffer.extend(warm)
        updates(updates_per_batch if warmup_updates is None else warmup_updates)

    first_batch_s = clock(warm_up)
    collect_s = store_s = update_s = 0.0
    steps = 0
    collected: list = []
    for _ in range(batches):
        collected.clear()
        collect_s += clock(lambda: collected.append(next(batches_iter)))
        store_s += clock(lambda: store(collected[0]))
        update_s += clock(lambda: updates(updates_per_batch))
        steps += collected[0].numel()
    collector.shutdown(close_env=False)
    return PhaseTimes(steps, batches * updates_per_batch, collect_s, store_s, update_s, first_batch_s)


def time_agent_phases(env, agent, buffer, **options) -> PhaseTimes:
    """`time_training_phases` for an `algos.agent.Agent`: its exploring policy, its update and its
    sequence shape; `options` are the rest of `time_training_phases`' keywords."""
    return time_training_phases(
        env,
        agent.policy(explore=True),
        buffer,
        agent.update,
        sequence_length=agent.sequence_length,
        replay_keys=agent.recurrent_keys,
        **options,
    )
