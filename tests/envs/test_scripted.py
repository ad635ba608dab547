"""Scripted controller (`envs/scripted.py`): geometry, the rotation convention it relies on, solving A1."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs.config import EnvConfig
from envs.scripted import ScriptedConfig, ScriptedController, signed_angle
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


def make_env(num_envs, task, seed=0, **kw):
    return ThromboNavEnv(
        batch_size=[num_envs], config=EnvConfig(patients=("P01",), tasks=(task,), **kw), seed=seed
    )


def step(env, action):
    return env.step(TensorDict({"action": action}, batch_size=env.batch_size))["next"]


def test_signed_angle_is_right_handed_and_ignores_the_axis_component():
    z = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    b = torch.tensor([[1.0, 0.0, 5.0]], dtype=torch.float64)
    d = torch.tensor([[0.0, 2.0, -3.0]], dtype=torch.float64)
    assert math.isclose(float(signed_angle(b, d, z)), math.pi / 2, rel_tol=1e-9), float(signed_angle(b, d, z))
    assert math.isclose(float(signed_angle(d, b, z)), -math.pi / 2, rel_tol=1e-9), float(
        signed_angle(d, b, z)
    )


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="ScriptedConfig.shaft_back_mm = 10.0 is invalid"):
        ScriptedConfig(shaft_back_mm=10.0)
    with pytest.raises(TypeError, match="needs a ThromboNavEnv"):
        ScriptedController(object())


def test_positive_wire_rotation_turns_the_j_tip_right_handed():
    """The controller's steering sign: +rotation turns the bend right-handedly about the distal tangent."""
    env = make_env(2, "A2L")
    env.reset()
    controller = ScriptedController(env)
    push = torch.zeros(2, ACTION_DIM)
    push[:, 0], push[:, 2] = 0.3, 0.5
    for _ in range(5):
        step(env, push)
    x = env.sim.x

    def bend():
        tangent = x[:, controller._bend_node] - x[:, controller._shaft_node]
        tangent = tangent / torch.linalg.norm(tangent, dim=1, keepdim=True)
        return tangent, x[:, controller._tip_node] - x[:, controller._bend_node]

    turn = torch.zeros(2, ACTION_DIM)
    turn[:, 3] = 1.0
    total = torch.zeros(2, dtype=torch.float64)
    for _ in range(6):
        tangent, before = bend()
        step(env, turn)
        _, after = bend()
        total += signed_angle(before, after, tangent)
    degrees = np.degrees(total.numpy())
    assert (degrees > 10.0).all(), (
        f"J-tip turned {degrees.round(1).tolist()} deg under +rotation; expected > +10"
    )


def test_route_matches_the_environment_path_length():
    env = make_env(3, "A2R", seed=4)
    env.reset()
    controller = ScriptedController(env)
    action = controller.act()
    assert action.shape == (3, ACTION_DIM) and action.abs().max() <= 1.0
    # The route point at (route length - path length) is where the tip is: within the aorta's radius.
    s_tip = controller._route_length - env.path_length
    gap = torch.linalg.norm(controller._route_point(s_tip) - env.sim.wire_tip(), dim=1)
    assert (gap < 15.0).all(), (
        f"route point vs tip distance {gap.numpy().round(1).tolist()} mm; expected < 15"
    )


def test_solves_a1():
    env = make_env(2, "A1", seed=0, max_steps=150)
    controller = ScriptedController(env)
    td = env.reset()
    success = torch.zeros(2, dtype=torch.bool)
    ended = torch.zeros(2, dtype=torch.bool)
    for _ in range(150):
        out = env.step(controller(td))["next"]
        done = out["done"][:, 0] & ~ended
        success |= done & out["terminated"][:, 0]
        ended |= done
        if ended.all():
            break
        td = out
    assert success.all(), (
        f"A1 successes {success.tolist()} (path left {env.path_length.numpy().round(1).tolist()} mm)"
    )
