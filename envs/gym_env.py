"""Gymnasium (1.x) adapters of the batched `ThromboNavEnv`: one environment, and a vector of them.

`gymnasium.make("ThromboNav-v0", task="A2L", patient="P01")` gives `ThromboNavGymEnv`, a single
environment (a `ThromboNavEnv` of batch size 1). `gymnasium.make_vec("ThromboNav-v0", num_envs=N,
vectorization_mode="vector_entry_point", task=..., patient=...)` gives `ThromboNavVectorEnv`, which
wraps ONE batched `ThromboNavEnv` of N environments, so the N simulations run in one set of Warp
launches instead of N Python objects. Both are registered when `envs` is imported.

Spaces. Observation `Box(-2, 2, (30,), float32)`: the environment's normalised image coordinates
(each episode's projected centreline box +10% is [-1, 1]; the lumen walls of all ten patients
at any augmentation stay within +/-0.89, and the devices live in the lumen, so +/-2 is never met)
and the previous action in [-1, 1]. Action `Box(-1, 1, (4,), float32)`: [catheter translation,
catheter rotation, guidewire translation, guidewire rotation].

`info` (plain Python / numpy values, fresh objects every call): "task_index", "task",
"patient_index", "patient", "path_length_mm", "tip_position_mm", "inserted_length_mm",
"tip_contact_force_n"; and when the episode ends, the episode metrics of `EPISODE_KEYS`
("episode_success", "episode_procedure_time_s", "episode_path_ratio", ...), and "is_success" (the
same as "episode_success", under the key Stable-Baselines3's `Monitor` and `EvalCallback` read).

Seeding. `reset(seed=s)` re-seeds the underlying environment, whose k-th episode of environment i
is drawn from (s, i, k) only: the same seed replays the same episodes whatever the actions were.
`reset()` without a seed draws the next episode.

Vector autoreset: `AutoresetMode.SAME_STEP` (gymnasium 1.x). The batched simulator resets single
environments in place, so an environment that ends in `step` is reset inside that same call: the
returned observation and info are the first of its new episode, while `info["final_obs"]` (object
array, `None` where the episode did not end; mask `info["_final_obs"]`) and `info["final_info"]`
(a dict of arrays with `_key` masks, holding the ended episode's last info and its metrics) keep
the end of the old one. Rewards, terminations and truncations are the old episode's. NEXT_STEP
would need an extra step in which the reset environments sit out while the others advance, which
one batched solver step cannot express.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict

from envs import GYM_ENV_ID  # noqa: F401  (re-exported: the registered id)
from envs.config import EnvConfig
from envs.thrombonav_env import ACTION_DIM, EPISODE_KEYS, OBS_DIM, ThromboNavEnv

#: Bound of the observation box; see the module docstring.
OBSERVATION_BOUND = 2.0
RENDER_MODES = ("rgb_array",)

_BOOL_EPISODE_KEYS = ("episode_success", "episode_fault")
_INT_EPISODE_KEYS = ("episode_steps", "episode_outcome", "episode_end_vessel")


def _names(value, what: str) -> tuple[str, ...] | None:
    """None (the config's default: all), or a tuple of names from a string or a sequence of strings."""
    if value is None:
        return None
    if isinstance(value, str):
        return (value,)
    if isinstance(value, Sequence) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ValueError(f"{what} must be a name, a non-empty sequence of names, or None (all); got {value!r}")


def make_config(task=None, patient=None, config: EnvConfig | None = None, **overrides) -> EnvConfig:
    """The `EnvConfig` for `task`/`patient` (a name, several names, or None = the config's default)."""
    tasks, patients = _names(task, "task"), _names(patient, "patient")
    if config is not None:
        if overrides:
            raise ValueError(f"pass either config or keyword options, not both (got {sorted(overrides)})")
        values = {f: getattr(config, f) for f in config.__dataclass_fields__}
    else:
        values = dict(overrides)
    if tasks is not None:
        values["tasks"] = tuple(t.upper() for t in tasks)
    if patients is not None:
        values["patients"] = patients
    return EnvConfig.from_dict(values)


def _check_render_mode(render_mode) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(
            f"render_mode {render_mode!r} is not supported; valid: None or one of {RENDER_MODES}"
        )


def _spaces() -> tuple[gym.spaces.Box, gym.spaces.Box]:
    observation = gym.spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, shape=(OBS_DIM,), dtype=np.float32)
    action = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
    return observation, action


def _step_info(env: ThromboNavEnv, td: TensorDict) -> dict[str, np.ndarray]:
    """Per-environment info arrays (leading dim E) read from an environment output TensorDict."""
    task_index = td["task_index"].cpu().numpy().astype(np.int64)
    patient_index = td["patient_index"].cpu().numpy().astype(np.int64)
    return {
        "task_index": task_index,
        "task": np.array([env.task_names[i] for i in task_index], dtype=object),
        "patient_index": patient_index,
        "patient": np.array([env.patient_labels[i] for i in patient_index], dtype=object),
        "path_length_mm": td["path_length_mm"][:, 0].cpu().numpy().astype(np.float64),
        "tip_position_mm": td["tip_position_mm"].cpu().numpy().astype(np.float64),
        "inserted_length_mm": td["inserted_length_mm"].cpu().numpy().astype(np.float64),
        "tip_contact_force_n": td["tip_contact_force_n"][:, 0].cpu().numpy().astype(np.float64),
    }


def _episode_info(td: TensorDict) -> dict[str, np.ndarray]:
    """Episode metric arrays (E,) with their natural dtypes (valid where the episode ended)."""
    out = {}
    for key in EPISODE_KEYS:
        values = td[key][:, 0].cpu().numpy()
        if key in _BOOL_EPISODE_KEYS:
            out[key] = values > 0.5
        elif key in _INT_EPISODE_KEYS:
            out[key] = np.round(values).astype(np.int64)
        else:
            out[key] = values.astype(np.float64)
    out["is_success"] = out["episode_success"]  # the name Stable-Baselines3's Monitor and EvalCallback read
    return out


def _action_tensor(action, num_envs: int, device: torch.device, single: bool) -> torch.Tensor:
    expected = (ACTION_DIM,) if single else (num_envs, ACTION_DIM)
    array = np.asarray(action, dtype=np.float32)
    if array.shape != expected:
        raise ValueError(f"action has shape {array.shape}; expected {expected}")
    return torch.as_tensor(array.reshape(num_envs, ACTION_DIM).copy(), device=device)


class ThromboNavGymEnv(gym.Env):
    """One navigation environment with the Gymnasium API (a `ThromboNavEnv` of batch size 1).

    `task` and `patient` are a name, several names (drawn per episode) or None (all). Other keyword
    options are `EnvConfig` fields (e.g. `max_steps=100`, `augment=False`); or pass `config`.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 7.5}

    def __init__(
        self,
        task: str | Sequence[str] | None = None,
        patient: str | Sequence[str] | None = None,
        render_mode: str | None = None,
        seed: int = 0,
        device: str = "cpu",
        config: EnvConfig | None = None,
        **config_overrides,
    ) -> None:
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        cfg = make_config(task, patient, config, **config_overrides)
        self.env = ThromboNavEnv(batch_size=[1], device=device, config=cfg, seed=seed)
        self.observation_space, self.action_space = _spaces()
        self.metadata = dict(self.metadata, render_fps=cfg.control_hz)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(int(seed))
        td = self.env.reset()
        return self._observation(td), self._info(td, done=False)

    def step(self, action):
        action = _action_tensor(action, 1, self.env.device, single=True)
        out = self.env.step(TensorDict({"action": action}, batch_size=self.env.batch_size))["next"]
        terminated, truncated = bool(out["terminated"][0, 0]), bool(out["truncated"][0, 0])
        reward = float(out["reward"][0, 0])
        info = self._info(out, done=terminated or truncated)
        return self._observation(out), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.env.render(0)
        return None

    def _observation(self, td: TensorDict) -> np.ndarray:
        return td["observation"][0].cpu().numpy().astype(np.float32, copy=True)

    def _info(self, td: TensorDict, done: bool) -> dict[str, Any]:
        info = {key: _scalar(values[0]) for key, values in _step_info(self.env, td).items()}
        if done:
            info.update({key: _scalar(values[0]) for key, values in _episode_info(td).items()})
        return info


def _scalar(value):
    """numpy scalars -> Python scalars; arrays stay (copied) arrays."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    return value


class ThromboNavVectorEnv(VectorEnv):
    """`num_envs` navigation environments stepped as one batch; autoreset SAME_STEP (module docstring).

    `reset(options={"reset_mask": mask})` resets only the environments where the (num_envs,) bool
    mask is True, as gymnasium's vector environments do.
    """

    metadata = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": list(RENDER_MODES),
        "render_fps": 7.5,
    }

    def __init__(
        self,
        num_envs: int,
        task: str | Sequence[str] | None = None,
        patient: str | Sequence[str] | None = None,
        render_mode: str | None = None,
        seed: int = 0,
        device: str = "cpu",
        config: EnvConfig | None = None,
        **config_overrides,
    ) -> None:
        if not (isinstance(num_envs, int | np.integer) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        cfg = make_config(task, patient, config, **config_overrides)
        self.num_envs = int(num_envs)
        self.env = ThromboNavEnv(batch_size=[self.num_envs], device=device, config=cfg, seed=seed)
        self.single_observation_space, self.single_action_space = _spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(self.metadata, render_fps=cfg.control_hz)
        self._latest: TensorDict | None = None  # the newest state of every environment

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(int(seed))
        mask = (options or {}).get("reset_mask")
        if mask is None or self._latest is None:
            td = self.env.reset()
            self._latest = td
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"reset_mask must be a ({self.num_envs},) bool array, got {mask.dtype} {mask.shape}"
                )
            td = self._reset_where(mask)
        return self._observations(td), _with_masks(_step_info(self.env, td))

    def step(self, actions):
        action = _action_tensor(actions, self.num_envs, self.env.device, single=False)
        out = self.env.step(TensorDict({"action": action}, batch_size=self.env.batch_size))["next"]
        self._latest = out
        rewards = out["reward"][:, 0].cpu().numpy().astype(np.float64)
        terminations = out["terminated"][:, 0].cpu().numpy().copy()
        truncations = out["truncated"][:, 0].cpu().numpy().copy()
        done = terminations | truncations
        observations = self._observations(out)
        info = _step_info(self.env, out)
        infos = _with_masks(info)
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = observations[i].copy()
            final_info = {key: value.copy() for key, value in info.items()}
            final_info.update(_episode_info(out))
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"] = _with_masks(final_info, done)
            infos["_final_info"] = done.copy()
            fresh = self._reset_where(done)
            observations[done] = self._observations(fresh)[done]
            for key, value in _step_info(self.env, fresh).items():
                infos[key][done] = value[done]
        return observations, rewards, terminations, truncations, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One frame per environment (gymnasium's vector convention), or None without a render mode."""
        if self.render_mode == "rgb_array":
            return tuple(self.env.render(i) for i in range(self.num_envs))
        return None

    def _reset_where(self, mask: np.ndarray) -> TensorDict:
        """Reset the masked environments; the others keep their newest entries (TorchRL copies them over)."""
        keep = self._latest.exclude("reward", *[k for k in self._latest.keys() if k.startswith("episode_")])
        request = keep.clone()
        request.set("_reset", torch.as_tensor(mask, device=self.env.device).reshape(self.num_envs, 1))
        self._latest = self.env.reset(request)
        return self._latest

    def _observations(self, td: TensorDict) -> np.ndarray:
        return td["observation"].cpu().numpy().astype(np.float32, copy=True)


def _with_masks(info: dict[str, np.ndarray], mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Gymnasium's vector info layout: each key beside a `_key` mask of the environments it is valid for."""
    out = {}
    for key, value in info.items():
        out[key] = value
        out[f"_{key}"] = np.ones(len(value), dtype=bool) if mask is None else mask.copy()
    return out
