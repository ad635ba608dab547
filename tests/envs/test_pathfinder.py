"""Tests for envs/anatomy/pathfinder.py and kernels/centerline.py: snapping and centerline path lengths.

The reference is an independent brute force: snap by looping over every segment, then a
Dijkstra search (scipy.sparse.csgraph) over the graph of all centerline points plus the two
snapped query points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from envs.anatomy.pathfinder import Pathfinder, PathfinderBatch, pack_centerlines
from envs.anatomy.vasculature import Vasculature, Vessel

PATIENT_FILES = sorted((Path(__file__).resolve().parents[2] / "envs" / "anatomy" / "data").glob("P*.json"))


# --------------------------------------------------------------------------- a real-ish test tree
def _curve(start, end, bulge=(0.0, 0.0, 0.0), r_start=3.0, r_end=None, spacing_mm=2.0):
    """A quadratic Bezier centerline from `start` to `end`, resampled every ~spacing_mm."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    control = 0.5 * (start + end) + np.asarray(bulge, float)
    u = np.linspace(0.0, 1.0, 400)[:, None]
    dense = (1 - u) ** 2 * start + 2 * (1 - u) * u * control + u**2 * end
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    count = max(2, int(np.ceil(arc[-1] / spacing_mm)) + 1)
    at = np.linspace(0.0, arc[-1], count)
    points = np.stack([np.interp(at, arc, dense[:, k]) for k in range(3)], axis=1)
    return points, np.linspace(r_start, r_start if r_end is None else r_end, count)


def make_tree(lcia_parent: str = "abdominal_aorta") -> Vasculature:
    """All 21 canonical vessels, femoral to ICA, with published-size radii (envs/anatomy/generator.py), 2 mm apart.

    Junction cases covered: children starting on a parent's last point (iliacs, ICA), on an
    interior point (arch branches), on its first point (LCIA on the abdominal aorta), and off
    the parent's points by a sub-millimetre gap (LSA, ECA).
    """
    v: dict[str, Vessel] = {}

    def add(name, parent, curve):
        v[name] = Vessel(name, curve[0], curve[1], parent)

    def end(name):
        return v[name].points_mm[-1]

    add("right_common_femoral", None, _curve((-75, -25, -200), (-65, -15, -150), (3, 0, 0), 3.6, 3.7))
    add(
        "right_external_iliac",
        "right_common_femoral",
        _curve(end("right_common_femoral"), (-45, 0, -60), (-8, -5, 0), 3.75, 3.9),
    )
    add(
        "right_common_iliac",
        "right_external_iliac",
        _curve(end("right_external_iliac"), (0, 5, 0), (-5, 0, 5), 4.3, 4.6),
    )
    bifurcation = end("right_common_iliac")
    add("abdominal_aorta", "right_common_iliac", _curve(bifurcation, (0, 15, 160), (0, 10, 0), 9.5, 10.0))
    add("left_common_iliac", lcia_parent, _curve(bifurcation, (45, 0, -60), (5, 0, 5), 4.5, 4.3))
    add(
        "left_external_iliac",
        "left_common_iliac",
        _curve(end("left_common_iliac"), (65, -15, -150), (8, -5, 0), 3.9, 3.75),
    )
    add(
        "left_common_femoral",
        "left_external_iliac",
        _curve(end("left_external_iliac"), (75, -25, -200), (-3, 0, 0), 3.7, 3.6),
    )
    centre, radius, toward_isthmus = np.array([-5.0, 0.0, 390.0]), 28.0, np.array([0.8, 0.6, 0.0])
    add(
        "descending_thoracic_aorta",
        "abdominal_aorta",
        _curve(end("abdominal_aorta"), centre + radius * toward_isthmus, (8, 10, 0), 11.0, 12.0),
    )
    theta = np.linspace(0.0, np.pi, 45)[:, None]
    arch = centre + radius * (np.cos(theta) * toward_isthmus + np.sin(theta) * np.array([0.0, 0.0, 1.0]))
    add("aortic_arch", "descending_thoracic_aorta", (arch, np.linspace(12.5, 14.0, len(arch))))
    add("ascending_aorta", "aortic_arch", _curve(arch[-1], arch[-1] + (2, -5, -70), (-4, -3, 0), 14.0, 15.0))

    def on_arch(fraction):
        return arch[int(round(fraction * (len(arch) - 1)))]

    bct = on_arch(0.72)
    add("brachiocephalic_trunk", "aortic_arch", _curve(bct, bct + (-15, -5, 37), (-2, 0, 0), 6.5, 6.0))
    bct_end = end("brachiocephalic_trunk")
    add("right_subclavian", "brachiocephalic_trunk", _curve(bct_end, (-75, 0, 445), (0, -5, 10), 5.0, 4.5))
    add(
        "right_common_carotid",
        "brachiocephalic_trunk",
        _curve(bct_end, bct_end + (-5, -5, 110), (-4, 3, 0), 3.4, 3.2),
    )
    rcca = end("right_common_carotid")
    add(
        "right_internal_carotid",
        "right_common_carotid",
        _curve(rcca, rcca + (0, 8, 85), (-6, 4, 0), 3.8, 2.5),
    )
    add(
        "right_external_carotid",
        "right_common_carotid",
        _curve(rcca + (0, -0.5, 0.3), rcca + (0, -18, 60), (3, 0, 0), 2.2, 2.0),
    )
    lcca = on_arch(0.55)
    add("left_common_carotid", "aortic_arch", _curve(lcca, lcca + (8, -3, 125), (5, 0, 0), 4.1, 3.3))
    lcca_end = end("left_common_carotid")
    add(
        "left_internal_carotid",
        "left_common_carotid",
        _curve(lcca_end, lcca_end + (2, 8, 85), (6, 4, 0), 3.8, 2.5),
    )
    add(
        "left_external_carotid",
        "left_common_carotid",
        _curve(lcca_end, lcca_end + (0, -18, 60), (-3, 0, 0), 2.2, 2.0),
    )
    lsa = on_arch(0.32) + np.array([0.0, 0.4, 0.5])
    add("left_subclavian", "aortic_arch", _curve(lsa, lsa + (55, 5, 35), (0, 0, 10), 5.2, 4.5))
    rsa_origin = v["right_subclavian"].points_mm[len(v["right_subclavian"].points_mm) // 3]
    add(
        "right_vertebral",
        "right_subclavian",
        _curve(rsa_origin, rsa_origin + (5, 10, 90), (3, 0, 0), 1.9, 1.7),
    )
    lsa_origin = v["left_subclavian"].points_mm[len(v["left_subclavian"].points_mm) // 3]
    add(
        "left_vertebral",
        "left_subclavian",
        _curve(lsa_origin, lsa_origin + (-5, 10, 90), (-3, 0, 0), 1.9, 1.7),
    )
    return Vasculature("toy", v, arch_type="I", branching="normal")


@pytest.fixture(scope="module")
def tree() -> Vasculature:
    return make_tree()


@pytest.fixture(scope="module")
def finder(tree) -> Pathfinder:
    return Pathfinder(tree)


# --------------------------------------------------------------------------- brute-force reference
def _reference_snap(vasculature: Vasculature, point: np.ndarray) -> tuple[str, int, float]:
    """(vessel, segment index, t) of the segment with the most negative |q - c| - r(t), vessel by vessel."""
    best = (np.inf, None, 0, 0.0)
    for name, vessel in vasculature.vessels.items():
        a, b = vessel.points_mm[:-1], vessel.points_mm[1:]
        t = np.clip(np.sum((point - a) * (b - a), axis=1) / np.sum((b - a) ** 2, axis=1), 0.0, 1.0)
        radius = vessel.radii_mm[:-1] + t * np.diff(vessel.radii_mm)
        score = np.linalg.norm(point - (a + t[:, None] * (b - a)), axis=1) - radius
        k = int(np.argmin(score))
        if score[k] < best[0]:
            best = (float(score[k]), name, k, float(t[k]))
    return best[1], best[2], best[3]


def _reference_graph(vasculature: Vasculature) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Edges (rows, cols, weights) between consecutive centerline points and across each junction."""
    names = list(vasculature.vessels)
    offsets = np.cumsum([0] + [len(vasculature.vessels[n].points_mm) for n in names])
    start_of = dict(zip(names, offsets[:-1].tolist(), strict=True))
    rows, cols, weights = [], [], []
    for name in names:
        pts = vasculature.vessels[name].points_mm
        ids = start_of[name] + np.arange(len(pts))
        rows.append(ids[:-1])
        cols.append(ids[1:])
        weights.append(np.linalg.norm(np.diff(pts, axis=0), axis=1))
        parent = vasculature.vessels[name].parent
        if parent is not None:
            parent_pts = vasculature.vessels[parent].points_mm
            k = int(np.argmin(np.linalg.norm(parent_pts - pts[0], axis=1)))
            rows.append([start_of[name]])
            cols.append([start_of[parent] + k])
            weights.append([np.linalg.norm(parent_pts[k] - pts[0])])
    return start_of, np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)


def _reference_path_length(vasculature: Vasculature, p: np.ndarray, q: np.ndarray, graph=None) -> float:
    """Dijkstra over all centerline points, junction edges and the two snapped query nodes."""
    start_of, rows, cols, weights = graph or _reference_graph(vasculature)
    nodes = int(max(rows.max(), cols.max()) + 1)
    extra_rows, extra_cols, extra_weights, snaps = [], [], [], []
    for node, point in ((nodes, p), (nodes + 1, q)):
        name, k, t = _reference_snap(vasculature, point)
        pts = vasculature.vessels[name].points_mm
        length = float(np.linalg.norm(pts[k + 1] - pts[k]))
        extra_rows += [node, node]
        extra_cols += [start_of[name] + k, start_of[name] + k + 1]
        extra_weights += [t * length, (1 - t) * length]
        snaps.append((name, k, t, length))
    if snaps[0][:2] == snaps[1][:2]:
        extra_rows.append(nodes)
        extra_cols.append(nodes + 1)
        extra_weights.append(abs(snaps[0][2] - snaps[1][2]) * snaps[0][3])
    r = np.concatenate([rows, extra_rows])
    c = np.concatenate([cols, extra_cols])
    w = np.maximum(np.concatenate([weights, extra_weights]), 1e-12)  # csgraph drops explicit zeros
    graph = coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(nodes + 2,) * 2
    )
    return float(dijkstra(graph.tocsr(), indices=nodes)[nodes + 1])


def _assert_brute_force_path_lengths(finder, tree, p, q, label: str) -> None:
    """The finder's path lengths between points p[i] and q[i] equal the brute-force graph's, to 1e-6 mm."""
    measured = finder.path_length(p, q)
    graph = _reference_graph(tree)
    expected = np.array([_reference_path_length(tree, a, b, graph) for a, b in zip(p, q, strict=True)])
    worst = int(np.argmax(np.abs(measured - expected)))
    assert np.allclose(measured, expected, atol=1e-6), (
        f"{label}: pair {worst} path length {measured[worst]:.6f} mm, brute force {expected[worst]:.6f} mm"
    )


def _lumen_points(finder: Pathfinder, vessel: str, count: int, rng, depth: float = 0.5) -> np.ndarray:
    """Random points in the owned part of `vessel`, offset from the axis by up to `depth` radii."""
    intervals = finder.owned_arc_intervals(vessel)
    lo, hi = intervals[np.argmax(intervals[:, 1] - intervals[:, 0])]
    margin = min(3.0, 0.2 * (hi - lo))
    arcs = rng.uniform(lo + margin, hi - margin, count)
    points, radii = finder.point_at(vessel, arcs)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return points + direction * (radii * rng.uniform(0.0, depth, count))[:, None]


# --------------------------------------------------------------------------- path length vs brute force
def _pair_cases(tree: Vasculature) -> dict[str, list[tuple[str, str]]]:
    parent_child = [(v.parent, n) for n, v in tree.vessels.items() if v.parent is not None]
    siblings = []
    for name in tree.vessels:
        kids = tree.children(name)
        siblings += [(a, b) for i, a in enumerate(kids) for b in kids[i + 1 :]]
    return {
        "same vessel": [(n, n) for n in tree.vessels],
        "parent-child": parent_child,
        "sibling": siblings,
        "far apart": [
            ("right_common_femoral", "left_internal_carotid"),
            ("left_common_femoral", "right_vertebral"),
            ("right_external_carotid", "left_external_carotid"),
            ("ascending_aorta", "left_vertebral"),
            ("right_internal_carotid", "left_common_iliac"),
        ],
    }


@pytest.mark.parametrize("case", ["same vessel", "parent-child", "sibling", "far apart"])
def test_path_length_matches_dijkstra(tree, finder, case):
    rng = np.random.default_rng(["same vessel", "parent-child", "sibling", "far apart"].index(case))
    pairs = _pair_cases(tree)[case]
    assert len(pairs) >= 3, f"test tree has only {len(pairs)} {case} pairs"
    p = np.concatenate([_lumen_points(finder, a, 2, rng) for a, _ in pairs])
    q = np.concatenate([_lumen_points(finder, b, 2, rng) for _, b in pairs])
    _assert_brute_force_path_lengths(finder, tree, p, q, case)


def test_path_length_is_symmetric_and_obeys_the_triangle_inequality(tree, finder):
    rng = np.random.default_rng(7)
    names = tree.vessel_names
    a, b, c = (
        np.concatenate([_lumen_points(finder, names[i], 1, rng) for i in rng.integers(0, 21, 60)])
        for _ in range(3)
    )
    ab, ba = finder.path_length(a, b), finder.path_length(b, a)
    assert np.allclose(ab, ba, atol=1e-9), f"L(a,b) - L(b,a) up to {np.abs(ab - ba).max():.3g} mm, expected 0"
    slack = finder.path_length(a, b) + finder.path_length(b, c) - finder.path_length(a, c)
    assert slack.min() >= -1e-9, f"triangle inequality broken by {-slack.min():.3g} mm"
    assert np.all(finder.path_length(a, a) < 1e-9), "L(a, a) should be 0"


def test_a_point_on_the_path_splits_its_length_exactly(tree, finder):
    rng = np.random.default_rng(3)
    start = _lumen_points(finder, "left_common_femoral", 1, rng)[0]
    end = _lumen_points(finder, "right_internal_carotid", 1, rng)[0]
    path = finder.path_points(start, end)
    total = finder.path_length(start, end)[0]
    for middle in path[[len(path) // 5, len(path) // 2, 4 * len(path) // 5]]:
        split = finder.path_length(start, middle)[0] + finder.path_length(middle, end)[0]
        assert split == pytest.approx(total, abs=1e-6), (
            f"L(a,m) + L(m,b) = {split:.6f} mm, L(a,b) = {total:.6f} mm"
        )


# --------------------------------------------------------------------------- polylines and routes
def test_path_points_is_the_polyline_of_the_path_length(tree, finder):
    rng = np.random.default_rng(11)
    for a, b in [
        ("right_common_iliac", "left_common_carotid"),
        ("left_vertebral", "right_vertebral"),
        ("abdominal_aorta", "abdominal_aorta"),
    ]:
        p, q = _lumen_points(finder, a, 1, rng)[0], _lumen_points(finder, b, 1, rng)[0]
        path = finder.path_points(p, q)
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        expected = finder.path_length(p, q)[0]
        assert length == pytest.approx(expected, abs=1e-6), (
            f"{a}->{b}: polyline {length:.6f} mm, path {expected:.6f} mm"
        )
        (va, sa), (vb, sb) = finder.project(p), finder.project(q)
        start, _ = finder.point_at(va, sa)
        stop, _ = finder.point_at(vb, sb)
        assert np.allclose(path[0], start[0]) and np.allclose(path[-1], stop[0]), (
            f"{a}->{b}: path runs {path[0]} -> {path[-1]}, expected the snaps {start[0]} -> {stop[0]}"
        )


def test_route_from_access_follows_route_points(tree, finder):
    for name, vessel in tree.vessels.items():
        route = finder.route_from_access(name, vessel.length_mm)
        expected = tree.route_points(tree.root, name)
        assert route.shape == expected.shape and np.allclose(route, expected, atol=1e-9), (
            f"{name}: route {route.shape} differs from Vasculature.route_points {expected.shape}"
        )
        length = float(np.linalg.norm(np.diff(expected, axis=0), axis=1).sum())
        measured = finder.distance_from_access_mm(name, vessel.length_mm)[0]
        assert measured == pytest.approx(length, abs=1e-9), (
            f"{name}: {measured:.6f} mm from access, expected {length:.6f}"
        )


def test_back_along_route_lands_that_far_before_on_the_route(tree, finder):
    """Walking back d mm from a point lands on its route from the access, d mm of path before it."""
    rng = np.random.default_rng(8)
    for name in ("right_internal_carotid", "left_common_carotid", "descending_thoracic_aorta"):
        length = tree.vessels[name].length_mm
        for arc in rng.uniform(0.0, length, 3):
            for distance in (0.0, 5.0, 0.7 * length, length + 30.0, 1e5):
                index, back_arc = finder.back_along_route(name, arc, distance)
                along = finder.path_length_between(index, back_arc, name, arc)[0]
                reachable = finder.distance_from_access_mm(name, arc)[0]
                expected = min(distance, reachable)
                gaps = sum(np.linalg.norm(finder.junction_gap_mm[v]) for v in range(finder.num_vessels))
                assert expected - gaps - 1e-9 <= along <= expected + 1e-9, (name, arc, distance, along, expected)
                if distance < reachable - gaps:
                    assert along == pytest.approx(distance, abs=max(gaps, 1e-9)), (name, arc, distance, along)
                ancestry = [finder.index_of(v) for v in tree.ancestry(name)]
                assert index in ancestry, f"{name}: landed in {finder.vessel_names[index]}, off the route"
    with pytest.raises(ValueError, match="distance_mm = -1.0 is invalid"):
        finder.back_along_route("aortic_arch", 1.0, -1.0)


# --------------------------------------------------------------------------- snapping
def test_centerline_points_snap_to_themselves(tree, finder):
    rng = np.random.default_rng(2)
    for name in tree.vessel_names:
        lo, hi = finder.owned_arc_intervals(name)[0]
        arcs = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), 20)
        points, _ = finder.point_at(name, arcs)
        vessel, arc = finder.project(points)
        assert np.all(vessel == finder.index_of(name)), f"{name}: snapped to {set(vessel.tolist())}"
        assert np.allclose(arc, arcs, atol=1e-9), f"{name}: arc error {np.abs(arc - arcs).max():.3g} mm"


def test_snap_prefers_the_deepest_lumen_over_the_nearest_axis():
    """A point 3 mm from a branch axis but deep in the parent lumen belongs to the parent, and vice versa."""
    z = np.linspace(0.0, 100.0, 51)
    parent = Vessel("abdominal_aorta", np.stack([0 * z, 0 * z, z], axis=1), np.full(51, 10.0))
    x = np.linspace(0.0, 40.0, 21)
    branch = Vessel(
        "left_common_iliac", np.stack([x, 0 * x, 0 * x + 50.0], axis=1), np.full(21, 2.0), "abdominal_aorta"
    )
    finder = Pathfinder(Vasculature("t", {parent.name: parent, branch.name: branch}))
    inside_parent = np.array([7.0, 0.0, 47.0])  # parent axis 7 mm (score -3), branch axis 3 mm (score +1)
    inside_branch = np.array([12.0, 0.0, 50.5])  # 2 mm outside the parent wall, 0.5 mm off the branch axis
    vessel, _ = finder.project(np.stack([inside_parent, inside_branch]))
    assert finder.vessel_names[vessel[0]] == "abdominal_aorta", f"got {finder.vessel_names[vessel[0]]}"
    assert finder.vessel_names[vessel[1]] == "left_common_iliac", f"got {finder.vessel_names[vessel[1]]}"
    axis_parent = np.hypot(inside_parent[0], inside_parent[1])
    axis_branch = np.hypot(inside_parent[1], inside_parent[2] - 50.0)
    assert axis_branch < axis_parent, "the case must be one where nearest-axis snapping would pick the branch"


def test_owned_intervals_start_where_the_snap_changes_vessel(tree, finder):
    for name in ("left_common_carotid", "brachiocephalic_trunk", "left_subclavian", "left_common_iliac"):
        index = finder.index_of(name)
        (lo, hi), *rest = finder.owned_arc_intervals(name)
        assert lo > 0.5, f"{name}: owned from {lo:.3f} mm, expected its origin to lie in the parent's lumen"
        points, _ = finder.point_at(name, np.array([lo - 0.01, lo + 0.01]))
        vessel, _ = finder.project(points)
        assert vessel[0] != index and vessel[1] == index, (
            f"{name}: snaps to {finder.vessel_names[vessel[0]]} / {finder.vessel_names[vessel[1]]} "
            f"around {lo:.3f} mm"
        )


def test_arcs_are_clamped_and_bad_inputs_named(tree, finder):
    length = finder.length_mm[finder.index_of("right_common_carotid")]
    beyond = finder.path_length_between("right_common_carotid", length + 50.0, "right_common_carotid", 0.0)
    assert beyond[0] == pytest.approx(length), f"clamped arc gives {beyond[0]:.3f} mm, expected {length:.3f}"
    with pytest.raises(ValueError, match="no vessel 'left_vertebra'"):
        finder.point_at("left_vertebra", 1.0)
    with pytest.raises(ValueError, match="out of range"):
        finder.path_length_between(99, 0.0, 0, 0.0)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        finder.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="not finite"):
        finder.path_length(np.array([[0.0, np.nan, 0.0]]), np.zeros(3))
    with pytest.raises(ValueError, match="target_mm"):
        finder.path_length(np.zeros((3, 3)), np.zeros((2, 3)))


# --------------------------------------------------------------------------- batched Warp kernel
@pytest.mark.parametrize("lanes", [1, 7])
def test_batched_kernel_matches_numpy_across_patients_and_scales(tree, finder, lanes):
    """One thread per query, and 7 threads sharing each query's scan (the CUDA layout; 7 divides nothing)."""
    other = make_tree(lcia_parent="right_common_iliac").scaled(1.1, 0.9)
    patients = [tree, other]
    batch = PathfinderBatch(patients, device="cpu", lanes=lanes)
    assert batch.graph.lanes == lanes
    rng = np.random.default_rng(4)
    scales = [(1.0, 1.0), (0.7, 1.3), (1.25, 0.8)]
    queries = []  # (patient, scale, point, target) with points in the scaled frame
    for patient_index, vasculature in enumerate(patients):
        base = Pathfinder.for_vasculature(vasculature)
        for scale in scales:
            names = rng.choice(vasculature.vessel_names, 40)
            points = np.concatenate([_lumen_points(base, n, 1, rng, depth=0.3) for n in names])
            targets = points[rng.permutation(len(points))]
            factor = np.array([scale[0], scale[0], scale[1]])
            queries.append((patient_index, scale, points * factor, targets * factor))
    points = np.concatenate([q[2] for q in queries])
    targets = np.concatenate([q[3] for q in queries])
    patient = np.concatenate([np.full(len(q[2]), q[0]) for q in queries])
    scale = np.concatenate([np.tile(q[1], (len(q[2]), 1)) for q in queries])
    measured = batch.path_length(points, patient, targets, scale=scale)
    vessel, arc = batch.project(points, patient, scale=scale)
    expected, expected_name, expected_arc = [], [], []
    for patient_index, (w, h), p, t in queries:
        reference = Pathfinder(patients[patient_index].scaled(w, h))
        expected.append(reference.path_length(p, t))
        index, position = reference.project(p)
        expected_name += [reference.vessel_names[i] for i in index]
        expected_arc.append(position)
    expected, expected_arc = np.concatenate(expected), np.concatenate(expected_arc)
    names = [batch.vessel_name(int(g))[1] for g in vessel]
    agree = np.mean([a == b for a, b in zip(names, expected_name, strict=True)])
    assert agree == 1.0, f"kernel snapped {100 * (1 - agree):.2f}% of points to another vessel than numpy"
    assert np.abs(arc - expected_arc).max() < 5e-3, (
        f"arc error {np.abs(arc - expected_arc).max():.2e} mm (float32)"
    )
    error = np.abs(measured - expected)
    assert error.max() < 1e-2, (
        f"path length error up to {error.max():.2e} mm (float32 kernel vs float64 numpy)"
    )
    assert expected.max() > 500.0, f"queries should include long paths, longest {expected.max():.0f} mm"


def test_batch_validates_its_inputs(tree):
    batch = PathfinderBatch([tree], device="cpu")
    assert batch.graph.lanes == 1, "on CPU one thread per query is the default"
    with pytest.raises(ValueError, match="lanes must be a positive int"):
        PathfinderBatch([tree], device="cpu", lanes=0)
    assert batch.vessel_name(batch.vessel_index(0, "aortic_arch")) == (0, "aortic_arch")
    with pytest.raises(ValueError, match="patient index 1 is out of range"):
        batch.project(np.zeros((2, 3)), 1)
    with pytest.raises(ValueError, match="scale"):
        batch.project(np.zeros((2, 3)), 0, scale=(0.0, 1.0))
    with pytest.raises(ValueError, match="no vessel 'aorta'"):
        batch.vessel_index(0, "aorta")
    with pytest.raises(ValueError, match="at least one vasculature"):
        pack_centerlines([])


def test_packing_offsets_are_consistent(tree):
    other = make_tree().scaled(0.8, 1.2)
    packed = pack_centerlines([tree, other])
    segments = sum(len(v.points_mm) - 1 for v in tree.vessels.values())
    assert packed.patient_segment_offset.tolist() == [0, segments, 2 * segments], (
        packed.patient_segment_offset
    )
    assert packed.patient_vessel_offset.tolist() == [0, 21, 42], packed.patient_vessel_offset
    parents = packed.vessel_parent[21:]
    assert np.all((parents == -1) | ((parents >= 21) & (parents < 42))), (
        "second patient's parents must stay in it"
    )
    first = packed.vessel_first_segment
    starts = np.flatnonzero(np.diff(packed.seg_vessel, prepend=-1))
    assert np.array_equal(first, starts), (
        f"vessel_first_segment {first[:5]}..., segments change vessel at {starts[:5]}..."
    )


# --------------------------------------------------------------------------- the shipped patients
@pytest.mark.parametrize("path", PATIENT_FILES, ids=[p.stem for p in PATIENT_FILES])
def test_shipped_patient_path_lengths_match_dijkstra(path):
    patient = Vasculature.load_json(path)
    finder = Pathfinder(patient)
    rng = np.random.default_rng(0)
    names = rng.choice(patient.vessel_names, 16)
    p = np.concatenate([_lumen_points(finder, n, 1, rng) for n in names])
    q = p[rng.permutation(len(p))]
    _assert_brute_force_path_lengths(finder, patient, p, q, path.name)
