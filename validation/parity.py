"""The CPU/CUDA parity scenario: fixed episodes and a fixed action sequence, replayed on any device.

Four environments (patients P01/P02, the env's seeded episodes), `PARITY_STEPS` steps of mostly
pushing actions into wall contact. `scripts/gpu_check.py` compares a CUDA run with a CPU reference
file; `tests/envs/test_simulation_continuity.py` uses it to check that the step is continuous in
the state (a tiny displacement gives a tiny change), the property that makes devices agree.
"""

from __future__ import annotations

import numpy as np
import torch

from envs.config import EnvConfig
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv

PARITY_STEPS = 100


def parity_actions() -> np.ndarray:
    """(PARITY_STEPS, 4, ACTION_DIM) float32 actions, fixed by their own seed."""
    rng = np.random.default_rng(12345)
    actions = rng.uniform(-0.3, 1.0, size=(PARITY_STEPS, 4, ACTION_DIM)).astype(np.float32)
    actions[:, :, [1, 3]] *= 0.3  # mostly pushing, a little rotation
    return actions


#: Size of the node perturbation (mm) of the CPU sensitivity run written with the reference.
SENSITIVITY_EPS_MM = 1e-9
#: A perturbation of the size at which another device's rounding enters: float32 wall queries at
#: coordinates of ~500 mm resolve ~3e-5 mm. The CPU run moved by this much is the reference's
#: "rounding envelope": how far the same scenario drifts on the CPU itself from such a difference.
ROUNDING_EPS_MM = 1e-4
#: Noise patterns of that move in the reference; the envelope is their widest drift.
ROUNDING_SEEDS = (1, 2, 3, 4)
#: Floor (mm) under the envelope, so that steps where the CPU runs agree exactly do not divide by 0.
ENVELOPE_FLOOR_MM = 1e-5
#: After one step, another device may differ from the CPU by at most this many times the CPU's own
#: difference under a `ROUNDING_EPS_MM` move (a 10% change of the friction coefficient gives ~70).
FIRST_STEP_RATIO = 10.0
#: Over the scenario's steps, the median of that ratio (per environment) may be at most this.
MEDIAN_RATIO = 3.0


def envelope_ratios(tips: np.ndarray, reference: np.ndarray, rounding: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per environment: (first-step ratio, median ratio over the steps) of a device's wire-tip
    distance from the CPU reference to the CPU's own widest distance under `ROUNDING_EPS_MM` moves.

    Contact-rich rods amplify rounding chaotically (a pushed catheter buckles to either side), so
    two devices cannot follow one trajectory for long; what they can do is diverge no faster than
    the CPU diverges from itself. Ratios near 1 mean "as close as rounding allows"; a change of the
    contact or friction mechanics gives large ratios from the first step on (one of the velocity
    damping alone does not show in this scenario's first step). `tips`, `reference`:
    (steps, E, 3); `rounding`: (patterns, steps, E, 3), the CPU runs moved by `ROUNDING_SEEDS`.
    """
    device_err = np.linalg.norm(tips - reference, axis=-1)
    drift = np.linalg.norm(rounding - reference[None], axis=-1).max(axis=0)
    envelope = np.maximum(drift, ENVELOPE_FLOOR_MM)
    ratio = device_err / envelope
    return ratio[0], np.median(ratio, axis=0)


def rounding_runs(steps: int = PARITY_STEPS) -> np.ndarray:
    """(patterns, steps, 4, 3) wire tips of the CPU runs moved by `ROUNDING_EPS_MM`, one per seed."""
    return np.stack([run_parity("cpu", ROUNDING_EPS_MM, steps, noise_seed=seed)[0] for seed in ROUNDING_SEEDS])


def run_parity(
    device: str,
    perturb_mm: float = 0.0,
    steps: int = PARITY_STEPS,
    rod_options: dict | None = None,
    noise_seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Wire tips (steps, 4, 3) and final nodes of the parity scenario; optionally with every node
    displaced by `perturb_mm` (Gaussian, seeded by `noise_seed`) after the reset, to measure how fast
    contact amplifies it, and with `RodSolverConfig` values changed (`rod_options`, e.g. the parallel
    solver paths)."""
    config = EnvConfig(patients=("P01", "P02"))
    if rod_options:
        config = config.with_rod(**rod_options)
    env = ThromboNavEnv(batch_size=[4], device=device, config=config, seed=7)
    td = env.reset()
    if perturb_mm:
        noise = torch.randn(env.sim.x.shape, generator=torch.Generator().manual_seed(noise_seed), dtype=env.sim.x.dtype)
        env.sim.x.add_(perturb_mm * noise.to(env.sim.x.device))
    tips = []
    for action in parity_actions()[:steps]:
        td["action"] = torch.as_tensor(action, device=env.device)
        td = env.step(td)["next"]
        tips.append(env.sim.wire_tip().cpu().numpy().copy())
    return np.stack(tips), env.sim.x.cpu().numpy().copy()
