"""Gymnasium adapters (`envs/gym_env.py`): registration, `check_env`, info, vector autoreset, seeding."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers ThromboNav-v0)
from envs.gym_env import ThromboNavGymEnv, ThromboNavVectorEnv
from envs.thrombonav_env import ACTION_DIM, EPISODE_KEYS, OBS_DIM

PATIENT = "P01"  # one patient: one small wall field, shared by every env of the process


def make_vec(num_envs=3, **kw):
    return gym.make_vec(
        "ThromboNav-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", patient=PATIENT, **kw
    )


def test_make_and_check_env_pass_without_warnings():
    env = gym.make("ThromboNav-v0", task="A3R", patient=PATIENT, render_mode="rgb_array")
    assert isinstance(env.unwrapped, ThromboNavGymEnv)
    assert env.observation_space.shape == (OBS_DIM,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (ACTION_DIM,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [
        str(w.message) for w in caught if "gymnasium" in str(w.filename) or "env_checker" in str(w.message)
    ]
    assert not messages, f"check_env warned: {messages}"
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3, (
        f"frame {frame.dtype} {frame.shape}"
    )


def test_single_info_carries_task_and_episode_metrics_at_the_end():
    env = gym.make("ThromboNav-v0", task="A1", patient=PATIENT, max_steps=3)
    obs, info = env.reset(seed=3)
    assert info["task_index"] == 0 and info["task"] == "A1" and info["patient"] == PATIENT, info
    assert not any(key in info for key in EPISODE_KEYS), f"episode metrics before the end: {sorted(info)}"
    zero = np.zeros(ACTION_DIM, dtype=np.float32)
    for step in range(1, 4):
        obs, reward, terminated, truncated, info = env.step(zero)
        assert obs.shape == (OBS_DIM,) and isinstance(reward, float)
        assert (terminated or truncated) == (step == 3), (
            f"step {step}: terminated {terminated}, truncated {truncated}"
        )
    missing = [key for key in EPISODE_KEYS if key not in info]
    assert not missing, f"final info lacks {missing}"
    assert info["episode_steps"] == 3, f"episode_steps {info['episode_steps']} vs 3"
    assert info["episode_success"] is False and info["episode_procedure_time_s"] == 0.0
    assert info["is_success"] is False, "Stable-Baselines3 reads the episode's success as info['is_success']"


def test_single_rejects_bad_actions_and_options():
    env = ThromboNavGymEnv(task="A1", patient=PATIENT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\); expected \(4,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="NaN or Inf"):
        env.step(np.full(4, np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="render_mode 'human'"):
        ThromboNavGymEnv(task="A1", patient=PATIENT, render_mode="human")
    with pytest.raises(ValueError, match="unknown task 'B7'"):
        ThromboNavGymEnv(task="B7", patient=PATIENT)


def test_vector_shapes_and_same_step_autoreset():
    vec = make_vec(3, task="A3R", max_steps=4)
    assert isinstance(vec, ThromboNavVectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = vec.reset(seed=7)
    assert obs.shape == (3, OBS_DIM) and obs.dtype == np.float32, f"{obs.shape} {obs.dtype}"
    # a single-task env: "task_index" is the position in its own task list, "task" the name
    assert info["task_index"].tolist() == [0, 0, 0] and info["_task_index"].all()
    assert info["task"].tolist() == ["A3R"] * 3
    zero = np.zeros((3, ACTION_DIM), dtype=np.float32)
    for step in range(1, 5):
        obs, rewards, terminated, truncated, info = vec.step(zero)
        assert rewards.shape == (3,) and terminated.shape == (3,) and truncated.shape == (3,)
        if step < 4:
            assert "final_obs" not in info, f"step {step}: final_obs present before any episode ended"
    assert truncated.all() and not terminated.any(), f"terminated {terminated}, truncated {truncated}"
    assert info["_final_obs"].all() and info["final_info"]["_episode_steps"].all()
    assert info["final_info"]["episode_steps"].tolist() == [4, 4, 4], info["final_info"]["episode_steps"]
    # SAME_STEP: the returned observation is the first of the next episode (episode 1 of seed 7) ...
    reference = make_vec(3, task="A3R", max_steps=4)
    reference.reset(seed=7)
    next_obs, next_info = reference.reset()
    np.testing.assert_allclose(obs, next_obs, atol=1e-6, err_msg="autoreset obs is not episode 1's first obs")
    np.testing.assert_allclose(info["path_length_mm"], next_info["path_length_mm"], rtol=1e-6)
    # ... while final_obs keeps the end of the old one.
    final = np.stack(list(info["final_obs"]))
    assert np.abs(final - obs).max() > 1e-3, "final_obs equals the reset observation"
    # The reset environments step on normally.
    obs, rewards, terminated, truncated, info = vec.step(zero)
    assert not (terminated | truncated).any() and "final_obs" not in info


def test_vector_seeding_is_deterministic_and_reset_mask_is_partial():
    vec = make_vec(2, task=("A3L", "A3R"))
    first, _ = vec.reset(seed=11)
    again, _ = vec.reset(seed=11)
    other, _ = vec.reset(seed=12)
    np.testing.assert_array_equal(first, again, err_msg="same seed gave different first observations")
    assert np.abs(first - other).max() > 1e-3, "different seeds gave the same episodes"
    vec.reset(seed=11)
    partial, _ = vec.reset(options={"reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(partial[0], first[0], err_msg="env 0 changed though it was not reset")
    assert np.abs(partial[1] - first[1]).max() > 1e-3, "env 1 was not reset to a new episode"
    with pytest.raises(ValueError, match=r"reset_mask must be a \(2,\) bool array"):
        vec.reset(options={"reset_mask": np.array([1, 0])})


def test_importing_envs_is_cheap_and_exports_the_env_lazily():
    import subprocess
    import sys

    code = (
        "import sys, envs; heavy = [m for m in ('warp', 'torch') if m in sys.modules]; "
        "assert not heavy, heavy; from envs import ThromboNavEnv; print(ThromboNavEnv.__name__)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ThromboNavEnv", result.stderr[-2000:]
