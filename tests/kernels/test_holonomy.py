"""The bending forces of a moving rest turning vector (`kernels.rod_kernels.holonomy_forces`).

The position solve holds each hinge's rest turning vector fixed; `holonomy_forces` adds what that
leaves out of the bending energy's gradient. Checked here against central finite differences of the
energy itself, written independently in numpy: Bishop frames transported from the first edge, each
hinge's rest turning built from its incoming tangent, that frame rolled by a fixed angle, and a
fixed turning angle. The full gradient minus the lagged part (rest turning held fixed) must equal
minus the kernel's added load at every free node.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import kernels.rod_kernels as K

NODES = 12
TOLERANCE = 1e-6  # of the largest gradient component; finite differences of float64 reach ~1e-9


def _transport(d: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Rotate d (normal to t1) by the rotation taking t1 to t2 about t1 x t2 (Rodrigues)."""
    axis = np.cross(t1, t2)
    s, c = np.linalg.norm(axis), float(t1 @ t2)
    if s < 1e-15:
        return d
    k = axis / s
    return d * c + np.cross(k, d) * s + k * (k @ d) * (1 - c)


class _Rod:
    """A free curved chain with random stiffness, rest lengths, rest angles and rolls."""

    def __init__(self, rng: np.random.Generator):
        self.rest = rng.uniform(0.8, 1.2, NODES - 1)
        self.stiffness = rng.uniform(0.5, 2.0, NODES)
        self.stiffness[[0, -1]] = 0.0  # no hinge at the chain's ends
        self.angle = rng.uniform(-0.4, 0.4, NODES)
        self.roll = rng.uniform(-np.pi, np.pi, NODES)
        self.normal = np.array([1.0, 0.3, 0.2])
        self.x = np.cumsum(rng.normal(0.0, 0.3, (NODES, 3)) + np.array([0.0, 0.0, 1.0]), axis=0)

    def rest_turning(self, x: np.ndarray) -> np.ndarray:
        edges = np.diff(x, axis=0)
        u = edges / np.linalg.norm(edges, axis=1, keepdims=True)
        d1 = self.normal - u[0] * (self.normal @ u[0])
        frames = [d1 / np.linalg.norm(d1)]
        for j in range(1, NODES - 1):
            frames.append(_transport(frames[-1], u[j - 1], u[j]))
        rho = np.zeros((NODES, 3))
        for p in range(1, NODES - 1):
            d1, d2 = frames[p - 1], np.cross(u[p - 1], frames[p - 1])
            m1 = d1 * np.cos(self.roll[p]) + d2 * np.sin(self.roll[p])
            rho[p] = u[p - 1] * (np.cos(self.angle[p]) - 1.0) + m1 * np.sin(self.angle[p])
        return rho

    def residuals(self, x: np.ndarray, rho: np.ndarray) -> np.ndarray:
        edges = np.diff(x, axis=0) / self.rest[:, None]
        res = np.zeros((NODES, 3))
        res[1:-1] = edges[1:] - edges[:-1] - rho[1:-1]
        return res

    def energy(self, x: np.ndarray) -> float:
        res = self.residuals(x, self.rest_turning(x))
        return float(0.5 * np.sum(self.stiffness * np.sum(res * res, axis=1)))

    def lagged_gradient(self, x: np.ndarray) -> np.ndarray:
        """Gradient with every rest turning vector held at its value at x (what the solve sees)."""
        res = self.residuals(x, self.rest_turning(x)) * self.stiffness[:, None]
        grad = np.zeros_like(x)
        for p in range(1, NODES - 1):
            grad[p + 1] += res[p] / self.rest[p]
            grad[p] -= res[p] * (1.0 / self.rest[p] + 1.0 / self.rest[p - 1])
            grad[p - 1] += res[p] / self.rest[p - 1]
        return grad

    def gradient(self, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
        grad = np.zeros_like(x)
        for i in range(NODES):
            for k in range(3):
                step = np.zeros_like(x)
                step[i, k] = h
                grad[i, k] = (self.energy(x + step) - self.energy(x - step)) / (2.0 * h)
        return grad


def _kernel_load(rod: _Rod, free: np.ndarray) -> np.ndarray:
    """The load `holonomy_forces` adds at each chain node (one environment, zero load before)."""
    chain = K.ChainInfo()
    chain.count = NODES  # every other field 0: a chain of catheter nodes 0 .. NODES-1, none clamped
    rest_len = np.zeros((1, NODES))
    rest_len[0, :-1] = rod.rest
    record = K.Chain()  # only what the kernel reads; it adds its load to `fext`
    record.info = wp.array([chain], dtype=K.ChainInfo)
    record.x = wp.array(rod.x[None], dtype=wp.vec3d)
    record.edge_len = wp.array(rest_len, dtype=wp.float64)
    record.free = wp.array(free[None].astype(np.int32), dtype=wp.int32)
    record.B = wp.array(rod.stiffness[None], dtype=wp.float64)
    record.dtbar = wp.array(rod.rest_turning(rod.x)[None], dtype=wp.vec3d)
    record.fext = wp.zeros((1, NODES), dtype=wp.vec3d)
    wp.launch(K.holonomy_forces, dim=1, inputs=[record, wp.zeros(1, dtype=wp.int32)], device="cpu")
    load = record.fext
    return load.numpy()[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_holonomy_forces_complete_the_bending_gradient(seed):
    rod = _Rod(np.random.default_rng(seed))
    free = np.ones(NODES, bool)
    free[:2] = False  # the first edge is clamped, as in the sheath: its frame is the reference
    missing = rod.gradient(rod.x) - rod.lagged_gradient(rod.x)
    load = _kernel_load(rod, free)
    scale = np.abs(rod.gradient(rod.x)).max()
    error = np.abs(load[free] + missing[free]).max() / scale
    assert np.abs(missing[free]).max() > 0.01 * scale, "the test rod must need the correction"
    assert error < TOLERANCE, f"holonomy load vs finite differences: max error {error:.3g} of the gradient"
    assert not load[~free].any(), "clamped nodes must get no load"
