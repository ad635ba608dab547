"""Episode starts relaxed ahead of their resets, so that a reset copies a relaxed state in.

After a reset the devices lie straight along a centreline and must relax against the walls before
the first observation (`RodSolver.settle`). On a GPU that relaxation is latency-bound: it costs
about half a step however few environments reset, every step (BENCHMARKS.md, TorchRL profile).
The environment already draws each environment's next episode ahead of its reset
(`EnvConfig.predraw_episodes`); with `EnvConfig.presettle_episodes` it also relaxes that start here,
in a second batch of the same size whose row i holds environment i's next start. On CUDA the
relaxation runs on a side stream, where it overlaps the step; the reset then copies row i over.
Each environment's arithmetic is its own, so the relaxed state is bitwise the one the reset would
have computed (tests/envs/test_relaxed_starts.py).
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
import warp as wp

from envs.simulation import BatchSimulator, EpisodeStart


class RelaxedStarts:
    """A second batch mirroring `sim`, holding each environment's next start, relaxed."""

    def __init__(self, sim: BatchSimulator) -> None:
        self.batch = BatchSimulator(
            sim.vasculatures,
            sim.num_envs,
            sim.torch_device,
            sim.solver.config,
            catheter=sim.model.catheter,
            wire=sim.model.wire,
            scale_range=sim.scale_range,
            walls=sim.walls,
            settle_substeps=sim.settle_substeps,
            settle_dt=sim.settle_dt,
        )
        self.episode = np.full(sim.num_envs, -1, dtype=np.int64)  # episode number relaxed in row i, -1 none
        cuda = sim.torch_device.type == "cuda"
        self._stream = torch.cuda.Stream(device=sim.torch_device) if cuda else None
        self._relaxed = torch.cuda.Event() if cuda else None  # the side stream's last relaxation
        self._copied = torch.cuda.Event() if cuda else None  # the main stream's last copy out
        self._copied_recorded = False

    def clear(self) -> None:
        self.episode[:] = -1

    @contextlib.contextmanager
    def _side_stream(self):
        if self._stream is None:
            yield
            return
        with torch.cuda.stream(self._stream), wp.ScopedStream(wp.stream_from_torch(self._stream)):
            yield

    def relax(self, env_ids: np.ndarray, numbers: np.ndarray, starts: list[EpisodeStart]) -> None:
        """Reset rows `env_ids` to the starts of these episode numbers and relax them (asynchronous on CUDA)."""
        env_ids = np.asarray(env_ids, dtype=np.int64)
        with self._side_stream():
            if self._copied_recorded:  # a row is not overwritten before the main stream has copied it out
                torch.cuda.current_stream().wait_event(self._copied)
            self.batch.reset(env_ids, starts, None)
            if self._relaxed is not None:
                self._relaxed.record()
        self.episode[env_ids] = numbers

    def ready(self, env_ids: np.ndarray, numbers: np.ndarray) -> np.ndarray:
        """Which of `env_ids` have the start of episode `numbers` relaxed."""
        return self.episode[np.asarray(env_ids, dtype=np.int64)] == np.asarray(numbers)

    def reset_from(self, sim: BatchSimulator, env_ids: np.ndarray, starts: list[EpisodeStart], targets_mm) -> None:
        """`sim.reset` of ready environments: their relaxed rows are copied in (on the current stream)."""
        if self._relaxed is not None:
            torch.cuda.current_stream().wait_event(self._relaxed)
        sim.reset(env_ids, starts, targets_mm, relaxed=self.batch)
        if self._copied is not None:
            self._copied.record()
            self._copied_recorded = True
        self.episode[np.asarray(env_ids, dtype=np.int64)] = -1
