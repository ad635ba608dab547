"""Path length along the vessel centerlines, from any point in the lumen to a target.

The paper's dense reward is -0.001 * (change of path length) per step, and its path-ratio metric
is the remaining path length over the initial one; "path length" is the distance from the
guidewire tip to the target along the centerlines of the arteries (Robertshaw et al., MICCAI
2025, Eq. 1; stEVE's `Pathfinder`, Karstensen et al. 2022). This module measures it.

How (the same formulation as the batched Warp kernel in `kernels.centerline`):

1. Snap. A point is assigned to the centerline segment with the most negative round-cone score
   |q - c| - r(t) (c: nearest point on the segment axis, r(t): radius interpolated there), i.e.
   to the lumen it lies deepest inside, which keeps points near a bifurcation in their own
   vessel (a point outside every lumen goes to the nearest wall). The snap gives (vessel
   index, arc position in mm from the vessel's first point).
2. Measure. Vessels form a tree; vessel v starts at point `attach_index[v]` of its parent
   (`Vasculature.attach_index`), plus a "junction gap" from that parent point to v's first
   point (0 when the child starts on a parent point). With `base[v]` the path length from the
   femoral access (first point of the root) to v's first point, the path between (a, s_a) and
   (b, s_b) with lowest common ancestor L, entered at x_a and x_b along L, is
   (base[a] + s_a - base[L] - x_a) + (base[b] + s_b - base[L] - x_b) + |x_a - x_b|.
   `lca` and the entry positions are small per-pair tables, so a batch of queries is a few
   array gathers with no loop over queries.

The path length is therefore measured on the same graph `Vasculature.route_points` walks:
centerline polylines joined parent-point to child-first-point. `path_points` returns that path
as a polyline whose length equals `path_length`.

Extra vessels (names outside the canonical vocabulary, e.g. the basilar of an imported export)
are vessels like any other here: they are snapped to, measured and routed through.

Cycles. The route graph is the tree of parents, so a vessel reaches its parent at one junction
only. Real trees have loops (two vertebrals joining into the basilar, the circle of Willis);
the junction that closes one is left out of the graph at one place, tree inference
(`loaders.vasculature_from_curves`), which warns naming it and records it in
`metadata["cycle_junctions"]`. `cycle_junctions` finds them: a vessel end that touches another
vessel whose tree path from it is much longer than the gap. The lumen there stays a wall (both
vessels are tubes), so a device can cross the junction; only path lengths go around the tree.

`Pathfinder` is the numpy reference for one patient (use `vasculature.scaled(w, h)` for a fixed
augmentation). `PathfinderBatch` packs several patients into flat arrays and runs the Warp
kernels, with a per-query (width, height) scale, for the batched environments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.anatomy.derived import derived
from envs.anatomy.vasculature import ATTACH_TOLERANCE_RADII, Vasculature

#: Points per chunk in the numpy snap; bounds its temporary memory to ~ chunk x segments x 8 B x 6.
_PROJECT_CHUNK = 512
#: Sampling step and bisection depth for `owned_arc_intervals`.
_OWNED_STEP_MM = 0.25
_OWNED_BISECTIONS = 20

#: A contact closes a cycle when the tree path between its two sides exceeds the gap by more than
#: this many times the sum of the two radii (siblings at one bifurcation are within ~1 radius).
CYCLE_SLACK_RADII = 3.0


def cycle_junctions(vasculature: Vasculature) -> list[dict]:
    """The vessel ends that close cycles: ends that touch other vessels but reach none of them
    through the tree.

    A vessel end (first or last centerline point) touches a vessel when it lies within
    ATTACH_TOLERANCE_RADII x that vessel's local radius (the rule tree inference attaches by).
    The tree joins the two when the path length between them is at most the gap plus
    CYCLE_SLACK_RADII x (both radii): a child at its parent, siblings at one bifurcation. An end
    whose contacts are all farther than that along the tree is a junction the tree leaves out
    (the left vertebral ending where the right vertebral and the basilar meet). Each entry is
    {"vessel", "end" ("first"/"last"), "touches" (names), "gap_mm" (smallest), "path_mm" (the
    shortest way round the tree)}; the other vessels at that junction are not listed again,
    since the tree links each of them to a neighbour there.
    """
    finder = Pathfinder.for_vasculature(vasculature)
    found = []
    for i, v in enumerate(finder.vessel_names):
        for end, k in (("first", 0), ("last", -1)):
            point, radius_v = finder._points[i][k], float(finder._radii[i][k])
            arc_v = 0.0 if k == 0 else float(finder.length_mm[i])
            far, linked = [], False
            for j, u in enumerate(finder.vessel_names):
                if j == i:
                    continue
                a, d = finder._points[j][:-1], np.diff(finder._points[j], axis=0)
                t = np.clip(np.einsum("ij,ij->i", point - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
                dist = np.linalg.norm(point - (a + t[:, None] * d), axis=1)
                m = int(np.argmin(dist))
                radius_u = float(finder._radii[j][m] + t[m] * (finder._radii[j][m + 1] - finder._radii[j][m]))
                gap = float(dist[m])
                if gap > ATTACH_TOLERANCE_RADII * radius_u + 1e-6:
                    continue
                arc_u = float(finder._arcs[j][m] + t[m] * (finder._arcs[j][m + 1] - finder._arcs[j][m]))
                path = float(finder.path_length_between(i, arc_v, j, arc_u)[0])
                if path <= gap + CYCLE_SLACK_RADII * (radius_v + radius_u):
                    linked = True
                    break
                far.append((gap, path, u))
            if far and not linked:
                found.append(
                    {
                        "vessel": v,
                        "end": end,
                        "touches": [u for _, _, u in far],
                        "gap_mm": round(min(g for g, _, _ in far), 4),
                        "path_mm": round(min(p for _, p, _ in far), 3),
                    }
                )
    return found


def _as_points(values, what: str) -> np.ndarray:
    points = np.asarray(values, dtype=np.float64)
    if points.ndim == 1 and points.shape == (3,):
        points = points[None, :]
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what} must have shape (N, 3) or (3,) in mm, got shape {np.shape(values)}")
    if not np.all(np.isfinite(points)):
        bad = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise ValueError(f"{what}[{bad}] is not finite: {points[bad].tolist()}")
    return points


class Pathfinder:
    """Snapping and centerline path lengths on one vasculature (numpy, float64).

    Vessel indices follow `vasculature.vessel_names`. Arc positions are mm from each vessel's
    first centerline point.
    """

    def __init__(self, vasculature: Vasculature) -> None:
        if not isinstance(vasculature, Vasculature):
            raise TypeError(f"Pathfinder needs a Vasculature, got {type(vasculature).__name__}")
        self.vasculature = vasculature
        self.vessel_names: tuple[str, ...] = tuple(vasculature.vessels)
        self._index = {name: i for i, name in enumerate(self.vessel_names)}
        vessels = [vasculature.vessels[n] for n in self.vessel_names]
        count = len(vessels)
        self.root_index = self._index[vasculature.root]

        self._points = [v.points_mm for v in vessels]
        self._radii = [v.radii_mm for v in vessels]
        self._arcs = [v.arc_length_mm for v in vessels]
        self.length_mm = np.array([a[-1] for a in self._arcs])

        self.parent = np.full(count, -1, dtype=np.int64)
        self.attach_index = np.zeros(count, dtype=np.int64)
        self.attach_arc_mm = np.zeros(count)
        self.junction_gap_mm = np.zeros((count, 3))
        for i, vessel in enumerate(vessels):
            if vessel.parent is None:
                continue
            p = self._index[vessel.parent]
            k = int(vasculature.attach_index[vessel.name])
            self.parent[i] = p
            self.attach_index[i] = k
            self.attach_arc_mm[i] = self._arcs[p][k]
            self.junction_gap_mm[i] = vessel.points_mm[0] - self._points[p][k]

        self._ancestry = [[self._index[n] for n in vasculature.ancestry(name)] for name in self.vessel_names]
        self.depth = np.array([len(chain) - 1 for chain in self._ancestry], dtype=np.int64)
        self.base_mm = np.zeros(count)
        for i in np.argsort(self.depth, kind="stable"):
            p = self.parent[i]
            if p >= 0:
                gap = float(np.linalg.norm(self.junction_gap_mm[i]))
                self.base_mm[i] = self.base_mm[p] + self.attach_arc_mm[i] + gap

        # Pair tables: lowest common ancestor and where each side's branch enters it.
        self.lca = np.zeros((count, count), dtype=np.int64)
        self.entry_arc_mm = np.full((count, count), np.nan)
        for a in range(count):
            position = {v: k for k, v in enumerate(self._ancestry[a])}
            for b in range(count):
                common = next(v for v in self._ancestry[b] if v in position)
                self.lca[a, b] = common
                k = position[common]
                if k > 0:
                    self.entry_arc_mm[a, b] = self.attach_arc_mm[self._ancestry[a][k - 1]]

        # Flat segment arrays for the snap, centred for numerical accuracy.
        self._segment_vessel = np.concatenate([np.full(len(p) - 1, i) for i, p in enumerate(self._points)])
        start = np.concatenate([p[:-1] for p in self._points])
        end = np.concatenate([p[1:] for p in self._points])
        self._origin = start.mean(axis=0)
        self._seg_a = start - self._origin
        self._seg_d = end - start
        self._seg_len_sq = np.einsum("ij,ij->i", self._seg_d, self._seg_d)
        self._seg_len = np.sqrt(self._seg_len_sq)
        self._seg_a_dot_d = np.einsum("ij,ij->i", self._seg_a, self._seg_d)
        self._seg_a_sq = np.einsum("ij,ij->i", self._seg_a, self._seg_a)
        self._seg_r0 = np.concatenate([r[:-1] for r in self._radii])
        self._seg_dr = np.concatenate([np.diff(r) for r in self._radii])
        self._seg_arc0 = np.concatenate([a[:-1] for a in self._arcs])
        self._owned: dict[int, np.ndarray] = {}
        #: Junctions left out of this tree because they close a cycle (see the module docstring).
        self.cycle_junctions: list[dict] = list(vasculature.metadata.get("cycle_junctions", []))

    @classmethod
    def for_vasculature(cls, vasculature: Vasculature) -> Pathfinder:
        """The Pathfinder of `vasculature`'s geometry, built on first use (`envs.anatomy.derived`)."""
        return derived("pathfinder", vasculature, cls.__qualname__, lambda: cls(vasculature))

    # ----------------------------------------------------------------- indexing
    @property
    def num_vessels(self) -> int:
        return len(self.vessel_names)

    def index_of(self, vessel: str | int) -> int:
        """Vessel index from a name or an index, validated."""
        if isinstance(vessel, str):
            if vessel not in self._index:
                raise ValueError(
                    f"{self.vasculature.source}: no vessel {vessel!r}; this vasculature has "
                    f"{', '.join(self.vessel_names)}"
                )
            return self._index[vessel]
        index = int(vessel)
        if not 0 <= index < self.num_vessels:
            raise ValueError(f"vessel index {index} is out of range [0, {self.num_vessels})")
        return index

    def _indices(self, vessels) -> np.ndarray:
        if isinstance(vessels, str):
            return np.array([self.index_of(vessels)])
        indices = np.atleast_1d(np.asarray(vessels))
        if indices.dtype.kind in "US":
            return np.array([self.index_of(str(v)) for v in indices])
        indices = indices.astype(np.int64)
        bad = (indices < 0) | (indices >= self.num_vessels)
        if bad.any():
            raise ValueError(f"vessel index {int(indices[bad][0])} is out of range [0, {self.num_vessels})")
        return indices

    def _positions(self, vessels, arcs_mm) -> tuple[np.ndarray, np.ndarray]:
        """Vessel indices and arc positions broadcast together, arcs clamped into [0, vessel length]."""
        indices = self._indices(vessels)
        arcs = np.atleast_1d(np.asarray(arcs_mm, dtype=np.float64))
        if arcs.ndim != 1:
            raise ValueError(f"arc positions must be a scalar or a 1-D array, got shape {arcs.shape}")
        if not np.all(np.isfinite(arcs)):
            raise ValueError(f"arc positions must be finite, got {arcs[~np.isfinite(arcs)][:3].tolist()}")
        try:
            indices, arcs = np.broadcast_arrays(indices, arcs)
        except ValueError as err:
            raise ValueError(f"{len(indices)} vessels do not match {len(arcs)} arc positions") from err
        return indices, np.clip(arcs, 0.0, self.length_mm[indices])

    # ----------------------------------------------------------------- snapping
    def project(self, points_mm) -> tuple[np.ndarray, np.ndarray]:
        """Snap points (N, 3) mm to the lumen they are deepest inside: (vessel index (N,), arc mm (N,))."""
        return self._snap(_as_points(points_mm, "points_mm") - self._origin)

    def _snap(self, points: np.ndarray, segments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """`project` for centred points, over all segments or only the candidate `segments`."""
        seg = np.arange(len(self._seg_len)) if segments is None else segments
        d, a, a_dot_d, a_sq = self._seg_d[seg], self._seg_a[seg], self._seg_a_dot_d[seg], self._seg_a_sq[seg]
        len_sq, r0, dr = self._seg_len_sq[seg], self._seg_r0[seg], self._seg_dr[seg]
        vessel = np.empty(len(points), dtype=np.int64)
        arc = np.empty(len(points))
        for lo in range(0, len(points), _PROJECT_CHUNK):
            q = points[lo : lo + _PROJECT_CHUNK]
            q_dot_d = q @ d.T
            t = np.clip((q_dot_d - a_dot_d) / len_sq, 0.0, 1.0)
            dist_sq = (
                np.einsum("ij,ij->i", q, q)[:, None]
                - 2.0 * (q @ a.T)
                + a_sq
                - 2.0 * t * (q_dot_d - a_dot_d)
                + t * t * len_sq
            )
            score = np.sqrt(np.maximum(dist_sq, 0.0)) - (r0 + t * dr)
            best = np.argmin(score, axis=1)
            k = seg[best]
            vessel[lo : lo + len(q)] = self._segment_vessel[k]
            arc[lo : lo + len(q)] = self._seg_arc0[k] + t[np.arange(len(q)), best] * self._seg_len[k]
        return vessel, arc

    # ----------------------------------------------------------------- points on the centerline
    def point_at(self, vessels, arcs_mm) -> tuple[np.ndarray, np.ndarray]:
        """Centerline points (N, 3) mm and radii (N,) mm at arc positions (clamped) of the given vessels."""
        indices, arcs = self._positions(vessels, arcs_mm)
        points = np.empty((len(arcs), 3))
        radii = np.empty(len(arcs))
        for v in np.unique(indices):
            rows = indices == v
            s = self._arcs[v]
            for axis in range(3):
                points[rows, axis] = np.interp(arcs[rows], s, self._points[v][:, axis])
            radii[rows] = np.interp(arcs[rows], s, self._radii[v])
        return points, radii

    # ----------------------------------------------------------------- lengths
    def distance_from_access_mm(self, vessels, arcs_mm) -> np.ndarray:
        """Path length (N,) from the femoral access (first point of the root) to (vessel, arc)."""
        indices, arcs = self._positions(vessels, arcs_mm)
        return self.base_mm[indices] + arcs

    def path_length_between(self, vessel_a, arc_a_mm, vessel_b, arc_b_mm) -> np.ndarray:
        """Path length (N,) mm between snapped positions (vessel, arc); arcs are clamped to the vessels."""
        a, sa = self._positions(vessel_a, arc_a_mm)
        b, sb = self._positions(vessel_b, arc_b_mm)
        try:
            a, b, sa, sb = np.broadcast_arrays(a, b, sa, sb)
        except ValueError as err:
            raise ValueError(f"{len(a)} start positions do not match {len(b)} end positions") from err
        common = self.lca[a, b]
        xa = np.where(a == common, sa, self.entry_arc_mm[a, b])
        xb = np.where(b == common, sb, self.entry_arc_mm[b, a])
        climb_a = self.base_mm[a] + sa - self.base_mm[common] - xa
        climb_b = self.base_mm[b] + sb - self.base_mm[common] - xb
        return climb_a + climb_b + np.abs(xa - xb)

    def path_length(self, points_mm, target_mm) -> np.ndarray:
        """Path length (N,) mm along the centerlines from each point to the target, (3,) or (N, 3)."""
        points = _as_points(points_mm, "points_mm")
        targets = _as_points(target_mm, "target_mm")
        if len(targets) not in (1, len(points)):
            raise ValueError(f"target_mm must be (3,) or ({len(points)}, 3), got {np.shape(target_mm)}")
        va, sa = self.project(points)
        vb, sb = self.project(targets)
        return self.path_length_between(va, sa, vb, sb)

    def back_along_route(self, vessel, arc_mm: float, distance_mm: float) -> tuple[int, float]:
        """The position (vessel index, arc mm) `distance_mm` before (vessel, arc) on the route from the
        femoral access, so that `path_length_between` of the two is `distance_mm` (less only where
        the access is nearer, or where the position falls in the gap at a junction, taken as the
        parent's attachment point)."""
        if not (math.isfinite(distance_mm) and distance_mm >= 0.0):
            raise ValueError(f"distance_mm = {distance_mm!r} is invalid; must be a finite number >= 0")
        (index,), (arc,) = self._positions(self.index_of(vessel), float(arc_mm))
        index, arc, left = int(index), float(arc), float(distance_mm)
        while left > arc and self.parent[index] >= 0:
            left = max(left - arc - float(np.linalg.norm(self.junction_gap_mm[index])), 0.0)
            index, arc = int(self.parent[index]), float(self.attach_arc_mm[index])
        return index, max(arc - left, 0.0)

    # ----------------------------------------------------------------- polylines
    def _piece(self, vessel: int, arc_from: float, arc_to: float) -> np.ndarray:
        """The centerline of `vessel` from `arc_from` to `arc_to` (either direction), interpolated ends."""
        s, points = self._arcs[vessel], self._points[vessel]
        lo, hi = min(arc_from, arc_to), max(arc_from, arc_to)
        inner = points[(s > lo) & (s < hi)]
        ends = np.stack([np.interp([lo, hi], s, points[:, axis]) for axis in range(3)], axis=1)
        piece = np.concatenate([ends[:1], inner, ends[1:]])
        return piece[::-1] if arc_from > arc_to else piece

    def path_points_between(self, vessel_a, arc_a_mm: float, vessel_b, arc_b_mm: float) -> np.ndarray:
        """The centerline path (M, 3) mm from (vessel_a, arc_a) to (vessel_b, arc_b); M >= 1.

        Its polyline length equals `path_length_between` for the same positions.
        """
        (a,), (sa,) = self._positions(self.index_of(vessel_a), float(arc_a_mm))
        (b,), (sb,) = self._positions(self.index_of(vessel_b), float(arc_b_mm))
        a, b, sa, sb = int(a), int(b), float(sa), float(sb)
        common = int(self.lca[a, b])

        def climb(vessel: int, arc: float) -> tuple[list[np.ndarray], float]:
            pieces = []
            while vessel != common:
                pieces.append(self._piece(vessel, arc, 0.0))
                arc = float(self.attach_arc_mm[vessel])
                vessel = int(self.parent[vessel])
            return pieces, arc

        up, xa = climb(a, sa)
        down, xb = climb(b, sb)
        pieces = up + [self._piece(common, xa, xb)] + [p[::-1] for p in reversed(down)]
        path = np.concatenate(pieces)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
        return path[keep]

    def path_points(self, point_mm, target_mm) -> np.ndarray:
        """The centerline path (M, 3) mm from the snap of `point_mm` to the snap of `target_mm`."""
        va, sa = self.project(_as_points(point_mm, "point_mm")[:1])
        vb, sb = self.project(_as_points(target_mm, "target_mm")[:1])
        return self.path_points_between(int(va[0]), float(sa[0]), int(vb[0]), float(sb[0]))

    def route_from_access(self, vessel, arc_mm: float) -> np.ndarray:
        """The centerline route (M, 3) mm from the femoral access (root's first point) to (vessel, arc).

        Devices are pre-inserted along this route at reset.
        """
        return self.path_points_between(self.root_index, 0.0, vessel, arc_mm)

    # ----------------------------------------------------------------- ownership
    def owned_arc_intervals(self, vessel) -> np.ndarray:
        """Arc intervals (K, 2) mm of `vessel` whose centerline points snap to `vessel` itself.

        Where a branch leaves a wider parent, its first millimetres lie inside the parent's lumen
        and snap to the parent; near its end, a wider child can take over. A point that is "in
        the vessel" for sampling starts and targets is one the pathfinder would place there.
        Boundaries are located to ~1e-6 mm by bisection after sampling every 0.25 mm.
        """
        index = self.index_of(vessel)
        if index not in self._owned:
            self._owned[index] = self._compute_owned(index)
        return self._owned[index].copy()

    def _compute_owned(self, index: int) -> np.ndarray:
        # A centerline point lies inside its own lumen, so only a segment whose lumen contains it
        # can win the snap: segments whose radius-inflated box misses the vessel's box are skipped.
        own = self._points[index] - self._origin
        seg_lo = np.minimum(self._seg_a, self._seg_a + self._seg_d)
        seg_hi = np.maximum(self._seg_a, self._seg_a + self._seg_d)
        reach = np.maximum(self._seg_r0, self._seg_r0 + self._seg_dr)[:, None]
        overlap = np.all((seg_lo - reach <= own.max(axis=0)) & (seg_hi + reach >= own.min(axis=0)), axis=1)
        candidates = np.flatnonzero(overlap)

        def owns(arcs: np.ndarray) -> np.ndarray:
            points, _ = self.point_at(index, arcs)
            return self._snap(points - self._origin, candidates)[0] == index

        length = float(self.length_mm[index])
        count = max(2, math.ceil(length / _OWNED_STEP_MM) + 1)
        arcs = np.linspace(0.0, length, count)
        owned = owns(arcs)
        change = np.flatnonzero(owned[1:] != owned[:-1])
        lo, hi = arcs[change], arcs[change + 1]
        for _ in range(_OWNED_BISECTIONS):
            mid = 0.5 * (lo + hi)
            same_as_left = owns(mid) == owned[change]
            lo = np.where(same_as_left, mid, lo)
            hi = np.where(same_as_left, hi, mid)
        edges = np.concatenate([[0.0], 0.5 * (lo + hi), [length]])
        states = np.concatenate([owned[:1], owned[change + 1]])
        intervals = np.stack([edges[:-1], edges[1:]], axis=1)[states]
        return intervals[intervals[:, 1] > intervals[:, 0]]


# --------------------------------------------------------------------------- batched, several patients
@dataclass(frozen=True)
class PackedCenterlines:
    """Several patients' centerlines as flat arrays (the layout `kernels.centerline` expects).

    Segments are grouped by vessel and vessels by patient. Vessel indices are global:
    patient p owns vessels `patient_vessel_offset[p]` .. `patient_vessel_offset[p + 1] - 1`, in
    the order of `vessel_names[p]`.
    """

    seg_start: np.ndarray
    seg_end: np.ndarray
    seg_radius_start: np.ndarray
    seg_radius_end: np.ndarray
    seg_vessel: np.ndarray
    patient_segment_offset: np.ndarray
    vessel_parent: np.ndarray
    vessel_depth: np.ndarray
    vessel_first_segment: np.ndarray
    vessel_attach_index: np.ndarray
    vessel_junction_gap: np.ndarray
    patient_vessel_offset: np.ndarray
    vessel_names: tuple[tuple[str, ...], ...]

    def kernel_arrays(self) -> dict[str, np.ndarray]:
        """The keyword arguments of `kernels.centerline.CenterlineGraph`."""
        skip = {"patient_vessel_offset", "vessel_names"}
        return {k: v for k, v in self.__dict__.items() if k not in skip}


def pack_centerlines(vasculatures: Sequence[Vasculature]) -> PackedCenterlines:
    """Concatenate patients into `PackedCenterlines` (one vasculature per patient index)."""
    if isinstance(vasculatures, Vasculature):
        vasculatures = [vasculatures]
    if len(vasculatures) == 0:
        raise ValueError("pack_centerlines needs at least one vasculature")
    for i, v in enumerate(vasculatures):
        if not isinstance(v, Vasculature):
            raise TypeError(f"vasculatures[{i}] is a {type(v).__name__}, not a Vasculature")
    fields: dict[str, list] = {k: [] for k in PackedCenterlines.__dataclass_fields__}
    segment_count, vessel_count = 0, 0
    patient_segments, patient_vessels, names = [0], [0], []
    for vasculature in vasculatures:
        finder = Pathfinder.for_vasculature(vasculature)
        names.append(finder.vessel_names)
        for i, _ in enumerate(finder.vessel_names):
            points, radii = finder._points[i], finder._radii[i]
            n = len(points) - 1
            fields["seg_start"].append(points[:-1])
            fields["seg_end"].append(points[1:])
            fields["seg_radius_start"].append(radii[:-1])
            fields["seg_radius_end"].append(radii[1:])
            fields["seg_vessel"].append(np.full(n, vessel_count + i))
            fields["vessel_first_segment"].append([segment_count])
            segment_count += n
        parent = finder.parent
        fields["vessel_parent"].append(np.where(parent >= 0, parent + vessel_count, -1))
        fields["vessel_depth"].append(finder.depth)
        fields["vessel_attach_index"].append(finder.attach_index)
        fields["vessel_junction_gap"].append(finder.junction_gap_mm)
        vessel_count += finder.num_vessels
        patient_segments.append(segment_count)
        patient_vessels.append(vessel_count)
    arrays = {k: np.concatenate(v) for k, v in fields.items() if v}
    return PackedCenterlines(
        **arrays,
        patient_segment_offset=np.array(patient_segments),
        patient_vessel_offset=np.array(patient_vessels),
        vessel_names=tuple(names),
    )


class PathfinderBatch:
    """Batched snapping and path lengths for several patients through the Warp kernels.

    Each query names its patient (index into `vasculatures`) and its (width, height) scale; the
    points are in that scaled frame. The numpy methods here copy in and out for convenience and
    tests; environments call `self.graph` directly with device arrays. `lanes` threads share each
    query's segment scan (see `kernels.centerline`).
    """

    def __init__(
        self, vasculatures: Sequence[Vasculature], device: str | None = None, lanes: int | None = None
    ) -> None:
        from kernels.centerline import CenterlineGraph

        self.packed = pack_centerlines(vasculatures)
        self.num_patients = len(self.packed.vessel_names)
        self.graph = CenterlineGraph(**self.packed.kernel_arrays(), lanes=lanes, device=device)

    def vessel_index(self, patient: int, name: str) -> int:
        """Global vessel index of `name` in `patient`."""
        patient = self._check_patient(np.array([patient]))[0]
        names = self.packed.vessel_names[patient]
        if name not in names:
            raise ValueError(f"patient {patient} has no vessel {name!r}; it has {', '.join(names)}")
        return int(self.packed.patient_vessel_offset[patient] + names.index(name))

    def vessel_name(self, global_index: int) -> tuple[int, str]:
        """(patient, vessel name) of a global vessel index."""
        offsets = self.packed.patient_vessel_offset
        if not 0 <= global_index < offsets[-1]:
            raise ValueError(f"global vessel index {global_index} is out of range [0, {offsets[-1]})")
        patient = int(np.searchsorted(offsets, global_index, side="right") - 1)
        return patient, self.packed.vessel_names[patient][global_index - offsets[patient]]

    def _check_patient(self, patient: np.ndarray) -> np.ndarray:
        if np.any((patient < 0) | (patient >= self.num_patients)):
            bad = int(patient[(patient < 0) | (patient >= self.num_patients)][0])
            raise ValueError(f"patient index {bad} is out of range [0, {self.num_patients})")
        return patient

    def _inputs(self, points_mm, patient, scale):
        import warp as wp

        points = _as_points(points_mm, "points_mm")
        count = len(points)
        patient = self._check_patient(np.broadcast_to(np.asarray(patient, dtype=np.int64), (count,)))
        if scale is None:
            scale = (1.0, 1.0)
        scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (count, 2))
        if not np.all(np.isfinite(scale) & (scale > 0.0)):
            raise ValueError(f"scale (width, height) must be finite and > 0, got {scale[~(scale > 0)][:2]}")
        device = self.graph.device
        return (
            wp.array(points.astype(np.float32), dtype=wp.vec3, device=device),
            wp.array(patient.astype(np.int32), dtype=wp.int32, device=device),
            wp.array(np.ascontiguousarray(scale, dtype=np.float32), dtype=wp.vec2, device=device),
        )

    def project(self, points_mm, patient, scale=None) -> tuple[np.ndarray, np.ndarray]:
        """Snap points: (global vessel index (N,), scaled arc mm (N,))."""
        import warp as wp

        points, patients, scales = self._inputs(points_mm, patient, scale)
        vessel = wp.empty(points.shape[0], dtype=wp.int32, device=self.graph.device)
        arc = wp.empty(points.shape[0], dtype=wp.float32, device=self.graph.device)
        self.graph.project(points, patients, scales, vessel, arc)
        return vessel.numpy().astype(np.int64), arc.numpy().astype(np.float64)

    def path_length(self, points_mm, patient, target_mm, scale=None) -> np.ndarray:
        """Path length (N,) mm from each point to its target point, (3,) or (N, 3), in the same patient."""
        import warp as wp

        points, patients, scales = self._inputs(points_mm, patient, scale)
        count = points.shape[0]
        targets = _as_points(target_mm, "target_mm")
        if len(targets) not in (1, count):
            raise ValueError(f"target_mm must be (3,) or ({count}, 3), got {np.shape(target_mm)}")
        targets = np.broadcast_to(targets, (count, 3))
        target_points = wp.array(targets.astype(np.float32), dtype=wp.vec3, device=self.graph.device)
        device = self.graph.device
        target_vessel = wp.empty(count, dtype=wp.int32, device=device)
        target_arc = wp.empty(count, dtype=wp.float32, device=device)
        self.graph.project(target_points, patients, scales, target_vessel, target_arc)
        vessel = wp.empty(count, dtype=wp.int32, device=device)
        arc = wp.empty(count, dtype=wp.float32, device=device)
        length = wp.empty(count, dtype=wp.float32, device=device)
        self.graph.path_length_to_target(points, patients, scales, target_vessel, target_arc, vessel, arc, length)
        return length.numpy().astype(np.float64)
