"""A privileged oracle: sampling model-predictive control over the true, batched simulator.

It answers "can this task be solved from here?" without hand-tuned rules. Every `replan_every`
steps it copies each environment's whole simulator state into `candidates` rows of a second
simulator batch (the shadow), rolls each row out for `horizon_steps` steps under its own candidate
action sequence, and keeps the sequence whose rollout reaches the target soonest or, failing that,
ends with the lowest score: the guidewire tip's path length to the target along the centrelines
plus `catheter_weight` times the catheter tip's (support that follows the wire, and a catheter
kept out of side branches). This is random-shooting MPC (Nagabandi et al. 2018, "Neural Network
Dynamics for Model-Based Deep Reinforcement Learning with Model-Free Fine-Tuning", ICRA) with the
simulator itself as the model, affordable because a step of many environments costs little more
than a step of one.

Candidates are the short manoeuvres interventionalists use: advance the wire at half or full
speed while spinning it, or first pull back, hold or creep for a few steps while turning the
J-tip ("retract and re-enter", "aim, then advance"); plus the previous plan shifted on, the
scripted controller's current action (`envs.scripted`) and a straight push. The catheter follows
one rule per candidate in the rollout: follow the wire, follow it closely, hold, or pull back.

Privileged: it reads and copies simulator state that no policy sees. It costs `candidates x
horizon_steps / replan_every` shadow environment-steps per real step (72 by default). Its
episodes can seed a replay buffer as demonstrations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp
from tensordict import TensorDictBase

from envs.scripted import ScriptedConfig, ScriptedController
from envs.simulation import BatchSimulator
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv
from kernels.checks import require_valid

#: Catheter rules a candidate can use in its rollout: follow the wire at `catheter_lag_mm`, follow
#: it closely (`close_lag_mm`, support for a push in a narrow vessel), hold, pull back. -1 in a
#: plan: the scripted controller's own catheter command, held.
FOLLOW, CLOSE, HOLD, PULL = 0, 1, 2, 3
#: How often a sampled candidate uses each rule.
RULE_WEIGHTS = (0.45, 0.25, 0.2, 0.1)


@dataclass(frozen=True)
class OracleConfig:
    """Search sizes and the catheter rule (mm, steps)."""

    candidates: int = 24
    horizon_steps: int = 12
    replan_every: int = 4
    catheter_lag_mm: float = 15.0
    close_lag_mm: float = 5.0
    catheter_gain_per_mm: float = 0.2
    #: Weight of the catheter tip's path length in a rollout's score (the wire tip's weighs 1): support
    #: that follows the wire along the route, and a catheter kept out of side branches.
    catheter_weight: float = 0.35
    #: Weight of the wire fed in during a rollout beyond the tip's progress along the route (buckling).
    slack_weight: float = 0.2
    #: Weight of the wire's lead over the catheter beyond `max_lead_mm` (unsupported wire pushes poorly).
    lead_weight: float = 0.1
    max_lead_mm: float = 80.0
    seed: int = 0

    def __post_init__(self) -> None:
        def positive_int(value) -> bool:
            return isinstance(value, int) and not isinstance(value, bool) and value >= 1

        checks = [
            ("candidates", positive_int(self.candidates) and self.candidates >= 4, "an int >= 4"),
            ("horizon_steps", positive_int(self.horizon_steps), "an int >= 1"),
            (
                "replan_every",
                positive_int(self.replan_every) and self.replan_every <= self.horizon_steps,
                f"an int in [1, horizon_steps = {self.horizon_steps}]",
            ),
            ("catheter_lag_mm", self.catheter_lag_mm >= 0, ">= 0"),
            (
                "close_lag_mm",
                0 <= self.close_lag_mm <= self.catheter_lag_mm,
                f"in [0, catheter_lag_mm = {self.catheter_lag_mm}]",
            ),
            ("catheter_gain_per_mm", self.catheter_gain_per_mm > 0, "> 0"),
            ("catheter_weight", 0 <= self.catheter_weight < 1, "in [0, 1)"),
            ("slack_weight", 0 <= self.slack_weight < 1, "in [0, 1)"),
            ("lead_weight", 0 <= self.lead_weight < 1, "in [0, 1)"),
            ("max_lead_mm", self.max_lead_mm > 0, "> 0"),
        ]
        require_valid("OracleConfig.", checks, self)


class SimulatorOracle:
    """Sampling MPC over a shadow copy of `env`'s simulator; a TorchRL policy like `ScriptedController`."""

    def __init__(
        self, env: ThromboNavEnv, config: OracleConfig | None = None, scripted: ScriptedConfig | None = None
    ) -> None:
        if not isinstance(env, ThromboNavEnv):
            raise TypeError(f"SimulatorOracle needs a ThromboNavEnv, got {type(env).__name__}")
        self.env = env
        self.config = config or OracleConfig()
        self.base = ScriptedController(env, scripted)
        e, k, h = env.num_envs, self.config.candidates, self.config.horizon_steps
        sim = env.sim
        self.shadow = BatchSimulator(
            env.patients,
            e * k,
            env.device,
            env.config.rod,
            catheter=sim.model.catheter,
            wire=sim.model.wire,
            scale_range=env.config.scale_range,
            walls=sim.walls,
        )
        self._generator = torch.Generator().manual_seed(int(self.config.seed))
        self._plan = torch.zeros(e, h, ACTION_DIM)
        self._plan_rule = torch.full((e,), FOLLOW, dtype=torch.int64)
        self._age = torch.zeros(e, dtype=torch.int64)  # steps of the current plan used
        self._valid = torch.zeros(e, dtype=torch.bool)  # False from a reset until the next plan
        self._clock = 0  # every environment is replanned together, every `replan_every` steps
        self._source = torch.as_tensor(np.repeat(np.arange(e), k), device=env.device)  # shadow row -> env

    # ------------------------------------------------------------------ candidates
    def _candidates(self, scripted: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(E, K, H, 4) action sequences and (E, K) catheter rules.

        A sampled candidate has two phases: for its first m steps (m in [0, H/2], 0 for half of
        them) the wire is pulled back, held or slowly advanced while spinning at one rate, then
        it advances at half or full speed, spinning on or not. The first three candidates are
        the previous plan shifted on, the scripted controller's action held, and a straight push.
        """
        cfg = self.config
        e, k, h = self.env.num_envs, cfg.candidates, cfg.horizon_steps
        g = self._generator
        shape = (e, k)
        rule = torch.multinomial(torch.tensor(RULE_WEIGHTS), e * k, replacement=True, generator=g).view(shape)
        first = torch.tensor([-1.0, -0.5, 0.0, 0.5])[torch.randint(0, 4, shape, generator=g)]
        then = torch.tensor([0.5, 1.0])[torch.randint(0, 2, shape, generator=g)]
        steps = torch.randint(1, max(2, h // 2 + 1), shape, generator=g)
        steps = torch.where(torch.rand(shape, generator=g) < 0.5, torch.zeros_like(steps), steps)
        spin = torch.rand(shape, generator=g) * 2.0 - 1.0
        spin_on = torch.rand(shape, generator=g) < 0.5
        early = torch.arange(h)[None, None, :] < steps[..., None]
        seq = torch.zeros(e, k, h, ACTION_DIM)
        seq[..., 2] = torch.where(early, first[..., None], then[..., None])
        seq[..., 3] = torch.where(early | spin_on[..., None], spin[..., None], torch.zeros(()))
        # Candidate 0: the previous plan, shifted on by the steps used and padded with its last action.
        used = self._age.clamp(max=h)
        idx = (torch.arange(h)[None, :] + used[:, None]).clamp(max=h - 1)
        seq[:, 0] = self._plan.gather(1, idx[..., None].expand(-1, -1, ACTION_DIM))
        rule[:, 0] = self._plan_rule
        # Candidate 1: the scripted controller's action, held (with its own catheter command).
        seq[:, 1] = scripted[:, None, :]
        rule[:, 1] = -1
        # Candidate 2: a straight push, the catheter following.
        seq[:, 2] = 0.0
        seq[:, 2, :, 2] = 1.0
        rule[:, 2] = FOLLOW
        return seq, rule

    # ------------------------------------------------------------------ rollouts
    def _load_shadow(self) -> None:
        """Every shadow row gets the whole simulator state of its source environment (rows
        i * K ... i * K + K - 1 of environment i): rods, insertion frame, patient, scale, target."""
        real, shadow = self.env.sim, self.shadow
        src = self._source
        for name, arr in real.state.named().items():
            wp.to_torch(getattr(shadow.state, name)).copy_(wp.to_torch(arr)[src])
        for name in ("insertion_point", "insertion_direction", "reference_normal"):
            wp.to_torch(getattr(shadow.scene, name)).copy_(wp.to_torch(getattr(real.scene, name))[src])
        shadow.patient.copy_(real.patient[src])
        shadow.scale.copy_(real.scale[src])
        shadow.scale_vec.copy_(real.scale_vec[src])
        wp.to_torch(shadow.target_vessel).copy_(wp.to_torch(real.target_vessel)[src])
        wp.to_torch(shadow.target_arc).copy_(wp.to_torch(real.target_arc)[src])

    def _catheter_command(self, rule: torch.Tensor, held: torch.Tensor, inserted: torch.Tensor) -> torch.Tensor:
        """(N,) catheter translation under each row's rule, from its (N, 2) inserted lengths (rule
        -1: `held`, the command the plan holds)."""
        cfg = self.config
        lead = inserted[:, 1] - inserted[:, 0]
        lag = torch.where(rule == CLOSE, cfg.close_lag_mm, cfg.catheter_lag_mm).to(lead.dtype)
        follow = ((lead - lag) * cfg.catheter_gain_per_mm).clamp(-1.0, 1.0)
        out = torch.where((rule == FOLLOW) | (rule == CLOSE), follow, torch.zeros_like(follow))
        out = torch.where(rule == PULL, -torch.ones_like(follow), out)
        return torch.where(rule < 0, held.to(out.dtype), out)

    def _plan_now(self, scripted: torch.Tensor) -> None:
        """Replan every environment from its current state."""
        cfg, env = self.config, self.env
        e, k, h = env.num_envs, cfg.candidates, cfg.horizon_steps
        seq, rule = self._candidates(scripted)
        self._load_shadow()
        fed_before = self.shadow.inserted[:, 1].clone()
        path_before = env.path_length[self._source]
        flat_seq = seq.reshape(e * k, h, ACTION_DIM).to(env.device, torch.float64)
        flat_rule = rule.reshape(e * k).to(env.device)
        target = env.target_mm[self._source]
        radius = env.target_radius_mm[self._source]
        reached_at = torch.full((e * k,), math.inf, dtype=torch.float64, device=env.device)
        path = None
        lim_t, lim_r = env.config.translation_limit_mm_s, math.radians(env.config.rotation_limit_deg_s)
        for step in range(h):
            action = flat_seq[:, step].clone()
            action[:, 0] = self._catheter_command(flat_rule, action[:, 0], self.shadow.inserted)
            self.shadow.step(action[:, [0, 2]] * lim_t, action[:, [1, 3]] * lim_r, env.config.dt)
            tip = self.shadow.wire_tip()
            path = self.shadow.path_length_mm(tip.float()).to(torch.float64)
            reached = torch.linalg.norm(tip - target, dim=1) <= radius
            reached_at = torch.where(reached & torch.isinf(reached_at), float(step), reached_at)
        faulted = self.shadow.fault != 0
        catheter = self.shadow.path_length_mm(self.shadow.tracking_points()[:, 0, 0].float()).to(torch.float64)
        # wire fed in beyond the tip's progress (buckling), and wire unsupported beyond the catheter
        slack = (self.shadow.inserted[:, 1] - fed_before) - (path_before - path)
        lead = self.shadow.inserted[:, 1] - self.shadow.inserted[:, 0]
        score = path + cfg.catheter_weight * catheter + cfg.slack_weight * slack.clamp(min=0.0)
        score = score + cfg.lead_weight * (lead - cfg.max_lead_mm).clamp(min=0.0)
        score = torch.where(torch.isfinite(reached_at), -1e6 + reached_at, score)
        score = torch.where(faulted, torch.full_like(score, math.inf), score).view(e, k).cpu()
        best = torch.argmin(score, dim=1)
        chosen = seq[torch.arange(e), best]
        self._plan = chosen
        self._plan_rule = rule[torch.arange(e), best]
        self._age.zero_()
        self._valid.fill_(True)

    # ------------------------------------------------------------------ acting
    def act(self) -> torch.Tensor:
        """The (E, 4) float32 action for the environment's current state."""
        env, cfg = self.env, self.config
        scripted = self.base.act().cpu()  # every step: keeps its episode bookkeeping current
        self._valid &= ~(env.step_count == 0).cpu()
        if self._clock % cfg.replan_every == 0:
            self._plan_now(scripted)
        self._clock += 1
        step = self._age.clamp(max=cfg.horizon_steps - 1)
        action = self._plan[torch.arange(env.num_envs), step].clone()
        action = torch.where(self._valid[:, None], action, scripted)
        rule = torch.where(self._valid, self._plan_rule, torch.full_like(self._plan_rule, -1))
        action[:, 0] = self._catheter_command(rule, action[:, 0], env.sim.inserted.cpu()).float()
        self._age += 1
        return action.to(env.device, torch.float32)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.act())
        return tensordict
