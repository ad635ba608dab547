"""Coaxial guide catheter + guidewire dynamics against rigid vessel walls, batched over environments.

Model. Each device is a discrete elastic rod on Lagrangian nodes (Bergou, Wardetzky, Robinson, Audoly
& Grinspun 2008, "Discrete Elastic Rods", ACM TOG 27(3) 63): stretch by axial springs EA/l; bending by
the quadratic discrete-curvature energy (B / 2 l_bar) |t_i - t_{i-1} - dt_bar_i|^2 with t = edge / rest
length (Bergou, Wardetzky, Harmon, Zorin & Grinspun 2006, "A Quadratic Bending Model for Inextensible
Surfaces", SGP; exact for isometric bending); twist by a per-node roll angle relative to the
space-parallel (Bishop) frame with torsional springs GJ/l. The rest turning vector dt_bar of a
pre-curved tip is expressed in the device's material frame, so rolling the device swings its tip.
Twist is quasi-static (as in DER): one projected-Newton step of the tridiagonal twist problem per
sub-step. The material frame entering the rest turning is lagged by one sub-step, which makes the
position problem quadratic in bending; the forces that the lag leaves out (the rest turning's own
dependence on positions, including the holonomy of the transported frame) enter each sub-step as
loads (`rod_kernels.holonomy_forces`), so static equilibria are those of the full energy.

Coaxial coupling follows SOFA BeamAdapter (Duriez, Cotin, Lenoir & Neumann 2006, "New approaches to
catheter navigation for interventional radiology simulation", Computer Aided Surgery 11(6)): where the
devices overlap, the wire is slaved to the catheter centreline, so coaxiality is exact, and the
overlap's bending stiffness is the sum of both devices' (their rest curvatures combine
stiffness-weighted, the exact minimiser of two coincident beams). Beyond the catheter tip the wire
carries its own nodes; either tip may lead. The wire is always the inner device; its hub can never
enter the catheter's hub (inserted_wire - inserted_catheter <= wire_length - catheter_length), and
neither device leaves its sheath range. Outside the patient both devices run straight along the
insertion axis (the introducer sheath): those nodes are prescribed, and the two sheath nodes next to
the insertion point clamp position and tangent. Only inserted nodes touch the vessel wall.

Time stepping: backward Euler on the incremental potential, each Newton iteration solved directly by a
Cholesky factorisation of the 3-DOF-per-node system in 3x3 blocks (block-pentadiagonal: bending couples
a node with its second neighbours), one environment per thread, O(N) per solve (as BeamAdapter's
block-tridiagonal solver and Deul, Kugelstadt, Weiler & Bender 2018, "Direct Position-Based Solver for
Stiff Rods", Computer Graphics Forum 37(6)). A direct solve is exact at any axial-to-bending stiffness
ratio, and backward Euler is unconditionally stable at the 7.5 Hz control step; a step's result still
depends on the sub-step count (BENCHMARKS.md, "Sub-step convergence"). Damping: mass-proportional
`velocity_damping`, plus optional Rayleigh stiffness damping `stiffness_damping_s` (stEVE's SOFA scenes
use 0.2 s): the dissipation potential (beta / 2h)|dx|^2_K of the elastic terms, contact excluded, the
sheath's kinematic feed included in dx. It also damps a curved tip's roll; `corotational_damping`
removes the rest turning's own change (from the last sub-step) from the damped turning, which needs
`newton_iterations >= 2` to keep the roll. `linear_solver = "cyclic_reduction"`
(`kernels/parallel_newton.py`) and `frames_solver = "parallel_scan"` (`kernels/parallel_frames.py`)
compute the same step as parallel work within each environment, for GPUs; they cost more arithmetic,
so the CPU keeps the sequential kernels (`SOLVER_PATHS` names the combinations).

Contact: penalty energy (k_c/2) min(0, gap)^2 on every free node against the signed distance field
(linearised about the current normal, implicit in the solve), then a projection of any penetration
beyond `max_penetration_mm` back to exactly that depth, so the step stays continuous in the state.
Coulomb friction as lagged implicit viscous friction, F_t = -mu N v_t / max(|v_t|, eps), which equals
mu N whenever the node slides faster than eps. Normal force magnitudes per node are kept
(`RodState.contact_force`) for safety metrics.

Faults: a node faster than `max_speed_mm_s` or non-finite flags its environment; flagged environments
are frozen (no work) until the caller resets them. The rest of the batch is untouched.

Known simplifications: no wire-catheter friction or clearance; the axial reaction of the free wire is
carried by the catheter tip; torsion has no wall friction. Design choices and the alternatives tried:
docs/design.md. Units: mm, s, kg throughout (see `kernels/devices.py`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import warp as wp

from kernels import parallel_frames as PF
from kernels import parallel_newton as PN
from kernels import rod_kernels as K
from kernels.checks import require_valid
from kernels.devices import DeviceSpec, guidewire_035, neuron_max_088
from kernels.graphs import GraphCache
from kernels.sdf import SignedDistanceField

CATHETER, WIRE = 0, 1
#: Ways to solve an environment's Newton system (`RodSolverConfig.linear_solver`).
LINEAR_SOLVERS = ("sequential", "cyclic_reduction")
#: Ways to compute the frames, the twist step and the rest turning (`RodSolverConfig.frames_solver`).
FRAMES_SOLVERS = ("sequential", "parallel_scan")
#: Named combinations of those two choices (the benchmarks' `--paths`).
SOLVER_PATHS = {
    "sequential": {"linear_solver": "sequential", "frames_solver": "sequential"},
    "cyclic_reduction": {"linear_solver": "cyclic_reduction", "frames_solver": "sequential"},
    "parallel_scan": {"linear_solver": "sequential", "frames_solver": "parallel_scan"},
    "parallel": {"linear_solver": "cyclic_reduction", "frames_solver": "parallel_scan"},
}


@dataclass(frozen=True)
class RodSolverConfig:
    """Numerical and contact parameters; every value validated on construction.

    CPU devices: `cpu_graphs` replays a step's (and a settle's) ~100 launches as one recorded Warp
    CPU graph, which removes the Python cost of each launch (most of a small batch's step). Warp
    runs a CPU kernel on one core, so `cpu_threads` splits the batch into contiguous shards of
    environments, each stepped from its own thread (see `RodSolver`): 0 = one thread per available
    core, divided among the data-parallel ranks of the machine (LOCAL_WORLD_SIZE) and at most
    `kernels.cpu_shards.MAX_AUTO_THREADS`, 1 = no sharding, N = N threads. Results
    are bitwise the same for every combination, since each environment's arithmetic is its own and
    a graph replays exactly the launches it recorded.
    """

    substeps: int = 10
    newton_iterations: int = 1
    contact_stiffness: float = 1e5  # kg/s^2: beyond the skin, 1 N more wall force = 0.01 mm deeper
    friction: float = 0.1  # Coulomb coefficient (stEVE's SOFA default)
    friction_speed_mm_s: float = 0.5  # below this sliding speed friction is viscous (regularised stick)
    velocity_damping: float = 1.0  # 1/s, mass-proportional
    stiffness_damping_s: float = 0.0  # s, Rayleigh stiffness-proportional (beta K v; stEVE's SOFA scenes: 0.2)
    corotational_damping: bool = False  # bending damping of deformation only, not of a rolled rest shape
    max_speed_mm_s: float = 5e3  # fault bound on any node's speed
    junction_fraction: float = 0.25  # a wire node closer than this x spacing beyond the catheter tip stays slaved
    max_node_step_mm: float = 1.0  # trust region of one Newton step (no node jumps through a wall)
    max_penetration_mm: float = 0.05  # deeper penetration is projected out at the end of each sub-step
    wall_skip_margin_mm: float = 0.5  # nodes provably farther than this from every wall skip the SDF query
    cuda_graphs: bool = True  # on CUDA, replay step and settle as recorded graphs (kernels/graphs.py)
    cpu_graphs: bool = True  # on CPU, the same with Warp's CPU graphs (no Python cost per launch)
    cpu_threads: int = 0  # on CPU, threads stepping shards of the batch: 0 = automatic, 1 = off
    # Newton system per environment: "sequential" (one thread factorises it, least arithmetic) or
    # "cyclic_reduction" (row-parallel assembly + block cyclic reduction, `kernels/parallel_newton.py`)
    linear_solver: str = "sequential"
    # Frames, twist and rest turning: "sequential" (one thread walks the chain) or "parallel_scan"
    # (a prefix product of hinge rotations and per-node kernels, `kernels/parallel_frames.py`)
    frames_solver: str = "sequential"

    def __post_init__(self) -> None:
        checks = [
            ("substeps", self.substeps >= 1, ">= 1"),
            ("newton_iterations", self.newton_iterations >= 1, ">= 1"),
            ("contact_stiffness", self.contact_stiffness > 0, "> 0"),
            ("friction", self.friction >= 0, ">= 0"),
            ("friction_speed_mm_s", self.friction_speed_mm_s > 0, "> 0"),
            ("velocity_damping", self.velocity_damping >= 0, ">= 0"),
            ("stiffness_damping_s", self.stiffness_damping_s >= 0, ">= 0"),
            ("max_speed_mm_s", self.max_speed_mm_s > 0, "> 0"),
            ("junction_fraction", 0 <= self.junction_fraction < 1, "in [0, 1)"),
            ("max_node_step_mm", self.max_node_step_mm > 0, "> 0"),
            ("max_penetration_mm", self.max_penetration_mm >= 0, ">= 0"),
            ("wall_skip_margin_mm", self.wall_skip_margin_mm >= 0, ">= 0"),
            (
                "cpu_threads",
                isinstance(self.cpu_threads, int) and not isinstance(self.cpu_threads, bool) and self.cpu_threads >= 0,
                "an int >= 0 (0 = automatic, 1 = no sharding)",
            ),
            ("cpu_graphs", isinstance(self.cpu_graphs, bool), "True or False"),
            ("corotational_damping", isinstance(self.corotational_damping, bool), "True or False"),
            ("cuda_graphs", isinstance(self.cuda_graphs, bool), "True or False"),
            ("linear_solver", self.linear_solver in LINEAR_SOLVERS, f"one of {LINEAR_SOLVERS}"),
            ("frames_solver", self.frames_solver in FRAMES_SOLVERS, f"one of {FRAMES_SOLVERS}"),
        ]
        require_valid("RodSolverConfig.", checks, self)


class RodModel:
    """Static per-node parameters of the two devices (never changes during a run)."""

    def __init__(
        self,
        catheter: DeviceSpec | None = None,
        wire: DeviceSpec | None = None,
        device: str = "cpu",
    ) -> None:
        self.catheter = catheter or neuron_max_088()
        self.wire = wire or guidewire_035()
        if self.wire.outer_diameter_mm >= self.catheter.inner_diameter_mm:
            raise ValueError(
                f"guidewire outer diameter {self.wire.outer_diameter_mm:.3f} mm does not fit the catheter's "
                f"inner diameter {self.catheter.inner_diameter_mm:.3f} mm"
            )
        self.device = wp.get_device(device)
        self.n_cath, self.n_wire = self.catheter.num_nodes, self.wire.num_nodes
        self.num_nodes = self.n_cath + self.n_wire
        node_s, density, ei, kappa, radius, ea, gj = [], [], [], [], [], [], []
        for spec in (self.catheter, self.wire):
            s = spec.node_material_coordinates()
            node_s.append(s)
            section = spec.node_sections(s)
            density.append(section["linear_density"])
            ei.append(section["bending_stiffness"])
            kappa.append(spec.rest_curvature_per_node(s))
            radius.append(section["outer_radius_mm"])
            # an edge takes the section of its proximal node (edge j joins nodes j and j + 1)
            ea.append(section["axial_stiffness"])
            gj.append(section["torsional_stiffness"])
        self.node_s_np = np.concatenate(node_s)
        lengths = np.array([self.catheter.length_mm, self.wire.length_mm])
        # Keep at least two nodes of each device in the sheath, so the clamp always exists.
        max_inserted = lengths - np.array([node_s[0][1], node_s[1][1]]) - 1e-6

        def f64(a):
            return wp.array(np.asarray(a, dtype=np.float64), dtype=wp.float64, device=self.device)

        self.node_s = f64(self.node_s_np)
        self.node_lin_density = f64(np.concatenate(density))
        self.node_EI = f64(np.concatenate(ei))
        self.node_kappa = f64(np.concatenate(kappa))
        self.node_radius = wp.array(np.concatenate(radius).astype(np.float32), dtype=wp.float32, device=self.device)
        self.edge_EA = f64(np.concatenate(ea))
        self.edge_GJ = f64(np.concatenate(gj))
        self.lengths = f64(lengths)
        self.lengths_np = lengths
        self.max_inserted = f64(max_inserted)
        self.max_inserted_np = max_inserted
        self.params = K.RodParams()  # the same arrays as one record for the kernels
        for name in K.RodParams.vars:
            setattr(self.params, name, getattr(self, name))

    def device_slice(self, dev: int) -> slice:
        return slice(0, self.n_cath) if dev == CATHETER else slice(self.n_cath, self.num_nodes)


@dataclass(frozen=True)
class RodState:
    """Time-varying arrays of a batch: positions, velocities, twist, inserted lengths, contact, faults.

    Frozen, so that `arrays`, the same arrays as one kernel record, can never go stale: the arrays
    are written in place, never replaced.
    """

    x: wp.array  # (E, nodes) vec3d, mm
    v: wp.array  # (E, nodes) vec3d, mm/s
    phi: wp.array  # (E, nodes) float64, roll of the material frame, rad
    contact_force: wp.array  # (E, nodes) float32, wall normal force magnitude, kg mm/s^2 (= mN)
    inserted: wp.array  # (E, 2) float64, inserted length per device, mm
    base_roll: wp.array  # (E, 2) float64, proximal rotation per device, rad
    fault: wp.array  # (E,) int32, 1 = diverged, reset me
    node_class: wp.array  # (E, nodes) int32: 0 in the sheath, 1 wire inside the catheter, 2 free
    wall_qgap: wp.array  # (E, nodes) float64, wall clearance (mm) where the wall was last queried
    wall_qpos: wp.array  # (E, nodes) vec3d, that query point
    wall_normal: wp.array  # (E, nodes) vec3d, outward wall normal there
    rest_turning: wp.array  # (E, nodes) vec3d, last sub-step's rest turning vector (corotational damping)

    def __post_init__(self) -> None:
        record = K.RodStateArrays()
        for name in K.RodStateArrays.vars:
            setattr(record, name, getattr(self, "contact_force" if name == "force" else name))
        object.__setattr__(self, "arrays", record)

    def named(self) -> dict[str, wp.array]:
        """Every array of the state, by field name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def num_envs(self) -> int:
        return self.x.shape[0]


@dataclass
class RodControl:
    """Proximal actuation per device and environment, plus optional external node loads (tests)."""

    translation_mm_s: wp.array  # (E, 2) float64
    rotation_rad_s: wp.array  # (E, 2) float64
    external_force: wp.array  # (E, nodes) vec3d, kg mm/s^2


@dataclass
class RodScene:
    """Where each environment's devices enter the patient, and which walls they touch."""

    insertion_point: wp.array  # (E,) vec3d, mm
    insertion_direction: wp.array  # (E,) vec3d, unit, pointing into the patient
    reference_normal: wp.array  # (E,) vec3d, unit, perpendicular to the insertion direction
    walls: SignedDistanceField | None = None  # vessel lumens of the batch's patients; None = no walls
    patient: wp.array | None = None  # (E,) int32, index into the SDF field's patients
    scale: wp.array | None = None  # (E, 2) float32, (width, height) augmentation
    extras: dict = field(default_factory=dict)


def reference_normals(insertion_directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit directions, deterministic unit normals perpendicular to them), both (E, 3)."""
    dirs = np.asarray(insertion_directions, dtype=np.float64)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    helper = np.where(np.abs(dirs[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    normal = np.cross(dirs, helper)
    return dirs, normal / np.linalg.norm(normal, axis=1, keepdims=True)


def make_scene(insertion_points: np.ndarray, insertion_directions: np.ndarray, device="cpu", **kw) -> RodScene:
    """Scene arrays from numpy (E, 3) points and directions; builds a deterministic reference normal."""
    dirs, normal = reference_normals(insertion_directions)

    def v3(a):
        return wp.array(np.asarray(a, dtype=np.float64), dtype=wp.vec3d, device=device)

    return RodScene(v3(insertion_points), v3(dirs), v3(normal), **kw)


@dataclass
class RodScratch:
    """The solver's per-environment working arrays: chains, wall queries, Newton blocks, twist.

    Allocated in one place for a batch size and a config (the parallel paths add their own blocks);
    a `RodSolver` owns one, and each CPU shard of a `ShardedRodSolver` its own.
    """

    chain: K.Chain  # the chain arrays (kernels.rod_kernels.Chain)
    feed_vel: wp.array
    x_start: wp.array
    twist: K.TwistSystem  # the twist step's arrays (kernels.rod_kernels.TwistSystem)
    diag: wp.array
    sub1: wp.array
    sub2: wp.array
    rhs: wp.array
    settle_mask: wp.array
    saved_fault: wp.array
    cr: PN.PairSystem | None = None  # the cyclic-reduction system (kernels.parallel_newton.PairSystem)
    cr_shrink: wp.array | None = None
    pf_rot: wp.array | None = None
    pf_rot_scan: wp.array | None = None
    pf_coupling: PF.HingeCoupling | None = None  # the hinges' pulls on the roll (parallel_frames.HingeCoupling)

    @classmethod
    def allocate(cls, model: RodModel, num_envs: int, config: RodSolverConfig) -> RodScratch:
        e, n, dev = num_envs, model.num_nodes, model.device

        def z(shape, dtype):
            return wp.zeros(shape, dtype=dtype, device=dev)

        def several(names: str, shape, dtype) -> dict[str, wp.array]:
            return {name: z(shape, dtype) for name in names.split()}

        def record(struct, shape):  # every array the record declares, zeroed: (E,) if one-dimensional
            instance = struct()
            for name, var in struct.vars.items():
                setattr(instance, name, z(e if var.type.ndim == 1 else shape, var.type.dtype))
            return instance

        chain = record(K.Chain, (e, n))
        arrays = {
            "chain": chain,
            "feed_vel": z((e, 2), wp.float64),
            "x_start": z((e, n), wp.vec3d),  # node positions before each sub-step's placement
            "twist": record(K.TwistSystem, (e, n)),
            # The per-environment solve runs one thread per environment, so its blocks and right-hand
            # side put the environment index last: a warp's 32 threads then read and write consecutive
            # blocks (coalesced on CUDA) at every step of the factorisation.
            **several("diag sub1 sub2", (n, e), wp.mat33d),
            "rhs": z((n, e), wp.vec3d),
            **several("settle_mask saved_fault", e, wp.int32),
        }
        if config.linear_solver == "cyclic_reduction":  # 6x6 blocks of node pairs (parallel_newton.py)
            m = (n + 1) // 2
            arrays |= {"cr": record(PN.PairSystem, (m, e)), "cr_shrink": z(e, wp.float64)}
        if config.frames_solver == "parallel_scan":  # kernels/parallel_frames.py
            arrays |= several("pf_rot pf_rot_scan", (e, n), wp.quatd)
            arrays |= {"pf_coupling": record(PF.HingeCoupling, (e, n))}
        return cls(**arrays)


def newton_params(config: RodSolverConfig, dt, stiffness_damping_s: float, max_step_mm: float | None = None):
    """The Newton step's scalars as one kernel record (`max_step_mm` overrides the config's trust region)."""
    sp = K.NewtonParams()
    sp.dt = wp.float64(dt)
    sp.contact_stiffness = wp.float64(config.contact_stiffness)
    sp.friction = wp.float64(config.friction)
    sp.friction_speed = wp.float64(config.friction_speed_mm_s)
    sp.velocity_damping = wp.float64(config.velocity_damping)
    sp.stiffness_damping = wp.float64(stiffness_damping_s)
    sp.max_step = wp.float64(config.max_node_step_mm if max_step_mm is None else max_step_mm)
    return sp


def make_rod_state(model: RodModel, num_envs: int) -> RodState:
    """Zeroed state for `num_envs` environments of `model` (rest turning unset, wall queries empty)."""
    e, n, dev = num_envs, model.num_nodes, model.device
    return RodState(
        x=wp.zeros((e, n), dtype=wp.vec3d, device=dev),
        v=wp.zeros((e, n), dtype=wp.vec3d, device=dev),
        phi=wp.zeros((e, n), dtype=wp.float64, device=dev),
        contact_force=wp.zeros((e, n), dtype=wp.float32, device=dev),
        inserted=wp.zeros((e, 2), dtype=wp.float64, device=dev),
        base_roll=wp.zeros((e, 2), dtype=wp.float64, device=dev),
        fault=wp.zeros(e, dtype=wp.int32, device=dev),
        node_class=wp.zeros((e, n), dtype=wp.int32, device=dev),
        wall_qgap=wp.full((e, n), -1.0e30, dtype=wp.float64, device=dev),
        wall_qpos=wp.zeros((e, n), dtype=wp.vec3d, device=dev),
        wall_normal=wp.zeros((e, n), dtype=wp.vec3d, device=dev),
        rest_turning=wp.full((e, n), K.NO_REST_TURNING, dtype=wp.vec3d, device=dev),
    )


def make_rod_control(model: RodModel, num_envs: int) -> RodControl:
    """Zero actuation and no external load for `num_envs` environments of `model`."""
    e, n, dev = num_envs, model.num_nodes, model.device
    return RodControl(
        translation_mm_s=wp.zeros((e, 2), dtype=wp.float64, device=dev),
        rotation_rad_s=wp.zeros((e, 2), dtype=wp.float64, device=dev),
        external_force=wp.zeros((e, n), dtype=wp.vec3d, device=dev),
    )


def checked_reset(
    model: RodModel, num_envs: int, env_mask, routes, inserted_mm
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`reset`'s arguments checked: (mask (num_envs,) bool, masked indices, inserted (k, 2) mm)."""
    mask = np.asarray(env_mask, dtype=bool)
    if mask.shape != (num_envs,):
        raise ValueError(f"reset: env_mask has shape {mask.shape}; expected ({num_envs},)")
    idx = np.flatnonzero(mask)
    if len(routes) != len(idx) or np.asarray(inserted_mm).shape != (len(idx), 2):
        raise ValueError(
            f"reset: {len(idx)} environments masked but {len(routes)} routes and inserted shape "
            f"{np.asarray(inserted_mm).shape} given (expected ({len(idx)}, 2))"
        )
    ins = np.asarray(inserted_mm, dtype=np.float64)
    bad = np.flatnonzero((ins < 0).any(axis=1) | (ins > model.max_inserted_np).any(axis=1))
    if bad.size:
        raise ValueError(
            f"reset: inserted lengths {ins[bad[0]].tolist()} of env {int(idx[bad[0]])} outside "
            f"[0, {model.max_inserted_np.round(1).tolist()}] mm"
        )
    return mask, idx, ins


def checked_settle_mask(num_envs: int, env_mask, substeps: int) -> np.ndarray | None:
    """`settle`'s mask checked, or None where there is nothing to relax."""
    mask = np.asarray(env_mask, dtype=bool)
    if mask.shape != (num_envs,):
        raise ValueError(f"settle: env_mask has shape {mask.shape}; expected ({num_envs},)")
    if substeps <= 0 or not mask.any():
        return None
    return mask


class RodSolver:
    """Steps a batch of coaxial rod pairs: `step(state, control, scene, dt)` advances in place.

    One solver steps its whole batch (on the CPU, one core); `kernels.sharded_solver` runs several
    of them over parts of a batch on several cores, and `make_rod_solver` picks between the two.
    One solver's calls must come from one thread at a time.
    """

    def __init__(self, model: RodModel, num_envs: int, config: RodSolverConfig | None = None) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.model = model
        self.config = config or RodSolverConfig()
        self.num_envs = num_envs
        dev = model.device
        self.scratch = RodScratch.allocate(model, num_envs, self.config)
        self.zero_control = self.make_control()
        self.graphs = GraphCache(dev, enabled=self.config.cuda_graphs if dev.is_cuda else self.config.cpu_graphs)

    # ----------------------------------------------------------------------------------- allocation
    @property
    def parts(self) -> list[tuple[int, int, RodSolver]]:
        """(start, stop, solver) of each part of the batch that one solver steps: here the whole batch."""
        return [(0, self.num_envs, self)]

    def make_state(self) -> RodState:
        return make_rod_state(self.model, self.num_envs)

    def make_control(self) -> RodControl:
        return make_rod_control(self.model, self.num_envs)

    # ----------------------------------------------------------------------------------- reset
    def reset(
        self,
        state: RodState,
        scene: RodScene,
        env_mask: np.ndarray,
        routes: list[np.ndarray],
        inserted_mm: np.ndarray,
    ) -> None:
        """Place the devices of the masked environments along route polylines (starting at the insertion point).

        `routes[i]` is an (M_i, 3) polyline for the i-th masked environment; `inserted_mm` is (k, 2).
        Twist, velocities, contact forces and fault flags of those environments are cleared.
        """
        mask, idx, ins = checked_reset(self.model, self.num_envs, env_mask, routes, inserted_mm)
        m = max(2, max(len(r) for r in routes)) if routes else 2
        route = np.zeros((len(idx), m, 3))  # compact: one row per environment being reset
        arc = np.zeros((len(idx), m))
        count = np.zeros(len(idx), dtype=np.int32)
        for k in range(len(idx)):
            r = np.asarray(routes[k], dtype=np.float64)
            route[k, : len(r)] = r
            arc[k, : len(r)] = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(r, axis=0), axis=1))])
            count[k] = len(r)
        dev = self.model.device
        inserted = state.inserted.numpy()
        inserted[idx] = ins
        state.inserted.assign(inserted)
        for arr in (state.base_roll,):
            a = arr.numpy()
            a[idx] = 0.0
            arr.assign(a)
        fault = state.fault.numpy()
        fault[idx] = 0
        state.fault.assign(fault)
        md = self.model
        if len(idx):  # a shard may have none of the masked environments
            wp.launch(
                K.place_along_route,
                dim=(len(idx), md.num_nodes),
                inputs=[
                    md.params,
                    wp.array(idx.astype(np.int32), dtype=wp.int32, device=dev),
                    wp.array(route, dtype=wp.vec3d, device=dev),
                    wp.array(arc, dtype=wp.float64, device=dev),
                    wp.array(count, dtype=wp.int32, device=dev),
                    state.arrays,
                ],
                device=dev,
            )
        self.scratch.feed_vel.zero_()
        self._place(state, scene)

    def settle(self, state: RodState, scene: RodScene, env_mask: np.ndarray, substeps: int, dt: float) -> None:
        """Relax the masked environments in place (zero actuation), leaving every other one untouched.

        Used after a reset: devices laid straight along a centreline (a J-tip too) relax to their
        rest shape against the walls before the first observation. Other environments are frozen
        through the fault flag, which every state-changing kernel honours, and then restored. The
        launches read the mask from a persistent array, so on CUDA they replay as one graph.
        """
        mask = checked_settle_mask(self.num_envs, env_mask, substeps)
        if mask is None:
            return
        self._settle(state, scene, mask, substeps, dt)

    @staticmethod
    def _settle_key(substeps: int, dt: float) -> tuple:
        return ("settle", int(substeps), float(dt))

    def _settle(self, state: RodState, scene: RodScene, mask: np.ndarray, substeps: int, dt: float) -> None:
        self.scratch.settle_mask.assign(mask.astype(np.int32))
        key = self._settle_key(substeps, dt)
        self.graphs.run(key, (state, scene), lambda: self._settle_launches(state, scene, substeps, dt))

    def _settle_launches(self, state: RodState, scene: RodScene, substeps: int, dt: float) -> None:
        e, dev = self.num_envs, self.model.device
        wp.launch(
            K.freeze_unmasked,
            dim=e,
            inputs=[self.scratch.settle_mask, state.fault, self.scratch.saved_fault],
            device=dev,
        )
        for _ in range(substeps):  # a search for the rest state, not a trajectory: no stiffness damping
            self.substep(state, self.zero_control, scene, dt, stiffness_damping_s=0.0)
        wp.launch(
            K.unfreeze_unmasked,
            dim=e,
            inputs=[self.scratch.settle_mask, state.fault, self.scratch.saved_fault],
            device=dev,
        )
        self.scratch.feed_vel.zero_()
        self._place(state, scene)

    # ----------------------------------------------------------------------------------- stepping
    def _place(self, state: RodState, scene: RodScene) -> None:
        md, e = self.model, self.num_envs
        wp.launch(
            K.plan_chain,
            dim=e,
            inputs=[md.params, wp.float64(self.config.junction_fraction)],
            outputs=[state.inserted, self.scratch.chain.info],
            device=md.device,
        )
        wp.launch(
            K.place_kinematic_nodes,
            dim=(e, md.num_nodes),
            inputs=[
                md.params,
                state.arrays,
                self.scratch.feed_vel,
                self.scratch.chain.info,
                scene.insertion_point,
                scene.insertion_direction,
                self.scratch.x_start,
            ],
            device=md.device,
        )

    def _query_walls(self, state: RodState, scene: RodScene) -> None:
        e, n = self.num_envs, self.model.num_nodes
        if scene.walls is None:
            wp.launch(
                K.clear_contacts,
                dim=(e, n),
                inputs=[self.scratch.chain],
                device=self.model.device,
            )
            return
        wp.launch(
            K.query_walls,
            dim=(e, n),
            inputs=[
                scene.walls.field,
                self.scratch.chain,
                state.fault,
                scene.patient,
                scene.scale,
                wp.float64(self.config.wall_skip_margin_mm),
            ],
            device=self.model.device,
        )

    def substep(
        self,
        state: RodState,
        control: RodControl,
        scene: RodScene,
        dt: float,
        stiffness_damping_s: float | None = None,
    ) -> None:
        """One backward-Euler sub-step of `dt` seconds (`step` runs `config.substeps` of them).

        `stiffness_damping_s` overrides the config's Rayleigh coefficient (`settle` relaxes with none).
        """
        md, cfg, e, n, dev = self.model, self.config, self.num_envs, self.model.num_nodes, self.model.device
        dt64 = wp.float64(dt)
        wp.launch(
            K.advance_inserted,
            dim=e,
            inputs=[md.params, control.translation_mm_s, control.rotation_rad_s, dt64, state.arrays],
            outputs=[self.scratch.feed_vel],
            device=dev,
        )
        self._place(state, scene)
        wp.launch(
            K.gather_chain,
            dim=(e, n),
            inputs=[md.params, state.arrays, self.scratch.chain, control.external_force, self.scratch.x_start],
            device=dev,
        )
        self._frames_and_twist(state, scene)
        wp.launch(
            K.holonomy_forces,
            dim=e,
            inputs=[self.scratch.chain, state.fault],
            device=dev,
        )
        if cfg.corotational_damping:
            beta = cfg.stiffness_damping_s if stiffness_damping_s is None else stiffness_damping_s
            wp.launch(
                K.fold_rest_turning_rate,
                dim=(e, n),
                inputs=[self.scratch.chain, state.arrays, md.n_cath, wp.float64(beta / dt)],
                device=dev,
            )
        for iteration in range(cfg.newton_iterations):
            if iteration > 0 or scene.walls is None:
                self._query_walls(state, scene)  # the first iteration reuses the walls seen at the last sub-step's end
            self._newton_step(state, dt64, stiffness_damping_s)
        self._query_walls(state, scene)
        wp.launch(
            K.finish_substep,
            dim=(e, n),
            inputs=[
                self.scratch.chain,
                md.n_cath,
                dt64,
                wp.float64(cfg.max_penetration_mm),
                wp.float64(cfg.max_speed_mm_s),
                state.arrays,
            ],
            device=dev,
        )
        if scene.walls is not None:
            wp.launch(
                K.refine_projection,
                dim=(e, n),
                inputs=[
                    scene.walls.field,
                    self.scratch.chain,
                    md.n_cath,
                    scene.patient,
                    scene.scale,
                    3,
                    wp.float64(cfg.max_penetration_mm),
                    dt64,
                    state.arrays,
                ],
                device=dev,
            )

    def _frames_and_twist(self, state: RodState, scene: RodScene) -> None:
        """Bishop frames, one twist step and the rest turning vectors of every chain (sequential or parallel)."""
        md, e, n, dev = self.model, self.num_envs, self.model.num_nodes, self.model.device
        sc = self.scratch
        if self.config.frames_solver == "sequential":
            inputs = [md.params, state.arrays, sc.chain, scene.reference_normal, sc.twist]
            wp.launch(K.frames_and_twist, dim=e, inputs=inputs, device=dev)
            return
        fault = state.fault
        chain = sc.chain
        wp.launch(PF.pf_hinge_rotations, dim=(e, n), inputs=[chain, fault, sc.pf_rot], device=dev)
        src, dst = sc.pf_rot, sc.pf_rot_scan
        offset = 1
        while offset < n:
            wp.launch(PF.pf_scan_rotations, dim=(e, n), inputs=[offset, fault, src, dst], device=dev)
            src, dst = dst, src
            offset *= 2
        wp.launch(PF.pf_frames, dim=(e, n), inputs=[chain, scene.reference_normal, fault, src], device=dev)
        rod = [md.params, state.arrays, chain]
        wp.launch(PF.pf_coupling, dim=(e, n), inputs=[*rod, sc.pf_coupling], device=dev)
        gather = [md.n_cath, chain.info, fault, sc.pf_coupling, sc.twist]
        wp.launch(PF.pf_gather_twist, dim=(e, n), inputs=gather, device=dev)
        wp.launch(PF.pf_twist_solve, dim=(e, 2), inputs=[md.params, state.arrays, sc.twist], device=dev)
        wp.launch(
            PF.pf_rest_turning,
            dim=(e, n),
            inputs=rod,
            device=dev,
        )

    def _newton_step(self, state: RodState, dt64, stiffness_damping_s: float | None = None) -> None:
        """Assemble and solve one Newton step of the sub-step's incremental potential; move the chain nodes."""
        md, cfg, e, dev = self.model, self.config, self.num_envs, self.model.device
        if stiffness_damping_s is None:
            stiffness_damping_s = cfg.stiffness_damping_s
        sp = newton_params(cfg, dt64, stiffness_damping_s)
        sc = self.scratch
        if cfg.linear_solver == "sequential":
            wp.launch(
                K.assemble_and_solve,
                dim=e,
                inputs=[sc.chain, state.fault, sp, md.params, sc.diag, sc.sub1, sc.sub2, sc.rhs],
                device=dev,
            )
            return
        cr = sc.cr
        m = cr.rhs.shape[0]
        wp.launch(PN.assemble_pairs, dim=(e, m), inputs=[sc.chain, state.fault, sp, md.params, cr], device=dev)
        stride = 1
        while 2 * stride <= m:
            wp.launch(PN.cr_reduce, dim=(e, m), inputs=[stride, m, state.fault, cr], device=dev)
            stride *= 2
        while stride >= 1:
            wp.launch(PN.cr_substitute, dim=(e, m), inputs=[stride, m, state.fault, cr], device=dev)
            stride //= 2
        wp.launch(
            PN.newton_shrink,
            dim=e,
            inputs=[sc.chain, state.fault, sp.max_step, cr.rhs],
            outputs=[sc.cr_shrink],
            device=dev,
        )
        wp.launch(
            PN.apply_newton_step,
            dim=(e, self.model.num_nodes),
            inputs=[sc.chain, state.fault, sp.contact_stiffness, cr.rhs, sc.cr_shrink],
            device=dev,
        )

    def step(self, state: RodState, control: RodControl, scene: RodScene, dt: float) -> None:
        """Advance by `dt` seconds (one environment step) in `config.substeps` sub-steps.

        The whole sub-step loop replays as one recorded graph (`config.cuda_graphs` on CUDA, no
        host synchronisation inside a step; `config.cpu_graphs` on CPU, no Python cost per launch).
        """
        key = ("step", float(dt))
        self.graphs.run(key, (state, control, scene), lambda: self._step_launches(state, control, scene, dt))

    def _step_launches(self, state: RodState, control: RodControl, scene: RodScene, dt: float) -> None:
        h = dt / self.config.substeps
        for _ in range(self.config.substeps):
            self.substep(state, control, scene, h)
        self.scratch.feed_vel.zero_()
        self._place(state, scene)
