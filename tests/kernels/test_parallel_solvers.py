"""The parallel-within-environment paths of the rod solver, for GPUs, against the sequential ones.

- `linear_solver = "cyclic_reduction"` (`kernels/parallel_newton.py`): against a dense solve of the
  same system (numpy) and against the sequential factorisation;
- `frames_solver = "parallel_scan"` (`kernels/parallel_frames.py`): frames, twist step and rest
  turning against the sequential kernel, and its twist sums bit for bit given the same frames;
- both, through the solver: one environment step, the rod reference cases and a short soak.

The paths agree to rounding, not bit for bit, and contact-rich trajectories amplify rounding fast
(a 1e-9 mm nudge grows to ~1e-7 mm in one step and to ~1 mm in five; `validation/parity.py`). So the
trajectory check is one step long, with a rounding-level first-step tolerance.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

import validation.reference_cases as reference_cases
import validation.wall_cases as wall_cases
from envs.config import EnvConfig
from envs.thrombonav_env import ThromboNavEnv
from kernels import parallel_frames as PF
from kernels import parallel_newton as PN
from kernels import rod_kernels as K
from kernels.rod_solver import RodSolverConfig, newton_params
from validation.soak import run_soak

CR = "cyclic_reduction"
SCAN = "parallel_scan"
PARALLEL = {"linear_solver": CR, "frames_solver": SCAN}
SOLVE_RTOL = 1e-9  # of the largest step component; float64 with condition numbers ~1e7
FIRST_STEP_TOLERANCE_MM = 1e-5  # rounding level, one step from the same state (same device)


def _env(num_envs: int = 4, **rod_options) -> ThromboNavEnv:
    base = EnvConfig(patients=("P01", "P02"))
    return ThromboNavEnv(batch_size=[num_envs], config=base.with_rod(cpu_threads=1, **rod_options), seed=7)


def _push(env: ThromboNavEnv, td, steps: int):
    for _ in range(steps):
        td["action"] = torch.tensor([[1.0, 0.0, 1.0, 0.3]] * env.batch_size[0])
        td = env.step(td)["next"]
    return td


def test_cyclic_reduction_solves_the_sequential_system():
    """On real contact-rich systems: CR = dense solve = sequential Cholesky, to rounding."""
    env = _env(linear_solver=CR)
    _push(env, env.reset(), 3)
    solver, fault = env.sim.solver, env.sim.state.fault
    sc = solver.scratch
    e, m = solver.num_envs, sc.cr.rhs.shape[0]
    md = solver.model
    sp = newton_params(solver.config, 1.0 / 75.0, solver.config.stiffness_damping_s)
    wp.launch(PN.assemble_pairs, dim=(e, m), inputs=[sc.chain, fault, sp, md.params, sc.cr])
    diag, low, rhs = sc.cr.diag.numpy(), sc.cr.low.numpy(), sc.cr.rhs.numpy()
    dense_x = []
    for env_i in range(e):
        a = np.zeros((6 * m, 6 * m))
        for k in range(m):
            a[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = diag[k, env_i]
            if k:
                a[6 * k : 6 * k + 6, 6 * k - 6 : 6 * k] = low[k, env_i]
                a[6 * k - 6 : 6 * k, 6 * k : 6 * k + 6] = low[k, env_i].T
        assert np.array_equal(a, a.T), f"env {env_i}: the paired system is not symmetric"
        assert np.linalg.eigvalsh(a).min() > 0, f"env {env_i}: the paired system is not positive definite"
        dense_x.append(np.linalg.solve(a, rhs[:, env_i].reshape(-1)))
    stride = 1
    while 2 * stride <= m:
        wp.launch(PN.cr_reduce, dim=(e, m), inputs=[stride, m, fault, sc.cr])
        stride *= 2
    while stride >= 1:
        wp.launch(PN.cr_substitute, dim=(e, m), inputs=[stride, m, fault, sc.cr])
        stride //= 2
    cr_x = sc.cr.rhs.numpy().transpose(1, 0, 2).reshape(e, -1)
    no_trust_region = newton_params(solver.config, 1.0 / 75.0, solver.config.stiffness_damping_s, max_step_mm=1e30)
    wp.launch(
        K.assemble_and_solve,
        dim=e,
        inputs=[sc.chain, fault, no_trust_region, md.params, sc.diag, sc.sub1, sc.sub2, sc.rhs],
    )
    seq_x = sc.rhs.numpy().transpose(1, 0, 2).reshape(e, -1)
    n = sc.chain.info.numpy()["count"]
    for env_i in range(e):
        ref = dense_x[env_i][: 3 * n[env_i]]
        scale = np.abs(ref).max()
        assert scale > 1e-3, f"env {env_i}: a trivial system (largest step {scale} mm) tests nothing"
        cr_err = np.abs(cr_x[env_i][: 3 * n[env_i]] - ref).max()
        seq_err = np.abs(seq_x[env_i][: 3 * n[env_i]] - ref).max()
        assert cr_err <= SOLVE_RTOL * scale, f"env {env_i}: cyclic reduction off the dense solve by {cr_err:.3e} mm"
        assert seq_err <= SOLVE_RTOL * scale, f"env {env_i}: sequential solve off the paired system by {seq_err:.3e}"
        assert np.all(dense_x[env_i][3 * n[env_i] :] == 0), "rows beyond the chain must solve to zero"


def test_parallel_frames_match_the_sequential_kernel():
    """Frames, twist step and rest turning: to rounding; the twist sums bit for bit from the same frames."""
    env = _env(num_envs=6, cpu_graphs=False, frames_solver=SCAN)
    td = env.reset()
    for _ in range(4):
        td["action"] = torch.tensor([[1.0, 0.3, 1.0, 0.5]] * 6)
        td = env.step(td)["next"]
    solver, state, scene = env.sim.solver, env.sim.state, env.sim.scene
    sc = solver.scratch
    phi0 = state.phi.numpy().copy()
    arrays = {"d1": sc.chain.d1, "B": sc.chain.B, "dtbar": sc.chain.dtbar}
    arrays |= {"tw_grad": sc.twist.grad, "tw_hess": sc.twist.hess}
    out = {}
    for mode in ("sequential", SCAN):
        state.phi.assign(phi0)
        solver.config = dataclasses.replace(solver.config, frames_solver=mode)
        solver._frames_and_twist(state, scene)
        out[mode] = {k: a.numpy().copy() for k, a in arrays.items()} | {"phi": state.phi.numpy().copy()}
    assert np.abs(out["sequential"]["phi"] - phi0).max() > 1e-3, "the twist step did nothing: the test is void"
    assert np.abs(out["sequential"]["tw_grad"]).max() > 1e-3, "no rest-curvature pull: the test is void"
    for k in (*arrays, "phi"):
        a, b = out["sequential"][k], out[SCAN][k]
        err = np.abs(a - b).max()
        assert err <= 1e-10 * max(1.0, np.abs(a).max()), f"{k}: parallel frames differ by {err:.3e}"
    # Given the sequential frames, the per-node coupling and its gather reproduce the sums exactly.
    sc.chain.d1.assign(out["sequential"]["d1"])
    state.phi.assign(phi0)
    md, e, n = solver.model, solver.num_envs, solver.model.num_nodes
    wp.launch(PF.pf_coupling, dim=(e, n), inputs=[md.params, state.arrays, sc.chain, sc.pf_coupling])
    wp.launch(PF.pf_gather_twist, dim=(e, n), inputs=[md.n_cath, sc.chain.info, state.fault, sc.pf_coupling, sc.twist])
    assert np.array_equal(sc.twist.grad.numpy(), out["sequential"]["tw_grad"]), "twist gradient sums differ"
    assert np.array_equal(sc.twist.hess.numpy(), out["sequential"]["tw_hess"]), "twist Hessian sums differ"


@pytest.mark.parametrize(
    "options", [{"linear_solver": CR}, {"frames_solver": SCAN}, PARALLEL], ids=["cr", "scan", "both"]
)
def test_one_step_matches_the_sequential_solver(options):
    """From one saved state, an environment step with the parallel path(s) gives the same chain, to rounding."""
    env = _env(cpu_graphs=False, **options)  # graphs off: no recorded graph replays a switched path
    sim = env.sim
    _push(env, env.reset(), 2)
    saved = {name: arr.numpy().copy() for name, arr in sim.state.named().items()}
    action = torch.tensor([[40.0, 20.0]] * env.batch_size[0], dtype=torch.float64)
    spin = torch.tensor([[0.0, 1.0]] * env.batch_size[0], dtype=torch.float64)
    parallel_config = sim.solver.config
    sequential_config = dataclasses.replace(parallel_config, linear_solver="sequential", frames_solver="sequential")
    x = {}
    for name, config in (("parallel", parallel_config), ("sequential", sequential_config)):
        for field, arr in sim.state.named().items():
            arr.assign(saved[field])
        sim.solver.config = config
        sim.step(action, spin, env.config.dt)
        x[name] = sim.x.clone()
    assert not bool(sim.fault.any()), "an environment faulted"
    moved = (x["parallel"] - torch.as_tensor(saved["x"])).norm(dim=2).max().item()
    err = (x["parallel"] - x["sequential"]).abs().max().item()
    assert moved > 1.0, f"the step moved no node more than {moved} mm"
    assert err <= FIRST_STEP_TOLERANCE_MM, f"the paths' chains differ by {err:.3e} mm after one step"


#: Every solver the reference cases build uses both parallel paths.
PARALLEL_SETUP = reference_cases.CaseSetup(solver=PARALLEL)


@pytest.mark.parametrize(
    "case",
    [
        "cantilever_small_deflection",
        "precurved_tip_load_and_recover",
        "torsion_transmission",
        "coaxial_overlap_stiffness",
        "coaxial_wire_leading",
        "first_bending_frequency",
    ],
)
def test_reference_cases_with_parallel_paths(case):
    result = reference_cases.BEAM_CASES[case](PARALLEL_SETUP)
    assert result.passed, f"{case} with the parallel paths: error {result.error:.4g} > tolerance {result.tolerance}"


def test_channel_and_friction_with_parallel_paths():
    for name, case in wall_cases.WALL_CASES.items():
        result = case(PARALLEL_SETUP)
        assert result.passed, f"{name} with the parallel paths: error {result.error:.4g} > tolerance {result.tolerance}"


def test_short_soak_with_parallel_paths():
    base = EnvConfig()
    config = base.with_rod(**PARALLEL)
    report = run_soak(num_envs=8, steps=40, seed=1, config=config, check_every=5)
    assert report.faults == 0 and report.non_finite_steps == 0, report
    assert report.worst_penetration_mm <= 0.1, report


def test_bad_solver_options_are_refused():
    with pytest.raises(ValueError, match="linear_solver.*'lu'.*sequential"):
        RodSolverConfig(linear_solver="lu")
    with pytest.raises(ValueError, match="frames_solver.*'fast'.*parallel_scan"):
        RodSolverConfig(frames_solver="fast")
    with pytest.raises(ValueError, match="stiffness_damping_s = -0.1 is invalid; must be >= 0"):
        RodSolverConfig(stiffness_damping_s=-0.1)
