"""Fluoroscopy frames (`envs/render.py`): layout, Beer-Lambert lumen, devices and target where observed."""

import io
import math

import numpy as np
import pytest
import torch
from PIL import Image

from envs.config import EnvConfig
from envs.render import (
    BACKGROUND_LEVEL,
    TARGET_RGB,
    WIRE_LEVEL,
    FluoroscopyRenderer,
    encode_gif,
    path_length_plot_png,
    record_episode,
)
from envs.thrombonav_env import ACTION_DIM, ThromboNavEnv


@pytest.fixture(scope="module")
def env():
    env = ThromboNavEnv(batch_size=[2], config=EnvConfig(patients=("P01",), tasks=("A2L",)), seed=0)
    env.reset()
    action = torch.zeros(2, ACTION_DIM)
    action[:, 0], action[:, 2] = 0.3, 0.6
    from tensordict import TensorDict

    for _ in range(3):
        out = env.step(TensorDict({"action": action}, batch_size=[2]))["next"]
    env.latest_observation = out["observation"]  # for the tests: the state the frames show
    return env


def test_frame_layout_and_env_selection(env):
    frame = env.render(0)
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8, f"{frame.shape} {frame.dtype}"
    small = FluoroscopyRenderer(env, width_px=200, height_px=120).render(1)
    assert small.shape == (120, 200, 3), small.shape
    assert not np.array_equal(env.render(0), env.render(1)), (
        "env 0 and env 1 (other scale, target) look the same"
    )
    with pytest.raises(ValueError, match=r"env_id 2 is out of range \[0, 2\)"):
        env.render(2)
    with pytest.raises(ValueError, match="width_px = 8 is invalid"):
        FluoroscopyRenderer(env, width_px=8)


def test_lumen_follows_beer_lambert_and_is_cached(env):
    renderer = FluoroscopyRenderer(env)
    lumen = renderer.lumen_transmission(0)
    assert lumen is renderer.lumen_transmission(0), "the lumen image was redrawn instead of cached"
    corner = float(lumen[0, 0])
    assert math.isclose(corner, BACKGROUND_LEVEL, rel_tol=1e-6), f"background {corner} vs {BACKGROUND_LEVEL}"
    # At the projected centreline of the descending aorta (straight, seen side-on in the AP view) the
    # beam crosses a full diameter: I = I0 exp(-mu 2 r).
    patient = env.patients[int(env.patient_index[0])]
    width, height = env.sim.scale[0].tolist()
    vessel = patient.vessels["descending_thoracic_aorta"]
    k = len(vessel.points_mm) // 2
    point = vessel.points_mm[k] * np.array([width, width, height])
    row, col = np.floor(renderer._patient_mm_to_pixels(0, point)).astype(int)
    expected = BACKGROUND_LEVEL * math.exp(-renderer.attenuation_per_mm * 2.0 * vessel.radii_mm[k] * width)
    measured = float(lumen[row, col])
    assert abs(measured - expected) < 0.03, f"aorta centre transmission {measured:.3f} vs {expected:.3f}"


def test_target_and_wire_tip_are_drawn_where_the_observation_puts_them(env):
    renderer = FluoroscopyRenderer(env)
    obs = env.latest_observation[0].numpy()
    frame = renderer.render(0)
    target_px = np.floor(renderer.normalised_to_pixels(0, obs[24:26])).astype(int)
    assert tuple(frame[target_px[0], target_px[1]]) == TARGET_RGB, (
        f"pixel {target_px} is {frame[target_px[0], target_px[1]]}, expected the target colour {TARGET_RGB}"
    )
    wire_px = np.floor(renderer.normalised_to_pixels(0, obs[6:8])).astype(int)
    level = round(WIRE_LEVEL * 255)
    patch = frame[wire_px[0] - 1 : wire_px[0] + 2, wire_px[1] - 1 : wire_px[1] + 2, 0]
    assert (patch == level).any(), (
        f"no wire-coloured pixel ({level}) around the wire tip {wire_px}: {patch.tolist()}"
    )


def test_gif_and_plot_encode():
    frames = [np.full((20, 30, 3), v, dtype=np.uint8) for v in (0, 128, 255)]
    image = Image.open(io.BytesIO(encode_gif(frames, fps=7.5)))
    assert image.n_frames == 3 and image.size == (30, 20), f"{image.n_frames} frames of {image.size}"
    with pytest.raises(ValueError, match="one shape"):
        encode_gif([frames[0], np.zeros((10, 10, 3), dtype=np.uint8)], fps=5)
    png = Image.open(io.BytesIO(path_length_plot_png([0.0, 0.1, 0.2], [30.0, 20.0, 5.0], "t")))
    assert png.format == "PNG" and png.size[0] > 100


def test_record_episode_stops_at_the_end():
    env = ThromboNavEnv(
        batch_size=[1], config=EnvConfig(patients=("P01",), tasks=("A1",), max_steps=4), seed=1
    )

    def still(td):
        td.set("action", torch.zeros(1, ACTION_DIM))
        return td

    recording = record_episode(env, still, max_steps=10)
    assert recording.steps == 4 and len(recording.frames) == 5, (
        f"{recording.steps} steps, {len(recording.frames)} frames"
    )
    assert not recording.success and len(recording.path_length_mm) == 5
