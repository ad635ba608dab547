"""CPU sharding and CPU graphs of the rod solver (`RodSolverConfig.cpu_threads`, `cpu_graphs`).

Each environment's arithmetic is independent of the others, so stepping contiguous shards of the
batch from separate threads, and replaying the launches as recorded Warp CPU graphs, must both
reproduce the single-threaded eager solver bit for bit: after resets, settles, random actions, a
fault (a frozen environment) and a masked reset mid-run.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import kernels.cpu_shards as cpu_shards
import kernels.sharded_solver as sharded_solver
from envs.config import EnvConfig
from envs.thrombonav_env import ThromboNavEnv
from kernels.cpu_shards import shard_bounds, slice_envs
from kernels.rod_solver import RodSolverConfig

NUM_ENVS = 6
STEPS = 20
FAULT_ENV, FAULT_STEP = 4, 3  # a non-finite tip load makes this environment fault (and freeze) at this step
RESET_ENVS, RESET_STEP = (1, 4), 12  # then these are reset (the faulted one among them)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()  # compares NaNs and signed zeros exactly too


def _run(threads: int, graphs: bool) -> tuple[dict[str, np.ndarray], np.ndarray, list]:
    """Final state arrays, fault flags after every step, and the shard ranges of one run."""
    rod = RodSolverConfig(cpu_threads=threads, cpu_graphs=graphs)
    config = EnvConfig(patients=("P01", "P02"), rod=rod)
    env = ThromboNavEnv(batch_size=[NUM_ENVS], config=config, seed=3)
    sim = env.sim
    shards = [(a, b) for a, b, _ in getattr(sim.solver, "shards", [])]
    env.reset()
    gen = torch.Generator().manual_seed(0)
    load = np.zeros((NUM_ENVS, sim.model.num_nodes, 3))
    load[FAULT_ENV, -1] = np.nan  # a non-finite tip load: the environment must fault
    faults = []
    for i in range(STEPS):
        a = torch.rand(NUM_ENVS, 4, generator=gen, dtype=torch.float64) * 2 - 1
        if i == FAULT_STEP:
            sim.control.external_force.assign(load)
        sim.step(a[:, [0, 2]] * 40.0, a[:, [1, 3]] * 3.14159, env.config.dt)
        if i == FAULT_STEP:
            sim.control.external_force.zero_()
        faults.append(sim.state.fault.numpy().copy())
        if i == RESET_STEP:
            mask = torch.zeros(NUM_ENVS, 1, dtype=torch.bool)
            mask[list(RESET_ENVS)] = True
            env.reset(TensorDict({"_reset": mask}, batch_size=[NUM_ENVS]))
    state = {name: value.numpy().copy() for name, value in sim.state.named().items()}
    solvers = [sub for _, _, sub in sim.solver.parts]
    recorded = [len(sub.graphs) for sub in solvers]
    # One graph each for the step and the settle, per solver: the steps replayed, not ran eagerly.
    assert recorded == [2 if graphs else 0] * len(solvers), f"graphs recorded per solver: {recorded}"
    return state, np.stack(faults), shards


@pytest.fixture(scope="module")
def unsharded_eager():
    state, faults, shards = _run(threads=1, graphs=False)
    assert shards == [], "cpu_threads = 1 must not shard"
    return state, faults


@pytest.mark.parametrize(("threads", "graphs"), [(1, True), (2, False), (2, True), (3, True)])
def test_sharded_and_graph_steps_are_bitwise_the_eager_ones(unsharded_eager, threads, graphs, monkeypatch):
    for name in ("MIN_ENVS_PER_SHARD", "MIN_ENVS_PER_SHARD_EAGER"):
        monkeypatch.setattr(sharded_solver, name, 2)  # 3 shards of 2 environments for threads = 3
    base_state, base_faults = unsharded_eager
    state, faults, shards = _run(threads, graphs)
    expected = shard_bounds(NUM_ENVS, threads) if threads > 1 else []
    assert shards == expected, f"expected shards {expected}, got {shards}"
    # The scenario exercises what it claims: a fault that freezes one environment until its reset.
    faulted = np.flatnonzero(base_faults[FAULT_STEP])
    assert faulted.tolist() == [FAULT_ENV], f"expected only env {FAULT_ENV} to fault, got {faulted.tolist()}"
    assert base_faults[RESET_STEP + 1, FAULT_ENV] == 0, "the masked reset should clear the fault"
    assert np.array_equal(faults, base_faults), "fault flags differ from the unsharded eager run"
    for name, value in base_state.items():
        assert _bits(state[name]) == _bits(value), (
            f"state.{name} differs with {threads} threads, graphs {graphs}: "
            f"max |diff| {np.nanmax(np.abs(state[name] - value))}"
        )


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_bad_cpu_threads_is_refused_by_name(bad):
    with pytest.raises(ValueError, match=f"cpu_threads = {bad!r}"):
        RodSolverConfig(cpu_threads=bad)


@pytest.mark.parametrize("name", ["cpu_graphs", "cuda_graphs", "corotational_damping"])
def test_boolean_switches_must_be_booleans(name):
    with pytest.raises(ValueError, match=f"{name} = 'yes' is invalid; must be True or False"):
        RodSolverConfig(**{name: "yes"})


def test_automatic_threads_share_the_cores_between_local_ranks(monkeypatch):
    monkeypatch.setattr(cpu_shards, "available_cores", lambda: 8)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    assert cpu_shards.resolve_threads(0) == 8
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "4")  # four data-parallel ranks on this machine
    assert cpu_shards.resolve_threads(0) == 2
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "16")
    assert cpu_shards.resolve_threads(0) == 1
    assert cpu_shards.resolve_threads(3) == 3  # an explicit count is kept


def test_shard_bounds_cover_the_batch_evenly():
    for num_envs in (1, 2, 7, 64, 257):
        for k in range(1, min(num_envs, 9) + 1):
            bounds = shard_bounds(num_envs, k)
            assert bounds[0][0] == 0 and bounds[-1][1] == num_envs
            assert all(b0[1] == b1[0] for b0, b1 in zip(bounds, bounds[1:], strict=False))
            sizes = [b - a for a, b in bounds]
            assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1
    with pytest.raises(ValueError, match="num_shards = 3"):
        shard_bounds(2, 3)


def test_shard_views_refuse_arrays_of_another_batch():
    from kernels.rod_solver import RodModel, RodSolver

    solver = RodSolver(RodModel(), 4, RodSolverConfig(cpu_threads=1))
    state = solver.make_state()
    view = slice_envs(state, 1, 3, 4)
    assert view.x.shape == (2, state.x.shape[1]) and view.x.ptr == state.x[1:].ptr  # a view, not a copy
    with pytest.raises(ValueError, match="RodState.x has shape"):
        slice_envs(state, 0, 2, 5)


def test_sharded_substeps_without_walls_are_bitwise_the_unsharded_ones(monkeypatch):
    """`substep` on its own, and a scene without walls (its patient and scale arrays are None)."""
    from kernels.rod_solver import RodModel, RodSolver, make_scene
    from kernels.sharded_solver import ShardedRodSolver, make_rod_solver

    monkeypatch.setattr(sharded_solver, "MIN_ENVS_PER_SHARD", 2)
    model, num_envs = RodModel(), 4
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.6, 0.8], [1.0, 1.0, 0.0]])
    results = []
    for threads in (1, 2):
        solver = make_rod_solver(model, num_envs, RodSolverConfig(cpu_threads=threads))
        assert type(solver) is (ShardedRodSolver if threads == 2 else RodSolver)
        assert len(getattr(solver, "shards", [])) == (2 if threads == 2 else 0)
        state, control = solver.make_state(), solver.make_control()
        scene = make_scene(np.zeros((num_envs, 3)), directions)
        routes = [np.array([[0.0, 0.0, 0.0], 2000.0 * d / np.linalg.norm(d)]) for d in directions]
        solver.reset(state, scene, np.ones(num_envs, dtype=bool), routes, np.tile([300.0, 330.0], (num_envs, 1)))
        control.translation_mm_s.assign(np.tile([10.0, 20.0], (num_envs, 1)))
        control.rotation_rad_s.assign(np.tile([0.5, -1.0], (num_envs, 1)))
        for _ in range(3):
            solver.substep(state, control, scene, 1.0 / 75.0)
        results.append({name: _bits(value.numpy()) for name, value in state.named().items()})
    assert results[0] == results[1]
