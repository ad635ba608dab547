"""A scripted navigation controller: the yardstick that shows the tasks can be solved.

It cheats on purpose. It reads privileged simulator state that no policy sees: the 3D guidewire
shape, the centreline route to the target (`envs.anatomy.pathfinder`) and which vessel each tip is
in. It drives the devices the way an interventionalist is taught to (advance the wire, steer its
J-tip into the next branch by rotating it, follow with the catheter for support, pull back and
retry out of a wrong branch), in the spirit of the rule-based baselines of stEVE (Karstensen et
al. 2024) and of the heuristic "follow the centreline" controllers used to sanity-check RL
navigation benchmarks.

Per step, for every environment at once (torch ops over the batch):

1. Where the tip is on the route: s_tip = route length - path length to the target (the
   environment's own centreline path length), and a look-ahead point `lookahead_mm` further on.
2. Steering: the J-tip's bending direction b (tip minus the wire point `bend_back_mm` behind
   it) and the wanted direction d (look-ahead point minus that point), both projected
   perpendicular to the shaft tangent just proximal of the J; the wire is rotated by the signed
   angle from b to d about the tangent (proportional, saturating at `steer_saturation_deg`).
   Positive wire rotation turns the J right-handedly about the distal tangent
   (`tests/envs/test_scripted.py` checks this against the simulator).
3. Translation: push the wire at full speed, slowed near a branch point of the route while the
   J is misaligned; the catheter follows to `catheter_lag_mm` behind the wire in inserted length.
4. Recovery: if the wire tip is in a vessel off the route (a wrong branch), or the path length has
   not improved by `stall_progress_mm` for `stall_steps` steps, pull the wire back for at least
   `retract_steps` steps (until the tip is on the route again), then advance again. A catheter
   tip off the route is pulled back too.

Episode changes are detected from `env.episode_count` and `env.step_count`; the route of an
environment is rebuilt only when it starts a new episode (a small per-environment Python loop, at
resets only; every per-step operation is batched).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase

from envs.anatomy.pathfinder import Pathfinder
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv
from kernels.checks import require_valid

ADVANCE, RETRACT = 0, 1
#: Route resampling step, mm.
ROUTE_STEP_MM = 1.0


@dataclass(frozen=True)
class ScriptedConfig:
    """Gains and thresholds of the scripted controller (mm, degrees, steps)."""

    lookahead_mm: float = 15.0
    bend_back_mm: float = 16.0  # just beyond the 15 mm arc of stEVE's J-tip (72 deg, r = 12.1 mm)
    shaft_back_mm: float = 28.0
    steer_saturation_deg: float = 45.0
    min_bend_mm: float = 2.0  # below this the J is straightened (inside the catheter): do not steer
    branch_window_mm: tuple[float, float] = (-5.0, 25.0)  # "near a branch": s_branch - s_tip in this range
    near_branch_min_push: float = 0.25
    slow_down_mm: float = 25.0  # within this path length of the target, push proportionally slower
    min_push: float = 0.3
    slack_limit_mm: float = 20.0  # wire inserted beyond the tip's route progress (buckling): pull back
    catheter_lag_mm: float = 15.0
    catheter_gain_per_mm: float = 0.2
    stall_steps: int = 12
    stall_progress_mm: float = 2.0
    retract_steps: int = 4
    retract_speed: float = 1.0

    def __post_init__(self) -> None:
        checks = [
            ("lookahead_mm", self.lookahead_mm > 0, "> 0"),
            ("bend_back_mm", self.bend_back_mm > 0, "> 0"),
            (
                "shaft_back_mm",
                self.shaft_back_mm > self.bend_back_mm,
                f"> bend_back_mm = {self.bend_back_mm}",
            ),
            ("steer_saturation_deg", 0 < self.steer_saturation_deg <= 180, "in (0, 180]"),
            ("min_bend_mm", self.min_bend_mm >= 0, ">= 0"),
            ("near_branch_min_push", 0 <= self.near_branch_min_push <= 1, "in [0, 1]"),
            ("slow_down_mm", self.slow_down_mm > 0, "> 0"),
            ("min_push", 0 < self.min_push <= 1, "in (0, 1]"),
            ("slack_limit_mm", self.slack_limit_mm > 0, "> 0"),
            ("catheter_lag_mm", self.catheter_lag_mm >= 0, ">= 0"),
            ("catheter_gain_per_mm", self.catheter_gain_per_mm > 0, "> 0"),
            ("stall_steps", isinstance(self.stall_steps, int) and self.stall_steps >= 1, "an int >= 1"),
            ("stall_progress_mm", self.stall_progress_mm >= 0, ">= 0"),
            ("retract_steps", isinstance(self.retract_steps, int) and self.retract_steps >= 1, "an int >= 1"),
            ("retract_speed", 0 < self.retract_speed <= 1, "in (0, 1]"),
        ]
        lo, hi = self.branch_window_mm
        checks.append(("branch_window_mm", lo < hi, "a (low, high) pair with low < high"))
        require_valid("ScriptedConfig.", checks, self)


def signed_angle(b: torch.Tensor, d: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """Signed angle (rad) from `b` to `d` about unit `axis`, right-handed, in the plane normal to it."""
    b_perp = b - (b * axis).sum(-1, keepdim=True) * axis
    d_perp = d - (d * axis).sum(-1, keepdim=True) * axis
    cross = torch.linalg.cross(b_perp, d_perp, dim=-1)
    return torch.atan2((cross * axis).sum(-1), (b_perp * d_perp).sum(-1))


class ScriptedController:
    """Privileged rule-based controller for a `ThromboNavEnv` (any batch size, any tasks and patients).

    Call it as a TorchRL policy (`env.rollout(n, policy=controller)`): it writes "action" into the
    TensorDict it is given, computed from the environment's current state. `act()` returns the
    (E, 4) action directly.
    """

    def __init__(self, env: ThromboNavEnv, config: ScriptedConfig | None = None) -> None:
        if not isinstance(env, ThromboNavEnv):
            raise TypeError(f"ScriptedController needs a ThromboNavEnv, got {type(env).__name__}")
        self.env = env
        self.config = config or ScriptedConfig()
        sim, e, dev = env.sim, env.num_envs, env.device
        model = sim.model
        wire_s = model.node_s_np[model.device_slice(1)]
        wire_length = model.wire.length_mm

        def wire_node(back_mm: float) -> int:
            return model.n_cath + int(np.argmin(np.abs(wire_s - (wire_length - back_mm))))

        self._tip_node = model.num_nodes - 1
        self._bend_node = wire_node(self.config.bend_back_mm)
        self._shaft_node = wire_node(self.config.shaft_back_mm)
        self._finders = [Pathfinder.for_vasculature(v) for v in env.patients]
        self._num_vessels = int(sim.paths.packed.patient_vessel_offset[-1])
        self._route = torch.zeros(e, 2, 3, dtype=torch.float64, device=dev)
        self._route_s = torch.arange(2, dtype=torch.float64, device=dev).repeat(e, 1)
        self._route_length = torch.zeros(e, dtype=torch.float64, device=dev)
        self._branch_s = torch.full((e, 1), math.inf, dtype=torch.float64, device=dev)
        self._on_route = torch.zeros(e, self._num_vessels, dtype=torch.bool, device=dev)
        self.mode = torch.zeros(e, dtype=torch.int64, device=dev)
        self._retract_left = torch.zeros(e, dtype=torch.int64, device=dev)
        self._best_path = torch.full((e,), math.inf, dtype=torch.float64, device=dev)
        self._since_progress = torch.zeros(e, dtype=torch.int64, device=dev)
        self._slack_offset = torch.zeros(e, dtype=torch.float64, device=dev)
        self._episode_seen = np.full(e, -1, dtype=np.int64)
        #: Count of recoveries (wrong branch or stall) per environment in the current episode.
        self.recoveries = torch.zeros(e, dtype=torch.int64, device=dev)

    # ------------------------------------------------------------------ per episode
    def _sync_episodes(self) -> None:
        # A new episode: the counter moved, or the env was just reset (a re-seed restarts the counter).
        fresh = (self.env.step_count == 0).cpu().numpy()
        changed = np.flatnonzero((self.env.episode_count != self._episode_seen) | fresh)
        if len(changed) == 0:
            return
        routes, branches = [], []
        for env_id in changed:
            route, branch_s, on_route = self._plan(int(env_id))
            routes.append(route)
            branches.append(branch_s)
            self._on_route[env_id] = on_route
        self._store_routes(changed, routes, branches)
        ids = torch.as_tensor(changed, device=self.env.device)
        self.mode[ids] = ADVANCE
        self._retract_left[ids] = 0
        self._best_path[ids] = self.env.path_length[ids]
        self._since_progress[ids] = 0
        self.recoveries[ids] = 0
        self._slack_offset[ids] = (self._wire_slack())[ids]
        self._episode_seen[changed] = self.env.episode_count[changed]

    def _plan(self, env_id: int) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """Scaled route (M, 3) from the access to env `env_id`'s target, its branch arcs, its vessel mask."""
        env, sim = self.env, self.env.sim
        patient = int(env.patient_index[env_id])
        width, height = (float(s) for s in sim.scale[env_id].tolist())
        factors = np.array([width, width, height])
        finder = self._finders[patient]
        target = env.target_mm[env_id].cpu().numpy() / factors
        (vessel,), (arc,) = finder.project(target)
        route = finder.route_from_access(int(vessel), float(arc)) * factors
        ancestry = env.patients[patient].ancestry(finder.vessel_names[int(vessel)])
        branch_s = []
        for name in ancestry[:-1]:  # every vessel entered on the way, except the root
            to_start = finder.route_from_access(name, 0.0) * factors
            branch_s.append(float(np.linalg.norm(np.diff(to_start, axis=0), axis=1).sum()))
        on_route = torch.zeros(self._num_vessels, dtype=torch.bool)
        for name in ancestry:
            on_route[sim.paths.vessel_index(patient, name)] = True
        return route, np.array(branch_s), on_route.to(env.device)

    def _store_routes(
        self, env_ids: np.ndarray, routes: list[np.ndarray], branches: list[np.ndarray]
    ) -> None:
        resampled = []
        for route in routes:
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
            grid = np.append(np.arange(0.0, s[-1], ROUTE_STEP_MM), s[-1])
            resampled.append((grid, np.stack([np.interp(grid, s, route[:, k]) for k in range(3)], axis=1)))
        width = max(self._route.shape[1], max(len(g) for g, _ in resampled))
        branch_width = max(self._branch_s.shape[1], max(len(b) for b in branches))
        self._route = _pad_to(self._route, width)
        self._route_s = _pad_to(self._route_s, width, step=1.0)
        self._branch_s = _pad_to(self._branch_s, branch_width)
        dev = self.env.device
        for env_id, (grid, points), branch_s in zip(env_ids, resampled, branches, strict=True):
            m = len(grid)
            self._route[env_id, :m] = torch.as_tensor(points, device=dev)
            self._route[env_id, m:] = torch.as_tensor(points[-1], device=dev)
            # Pad arc positions strictly increasing past the end, so searchsorted stays on the last point.
            self._route_s[env_id, :m] = torch.as_tensor(grid, device=dev)
            self._route_s[env_id, m:] = (
                grid[-1] + 1.0 + torch.arange(width - m, dtype=torch.float64, device=dev)
            )
            self._route_length[env_id] = float(grid[-1])
            self._branch_s[env_id] = math.inf
            self._branch_s[env_id, : len(branch_s)] = torch.as_tensor(branch_s, device=dev)

    # ------------------------------------------------------------------ per step
    def _route_point(self, s: torch.Tensor) -> torch.Tensor:
        """Points (E, 3) on each env's route at arc positions `s` (E,), clamped to the route."""
        s = torch.minimum(s.clamp(min=0.0), self._route_length)
        hi = torch.searchsorted(self._route_s, s[:, None]).clamp(1, self._route_s.shape[1] - 1)
        lo = hi - 1
        s_lo, s_hi = self._route_s.gather(1, lo), self._route_s.gather(1, hi)
        frac = ((s[:, None] - s_lo) / (s_hi - s_lo).clamp(min=1e-9)).clamp(0.0, 1.0)
        p_lo = self._route.gather(1, lo[:, :, None].expand(-1, -1, 3))[:, 0]
        p_hi = self._route.gather(1, hi[:, :, None].expand(-1, -1, 3))[:, 0]
        return p_lo + frac * (p_hi - p_lo)

    def _wire_slack(self) -> torch.Tensor:
        """(E,) wire inserted length minus the tip's progress along the route (grows as the wire buckles)."""
        return self.env.sim.inserted[:, 1] - (self._route_length - self.env.path_length)

    def _tips_on_route(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Whether the (wire tip, catheter tip) of each env lies in a vessel on its route."""
        sim, e = self.env.sim, self.env.num_envs
        tips = torch.stack([sim.wire_tip(), sim.tracking_points()[:, 0, 0]], dim=1)  # (E, 2, 3)
        points = tips.reshape(-1, 3).cpu().numpy()
        patient = np.repeat(sim.patient.cpu().numpy(), 2)
        scale = np.repeat(sim.scale.cpu().numpy().astype(np.float64), 2, axis=0)
        vessel, _ = sim.paths.project(points, patient, scale)
        vessel = torch.as_tensor(vessel, device=self.env.device).view(e, 2)
        on = self._on_route.gather(1, vessel)
        return on[:, 0], on[:, 1]

    def act(self) -> torch.Tensor:
        """The (E, 4) float32 action for the environment's current state."""
        self._sync_episodes()
        cfg, env, sim = self.config, self.env, self.env.sim
        x = sim.x
        tip, bend, shaft = x[:, self._tip_node], x[:, self._bend_node], x[:, self._shaft_node]
        path = env.path_length
        s_tip = self._route_length - path

        # Steering: align the J-tip's bending direction with the route ahead.
        tangent = bend - shaft
        tangent = tangent / torch.linalg.norm(tangent, dim=1, keepdim=True).clamp(min=1e-9)
        wanted = self._route_point(s_tip + cfg.lookahead_mm) - bend
        bending = tip - bend
        angle = signed_angle(bending, wanted, tangent)
        bend_size = torch.linalg.norm(bending - (bending * tangent).sum(1, keepdim=True) * tangent, dim=1)
        wanted_side = torch.linalg.norm(wanted - (wanted * tangent).sum(1, keepdim=True) * tangent, dim=1)
        confidence = (wanted_side / (0.2 * torch.linalg.norm(wanted, dim=1)).clamp(min=1e-9)).clamp(max=1.0)
        steer = (angle / math.radians(cfg.steer_saturation_deg)).clamp(-1.0, 1.0) * confidence
        steer = torch.where(bend_size >= cfg.min_bend_mm, steer, torch.zeros_like(steer))

        # Push, slower near a branch while misaligned.
        to_branch = self._branch_s - s_tip[:, None]
        lo, hi = cfg.branch_window_mm
        near_branch = ((to_branch > lo) & (to_branch < hi)).any(dim=1)
        alignment = torch.cos(angle).clamp(min=0.0)
        push = torch.where(
            near_branch,
            cfg.near_branch_min_push + (1.0 - cfg.near_branch_min_push) * alignment,
            torch.ones_like(path),
        )
        push = torch.minimum(push, (path / cfg.slow_down_mm).clamp(min=cfg.min_push, max=1.0))
        buckled = self._wire_slack() - self._slack_offset > cfg.slack_limit_mm
        push = torch.where(buckled, -torch.ones_like(push), push)

        # Recovery: wrong branch or stall -> retract for a while.
        wire_on_route, catheter_on_route = self._tips_on_route()
        improved = path < self._best_path - cfg.stall_progress_mm
        self._best_path = torch.where(improved, path, self._best_path)
        self._since_progress = torch.where(
            improved, torch.zeros_like(self._since_progress), self._since_progress + 1
        )
        advancing = self.mode == ADVANCE
        start_retract = advancing & (~wire_on_route | (self._since_progress >= cfg.stall_steps))
        self.recoveries += start_retract.long()
        self._retract_left = torch.where(start_retract, cfg.retract_steps, self._retract_left - 1).clamp(
            min=0
        )
        self.mode = torch.where(start_retract, RETRACT, self.mode)
        finished = (self.mode == RETRACT) & (self._retract_left == 0) & wire_on_route
        self.mode = torch.where(finished, ADVANCE, self.mode)
        self._best_path = torch.where(finished, path, self._best_path)
        self._since_progress = torch.where(
            finished, torch.zeros_like(self._since_progress), self._since_progress
        )
        retracting = self.mode == RETRACT

        wire_translation = torch.where(retracting, -cfg.retract_speed * torch.ones_like(push), push)
        lead = sim.inserted[:, 1] - sim.inserted[:, 0]
        follow = ((lead - cfg.catheter_lag_mm) * cfg.catheter_gain_per_mm).clamp(-1.0, 1.0)
        follow = torch.where(retracting, torch.zeros_like(follow), follow)  # hold while the wire backs out
        catheter_translation = torch.where(catheter_on_route, follow, -torch.ones_like(follow))

        action = torch.zeros(env.num_envs, ACTION_DIM, dtype=torch.float32, device=env.device)
        action[:, 0] = catheter_translation.float()
        action[:, 2] = wire_translation.float()
        action[:, 3] = steer.float()
        return action

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.act())
        return tensordict


def _pad_to(tensor: torch.Tensor, width: int, step: float | None = None) -> torch.Tensor:
    """`tensor` (E, W, ...) widened to (E, width, ...) along dim 1 by repeating each row's last entry.

    With `step`, the repeated entries grow by `step` per column, which keeps sorted rows sorted.
    """
    extra = width - tensor.shape[1]
    if extra <= 0:
        return tensor
    pad = tensor[:, -1:].expand(-1, extra, *tensor.shape[2:]).clone()
    if step is not None:
        pad = pad + step * (1.0 + torch.arange(extra, dtype=tensor.dtype, device=tensor.device))
    return torch.cat([tensor, pad], dim=1)
