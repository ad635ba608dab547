"""The batched simulator behind the environment: patients, walls, centreline paths and the rods.

`BatchSimulator` owns everything that lives in Warp arrays and exposes it as zero-copy torch
views (`wp.to_torch`), so the TorchRL layer above works in torch only. It knows nothing of tasks,
rewards or agents: it places devices along a route, steps them under velocity commands, and
measures tips, tracking points, contact forces and path lengths.

Augmentation follows `Vasculature.scaled`: x, y and radii scale by `width`, z by `height`, about
the patient-frame origin. Each environment's rods live in its scaled frame; the walls and the
pathfinder apply the scale inside their kernels, so changing scale costs nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from envs.anatomy.derived import derived
from envs.anatomy.pathfinder import PathfinderBatch
from envs.anatomy.sdf import build_sdf_field
from envs.anatomy.vasculature import Vasculature
from kernels.devices import DeviceSpec
from kernels.rod_solver import CATHETER, WIRE, RodModel, RodScene, RodSolverConfig, reference_normals
from kernels.sharded_solver import make_rod_solver

#: Tracking samples along each device, measured back from its tip (the paper: 3 points, 2 mm apart).
TRACKING_OFFSETS_MM = (0.0, 2.0, 4.0)
#: Contact force at the "tip" is the largest over the distal part of the guidewire.
TIP_FORCE_LENGTH_MM = 5.0
KG_MM_S2_TO_N = 1e-3


def walls_for(vasculatures: Sequence[Vasculature], scale_range: tuple[float, float], device: str):
    """The SDF field of these patients, built once for each (patients, scales, device) (`envs.anatomy.derived`)."""
    return derived(
        "walls",
        vasculatures,
        (tuple(scale_range), str(device)),
        lambda: build_sdf_field(list(vasculatures), width_range=scale_range, height_range=scale_range, device=device),
    )


def warp_device_for(device: torch.device | str) -> str:
    device = torch.device(device)
    if device.type == "cuda":
        return f"cuda:{device.index or 0}"
    if device.type != "cpu":
        raise ValueError(f"device {device!s} is not supported; use 'cpu' or 'cuda[:N]'")
    return "cpu"


@dataclass(frozen=True)
class EpisodeStart:
    """Where one environment's devices start: patient, scale, route from the access, inserted lengths."""

    patient: int
    width: float
    height: float
    route_mm: np.ndarray  # (M, 3) unscaled route from the femoral access
    catheter_inserted_mm: float
    wire_inserted_mm: float


class BatchSimulator:
    """Steps E environments of coaxial devices inside their own (scaled) patients."""

    def __init__(
        self,
        vasculatures: Sequence[Vasculature],
        num_envs: int,
        device: torch.device | str = "cpu",
        rod_config: RodSolverConfig | None = None,
        catheter: DeviceSpec | None = None,
        wire: DeviceSpec | None = None,
        scale_range: tuple[float, float] = (0.7, 1.3),
        walls=None,
        settle_substeps: int = 10,
        settle_dt: float = 1.0 / 75.0,
    ) -> None:
        self.torch_device = torch.device(device)
        self.wp_device = warp_device_for(self.torch_device)
        self.vasculatures = list(vasculatures)
        self.num_envs = num_envs
        self.scale_range = scale_range
        self.settle_substeps, self.settle_dt = settle_substeps, settle_dt  # relaxation after each reset
        self.walls = walls or walls_for(self.vasculatures, scale_range, self.wp_device)
        self.paths = PathfinderBatch(self.vasculatures, device=self.wp_device)
        self.model = RodModel(catheter, wire, device=self.wp_device)
        self.solver = make_rod_solver(self.model, num_envs, rod_config)
        self.state = self.solver.make_state()
        self.control = self.solver.make_control()
        e = num_envs
        dev = self.wp_device
        self.patient_wp = wp.zeros(e, dtype=wp.int32, device=dev)
        self.scale_wp = wp.ones((e, 2), dtype=wp.float32, device=dev)
        self.scale_vec_wp = wp.ones(e, dtype=wp.vec2, device=dev)
        self.scene = RodScene(
            insertion_point=wp.zeros(e, dtype=wp.vec3d, device=dev),
            insertion_direction=wp.zeros(e, dtype=wp.vec3d, device=dev),
            reference_normal=wp.zeros(e, dtype=wp.vec3d, device=dev),
            walls=self.walls,
            patient=self.patient_wp,
            scale=self.scale_wp,
        )
        # Zero-copy torch views.
        t = wp.to_torch
        self.x = t(self.state.x)  # (E, nodes, 3) float64
        self.contact_force = t(self.state.contact_force)  # (E, nodes) float32
        self.inserted = t(self.state.inserted)  # (E, 2) float64
        self.fault = t(self.state.fault)  # (E,) int32
        self.translation = t(self.control.translation_mm_s)  # (E, 2) float64
        self.rotation = t(self.control.rotation_rad_s)
        self.patient = t(self.patient_wp)
        self.scale = t(self.scale_wp)
        self.scale_vec = t(self.scale_vec_wp)
        self._tracking_index, self._tracking_weight = self._tracking_stencil()
        s = self.model.node_s_np[self.model.device_slice(WIRE)]
        tip_nodes = np.flatnonzero(self.model.wire.length_mm - s <= TIP_FORCE_LENGTH_MM) + self.model.n_cath
        self._tip_force_nodes = torch.as_tensor(tip_nodes, device=self.torch_device)
        self._node_radius = wp.to_torch(self.model.node_radius)[None, :]
        self._path_out = [wp.zeros(e, dtype=dt, device=dev) for dt in (wp.int32, wp.float32, wp.float32)]
        self.target_vessel = wp.zeros(e, dtype=wp.int32, device=dev)
        self.target_arc = wp.zeros(e, dtype=wp.float32, device=dev)
        self.target_vessel_index = wp.to_torch(self.target_vessel)  # (E,) int32 view: global vessel index
        self._tip32 = torch.zeros(e, 3, dtype=torch.float32, device=self.torch_device)
        root_points = [v.vessels[v.root].points_mm for v in self.vasculatures]
        self._access = np.array([p[0] for p in root_points])
        self._access_dir = np.array([p[min(5, len(p) - 1)] - p[0] for p in root_points])

    # ------------------------------------------------------------------------------ geometry helpers
    def _tracking_stencil(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Node pairs and weights that interpolate each device at TRACKING_OFFSETS_MM from its tip."""
        index, weight = [], []
        for dev in (CATHETER, WIRE):
            sl = self.model.device_slice(dev)
            s = self.model.node_s_np[sl]
            length = self.model.lengths_np[dev]
            for offset in TRACKING_OFFSETS_MM:
                target = length - offset
                j = int(np.clip(np.searchsorted(s, target) - 1, 0, len(s) - 2))
                a = (target - s[j]) / (s[j + 1] - s[j])
                index.append([sl.start + j, sl.start + j + 1])
                weight.append([1.0 - a, a])
        idx = torch.as_tensor(index, device=self.torch_device)  # (6, 2)
        w = torch.as_tensor(weight, dtype=torch.float64, device=self.torch_device)
        return idx, w

    def tracking_points(self) -> torch.Tensor:
        """(E, 2 devices, 3 points, 3) mm: each device's distal samples, tip first."""
        pts = self.x[:, self._tracking_index]  # (E, 6, 2, 3)
        pts = (pts * self._tracking_weight[None, :, :, None]).sum(dim=2)
        return pts.view(self.num_envs, 2, len(TRACKING_OFFSETS_MM), 3)

    def wire_tip(self) -> torch.Tensor:
        return self.x[:, -1]

    def tip_contact_force_n(self) -> torch.Tensor:
        """(E,) largest wall force on the guidewire's distal TIP_FORCE_LENGTH_MM, newtons."""
        return self.contact_force[:, self._tip_force_nodes].amax(dim=1) * KG_MM_S2_TO_N

    def wire_node(self, back_mm: float) -> int:
        """Index of the guidewire node nearest `back_mm` proximal of its tip."""
        s = self.model.node_s_np[self.model.device_slice(WIRE)]
        return self.model.n_cath + int(np.argmin(np.abs(s - (self.model.wire.length_mm - back_mm))))

    def path_query(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(global vessel index (E,) int64, path length (E,) float64 mm to the target) of each env's point."""
        length = self.path_length_mm(points).to(torch.float64)
        return wp.to_torch(self._path_out[0]).to(torch.int64), length

    def path_length_mm(self, points: torch.Tensor) -> torch.Tensor:
        """(E,) centreline path length from each env's point (E, 3) to its target (set at reset)."""
        self._tip32.copy_(points)
        vessel, arc, length = self._path_out
        self.paths.graph.path_length_to_target(
            wp.from_torch(self._tip32, dtype=wp.vec3),
            self.patient_wp,
            self.scale_vec_wp,
            self.target_vessel,
            self.target_arc,
            vessel,
            arc,
            length,
        )
        return wp.to_torch(length)

    def wall_penetration_mm(self) -> torch.Tensor:
        """(E,) deepest penetration (mm, > 0 = inside the wall) of any node that touches the walls.

        Measured independently of the solver: the SDF at the final node positions minus the
        device radius, over free nodes (not in the sheath, not the wire inside the catheter).
        """
        points = self.x.to(torch.float32).contiguous()
        dist, _ = self.walls.query(
            wp.from_torch(points, dtype=wp.vec3), self.patient_wp, self.scale_vec_wp, validate=False
        )
        pen = wp.to_torch(dist) + self._node_radius
        free = wp.to_torch(self.state.node_class) == 2
        return torch.where(free, pen, torch.full_like(pen, -1e9)).amax(dim=1)

    # ------------------------------------------------------------------------------ reset / step
    def reset(
        self,
        env_ids: np.ndarray,
        starts: Sequence[EpisodeStart],
        targets_mm: np.ndarray | None,
        relaxed: BatchSimulator | None = None,
    ) -> None:
        """Place the devices of `env_ids` along their routes and relax them; snap their (scaled) targets.

        With `relaxed`, a simulator of the same size whose rows `env_ids` were reset to these same
        starts, the relaxed devices are copied from it instead (`EnvConfig.presettle_episodes`).
        `targets_mm` None leaves the targets as they are (a batch that only relaxes starts).
        """
        env_ids = np.asarray(env_ids, dtype=np.int64)
        if len(env_ids) == 0:
            return
        patient = np.array([s.patient for s in starts], dtype=np.int32)
        scale = np.array([[s.width, s.height] for s in starts], dtype=np.float64)
        lo, hi = self.scale_range
        if np.any((scale < lo - 1e-9) | (scale > hi + 1e-9)):
            raise ValueError(f"scales {scale.tolist()} outside the simulator's range [{lo}, {hi}]")
        factors = np.stack([scale[:, 0], scale[:, 0], scale[:, 1]], axis=1)
        routes = [s.route_mm * f for s, f in zip(starts, factors, strict=True)]
        ids = torch.as_tensor(env_ids, device=self.torch_device)
        self.patient[ids] = torch.as_tensor(patient, device=self.torch_device)
        self.scale[ids] = torch.as_tensor(scale, dtype=torch.float32, device=self.torch_device)
        self.scale_vec[ids] = torch.as_tensor(scale, dtype=torch.float32, device=self.torch_device)
        access = self._access[patient] * factors
        direction, normal = reference_normals(self._access_dir[patient] * factors)
        for arr, values in (
            (self.scene.insertion_point, access),
            (self.scene.insertion_direction, direction),
            (self.scene.reference_normal, normal),
        ):
            view = wp.to_torch(arr)
            view[ids] = torch.as_tensor(values, device=self.torch_device)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[env_ids] = True
        order = np.argsort(env_ids)  # the solver takes routes in env order
        inserted = np.array([[s.catheter_inserted_mm, s.wire_inserted_mm] for s in starts])
        inserted = np.minimum(inserted, self.model.max_inserted_np)
        if relaxed is None:
            self.solver.reset(self.state, self.scene, mask, [routes[k] for k in order], inserted[order])
            self.solver.settle(self.state, self.scene, mask, self.settle_substeps, self.settle_dt)
        else:
            self.copy_rods_from(relaxed, ids)
        if targets_mm is None:
            return
        # Targets are snapped once per episode.
        tv, ta = self.paths.project(np.asarray(targets_mm), patient, scale)
        tv_t, ta_t = wp.to_torch(self.target_vessel), wp.to_torch(self.target_arc)
        tv_t[ids] = torch.as_tensor(tv, dtype=torch.int32, device=self.torch_device)
        ta_t[ids] = torch.as_tensor(ta, dtype=torch.float32, device=self.torch_device)

    def copy_rods_from(self, other: BatchSimulator, ids: torch.Tensor) -> None:
        """Rows `ids` of every rod state array from `other` (same size and devices), on the device."""
        if other.num_envs != self.num_envs or other.model.num_nodes != self.model.num_nodes:
            raise ValueError(
                f"copy_rods_from: a batch of {other.num_envs} x {other.model.num_nodes} nodes into "
                f"{self.num_envs} x {self.model.num_nodes}"
            )
        for name, arr in self.state.named().items():
            wp.to_torch(arr)[ids] = wp.to_torch(getattr(other.state, name))[ids]

    def step(self, translation_mm_s: torch.Tensor, rotation_rad_s: torch.Tensor, dt: float) -> None:
        """Advance every environment by `dt` seconds under (E, 2) proximal velocities.

        On CUDA the solver replays the whole sub-step loop as a recorded graph (no host
        synchronisation inside a step; `RodSolverConfig.cuda_graphs`).
        """
        self.translation.copy_(translation_mm_s)
        self.rotation.copy_(rotation_rad_s)
        self.solver.step(self.state, self.control, self.scene, dt)
