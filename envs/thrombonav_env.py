"""`ThromboNavEnv`: batched mechanical-thrombectomy navigation as a TorchRL `EnvBase`.

Every sub-environment has its own patient, task, augmentation scale, start and target, drawn per
episode, and resets on its own (TorchRL's `_reset` mask). Quantities follow the paper
(Robertshaw et al. 2025) and stEVE (Karstensen et al. 2024):

Action (E, 4) in [-1, 1]: [catheter translation, catheter rotation, guidewire translation,
guidewire rotation], scaled to +/-40 mm/s and +/-180 deg/s and held for one control step (1/7.5 s).
Values outside [-1, 1] are clipped; NaN/Inf, a wrong shape or dtype raise `ValueError` naming the
offending environments, before anything changes.

Observation "observation" (E, 30) float32, all in the normalised image frame of
`envs.fluoroscopy` (each episode's projected lumen box +10% -> [-1, 1]):
  [0:12]  tracking: catheter then guidewire, 3 points 2 mm apart from each tip, (u, v) each;
  [12:24] the same at the previous step;
  [24:26] the target; [26:30] the previous action.
"task_index" (E,) int64 names the task for multi-task agents: its position in `task_names`
(`EnvConfig.task_names`; the tasks' own order unless an agent's `task_space` is given). Extra keys
for metrics and research, not meant as policy input: "tip_position_mm", "inserted_length_mm", "path_length_mm",
"tip_contact_force_n", "patient_index", "norm_centre_mm", "norm_half_extent_mm" (to invert the
normalisation), and the episode metrics "episode_*" (valid where done; zero elsewhere).

Reward R = -0.00015 - 0.001 * delta_path_length_mm + 1 [target reached]. Terminated when the
guidewire tip is within the target vessel's cross-section (distance to the target point <= the
local lumen radius). Truncated at 200 steps or on a simulation fault (that environment alone).

Path ratio is stEVE's: 1 - remaining / initial path length, over all episodes. The paper's Table 1
words it as remaining / initial for unsuccessful episodes; its reported numbers (100% where every
episode succeeded) match stEVE's definition, which we use.

Episode draws are seeded per (seed, environment, episode number), so an environment's k-th
episode is the same whatever the agent did before: two agents face identical episodes. With
`EnvConfig.episode_schedule = "balanced"` (evaluation), episode k of environment i has the global
index g = k * E + i, its (patient, task) pair is `balanced_pair(g, ...)` (every pair in turn) and
its other draws come from (seed, g): the first N episodes in (k, i) order are then the same N
episodes for any number of environments E.
"""

from __future__ import annotations

import collections
import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.anatomy.pathfinder import Pathfinder
from envs.anatomy.patients import load_patient_spec, patient_label
from envs.config import EnvConfig
from envs.fluoroscopy import CArmView, normalisation_box, normalise
from envs.outcomes import FOLD_BACK_MM, OutcomeTracker
from envs.relaxed_starts import RelaxedStarts
from envs.simulation import BatchSimulator, EpisodeStart
from envs.tasks.tasks import VesselSample

OBS_DIM = 30
ACTION_DIM = 4
#: The shipped tasks' count (the paper's five); an environment's own is len(env.task_names).
NUM_TASKS = 5

EPISODE_KEYS = (
    "episode_success",
    "episode_procedure_time_s",
    "episode_path_ratio",
    "episode_trajectory_length_mm",
    "episode_mean_tip_force_n",
    "episode_peak_tip_force_n",
    "episode_fault",
    "episode_steps",
    "episode_outcome",  # envs.outcomes.OUTCOMES index: how the episode ended
    "episode_end_vessel",  # the guidewire tip's vessel at the end, an index into the patient's vessel_names
    "episode_slack_mm",  # wire fed in beyond the tip's progress along the route (buckling)
)


#: Stream tag of the balanced schedule's generators (keeps them apart from the random schedule's).
BALANCED_STREAM = 0xBA1A


def balanced_pair(index: int, num_patients: int, num_tasks: int) -> tuple[int, int]:
    """(patient, task) of global episode `index` under the balanced schedule.

    Tasks cycle fastest, so the first `num_tasks` episodes cover every task, and each block of
    num_patients * num_tasks episodes covers every (patient, task) pair exactly once.
    """
    pair = int(index) % (num_patients * num_tasks)
    return pair // num_tasks, pair % num_tasks


class ThromboNavEnv(EnvBase):
    """Batched TorchRL environment; `ThromboNavEnv(batch_size=[E], device="cpu")` works as is."""

    batch_locked = True

    def __init__(
        self,
        batch_size=(16,),
        device: str | torch.device = "cpu",
        config: EnvConfig | None = None,
        seed: int = 0,
        simulator: BatchSimulator | None = None,
        **config_overrides,
    ) -> None:
        if config is None:
            config = EnvConfig(**config_overrides)
        elif config_overrides:
            raise ValueError(f"pass either config or keyword options, not both (got {sorted(config_overrides)})")
        batch_size = torch.Size(batch_size if not isinstance(batch_size, int) else [batch_size])
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size must be [E] with E >= 1, got {list(batch_size)}")
        super().__init__(device=torch.device(device), batch_size=batch_size)
        self.config = config
        self.num_envs = int(batch_size[0])
        self.view = CArmView(config.lao_rao_deg, config.cra_cau_deg)
        self.patients = [load_patient_spec(p) for p in config.patients]
        self.patient_labels = [patient_label(p) for p in config.patients]
        self.tasks = list(config.task_list)
        self.task_names = config.task_names  # what each "task_index" value names
        for task in self.tasks:
            for vasc in self.patients:
                task.check(vasc)  # a task a patient cannot serve fails here, not mid-episode
        self.sim = simulator or BatchSimulator(
            self.patients, self.num_envs, self.device, config.rod, scale_range=config.scale_range
        )
        self.outcomes = OutcomeTracker(self.sim.paths.packed, self.num_envs, self.device)
        self._fold_node = self.sim.wire_node(FOLD_BACK_MM)
        self._projected_lumen = [np.concatenate([v.points_mm for v in vasc.vessels.values()]) for vasc in self.patients]
        self._make_specs()
        self._allocate()
        self._set_seed(seed)

    # ---------------------------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        e, dev = self.num_envs, self.device
        shape = (e,)
        self.action_spec = Bounded(-1.0, 1.0, shape=(e, ACTION_DIM), dtype=torch.float32, device=dev)
        f32 = torch.float32
        self.observation_spec = Composite(
            observation=Unbounded(shape=(e, OBS_DIM), dtype=f32, device=dev),
            task_index=Categorical(len(self.task_names), shape=shape, dtype=torch.int64, device=dev),
            patient_index=Categorical(len(self.patients), shape=shape, dtype=torch.int64, device=dev),
            tip_position_mm=Unbounded(shape=(e, 3), dtype=f32, device=dev),
            inserted_length_mm=Unbounded(shape=(e, 2), dtype=f32, device=dev),
            path_length_mm=Unbounded(shape=(e, 1), dtype=f32, device=dev),
            tip_contact_force_n=Unbounded(shape=(e, 1), dtype=f32, device=dev),
            norm_centre_mm=Unbounded(shape=(e, 2), dtype=f32, device=dev),
            norm_half_extent_mm=Unbounded(shape=(e, 2), dtype=f32, device=dev),
            **{key: Unbounded(shape=(e, 1), dtype=f32, device=dev) for key in EPISODE_KEYS},
            shape=shape,
            device=dev,
        )
        self.reward_spec = Unbounded(shape=(e, 1), dtype=f32, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(e, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(e, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(e, 1), dtype=torch.bool, device=dev),
            shape=shape,
            device=dev,
        )

    def _allocate(self) -> None:
        e, dev = self.num_envs, self.device

        def z(*shape, dtype=torch.float32):
            return torch.zeros(*shape, dtype=dtype, device=dev)

        self.task_index = z(e, dtype=torch.int64)
        self.patient_index = z(e, dtype=torch.int64)
        self.target_mm = z(e, 3, dtype=torch.float64)
        self.target_radius_mm = z(e, dtype=torch.float64)
        self.norm_centre = z(e, 2)
        self.norm_half = torch.ones(e, 2, device=dev)
        self.prev_tracking = z(e, 12)
        self._last_tracking = z(e, 12)
        self.prev_action = z(e, ACTION_DIM)
        self.path_length = z(e, dtype=torch.float64)
        self.initial_path_length = z(e, dtype=torch.float64)
        self.step_count = z(e, dtype=torch.int64)
        self.trajectory_length = z(e, dtype=torch.float64)
        self.force_sum = z(e, dtype=torch.float64)
        self.force_peak = z(e, dtype=torch.float64)
        self.prev_tip = z(e, 3, dtype=torch.float64)
        self.episode_count = np.zeros(e, dtype=np.int64)
        self.seed_value = 0
        # Episodes drawn ahead of their reset: env id -> (episode number, draw), and the envs to refill.
        predraw = self.config.predraw_episodes
        presettle = self.config.presettle_episodes
        self.predraw = presettle or (dev.type == "cuda" if predraw is None else bool(predraw))
        self._predrawn: dict[int, tuple[int, tuple]] = {}
        self._predraw_queue: collections.deque[int] = collections.deque()
        self.relaxed_starts = RelaxedStarts(self.sim) if presettle else None

    # ---------------------------------------------------------------------------------- seeding
    def _set_seed(self, seed: int | None) -> int | None:
        self.seed_value = int(seed) if seed is not None else 0
        self.episode_count[:] = 0
        self._predrawn.clear()
        self._predraw_queue.clear()
        if self.relaxed_starts is not None:
            self.relaxed_starts.clear()
        return seed

    def episode_index(self, env_id: int) -> int:
        """Global index of env `env_id`'s next episode: episode number * E + env_id."""
        return int(self.episode_count[env_id]) * self.num_envs + int(env_id)

    def episode_rng(self, env_id: int) -> np.random.Generator:
        """The generator of env `env_id`'s next episode: a function of (seed, env, episode number) only
        (of (seed, global episode index) under the balanced schedule)."""
        if self.config.episode_schedule == "balanced":
            return np.random.default_rng([self.seed_value, BALANCED_STREAM, self.episode_index(env_id)])
        return np.random.default_rng([self.seed_value, int(env_id), int(self.episode_count[env_id])])

    # ---------------------------------------------------------------------------------- episodes
    def _draw_episode(self, env_id: int) -> tuple:
        """Env `env_id`'s next episode (a function of the seed, the env and its episode number only):
        (start, scaled target, target radius, task index, patient index, normalisation box)."""
        cfg = self.config
        rng = self.episode_rng(env_id)
        if cfg.episode_schedule == "balanced":
            p, t = balanced_pair(self.episode_index(env_id), len(self.patients), len(self.tasks))
        else:
            p, t = int(rng.integers(len(self.patients))), int(rng.integers(len(self.tasks)))
        task = self.tasks[t]
        lo, hi = cfg.scale_range
        width, height = (rng.uniform(lo, hi), rng.uniform(lo, hi)) if cfg.augment else (1.0, 1.0)
        vasc = self.patients[p]
        start, target = self._draw_start_target(task, vasc, rng)
        factors = np.array([width, width, height])
        # The wire tip starts at the start point: its inserted length is the scaled route length.
        wire_in = float(np.linalg.norm(np.diff(start.route_mm * factors, axis=0), axis=1).sum())
        episode_start = EpisodeStart(
            p, width, height, start.route_mm, max(0.0, wire_in - cfg.catheter_lag_mm), wire_in
        )
        box = normalisation_box(self.view.project_np(self._projected_lumen[p] * factors))
        return episode_start, target.point_mm * factors, target.radius_mm * width, task.index, p, box

    def _draw_episodes(self, env_ids: np.ndarray):
        draws = []
        for env_id in env_ids:
            number, draw = self._predrawn.pop(int(env_id), (None, None))
            if number != self.episode_count[env_id]:
                draw = self._draw_episode(env_id)
            draws.append(draw)
            self.episode_count[env_id] += 1
        if self.predraw:
            self._predraw_queue.extend(int(i) for i in env_ids)
        starts, targets, radii, tasks, patients, boxes = zip(*draws, strict=True) if draws else ([],) * 6
        return list(starts), np.array(targets), np.array(radii), list(tasks), list(patients), list(boxes)

    def _predraw(self) -> None:
        """Draw ahead the next episodes of recently reset envs, a few per step (twice the mean reset
        rate), so that a full reset of every env does not stall the following step."""
        budget = 2 * math.ceil(self.num_envs / self.config.max_steps) + 8
        drawn = []
        while self._predraw_queue and budget > 0:
            env_id = self._predraw_queue.popleft()
            number = int(self.episode_count[env_id])
            if self._predrawn.get(env_id, (None,))[0] == number:
                continue  # queued twice (reset again before its refill): already drawn
            self._predrawn[env_id] = (number, self._draw_episode(env_id))
            drawn.append(env_id)
            budget -= 1
        if self.relaxed_starts is not None and drawn:
            numbers = np.array([self._predrawn[i][0] for i in drawn])
            self.relaxed_starts.relax(np.array(drawn), numbers, [self._predrawn[i][1][0] for i in drawn])

    #: Redraws allowed for `EnvConfig.max_start_target_path_mm` before giving up with an error.
    MAX_START_TARGET_DRAWS = 1000

    def _draw_start_target(self, task, vasc, rng):
        """A start and a target of `task`; redrawn while their path exceeds `max_start_target_path_mm`."""
        limit = self.config.max_start_target_path_mm
        for _ in range(self.MAX_START_TARGET_DRAWS):
            start = task.sample_start(vasc, rng)
            target = task.sample_target(vasc, rng)
            if self.config.start_within_path_mm is not None:
                return self._start_within_path(start, target, self.config.start_within_path_mm), target
            if limit is None:
                return start, target
            finder = Pathfinder.for_vasculature(vasc)
            path_mm = float(finder.path_length_between(start.vessel, start.arc_mm, target.vessel, target.arc_mm)[0])
            if path_mm <= limit:
                return start, target
        raise ValueError(
            f"EnvConfig.max_start_target_path_mm = {limit} mm: no start/target pair of task {task.name} in "
            f"patient {vasc.name} within it after {self.MAX_START_TARGET_DRAWS} draws; use a larger limit"
        )

    @staticmethod
    def _start_within_path(start, target, distance_mm: float):
        """`start`, or the point `distance_mm` before `target` on its route if `start` is farther."""
        finder = start.finder
        path_mm = float(finder.path_length_between(start.vessel, start.arc_mm, target.vessel, target.arc_mm)[0])
        if path_mm <= distance_mm:
            return start
        index, arc = finder.back_along_route(target.vessel, target.arc_mm, distance_mm)
        points, radii = finder.point_at(index, arc)
        vessel = finder.vessel_names[index]
        return VesselSample(vessel=vessel, arc_mm=arc, point_mm=points[0], radius_mm=float(radii[0]), finder=finder)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs)
            env_ids = torch.nonzero(mask).flatten().cpu().numpy()
        else:
            env_ids = np.arange(self.num_envs)
        if len(env_ids):
            self._reset_envs(env_ids)
        return self._observe(reward=None, done=None)

    def _reset_envs(self, env_ids: np.ndarray) -> None:
        numbers = self.episode_count[env_ids].copy()
        starts, targets, radii, tasks, patients, boxes = self._draw_episodes(env_ids)
        ready = np.zeros(len(env_ids), dtype=bool)
        if self.relaxed_starts is not None:
            ready = self.relaxed_starts.ready(env_ids, numbers)

        def subset(group):
            return env_ids[group], [starts[k] for k in np.flatnonzero(group)], targets[group]

        if not ready.all():
            self.sim.reset(*subset(~ready))
        if ready.any():
            self.relaxed_starts.reset_from(self.sim, *subset(ready))
        ids = torch.as_tensor(env_ids, device=self.device)
        dev = self.device
        self.task_index[ids] = torch.as_tensor(tasks, device=dev)
        self.patient_index[ids] = torch.as_tensor(patients, device=dev)
        self.target_mm[ids] = torch.as_tensor(targets, dtype=torch.float64, device=dev)
        self.target_radius_mm[ids] = torch.as_tensor(radii, dtype=torch.float64, device=dev)
        self.norm_centre[ids] = torch.as_tensor(np.array([b[0] for b in boxes]), dtype=torch.float32, device=dev)
        self.norm_half[ids] = torch.as_tensor(np.array([b[1] for b in boxes]), dtype=torch.float32, device=dev)
        tip = self._tip()
        vessel, length = self.sim.path_query(tip)
        self.outcomes.reset(ids, length, self.sim.inserted[:, 1], vessel)
        self.path_length[ids] = length[ids]
        self.initial_path_length[ids] = length[ids]
        self.prev_tip[ids] = tip[ids]
        self.prev_tracking[ids] = self._tracking()[ids]
        for buf in (self.prev_action, self.step_count, self.trajectory_length, self.force_sum, self.force_peak):
            buf[ids] = 0

    # ---------------------------------------------------------------------------------- observation
    def _tip(self) -> torch.Tensor:
        if self.config.tip_device == "guidewire":
            return self.sim.wire_tip().clone()
        points = self.sim.tracking_points()[:, :, 0]  # (E, 2, 3) tips
        wire_leads = self.sim.inserted[:, 1] >= self.sim.inserted[:, 0]
        return torch.where(wire_leads[:, None], points[:, 1], points[:, 0])

    def _tracking(self) -> torch.Tensor:
        image = self.view.project(self.sim.tracking_points())  # (E, 2, 3, 2) mm
        return normalise(image.float(), self.norm_centre, self.norm_half).reshape(self.num_envs, 12)

    def _observe(
        self, reward, done, terminated=None, truncated=None, episode=None, tip=None, force_n=None
    ) -> TensorDict:
        e, dev = self.num_envs, self.device
        tracking = self._tracking()
        self._last_tracking = tracking  # the next step's "previous" tracking, without recomputing it
        tip = self._tip() if tip is None else tip
        force_n = self.sim.tip_contact_force_n() if force_n is None else force_n
        target_img = normalise(self.view.project(self.target_mm).float(), self.norm_centre, self.norm_half)
        obs = torch.cat([tracking, self.prev_tracking, target_img, self.prev_action], dim=1)
        out = {
            "observation": obs,
            "task_index": self.task_index.clone(),
            "patient_index": self.patient_index.clone(),
            "tip_position_mm": tip.float(),
            "inserted_length_mm": self.sim.inserted.float(),
            "path_length_mm": self.path_length.float().unsqueeze(1),
            "tip_contact_force_n": force_n.float().unsqueeze(1),
            "norm_centre_mm": self.norm_centre.clone(),
            "norm_half_extent_mm": self.norm_half.clone(),
        }
        zeros = torch.zeros(e, 1, device=dev)
        for key in EPISODE_KEYS:
            out[key] = episode[key] if episode is not None else zeros
        false = torch.zeros(e, 1, dtype=torch.bool, device=dev)
        out["done"] = done if done is not None else false
        out["terminated"] = terminated if terminated is not None else false
        out["truncated"] = truncated if truncated is not None else false
        if reward is not None:
            out["reward"] = reward
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    # ---------------------------------------------------------------------------------- step
    def validate_action(self, action: torch.Tensor) -> torch.Tensor:
        """Check shape, dtype and finiteness; returns the clipped action. Raises ValueError otherwise."""
        if not isinstance(action, torch.Tensor):
            raise ValueError(f"action must be a torch.Tensor, got {type(action).__name__}")
        if action.shape != (self.num_envs, ACTION_DIM):
            raise ValueError(f"action has shape {tuple(action.shape)}; expected ({self.num_envs}, {ACTION_DIM})")
        if action.dtype != torch.float32:
            raise ValueError(f"action has dtype {action.dtype}; expected torch.float32")
        bad = ~torch.isfinite(action).all(dim=1)
        if bad.any():
            ids = torch.nonzero(bad).flatten().tolist()
            raise ValueError(f"action is NaN or Inf in environment(s) {ids}; values must be finite in [-1, 1]")
        return action.clamp(-1.0, 1.0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg = self.config
        action = self.validate_action(tensordict.get("action")).to(self.device)
        a64 = action.to(torch.float64)
        translation = a64[:, [0, 2]] * cfg.translation_limit_mm_s
        rotation = a64[:, [1, 3]] * math.radians(cfg.rotation_limit_deg_s)
        self.prev_tracking = self._last_tracking
        self.sim.step(translation, rotation, cfg.dt)
        if self.predraw:
            self._predraw()  # host work while the device runs the step (CUDA launches are asynchronous)
        self.prev_action = action.clone()
        self.step_count += 1
        tip = self._tip()
        vessel, length = self.sim.path_query(tip)
        proximal = self.sim.path_length_mm(self.sim.x[:, self._fold_node]).to(torch.float64)
        self.outcomes.update(self.step_count, length, proximal, self.sim.inserted[:, 1], vessel)
        delta = length - self.path_length
        self.path_length = length
        self.trajectory_length += torch.linalg.norm(tip - self.prev_tip, dim=1)
        self.prev_tip = tip
        force = self.sim.tip_contact_force_n().to(torch.float64)
        self.force_sum += force
        self.force_peak = torch.maximum(self.force_peak, force)
        reached = torch.linalg.norm(tip - self.target_mm, dim=1) <= self.target_radius_mm
        fault = self.sim.fault != 0
        truncated = ((self.step_count >= cfg.max_steps) | fault) & ~reached
        done = reached | truncated
        reward = cfg.reward.step + cfg.reward.path * delta + cfg.reward.target * reached.to(torch.float64)
        steps = self.step_count.to(torch.float64)
        ratio = 1.0 - length / torch.clamp(self.initial_path_length, min=1e-6)
        col = lambda v: (v.to(torch.float32) * done).unsqueeze(1)  # noqa: E731
        outcome, _ = self.outcomes.classify(self.step_count, self.sim.target_vessel_index, reached, fault)
        episode = {
            "episode_success": col(reached),
            "episode_procedure_time_s": col(steps * cfg.dt * reached),
            "episode_path_ratio": col(torch.where(reached, torch.ones_like(ratio), ratio)),
            "episode_trajectory_length_mm": col(self.trajectory_length),
            "episode_mean_tip_force_n": col(self.force_sum / steps.clamp(min=1)),
            "episode_peak_tip_force_n": col(self.force_peak),
            "episode_fault": col(fault),
            "episode_steps": col(steps),
            "episode_outcome": col(outcome),
            "episode_end_vessel": col(self.outcomes.local_vessel(self.patient_index)),
            "episode_slack_mm": col(self.outcomes.slack_mm),
        }
        return self._observe(
            reward=reward.float().unsqueeze(1),
            done=done.unsqueeze(1),
            terminated=reached.unsqueeze(1),
            truncated=truncated.unsqueeze(1),
            episode=episode,
            tip=tip,
            force_n=force,
        )

    # ---------------------------------------------------------------------------------- rendering
    def render(self, env_id: int = 0):
        """RGB frame (H, W, 3) uint8 of environment `env_id`'s fluoroscopy view (see `envs/render.py`)."""
        if getattr(self, "_renderer", None) is None:
            from envs.render import FluoroscopyRenderer

            self._renderer = FluoroscopyRenderer(self)
        return self._renderer.render(env_id)
