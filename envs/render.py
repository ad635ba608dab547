"""Synthetic fluoroscopy frames of a `ThromboNavEnv`: contrast-filled lumen, both devices, the target.

What the picture is. The C-arm view of the observation (`envs.fluoroscopy.CArmView`): an
orthographic projection with the patient's cranial side up and the patient's left on the image's
right (radiological convention). The frame covers the environment's normalisation box (the
projected lumen box +10%, the [-1, 1] square of the observation) with square pixels; the shorter
side is padded so the anatomy is not distorted. `FluoroscopyRenderer.normalised_to_pixels` maps
observation coordinates to pixels, so anything in the observation can be drawn on the frame.

Lumen. X-ray attenuation follows Beer-Lambert, I = I0 exp(-mu t), with t the chord the beam
crosses through contrast-filled lumen. Each centreline segment is a round cone (radius
interpolated along it); the chord through a cone at projected distance d from its axis is
2 sqrt(r^2 - d^2), and overlapping vessels take the largest chord (joints would otherwise double
up). This is the usual "digitally reconstructed radiograph" idea reduced to tubes. The lumen
image depends only on patient, augmentation scale and frame size, so it is cached.

Devices are drawn as thick strokes of their inserted nodes (nodes still in the sheath, outside the
patient, are not drawn): the catheter mid-grey, the guidewire near-black on top, each at its true
diameter but never thinner than a few pixels. The target is a red ring of its reach radius (the
lumen radius at the target: the tip inside it ends the episode).

numpy only (no matplotlib on the per-frame path): a frame costs a few milliseconds after the
first one of an episode.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from envs.io_utils import atomic_write_bytes

BACKGROUND_LEVEL = 0.86
CATHETER_LEVEL = 0.30
WIRE_LEVEL = 0.04
TARGET_RGB = (220, 40, 40)
#: Strokes are never thinner than this many pixels in radius, so a 0.9 mm wire stays visible.
MIN_WIRE_RADIUS_PX = 1.0
MIN_CATHETER_RADIUS_PX = 2.5
#: Samples per pixel along a device stroke.
STROKE_SAMPLES_PER_PX = 2.0


def _disc_offsets(radius_px: float) -> np.ndarray:
    """Integer pixel offsets (K, 2) within `radius_px` of the origin (at least the origin itself)."""
    reach = int(np.ceil(radius_px))
    grid = np.arange(-reach, reach + 1)
    dr, dc = np.meshgrid(grid, grid, indexing="ij")
    inside = dr**2 + dc**2 <= radius_px**2 + 1e-9
    inside[reach, reach] = True
    return np.stack([dr[inside], dc[inside]], axis=1)


class FluoroscopyRenderer:
    """Draws RGB frames (height_px, width_px, 3) uint8 of any environment of a batched `ThromboNavEnv`.

    `attenuation_per_mm` sets the contrast: with the default a 25 mm aorta transmits ~37% and a
    7 mm carotid ~75% of the background.
    """

    def __init__(
        self,
        env,
        width_px: int = 320,
        height_px: int = 320,
        attenuation_per_mm: float = 0.04,
    ) -> None:
        for name, value in (("width_px", width_px), ("height_px", height_px)):
            if not (isinstance(value, int | np.integer) and 16 <= value <= 4096):
                raise ValueError(
                    f"FluoroscopyRenderer.{name} = {value!r} is invalid; must be an int in [16, 4096]"
                )
        if not (np.isfinite(attenuation_per_mm) and attenuation_per_mm > 0):
            raise ValueError(
                f"attenuation_per_mm = {attenuation_per_mm!r} is invalid; must be finite and > 0"
            )
        self.env = env
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self.attenuation_per_mm = float(attenuation_per_mm)
        self._projection = env.view.projection()
        self._lumen_cache: dict[tuple, np.ndarray] = {}
        model = env.sim.model
        self._n_cath = model.n_cath
        self._device_radius_mm = (model.catheter.outer_radius_mm, model.wire.outer_radius_mm)

    # ------------------------------------------------------------------ frame geometry
    def _check_env_id(self, env_id: int) -> int:
        if not (isinstance(env_id, int | np.integer) and 0 <= env_id < self.env.num_envs):
            raise ValueError(f"env_id {env_id!r} is out of range [0, {self.env.num_envs})")
        return int(env_id)

    def viewport(self, env_id: int = 0) -> tuple[np.ndarray, float]:
        """(centre (2,) image mm, mm per pixel) of env `env_id`'s frame: its normalisation box."""
        env_id = self._check_env_id(env_id)
        centre = self.env.norm_centre[env_id].detach().cpu().double().numpy()
        half = self.env.norm_half[env_id].detach().cpu().double().numpy()
        mm_per_px = max(2.0 * half[0] / self.width_px, 2.0 * half[1] / self.height_px)
        return centre, float(mm_per_px)

    def image_mm_to_pixels(self, env_id: int, image_mm: np.ndarray) -> np.ndarray:
        """Projected image mm (..., 2) -> pixel (row, col) floats (..., 2); row 0 is the cranial edge."""
        centre, mm_per_px = self.viewport(env_id)
        image_mm = np.asarray(image_mm, dtype=np.float64)
        col = (image_mm[..., 0] - centre[0]) / mm_per_px + 0.5 * self.width_px
        row = 0.5 * self.height_px - (image_mm[..., 1] - centre[1]) / mm_per_px
        return np.stack([row, col], axis=-1)

    def normalised_to_pixels(self, env_id: int, normalised: np.ndarray) -> np.ndarray:
        """Observation coordinates (..., 2) in the [-1, 1] frame -> pixel (row, col) floats (..., 2)."""
        env_id = self._check_env_id(env_id)
        centre = self.env.norm_centre[env_id].detach().cpu().double().numpy()
        half = self.env.norm_half[env_id].detach().cpu().double().numpy()
        return self.image_mm_to_pixels(env_id, np.asarray(normalised, dtype=np.float64) * half + centre)

    def _patient_mm_to_pixels(self, env_id: int, points_mm: np.ndarray) -> np.ndarray:
        return self.image_mm_to_pixels(env_id, np.asarray(points_mm, dtype=np.float64) @ self._projection.T)

    # ------------------------------------------------------------------ lumen (cached)
    def _lumen_key(self, env_id: int) -> tuple:
        patient = int(self.env.patient_index[env_id])
        width, height = (float(s) for s in self.env.sim.scale[env_id].tolist())
        return patient, width, height

    def lumen_transmission(self, env_id: int = 0) -> np.ndarray:
        """(H, W) float32 in (0, BACKGROUND_LEVEL]: the contrast-filled lumen of env `env_id`'s patient."""
        env_id = self._check_env_id(env_id)
        key = self._lumen_key(env_id)
        if key not in self._lumen_cache:
            if len(self._lumen_cache) >= 64:
                self._lumen_cache.clear()
            self._lumen_cache[key] = self._draw_lumen(env_id, *key)
        return self._lumen_cache[key]

    def _draw_lumen(self, env_id: int, patient: int, width: float, height: float) -> np.ndarray:
        _, mm_per_px = self.viewport(env_id)
        factors = np.array([width, width, height])
        chord_px = np.zeros((self.height_px, self.width_px), dtype=np.float64)
        for vessel in self.env.patients[patient].vessels.values():
            pixels = self._patient_mm_to_pixels(env_id, vessel.points_mm * factors)
            radii_px = vessel.radii_mm * width / mm_per_px
            for k in range(len(pixels) - 1):
                self._stamp_round_cone(chord_px, pixels[k], pixels[k + 1], radii_px[k], radii_px[k + 1])
        transmission = BACKGROUND_LEVEL * np.exp(-self.attenuation_per_mm * chord_px * mm_per_px)
        return transmission.astype(np.float32)

    def _stamp_round_cone(self, chord_px, a, b, radius_a, radius_b) -> None:
        """chord_px = max(chord_px, chord through the cone a->b) over the cone's pixel box."""
        reach = max(radius_a, radius_b)
        lo = np.floor(np.minimum(a, b) - reach).astype(int)
        hi = np.ceil(np.maximum(a, b) + reach).astype(int) + 1
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, chord_px.shape)
        if np.any(hi <= lo):
            return
        rows = np.arange(lo[0], hi[0])[:, None] + 0.5
        cols = np.arange(lo[1], hi[1])[None, :] + 0.5
        axis = b - a
        length_sq = float(axis @ axis)
        dr, dc = rows - a[0], cols - a[1]
        t = np.clip((dr * axis[0] + dc * axis[1]) / length_sq, 0.0, 1.0) if length_sq > 1e-12 else 0.0 * dr
        dist_sq = (dr - t * axis[0]) ** 2 + (dc - t * axis[1]) ** 2
        radius = radius_a + t * (radius_b - radius_a)
        chord = 2.0 * np.sqrt(np.maximum(radius**2 - dist_sq, 0.0))
        window = chord_px[lo[0] : hi[0], lo[1] : hi[1]]
        np.maximum(window, chord, out=window)

    # ------------------------------------------------------------------ devices and target
    def device_polylines_mm(self, env_id: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(catheter, guidewire) inserted node positions (K, 3) mm in the patient frame, proximal first."""
        env_id = self._check_env_id(env_id)
        sim = self.env.sim
        x = sim.x[env_id].detach().cpu().numpy()
        node_class = wp.to_torch(sim.state.node_class)[env_id].detach().cpu().numpy()
        inside = node_class != 0
        n = self._n_cath
        return x[:n][inside[:n]], x[n:][inside[n:]]

    def _stroke(self, image, pixels: np.ndarray, radius_px: float, level) -> None:
        """Paint a polyline of pixel (row, col) points with a round brush of `radius_px`."""
        if len(pixels) == 0:
            return
        if len(pixels) > 1:
            steps = np.linalg.norm(np.diff(pixels, axis=0), axis=1)
            counts = np.maximum(1, np.ceil(steps * STROKE_SAMPLES_PER_PX)).astype(int)
            seg = np.repeat(np.arange(len(steps)), counts)
            frac = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)) / np.repeat(
                counts, counts
            )
            samples = pixels[seg] + frac[:, None] * (pixels[seg + 1] - pixels[seg])
            samples = np.concatenate([samples, pixels[-1:]])
        else:
            samples = pixels
        centres = np.floor(samples).astype(int)
        brush = (centres[:, None, :] + _disc_offsets(radius_px)[None]).reshape(-1, 2)
        keep = (
            (brush[:, 0] >= 0)
            & (brush[:, 0] < image.shape[0])
            & (brush[:, 1] >= 0)
            & (brush[:, 1] < image.shape[1])
        )
        brush = brush[keep]
        image[brush[:, 0], brush[:, 1]] = level

    def _ring(self, rgb, centre_px: np.ndarray, radius_px: float, colour) -> None:
        radius_px = max(radius_px, 3.0)
        thickness = 1.2
        reach = radius_px + thickness + 1
        lo = np.maximum(np.floor(centre_px - reach).astype(int), 0)
        hi = np.minimum(np.ceil(centre_px + reach).astype(int) + 1, rgb.shape[:2])
        if np.any(hi <= lo):
            return
        rows = np.arange(lo[0], hi[0])[:, None] + 0.5
        cols = np.arange(lo[1], hi[1])[None, :] + 0.5
        dist = np.hypot(rows - centre_px[0], cols - centre_px[1])
        on = (np.abs(dist - radius_px) <= thickness) | (dist <= 1.0)
        window = rgb[lo[0] : hi[0], lo[1] : hi[1]]
        window[on] = colour

    def render(self, env_id: int = 0) -> np.ndarray:
        """The fluoroscopy frame (height_px, width_px, 3) uint8 of env `env_id` in its current state."""
        env_id = self._check_env_id(env_id)
        grey = self.lumen_transmission(env_id).copy()
        _, mm_per_px = self.viewport(env_id)
        catheter_mm, wire_mm = self.device_polylines_mm(env_id)
        cath_radius = max(self._device_radius_mm[0] / mm_per_px, MIN_CATHETER_RADIUS_PX)
        wire_radius = max(self._device_radius_mm[1] / mm_per_px, MIN_WIRE_RADIUS_PX)
        self._stroke(grey, self._patient_mm_to_pixels(env_id, catheter_mm), cath_radius, CATHETER_LEVEL)
        self._stroke(grey, self._patient_mm_to_pixels(env_id, wire_mm), wire_radius, WIRE_LEVEL)
        rgb = np.repeat(np.round(grey * 255.0).astype(np.uint8)[:, :, None], 3, axis=2)
        target_mm = self.env.target_mm[env_id].detach().cpu().double().numpy()
        target_radius_mm = float(self.env.target_radius_mm[env_id])
        self._ring(
            rgb, self._patient_mm_to_pixels(env_id, target_mm), target_radius_mm / mm_per_px, TARGET_RGB
        )
        return rgb


# ---------------------------------------------------------------------- files
def encode_gif(frames: Sequence[np.ndarray], fps: float) -> bytes:
    """Animated GIF bytes (looping) of RGB uint8 frames, all of one shape."""
    from PIL import Image

    if len(frames) == 0:
        raise ValueError("encode_gif needs at least one frame")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
        raise ValueError(f"frames must all be (H, W, 3) uint8 of one shape, got shapes {sorted(shapes)}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} is invalid; must be > 0")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    buffer = io.BytesIO()
    duration_ms = max(20, int(round(1000.0 / fps)))
    images[0].save(
        buffer, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0
    )
    return buffer.getvalue()


def write_gif(path: Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Write `frames` as an animated GIF at `path` (atomically); returns the path."""
    path = Path(path)
    atomic_write_bytes(path, encode_gif(frames, fps))
    return path


def path_length_plot_png(time_s: Sequence[float], path_length_mm: Sequence[float], title: str = "") -> bytes:
    """PNG bytes of the tip's remaining path length to the target over time (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    if len(time_s) != len(path_length_mm) or len(time_s) == 0:
        raise ValueError(
            f"need equal, non-zero numbers of times and lengths, got {len(time_s)} and {len(path_length_mm)}"
        )
    figure = Figure(figsize=(6.0, 3.5), dpi=100)
    axes = figure.subplots()
    axes.plot(np.asarray(time_s), np.asarray(path_length_mm), color="tab:blue")
    axes.set_xlabel("time (s)")
    axes.set_ylabel("path length to target (mm)")
    axes.set_ylim(bottom=0.0)
    axes.grid(alpha=0.3)
    if title:
        axes.set_title(title)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


@dataclass
class EpisodeRecording:
    """Frames and traces of one recorded episode of environment 0."""

    frames: list[np.ndarray]
    time_s: list[float]
    path_length_mm: list[float]
    success: bool
    steps: int


def record_episode(
    env, policy, max_steps: int, renderer: FluoroscopyRenderer | None = None
) -> EpisodeRecording:
    """Reset `env` (a `ThromboNavEnv`, possibly inside a TorchRL `TransformedEnv`) and run `policy` on it.

    Records environment 0 from its first state until its episode ends or `max_steps` steps pass:
    one frame per state, and its path length to the target. Other environments of the batch run
    along and are not reset when they end (use a batch of one for a clean recording).
    """
    from torchrl.envs.utils import step_mdp

    if not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    base = getattr(env, "base_env", env)
    renderer = renderer or FluoroscopyRenderer(base)
    td = env.reset()
    dt = base.config.dt
    recording = EpisodeRecording([renderer.render(0)], [0.0], [float(td["path_length_mm"][0, 0])], False, 0)
    for step in range(1, max_steps + 1):
        td = env.step(policy(td))
        out = td["next"]
        recording.frames.append(renderer.render(0))
        recording.time_s.append(step * dt)
        recording.path_length_mm.append(float(out["path_length_mm"][0, 0]))
        recording.steps = step
        if bool(out["done"][0, 0]):
            recording.success = bool(out["terminated"][0, 0])
            break
        td = step_mdp(td)
    return recording
