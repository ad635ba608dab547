"""Replay of fixed launch sequences as CUDA graphs, keyed by their scalar arguments.

Warp records a sequence of launches on a CUDA device with `wp.ScopedCapture` and replays it with
`wp.capture_launch`, which removes the per-launch host cost (the simulator's sub-step loop is about
100 launches per environment step). Captured graphs read whatever their arrays hold at replay time,
so inputs are passed by writing into persistent arrays before `run`. On the CPU the launches run
directly.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import warp as wp


class GraphCache:
    """Runs `launches()` for a key: eagerly on CPU; on CUDA once eagerly, then as a captured graph."""

    def __init__(self, device, enabled: bool = True) -> None:
        self.device = wp.get_device(device)
        self.enabled = bool(enabled) and self.device.is_cuda
        self._graphs: dict[Hashable, object] = {}

    def run(self, key: Hashable, arrays: tuple, launches: Callable[[], None]) -> None:
        """Execute `launches` (a function that only launches kernels on `arrays`' buffers).

        A graph is recorded per `key` and per identity of the objects in `arrays` (state, control,
        scene), which the cache keeps alive so that their buffers stay the ones recorded.
        """
        if not self.enabled:
            launches()
            return
        full_key = (key, tuple(id(a) for a in arrays))
        entry = self._graphs.get(full_key)
        if entry is not None:
            wp.capture_launch(entry[0])
            return
        launches()  # a real run first: loads the modules, which capture cannot do
        with wp.ScopedCapture(device=self.device) as capture:  # records without running
            launches()
        self._graphs[full_key] = (capture.graph, arrays)

    def clear(self) -> None:
        self._graphs.clear()
