"""Batched centerline queries: snap points to a vessel tree and measure path lengths along it.

The reward (change of path length to the target per step) and the path-ratio metric need, for
every environment at every step, the distance from the device tip to the target *along the
vessel centerlines* (stEVE's pathfinder, Karstensen et al. 2022/2024; the paper's Eq. 1). This
module computes it for thousands of environments in one launch, for several patients at once
and under the paper's width/height augmentation, without copying or rebuilding any geometry.

Formulation (the numpy reference is `envs.anatomy.pathfinder.Pathfinder`):

- Centerlines are polylines with a radius per point; segment k joins points k and k+1 of one
  vessel. A query point q is *snapped* to the segment with the smallest "round-cone score"
  |q - c| - r(t), c being the nearest point on the segment axis and r(t) the radius interpolated
  there. The most negative score belongs to the lumen the point is deepest inside, so a point
  near a bifurcation snaps to the vessel it is in, not to a neighbour whose axis is closer.
  The snap gives (vessel, arc position in mm).
- Vessels form a tree: vessel v starts (after a short "junction gap", normally 0) at point
  `attach_index[v]` of its parent. The path between (a, s_a) and (b, s_b) climbs from both ends
  to their lowest common ancestor L and joins the two entry positions on L:
  length = climb_a + climb_b + |x_a - x_b|.
- Anisotropic scaling (x, y and radii by `width`, z by `height`, as in `Vasculature.scaled`) is
  applied on the fly per query, so arc lengths are exact for any scale; nothing is precomputed
  per scale.

Layout (struct of arrays, all patients concatenated): segments are grouped by vessel and
vessels by patient; `patient_segment_offset[p]..[p+1]` are patient p's segments, and vessel
indices are global. The snap is a brute-force scan of the patient's segments (a few thousand),
split over `lanes` threads per query (each takes every lanes-th segment, so neighbouring threads
read neighbouring segments): one launch over (query, lane) writes each lane's best segment, a
second over queries reduces the lanes (ties go to the lower segment index, as a serial scan
would) and finishes the arc position and the path length. Every environment step waits on
these launches, so their latency counts; the lanes shorten the scan (timings in BENCHMARKS.md,
"Design measurements moved from module docstrings"). The second stage's climb of the tree sums
scaled segment lengths up to each attach point, serially per query.
"""

# Warp needs loop-carried kernel variables declared as float(...)/int(...), not bare literals.
# ruff: noqa: UP018

from __future__ import annotations

import numpy as np
import warp as wp

_BIG = wp.constant(1.0e30)
#: Threads per query on CUDA: the fastest of 1 / 8 / 32 / 64 lanes on an H100 with the ten shipped
#: patients (BENCHMARKS.md, "Design measurements moved from module docstrings").
DEFAULT_CUDA_LANES = 32


@wp.struct
class CenterlineTree:
    """Centerline segments and vessel-tree links of the patients, as one record for the kernels
    (fields as described in `CenterlineGraph`)."""

    seg_start: wp.array(dtype=wp.vec3)
    seg_end: wp.array(dtype=wp.vec3)
    seg_radius_start: wp.array(dtype=float)
    seg_radius_end: wp.array(dtype=float)
    seg_vessel: wp.array(dtype=wp.int32)
    patient_segment_offset: wp.array(dtype=wp.int32)
    vessel_parent: wp.array(dtype=wp.int32)
    vessel_depth: wp.array(dtype=wp.int32)
    vessel_first_segment: wp.array(dtype=wp.int32)
    vessel_attach_index: wp.array(dtype=wp.int32)
    vessel_junction_gap: wp.array(dtype=wp.vec3)


@wp.struct
class LaneBest:
    """Each lane's best segment of a snap's first stage, (queries * lanes,)."""

    score: wp.array(dtype=float)
    segment: wp.array(dtype=wp.int32)
    t: wp.array(dtype=float)


@wp.func
def _scale_point(p: wp.vec3, scale: wp.vec2):
    """Apply the (width, height) augmentation: x and y by width, z by height."""
    return wp.vec3(p[0] * scale[0], p[1] * scale[0], p[2] * scale[1])


@wp.func
def _scaled_length(v: wp.vec3, scale: wp.vec2):
    return wp.length(_scale_point(v, scale))


@wp.func
def _arc_to_point(
    tree: CenterlineTree,
    first_segment: int,
    point_index: int,
    scale: wp.vec2,
):
    """Scaled arc length from a vessel's first point to its point `point_index`."""
    total = float(0.0)
    for k in range(first_segment, first_segment + point_index):
        total += _scaled_length(tree.seg_end[k] - tree.seg_start[k], scale)
    return total


@wp.func
def _segment_score(
    q: wp.vec3,
    k: int,
    scale: wp.vec2,
    tree: CenterlineTree,
):
    """Round-cone score |q - c| - r(t) of segment k (scaled) and the axis parameter t of c."""
    a = _scale_point(tree.seg_start[k], scale)
    ab = _scale_point(tree.seg_end[k], scale) - a
    t = wp.clamp(wp.dot(q - a, ab) / wp.dot(ab, ab), 0.0, 1.0)
    radius = (tree.seg_radius_start[k] + t * (tree.seg_radius_end[k] - tree.seg_radius_start[k])) * scale[0]
    return wp.length(q - (a + t * ab)) - radius, t


@wp.func
def _finish_snap(
    query: int,
    lanes: int,
    scale: wp.vec2,
    best: LaneBest,
    tree: CenterlineTree,
):
    """Reduce a query's lanes to its best segment and return (vessel, scaled arc mm)."""
    best_score = float(_BIG)
    best_segment = int(-1)
    best_t = float(0.0)
    for lane in range(lanes):
        j = query * lanes + lane
        k = int(best.segment[j])
        if k >= 0:
            score = best.score[j]
            if score < best_score or (score == best_score and k < best_segment):
                best_score = score
                best_segment = k
                best_t = best.t[j]
    vessel = int(tree.seg_vessel[best_segment])
    first = int(tree.vessel_first_segment[vessel])
    arc = _arc_to_point(tree, first, best_segment - first, scale)
    arc += best_t * _scaled_length(tree.seg_end[best_segment] - tree.seg_start[best_segment], scale)
    return vessel, arc


@wp.func
def _tree_path_length(
    vessel_a: int,
    arc_a: float,
    vessel_b: int,
    arc_b: float,
    scale: wp.vec2,
    tree: CenterlineTree,
):
    """Path length along the tree between (vessel_a, arc_a) and (vessel_b, arc_b), scaled."""
    ua = vessel_a
    xa = arc_a
    climb_a = float(0.0)
    ub = vessel_b
    xb = arc_b
    climb_b = float(0.0)
    while tree.vessel_depth[ua] > tree.vessel_depth[ub]:
        parent = int(tree.vessel_parent[ua])
        climb_a += xa + _scaled_length(tree.vessel_junction_gap[ua], scale)
        xa = _arc_to_point(tree, tree.vessel_first_segment[parent], tree.vessel_attach_index[ua], scale)
        ua = parent
    while tree.vessel_depth[ub] > tree.vessel_depth[ua]:
        parent = int(tree.vessel_parent[ub])
        climb_b += xb + _scaled_length(tree.vessel_junction_gap[ub], scale)
        xb = _arc_to_point(tree, tree.vessel_first_segment[parent], tree.vessel_attach_index[ub], scale)
        ub = parent
    while ua != ub:
        parent_a = int(tree.vessel_parent[ua])
        climb_a += xa + _scaled_length(tree.vessel_junction_gap[ua], scale)
        xa = _arc_to_point(tree, tree.vessel_first_segment[parent_a], tree.vessel_attach_index[ua], scale)
        ua = parent_a
        parent_b = int(tree.vessel_parent[ub])
        climb_b += xb + _scaled_length(tree.vessel_junction_gap[ub], scale)
        xb = _arc_to_point(tree, tree.vessel_first_segment[parent_b], tree.vessel_attach_index[ub], scale)
        ub = parent_b
    return climb_a + climb_b + wp.abs(xa - xb)


@wp.kernel
def snap_lanes_kernel(
    points: wp.array(dtype=wp.vec3),
    patient: wp.array(dtype=wp.int32),
    scale: wp.array(dtype=wp.vec2),
    tree: CenterlineTree,
    best: LaneBest,
):
    """Stage 1, dim (queries, lanes): lane l scans segments first + l, first + l + lanes, ..."""
    i, lane = wp.tid()
    lanes = best.score.shape[0] // points.shape[0]
    p = patient[i]
    s = scale[i]
    q = points[i]
    best_score = float(_BIG)
    best_segment = int(-1)
    best_t = float(0.0)
    k = int(tree.patient_segment_offset[p] + lane)
    last = int(tree.patient_segment_offset[p + 1])
    while k < last:
        score, t = _segment_score(q, k, s, tree)
        if score < best_score:
            best_score = score
            best_segment = k
            best_t = t
        k += lanes
    j = i * lanes + lane
    best.score[j] = best_score
    best.segment[j] = best_segment
    best.t[j] = best_t


@wp.kernel
def finish_snap_kernel(
    scale: wp.array(dtype=wp.vec2),
    best: LaneBest,
    tree: CenterlineTree,
    vessel_out: wp.array(dtype=wp.int32),
    arc_out: wp.array(dtype=float),
):
    """Stage 2 of a snap, dim (queries,): (vessel, arc) of each query."""
    i = wp.tid()
    lanes = best.score.shape[0] // vessel_out.shape[0]
    vessel, arc = _finish_snap(i, lanes, scale[i], best, tree)
    vessel_out[i] = vessel
    arc_out[i] = arc


@wp.kernel
def path_length_between_kernel(
    vessel_a: wp.array(dtype=wp.int32),
    arc_a: wp.array(dtype=float),
    vessel_b: wp.array(dtype=wp.int32),
    arc_b: wp.array(dtype=float),
    scale: wp.array(dtype=wp.vec2),
    tree: CenterlineTree,
    length_out: wp.array(dtype=float),
):
    i = wp.tid()
    length_out[i] = _tree_path_length(int(vessel_a[i]), arc_a[i], int(vessel_b[i]), arc_b[i], scale[i], tree)


@wp.kernel
def finish_path_length_kernel(
    scale: wp.array(dtype=wp.vec2),
    target_vessel: wp.array(dtype=wp.int32),
    target_arc: wp.array(dtype=float),
    best: LaneBest,
    tree: CenterlineTree,
    vessel_out: wp.array(dtype=wp.int32),
    arc_out: wp.array(dtype=float),
    length_out: wp.array(dtype=float),
):
    """Stage 2 of a snap plus the path length to each query's (already snapped) target."""
    i = wp.tid()
    lanes = best.score.shape[0] // vessel_out.shape[0]
    s = scale[i]
    vessel, arc = _finish_snap(i, lanes, s, best, tree)
    vessel_out[i] = vessel
    arc_out[i] = arc
    length_out[i] = _tree_path_length(vessel, arc, int(target_vessel[i]), target_arc[i], s, tree)


class CenterlineGraph:
    """Centerline segments and vessel-tree links of one or more patients, resident on a Warp device.

    Built once from flat numpy arrays (see `envs.anatomy.pathfinder.pack_centerlines`, which
    validates them); queries take and fill Warp arrays so callers can hand over torch tensors
    zero-copy with `wp.from_torch`. Per-query inputs: `points` (N,) vec3 mm in the scaled
    patient frame, `patient` (N,) int32, `scale` (N,) vec2 = (width, height).

    Segment arrays (S,): `seg_start`, `seg_end` (S, 3) mm, `seg_radius_start`, `seg_radius_end`
    mm, `seg_vessel` (global vessel index). Vessel arrays (V,): `vessel_parent` (-1 for a root),
    `vessel_depth` (0 for a root), `vessel_first_segment`, `vessel_attach_index` (index of the
    parent point the vessel starts at), `vessel_junction_gap` (V, 3) mm (first point minus that
    parent point). `patient_segment_offset` (P+1,) delimits each patient's segments. `lanes` is
    the number of threads that share one query's segment scan (default 1 on CPU, where threads
    are few, and DEFAULT_CUDA_LANES on CUDA).

    The per-lane scratch arrays are kept between calls of the same size, so a fixed-size loop
    (one environment batch) allocates nothing after its first step and can be graph-captured.
    """

    def __init__(
        self,
        *,
        seg_start: np.ndarray,
        seg_end: np.ndarray,
        seg_radius_start: np.ndarray,
        seg_radius_end: np.ndarray,
        seg_vessel: np.ndarray,
        patient_segment_offset: np.ndarray,
        vessel_parent: np.ndarray,
        vessel_depth: np.ndarray,
        vessel_first_segment: np.ndarray,
        vessel_attach_index: np.ndarray,
        vessel_junction_gap: np.ndarray,
        lanes: int | None = None,
        device: str | None = None,
    ) -> None:
        self.device = wp.get_device(device)
        if lanes is None:
            lanes = 1 if self.device.is_cpu else DEFAULT_CUDA_LANES
        if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
            raise ValueError(f"lanes must be a positive int, got {lanes!r}")
        self.lanes = lanes
        self.num_patients = int(len(patient_segment_offset) - 1)
        self.num_vessels = int(len(vessel_parent))
        self.num_segments = int(len(seg_vessel))

        def put(values, dtype):
            return wp.array(np.ascontiguousarray(values), dtype=dtype, device=self.device)

        self.tree = CenterlineTree()  # the arrays, on the device, as one record for the kernels
        self.tree.seg_start = put(np.asarray(seg_start, np.float32), wp.vec3)
        self.tree.seg_end = put(np.asarray(seg_end, np.float32), wp.vec3)
        self.tree.seg_radius_start = put(np.asarray(seg_radius_start, np.float32), wp.float32)
        self.tree.seg_radius_end = put(np.asarray(seg_radius_end, np.float32), wp.float32)
        self.tree.seg_vessel = put(np.asarray(seg_vessel, np.int32), wp.int32)
        self.tree.patient_segment_offset = put(np.asarray(patient_segment_offset, np.int32), wp.int32)
        self.tree.vessel_parent = put(np.asarray(vessel_parent, np.int32), wp.int32)
        self.tree.vessel_depth = put(np.asarray(vessel_depth, np.int32), wp.int32)
        self.tree.vessel_first_segment = put(np.asarray(vessel_first_segment, np.int32), wp.int32)
        self.tree.vessel_attach_index = put(np.asarray(vessel_attach_index, np.int32), wp.int32)
        self.tree.vessel_junction_gap = put(np.asarray(vessel_junction_gap, np.float32), wp.vec3)
        self._lane_buffers: LaneBest | None = None

    def _scan(self, points, patient, scale) -> LaneBest:
        """Stage 1 of a snap: each lane's best segment, in scratch arrays of shape (N * lanes,)."""
        size = points.shape[0] * self.lanes
        if self._lane_buffers is None or self._lane_buffers.score.shape[0] != size:
            self._lane_buffers = LaneBest()
            self._lane_buffers.score = wp.empty(size, dtype=wp.float32, device=self.device)
            self._lane_buffers.segment = wp.empty(size, dtype=wp.int32, device=self.device)
            self._lane_buffers.t = wp.empty(size, dtype=wp.float32, device=self.device)
        wp.launch(
            snap_lanes_kernel,
            dim=(points.shape[0], self.lanes),
            inputs=[points, patient, scale, self.tree, self._lane_buffers],
            device=self.device,
        )
        return self._lane_buffers

    def project(self, points, patient, scale, vessel_out, arc_out) -> None:
        """Snap each point to (global vessel index, scaled arc mm along that vessel)."""
        if points.shape[0] == 0:
            return
        lanes = self._scan(points, patient, scale)
        wp.launch(
            finish_snap_kernel,
            dim=points.shape[0],
            inputs=[scale, lanes, self.tree],
            outputs=[vessel_out, arc_out],
            device=self.device,
        )

    def path_length_between(self, vessel_a, arc_a, vessel_b, arc_b, scale, length_out) -> None:
        """Path length (mm) between already snapped positions (vessel indices are global)."""
        if vessel_a.shape[0] == 0:
            return
        wp.launch(
            path_length_between_kernel,
            dim=vessel_a.shape[0],
            inputs=[vessel_a, arc_a, vessel_b, arc_b, scale, self.tree],
            outputs=[length_out],
            device=self.device,
        )

    def path_length_to_target(
        self, points, patient, scale, target_vessel, target_arc, vessel_out, arc_out, length_out
    ) -> None:
        """Snap each point and measure its path length to its (already snapped) target."""
        if points.shape[0] == 0:
            return
        lanes = self._scan(points, patient, scale)
        wp.launch(
            finish_path_length_kernel,
            dim=points.shape[0],
            inputs=[scale, target_vessel, target_arc, lanes, self.tree],
            outputs=[vessel_out, arc_out, length_out],
            device=self.device,
        )
