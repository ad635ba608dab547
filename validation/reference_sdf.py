"""The host (numpy, float64) twin of the wall field: every segment, no grid, no culling.

`lumen_distance_np` evaluates the same hard minimum of round cones and the same rolling-ball
junction blends as `kernels.sdf.sdf_eval`, at O(points x segments) cost; the tests check the
kernel's culled, banded field against it. Lengths mm.
"""

from __future__ import annotations

import numpy as np

from envs.anatomy.field_data import LumenPrimitives
from envs.anatomy.sdf import round_cone_distance_np
from kernels.sdf import RIM_MAX_STEP, RIM_STARTS, RIM_STEPS, RIM_TOLERANCE_MM


def _segment_ball_np(start, end, points) -> tuple[np.ndarray, np.ndarray]:
    """Per-point nearest ball (centre (M, 3), radius (M,)) of segments start/end (M, 4), scaled."""
    a, b = start[:, :3], end[:, :3]
    ra, rb = start[:, 3], end[:, 3]
    axis = b - a
    length = np.linalg.norm(axis, axis=1)
    safe = np.maximum(length, 1e-12)
    slope = (ra - rb) / safe
    pa = points - a
    along = np.sum(pa * axis, axis=1) / safe
    across = np.sqrt(np.maximum(np.sum(pa * pa, axis=1) - along * along, 0.0))
    cone = (np.abs(slope) < 1.0) & (length > 1e-6)
    t = np.clip(along - slope * across / np.sqrt(np.maximum(1.0 - slope * slope, 1e-30)), 0.0, length)
    centre = np.where(cone[:, None], a + axis * (t / safe)[:, None], a)
    radius = np.where(cone, ra - slope * t, ra)
    use_b = ~cone & (np.linalg.norm(points - b, axis=1) - rb < np.linalg.norm(pa, axis=1) - ra)
    return np.where(use_b[:, None], b, centre), np.where(use_b, rb, radius)


def _segment_distance_normal_np(start, end, points) -> tuple[np.ndarray, np.ndarray]:
    """Per-point segment (start/end (M, 4) already scaled) distance (M,) and unit normal (M, 3)."""
    centre, radius = _segment_ball_np(start, end, points)
    delta = points - centre
    norm = np.linalg.norm(delta, axis=1)
    axis = end[:, :3] - start[:, :3]
    side = np.cross(axis, [1.0, 0.0, 0.0])
    weak = np.linalg.norm(side, axis=1) < 1e-6 * np.linalg.norm(axis, axis=1)
    side[weak] = np.cross(axis[weak], [0.0, 1.0, 0.0])
    side /= np.maximum(np.linalg.norm(side, axis=1), 1e-30)[:, None]
    normal = np.where((norm > 1e-9)[:, None], delta / np.maximum(norm, 1e-30)[:, None], side)
    return norm - radius, normal


def _rim_descend_np(seg_a, seg_b, radius, x, start, max_step) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin of `kernels.sdf._rim_descend`: rim points (M, 3) and converged flags (M,)."""
    y = start.copy()
    ok = np.ones(len(x), dtype=bool)
    for step in range(RIM_STEPS + 2):
        da, na = _segment_distance_normal_np(*seg_a, y)
        db, nb = _segment_distance_normal_np(*seg_b, y)
        c = np.sum(na * nb, axis=1)
        det = 1.0 - c * c
        good = det > 1e-4
        ok &= good
        det = np.where(good, det, 1.0)
        ra, rb = radius - da, radius - db
        move = na * ((ra - c * rb) / det)[:, None] + nb * ((rb - c * ra) / det)[:, None]
        if step < RIM_STEPS:
            length = np.linalg.norm(move, axis=1)
            move *= np.minimum(1.0, max_step / np.maximum(length, 1e-30))[:, None]
            moved = y + move
            tangent = np.cross(na, nb) / np.sqrt(det)[:, None]
            moved = moved + tangent * np.sum((x - moved) * tangent, axis=1)[:, None]
        else:
            moved = y + move
        y = np.where(good[:, None], moved, y)
    residual = np.abs(_segment_distance_normal_np(*seg_a, y)[0] - radius) + np.abs(
        _segment_distance_normal_np(*seg_b, y)[0] - radius
    )
    return y, ok & (residual < RIM_TOLERANCE_MM * (1.0 + radius))


def _fillet_rim_point_np(seg_a, seg_b, radius, x) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin of `kernels.sdf._fillet_rim_point`: nearest rim points (M, 3) and found flags (M,)."""
    centre_a, radius_a = _segment_ball_np(*seg_a, x)
    centre_b, radius_b = _segment_ball_np(*seg_b, x)
    max_step = RIM_MAX_STEP * (np.minimum(radius_a, radius_b) + radius)
    radius_a, radius_b = radius_a + radius, radius_b + radius
    axis = centre_b - centre_a
    gap = np.linalg.norm(axis, axis=1)
    crossing = (gap < radius_a + radius_b) & (gap > np.abs(radius_a - radius_b)) & (gap >= 1e-9)
    safe = np.where(crossing, gap, 1.0)
    e = axis / safe[:, None]
    along = (safe * safe + radius_a * radius_a - radius_b * radius_b) / (2.0 * safe)
    ring = np.sqrt(np.maximum(radius_a * radius_a - along * along, 0.0))
    centre = centre_a + e * along[:, None]
    v = x - centre
    v = v - e * np.sum(v * e, axis=1)[:, None]
    u = np.cross(e, [1.0, 0.0, 0.0])
    weak = np.linalg.norm(u, axis=1) < 1e-3
    u[weak] = np.cross(e[weak], [0.0, 1.0, 0.0])
    u = np.where((np.linalg.norm(v, axis=1) > 1e-9)[:, None], v, u)
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(e, u)
    best = x.copy()
    best_distance = np.full(len(x), np.inf)
    for k in range(RIM_STARTS):
        angle = k * 2.0 * np.pi / RIM_STARTS
        start = centre + (u * np.cos(angle) + w * np.sin(angle)) * ring[:, None]
        point, converged = _rim_descend_np(seg_a, seg_b, radius, x, start, max_step)
        distance = np.linalg.norm(point - x, axis=1)
        better = crossing & converged & (distance < best_distance)
        best[better], best_distance[better] = point[better], distance[better]
    return best, np.isfinite(best_distance)


def lumen_distance_np(
    primitives: LumenPrimitives, points, scale: tuple[float, float] = (1.0, 1.0)
) -> np.ndarray:
    """Brute-force float64 field of `primitives` at (w, h) scale: every segment, no grid.

    The host twin of `kernels.sdf.sdf_eval` (same hard min and rolling-ball blends, no culling,
    no band clamp), O(points x segments); the reference the kernel's culling is checked against.
    """
    w, h = scale
    factors = np.array([w, w, h, w])
    start = primitives.segment_start * factors
    end = primitives.segment_end * factors
    p = np.asarray(points, dtype=np.float64)
    d = round_cone_distance_np(p[:, None, :], start[:, :3], start[:, 3], end[:, :3], end[:, 3])
    field = d.min(axis=1)
    rows = np.arange(len(p))
    groups = primitives.segment_group
    for (ga, gb), width in zip(primitives.blend_groups, primitives.blend_mm, strict=True):
        radius = width * w
        in_a, in_b = np.flatnonzero(groups == ga), np.flatnonzero(groups == gb)
        seg_a = in_a[np.argmin(d[:, in_a], axis=1)]
        seg_b = in_b[np.argmin(d[:, in_b], axis=1)]
        swap = d[rows, seg_b] < d[rows, seg_a]
        near, far = np.where(swap, seg_b, seg_a), np.where(swap, seg_a, seg_b)
        d_near, d_far = d[rows, near], d[rows, far]
        todo = np.flatnonzero((d_near + d_far < 2.0 * radius) & (d_near < radius))
        if not len(todo):
            continue
        x, sn, sf = p[todo], near[todo], far[todo]
        _, normal = _segment_distance_normal_np(start[sn], end[sn], x)
        foot = x + normal * (radius - d_near[todo])[:, None]
        hidden = _segment_distance_normal_np(start[sf], end[sf], foot)[0] < radius - RIM_TOLERANCE_MM
        todo, x, sn, sf = todo[hidden], x[hidden], sn[hidden], sf[hidden]
        rim, converged = _fillet_rim_point_np((start[sn], end[sn]), (start[sf], end[sf]), radius, x)
        value = radius - np.maximum(np.linalg.norm(rim - x, axis=1), radius - d_near[todo])
        field[todo[converged]] = np.minimum(field[todo[converged]], value[converged])
    return field
