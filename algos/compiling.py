"""`torch.compile` and CUDA graphs for the agents' updates and the TD-MPC2 planner.

TorchRL's and LeanRL's SAC (Huang et al., LeanRL 2024) compile the update and replay it as a CUDA
graph; the official TD-MPC2 reports ~4.5x from `torch.compile` + CUDA graphs. An agent compiles
each hot function (loss forward with its backward, the optimiser step, the planner) as one graph
with `fullgraph=True`, so a graph break is an error rather than a silent slowdown, and with static
shapes (`dynamic=False`: one specialisation per batch shape, which CUDA graphs need anyway).

Settings (the `agent:` section of configs/algo/*.yaml):
- `compile`: off by default (on CPU, inductor needs minutes to build the TD-MPC2 update);
- `compile_mode`: torch.compile's inductor mode; "reduce-overhead" and "max-autotune" add CUDA
  graphs (inductor's cudagraph trees);
- `compile_backend`: "inductor" (default), "cudagraphs" (CUDA graphs of the captured graph without
  inductor's kernels), or the debug backends "aot_eager" / "eager" (capture only: the tests use
  them to check graph capture and numerics cheaply).

Functions compiled here must not sync with the host (no `.item()`, no data-dependent shapes):
scalars for logging stay on the device until the training loop reads them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch.utils._pytree import tree_map

from kernels.checks import require_valid

COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
COMPILE_BACKENDS = ("inductor", "cudagraphs", "aot_eager", "eager")
_CUDAGRAPH_MODES = ("reduce-overhead", "max-autotune")


@dataclass(frozen=True)
class CompileOptions:
    """Whether and how to compile; `wrap(fn)` returns `fn` itself when `enabled` is false."""

    enabled: bool = False
    mode: str = "default"
    backend: str = "inductor"

    def __post_init__(self) -> None:
        checks = [
            ("compile", isinstance(self.enabled, bool), "true or false"),
            ("compile_mode", self.mode in COMPILE_MODES, f"one of {COMPILE_MODES}"),
            ("compile_backend", self.backend in COMPILE_BACKENDS, f"one of {COMPILE_BACKENDS}"),
            (
                "compile_mode",
                self.mode == "default" or self.backend == "inductor",
                f"'default' with compile_backend {self.backend!r} (other modes apply to 'inductor' only)",
            ),
        ]
        require_valid("", checks, {"compile": self.enabled, "compile_mode": self.mode, "compile_backend": self.backend})

    @property
    def cudagraphs(self) -> bool:
        """Whether compiled functions replay CUDA graphs (their outputs are then reused buffers)."""
        return self.enabled and (self.backend == "cudagraphs" or self.mode in _CUDAGRAPH_MODES)

    def wrap(self, fn: Callable) -> Callable:
        """`fn` compiled as one static-shape graph (or `fn` itself when compilation is off)."""
        if not self.enabled:
            return fn
        kwargs = {"mode": self.mode} if self.backend == "inductor" else {}
        compiled = torch.compile(fn, backend=self.backend, fullgraph=True, dynamic=False, **kwargs)
        if not self.cudagraphs:
            return compiled

        def replay(*args, **kw):
            # A CUDA-graph replay overwrites the previous replay's outputs: mark the step, and
            # clone what is returned so that callers may keep it (plan means, logged losses).
            torch.compiler.cudagraph_mark_step_begin()
            out = compiled(*args, **kw)
            if isinstance(out, TensorDictBase):
                return out.clone()
            return tree_map(lambda x: x.clone() if isinstance(x, torch.Tensor) else x, out)

        return replay


class CompiledAgentSettings:
    """Mixin for agent settings with `compile`, `compile_mode` and `compile_backend` fields."""

    @property
    def compile_options(self) -> CompileOptions:
        """The three fields as `CompileOptions` (which checks them)."""
        return CompileOptions(self.compile, self.compile_mode, self.compile_backend)
