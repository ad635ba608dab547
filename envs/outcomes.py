"""How each episode ended: reached, or why not (wrong branch, stalled, folded back, out of time, fault).

A success rate says how often a controller fails, not why. Following how interventionalists
describe failed catheterisations, an episode that does not reach its target is put in one class,
checked in this order:

- "fault": the simulator flagged the environment (`kernels.rod_solver`'s fault bound);
- "wrong_branch": the guidewire tip ends in a vessel off the route from the access to the target
  (its vessel is recorded, `episode_end_vessel`);
- "folded": the wire has folded back on itself: its tip lies farther from the target along the
  centrelines than the wire point FOLD_BACK_MM proximal of it (a prolapsed J-tip);
- "out_of_time": on the route and still gaining, its best path length improved by PROGRESS_MM
  within the last RECENT_STEPS steps;
- "stalled": on the route, no such gain: stopped against a wall or buckled. `episode_slack_mm`,
  the wire fed in beyond the tip's progress along the route, tells buckling (large) from a tip
  that is held (small).

Every quantity is one of the environment's own (path lengths along the centrelines, inserted
lengths), so the classes cost a second path query per step and a few batched tensor operations.
"""

from __future__ import annotations

import numpy as np
import torch

from envs.anatomy.pathfinder import PackedCenterlines

OUTCOMES = ("success", "wrong_branch", "stalled", "folded", "out_of_time", "fault")
SUCCESS, WRONG_BRANCH, STALLED, FOLDED, OUT_OF_TIME, FAULT = range(len(OUTCOMES))
#: A gain of the best path length of at least this counts as progress, mm.
PROGRESS_MM = 2.0
#: Progress within this many last steps (2.7 s at 7.5 Hz) makes a time-out "still on its way".
RECENT_STEPS = 20
#: The wire point compared with the tip for folding: beyond the 15 mm J-tip, mm from the tip.
FOLD_BACK_MM = 25.0
#: The tip must lie this much farther from the target than that point to count as folded, mm.
FOLD_MARGIN_MM = 3.0


def route_matrix(packed: PackedCenterlines) -> np.ndarray:
    """(V, V) bool over global vessel indices: [t, v] is True when v is t or one of its ancestors,
    i.e. when a tip in v is on the route from the access to a target in t."""
    parent = np.asarray(packed.vessel_parent, dtype=np.int64)
    count = len(parent)
    on_route = np.eye(count, dtype=bool)
    for target in range(count):
        v = parent[target]
        while v >= 0:
            on_route[target, v] = True
            v = parent[v]
    return on_route


class OutcomeTracker:
    """Per-environment running state for the classes above, updated every step of a batch."""

    def __init__(self, packed: PackedCenterlines, num_envs: int, device: torch.device) -> None:
        self._on_route = torch.as_tensor(route_matrix(packed), device=device)
        self._offset = torch.as_tensor(np.asarray(packed.patient_vessel_offset[:-1]), device=device)
        e = num_envs

        def z(dtype=torch.float64):
            return torch.zeros(e, dtype=dtype, device=device)

        self.best_path = z()
        self.last_gain_step = z(torch.int64)
        self.start_wire_mm = z()
        self.start_path = z()
        self.tip_vessel = z(torch.int64)  # global index
        self.folded = z(torch.bool)
        self.slack_mm = z()

    def reset(self, ids: torch.Tensor, path: torch.Tensor, wire_inserted: torch.Tensor, vessel: torch.Tensor) -> None:
        """Start new episodes for `ids`: path lengths, wire inserted lengths and tip vessels (E,)."""
        self.best_path[ids] = path[ids]
        self.start_path[ids] = path[ids]
        self.start_wire_mm[ids] = wire_inserted[ids]
        self.last_gain_step[ids] = 0
        self.tip_vessel[ids] = vessel[ids]
        self.folded[ids] = False
        self.slack_mm[ids] = 0.0

    def update(
        self,
        step: torch.Tensor,
        path: torch.Tensor,
        proximal_path: torch.Tensor,
        wire_inserted: torch.Tensor,
        vessel: torch.Tensor,
    ) -> None:
        """After a step: episode step counts, the tip's and the proximal wire point's path lengths,
        the wire's inserted lengths and the tip's global vessel indices, all (E,)."""
        gained = path < self.best_path - PROGRESS_MM
        self.best_path = torch.where(gained, path, self.best_path)
        self.last_gain_step = torch.where(gained, step, self.last_gain_step)
        self.tip_vessel = vessel.to(torch.int64)
        self.folded = path > proximal_path + FOLD_MARGIN_MM
        self.slack_mm = (wire_inserted - self.start_wire_mm) - (self.start_path - path)

    def classify(self, step: torch.Tensor, target_vessel: torch.Tensor, reached: torch.Tensor, fault: torch.Tensor):
        """(outcome code (E,), tip vessel as the patient's own index (E,)) for the current state."""
        on_route = self._on_route[target_vessel.to(torch.int64), self.tip_vessel]
        code = torch.full_like(self.tip_vessel, STALLED)
        code = torch.where(step - self.last_gain_step < RECENT_STEPS, OUT_OF_TIME, code)
        code = torch.where(self.folded, FOLDED, code)
        code = torch.where(~on_route, WRONG_BRANCH, code)
        code = torch.where(reached, SUCCESS, code)
        code = torch.where(fault, FAULT, code)
        return code, self.tip_vessel

    def local_vessel(self, patient: torch.Tensor) -> torch.Tensor:
        """The tip vessels as indices into each environment's patient's `vessel_names`."""
        return self.tip_vessel - self._offset[patient.to(torch.int64)]
