"""Builds the Warp signed-distance field of `kernels.sdf` from `Vasculature` objects.

The lumen is the union of round cones between consecutive centerline points (see
`kernels.sdf` for the distance itself and why it is analytic). This module decides two
things; `envs.anatomy.field_data` stores them, with candidate lists per grid cell, in flat arrays.

1. Segments. Each vessel's polyline is simplified greedily. Runs of points are merged while
   every dropped point's ball stays within `simplify_tolerance_mm` (centre offset plus radius
   change) of the merged cone at the same arc length. The union-of-balls distance moves by at
   most that much, about 1.3 times as much under the augmentation. At the default 0.02 mm the
   1684 points of P01 become 743 segments, which halves the candidates per query.
2. Blends. At each junction, every pair of branches is blended with a rolling-ball fillet of
   radius `blend_factor` times the smaller branch radius: a child and its parent, or two
   siblings leaving the same point. The exception is a pair that leaves the junction at
   `STRAIGHT_JOINT_DEG` or more to each other. Those continue almost straight, and a hard min
   is already exact for them. A rolling ball adds only about rho (1/cos(theta/2) - 1) at a joint
   that turns by theta, so ordinary joints never bulge. A blend group is a branch's head (its
   segments up to where its balls clear every partner's lumen by 2 rho, at most
   `HEAD_CAP_RADII` times (parent + child radius) long) or a parent's head or body.

Sources: vessels as truncated cones, or balls, swept along centerlines follow Hahn et al.
(2001, "Visualization and interaction techniques for the exploration of vascular structures",
IEEE Visualization) and Oeltze & Preim (2005, "Visualization of vasculature with convolution
surfaces", IEEE TMI). The rolling-ball blend follows Rossignac & Requicha (1984).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.anatomy.derived import derived
from envs.anatomy.field_data import (
    DEFAULT_ASPECT_BINS,
    DEFAULT_BAND_MM,
    DEFAULT_CELL_MM,
    DEFAULT_SCALE_RANGE,
    LumenPrimitives,
    build_field_data,
)
from envs.anatomy.mesh_walls import load_lumen_mesh
from envs.anatomy.vasculature import Vasculature, Vessel, angle_between_deg
from kernels.sdf import BLOCK_CELLS, CELLS_PER_BLOCK, SdfFieldData, SignedDistanceField

#: Rolling-ball fillet radius as a fraction of the smaller branch radius at a junction.
DEFAULT_BLEND_FACTOR = 0.5
#: Greedy centerline simplification tolerance (centre offset + radius change, mm).
DEFAULT_SIMPLIFY_TOLERANCE_MM = 0.02
#: Two branches leaving a junction at at least this angle continue each other almost straight:
#: the hard min is exact there, so they are not blended.
STRAIGHT_JOINT_DEG = 170.0
#: A branch head is at most this many (parent + child radius) long.
HEAD_CAP_RADII = 3.0


# --------------------------------------------------------------------------- numpy geometry
def round_cone_distance_np(points, start, radius_start, end, radius_end) -> np.ndarray:
    """Exact signed distance (float64) from points to round cones; all inputs broadcast.

    The numpy twin of `kernels.sdf.round_cone_nearest_ball`, for builds and checks on the host.
    """
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    ra = np.asarray(radius_start, dtype=np.float64)
    rb = np.asarray(radius_end, dtype=np.float64)
    axis = b - a
    length = np.sqrt(np.sum(axis * axis, axis=-1))
    safe_length = np.maximum(length, 1e-12)
    slope = (ra - rb) / safe_length
    pa = p - a
    along = np.sum(pa * axis, axis=-1) / safe_length
    across = np.sqrt(np.maximum(np.sum(pa * pa, axis=-1) - along * along, 0.0))
    cone = np.abs(slope) < 1.0
    cos = np.sqrt(np.maximum(1.0 - slope * slope, 1e-30))
    t = np.clip(along - slope * across / cos, 0.0, length)
    centre = a + axis * (t / safe_length)[..., None]
    d_cone = np.linalg.norm(p - centre, axis=-1) - (ra - slope * t)
    d_balls = np.minimum(np.linalg.norm(pa, axis=-1) - ra, np.linalg.norm(p - b, axis=-1) - rb)
    return np.where(cone & (length > 1e-6), d_cone, d_balls)


def vessel_distance_np(vessel: Vessel, points) -> np.ndarray:
    """Signed distance (N,) from points to one vessel's lumen (hard min over its round cones)."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    c, r = vessel.points_mm, vessel.radii_mm
    return round_cone_distance_np(p, c[:-1], r[:-1], c[1:], r[1:]).min(axis=1)


def simplify_polyline(points_mm: np.ndarray, radii_mm: np.ndarray, tolerance_mm: float) -> np.ndarray:
    """Indices of the points kept by greedy merging within `tolerance_mm` (first and last kept).

    A run i..j merges when each inner point's ball is within the tolerance (|centre offset| +
    |radius change|) of the ball at the same arc length on the straight cone i-j. Deviations
    between points are then bounded by those at the points, since both are piecewise linear.
    """
    n = len(points_mm)
    if tolerance_mm <= 0.0 or n <= 2:
        return np.arange(n)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])
    keep = [0]
    i = 0
    while i < n - 1:
        j = i + 1
        while j + 1 < n and _run_deviation(points_mm, radii_mm, arc, i, j + 1) <= tolerance_mm:
            j += 1
        keep.append(j)
        i = j
    return np.asarray(keep)


def _run_deviation(points, radii, arc, i: int, j: int) -> float:
    frac = (arc[i + 1 : j] - arc[i]) / (arc[j] - arc[i])
    centre = points[i] + (points[j] - points[i]) * frac[:, None]
    radius = radii[i] + (radii[j] - radii[i]) * frac
    deviation = np.linalg.norm(points[i + 1 : j] - centre, axis=1) + np.abs(radii[i + 1 : j] - radius)
    return float(deviation.max())


# --------------------------------------------------------------------------- primitives
def _leaving_direction(vessel: Vessel, at_end: bool) -> np.ndarray:
    """Unit tangent with which the vessel leaves its first (or last) point (over half a radius).

    Local, so that a smoothly curving joint (the arch into the descending aorta) reads as the
    straight continuation it is.
    """
    arc = vessel.arc_length_mm
    radius = float(vessel.radii_mm[-1] if at_end else vessel.radii_mm[0])
    reach = min(max(0.5 * radius, 1.0), 0.5 * float(arc[-1]))
    if at_end:
        target, _ = vessel.point_at(float(arc[-1]) - reach)
        here = vessel.points_mm[-1]
    else:
        target, _ = vessel.point_at(reach)
        here = vessel.points_mm[0]
    direction = target - here
    return direction / np.linalg.norm(direction)


@dataclass
class _Branch:
    """A child vessel and what it blends with at its junction."""

    name: str
    partners: list[str]
    blend_mm: float
    cap_mm: float


def _junction_blends(vasculature: Vasculature, blend_factor: float) -> tuple[list, dict[str, _Branch]]:
    """Blend pairs (child, partner, width, kind) and, per blending child, its partners."""
    pairs: list[tuple[str, str, float, str]] = []
    branches: dict[str, _Branch] = {}
    vessels = vasculature.vessels
    start_dir = {name: _leaving_direction(v, at_end=False) for name, v in vessels.items()}

    def add(child: str, partner: str, width: float, kind: str, cap: float) -> None:
        pairs.append((child, partner, width, kind))
        branch = branches.setdefault(child, _Branch(child, [], 0.0, cap))
        branch.partners.append(partner)
        branch.blend_mm = max(branch.blend_mm, width)
        branch.cap_mm = max(branch.cap_mm, cap)

    for child in vessels.values():
        if child.parent is None:
            continue
        parent = vessels[child.parent]
        k = vasculature.attach_index[child.name]
        r_child, r_parent = float(child.radii_mm[0]), float(parent.radii_mm[k])
        cap = HEAD_CAP_RADII * (r_parent + r_child)
        continuation = False
        if k in (0, len(parent.points_mm) - 1):
            parent_dir = _leaving_direction(parent, at_end=k > 0)
            continuation = angle_between_deg(parent_dir, start_dir[child.name]) >= STRAIGHT_JOINT_DEG
        if not continuation:
            add(child.name, parent.name, blend_factor * r_child, "parent", cap)
    for parent in vessels.values():
        kids = vasculature.children(parent.name)
        for i, first in enumerate(kids):
            for second in kids[i + 1 :]:
                v1, v2 = vessels[first], vessels[second]
                k = vasculature.attach_index[first]
                gap = float(np.linalg.norm(v1.points_mm[0] - v2.points_mm[0]))
                if gap > float(parent.radii_mm[k]):
                    continue
                if angle_between_deg(start_dir[first], start_dir[second]) >= STRAIGHT_JOINT_DEG:
                    continue
                width = blend_factor * min(float(v1.radii_mm[0]), float(v2.radii_mm[0]))
                cap = HEAD_CAP_RADII * (float(parent.radii_mm[k]) + max(v1.radii_mm[0], v2.radii_mm[0]))
                add(first, second, width, "sibling", cap)
                add(second, first, width, "sibling", cap)
    return pairs, branches


def _head_end_index(vasculature: Vasculature, branch: _Branch) -> int:
    """Last point of the branch head: where its ball clears all partners' lumens by 2 rho.

    A rolling ball of radius rho touches both walls only where they are less than 2 rho apart.
    """
    vessel = vasculature.vessels[branch.name]
    points, radii, arc = vessel.points_mm, vessel.radii_mm, vessel.arc_length_mm
    clearance = np.full(len(points), np.inf)
    for partner in branch.partners:
        clearance = np.minimum(clearance, vessel_distance_np(vasculature.vessels[partner], points) - radii)
    clear = (clearance >= 2.0 * branch.blend_mm) | (arc >= branch.cap_mm)
    clear[0] = False
    return int(np.argmax(clear)) if clear.any() else len(points) - 1


def lumen_primitives(
    vasculature: Vasculature,
    *,
    blend_factor: float = DEFAULT_BLEND_FACTOR,
    simplify_tolerance_mm: float = DEFAULT_SIMPLIFY_TOLERANCE_MM,
) -> LumenPrimitives:
    """Round cones and junction blends of one patient (unscaled), ready for `build_field_data`."""
    if not isinstance(vasculature, Vasculature):
        raise TypeError(f"expected a Vasculature, got {type(vasculature).__name__}")
    if not vasculature.vessels:
        raise ValueError(f"{vasculature.source}: vasculature {vasculature.name!r} has no vessels")
    if not (0.0 <= blend_factor <= 2.0):
        raise ValueError(f"blend_factor {blend_factor!r} must be in [0, 2] (0 turns blending off)")
    if not (0.0 <= simplify_tolerance_mm <= 0.1):
        raise ValueError(f"simplify_tolerance_mm {simplify_tolerance_mm!r} must be in [0, 0.1] mm")

    pairs, branches = _junction_blends(vasculature, blend_factor) if blend_factor > 0 else ([], {})
    head_end = {name: _head_end_index(vasculature, b) for name, b in branches.items()}
    parents_blended = {partner for _, partner, _, kind in pairs if kind == "parent"}

    group_names: list[str] = []
    group_index: dict[str, int] = {}

    def group(name: str) -> int:
        if name not in group_index:
            group_index[name] = len(group_names)
            group_names.append(name)
        return group_index[name]

    starts, ends, seg_vessel, seg_group = [], [], [], []
    vessel_names = tuple(vasculature.vessels)
    for vi, (name, vessel) in enumerate(vasculature.vessels.items()):
        n = len(vessel.points_mm)
        split = head_end.get(name, 0)
        pieces = [(0, split, f"{name}:head" if name in branches else None)] if split > 0 else []
        if split < n - 1:
            pieces.append((split, n - 1, f"{name}:body" if name in parents_blended else None))
        for lo, hi, group_name in pieces:
            pts, rad = vessel.points_mm[lo : hi + 1], vessel.radii_mm[lo : hi + 1]
            keep = simplify_polyline(pts, rad, simplify_tolerance_mm)
            kept = np.column_stack([pts[keep], rad[keep]])
            starts.append(kept[:-1])
            ends.append(kept[1:])
            seg_vessel.append(np.full(len(kept) - 1, vi))
            g = group(group_name) if group_name is not None else -1
            seg_group.append(np.full(len(kept) - 1, g))

    blend_groups, blend_mm = [], []
    for child, partner, width, kind in pairs:
        child_group = group_index[f"{child}:head"]
        if kind == "sibling":
            if child < partner:  # each sibling pair once
                blend_groups.append((child_group, group_index[f"{partner}:head"]))
                blend_mm.append(width)
            continue
        for part in ("head", "body"):
            partner_group = group_index.get(f"{partner}:{part}")
            if partner_group is not None:
                blend_groups.append((child_group, partner_group))
                blend_mm.append(width)
    return LumenPrimitives(
        name=vasculature.name,
        segment_start=np.concatenate(starts),
        segment_end=np.concatenate(ends),
        segment_vessel=np.concatenate(seg_vessel).astype(np.int32),
        segment_group=np.concatenate(seg_group).astype(np.int32),
        vessel_names=vessel_names,
        group_names=tuple(group_names),
        blend_groups=np.asarray(blend_groups, dtype=np.int32).reshape(-1, 2),
        blend_mm=np.asarray(blend_mm, dtype=np.float64),
    )


def build_sdf_field(
    vasculatures: Vasculature | Sequence[Vasculature],
    *,
    width_range=DEFAULT_SCALE_RANGE,
    height_range=DEFAULT_SCALE_RANGE,
    band_mm: float = DEFAULT_BAND_MM,
    cell_mm: float = DEFAULT_CELL_MM,
    aspect_bins: int = DEFAULT_ASPECT_BINS,
    blend_factor: float = DEFAULT_BLEND_FACTOR,
    simplify_tolerance_mm: float = DEFAULT_SIMPLIFY_TOLERANCE_MM,
    device=None,
) -> SignedDistanceField:
    """One `SignedDistanceField` serving every given patient (patient i = the i-th vasculature).

    A vasculature with a `wall_mesh` gets the signed distance to that mesh
    (`envs.anatomy.mesh_walls`); the others get the analytic lumen of their centerlines.
    """
    if isinstance(vasculatures, Vasculature):
        vasculatures = [vasculatures]
    vasculatures = list(vasculatures)
    if not vasculatures:
        raise ValueError("build_sdf_field needs at least one vasculature")
    primitives = [
        load_lumen_mesh(v, device=device)
        if v.wall_mesh is not None
        else lumen_primitives(v, blend_factor=blend_factor, simplify_tolerance_mm=simplify_tolerance_mm)
        for v in vasculatures
    ]
    data = build_field_data(
        primitives,
        width_range=width_range,
        height_range=height_range,
        band_mm=band_mm,
        cell_mm=cell_mm,
        aspect_bins=aspect_bins,
        device=device,
    )
    return SignedDistanceField(data, device=device)


# --------------------------------------------------------------------------- convenience
def cached_sdf_field(vasculature: Vasculature, device=None, **build_kwargs) -> SignedDistanceField:
    """`build_sdf_field` for one patient, remembered by geometry and options (`envs.anatomy.derived`)."""
    options = (str(device), tuple(sorted(build_kwargs.items())))
    return derived("field", vasculature, options, lambda: build_sdf_field(vasculature, device=device, **build_kwargs))


def signed_distance(
    vasculature: Vasculature, points_mm, scale: tuple[float, float] = (1.0, 1.0), device=None
) -> np.ndarray:
    """Signed distance (N,) float64 mm to the lumen wall of `vasculature.scaled(*scale)`.

    The points are in the scaled frame; the distance is negative inside and clamped to
    +DEFAULT_BAND_MM beyond the band. The scale must lie in DEFAULT_SCALE_RANGE, the range the
    cached field is built for.
    """
    points = np.asarray(points_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_mm must have shape (N, 3), got {points.shape}")
    field = cached_sdf_field(vasculature, device=device)
    distance, _ = field.query(points, 0, scale)
    return distance


def candidate_counts(data: SdfFieldData, patient: int, points_mm, scale: tuple[float, float] = (1.0, 1.0)):
    """Candidate-list length (N,) the kernel loops over at each point (host replica of its lookup).

    For benchmarks and reports: how many round cones a query evaluates. 0 outside every block.
    """
    w, h = scale
    q = np.asarray(points_mm, dtype=np.float64) / np.array([w, w, h])
    origin = data.patient_grid_origin[patient]
    blocks = data.patient_grid_blocks[patient]
    cell = np.floor((q - origin) / data.cell_mm).astype(np.int64)
    inside = np.all((cell >= 0) & (cell < blocks * BLOCK_CELLS), axis=1)
    cell = np.where(inside[:, None], cell, 0)
    block_ijk, local_ijk = cell // BLOCK_CELLS, cell % BLOCK_CELLS
    table = data.patient_block_table_start[patient] + (
        (block_ijk[:, 2] * blocks[1] + block_ijk[:, 1]) * blocks[0] + block_ijk[:, 0]
    )
    block = np.where(inside, data.block_table[table], -1)
    local = (local_ijk[:, 2] * BLOCK_CELLS + local_ijk[:, 1]) * BLOCK_CELLS + local_ijk[:, 0]
    low, high = data.aspect_range
    if high > low:
        aspect_bin = int(np.floor(math.log((h / w) / low) * data.num_aspect_bins / math.log(high / low)))
    else:
        aspect_bin = 0
    aspect_bin = min(max(aspect_bin, 0), data.num_aspect_bins - 1)
    lists = (np.maximum(block, 0) * CELLS_PER_BLOCK + local) * data.num_aspect_bins + aspect_bin
    counts = np.diff(data.list_start)[lists]
    return np.where(block >= 0, counts, 0)
