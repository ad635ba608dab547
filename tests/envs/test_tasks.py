"""Tests for envs/tasks/tasks.py: the five tasks, their binding check, seeded sampling and success test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import kstest

from envs.anatomy.loaders import Curve, vasculature_from_curves
from envs.anatomy.pathfinder import Pathfinder
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel
from envs.tasks import (
    TASK_NAMES,
    TASKS,
    TOP_OF_DESCENDING_AORTA,
    Task,
    get_task,
    resolve_tasks,
    target_reached,
    task_spec,
)
from tests.envs.test_pathfinder import make_tree

PATIENT_DIR = Path(__file__).resolve().parents[2] / "envs" / "anatomy" / "data"
PATIENT_FILES = sorted(PATIENT_DIR.glob("P*.json"))


@pytest.fixture(scope="module")
def tree() -> Vasculature:
    return make_tree()


def _straight(name, parent, start, direction, length_mm, radius_mm, spacing_mm=1.0):
    count = int(round(length_mm / spacing_mm)) + 1
    s = np.linspace(0.0, length_mm, count)[:, None]
    points = np.asarray(start, float) + s * np.asarray(direction, float) / np.linalg.norm(direction)
    return Vessel(name, points, np.full(count, radius_mm), parent)


# --------------------------------------------------------------------------- registry
def test_registry_lists_the_papers_five_tasks_in_order():
    assert TASK_NAMES == ("A1", "A2L", "A2R", "A3L", "A3R"), TASK_NAMES
    for position, name in enumerate(TASK_NAMES):
        task = get_task(name)
        assert task is TASKS[name] and task.index == position, (
            f"{name}: index {task.index}, expected {position}"
        )
    assert get_task("a2r") is TASKS["A2R"]
    expected = {
        "A1": ("right_common_iliac", "descending_thoracic_aorta"),
        "A2L": ("descending_thoracic_aorta", "left_common_carotid"),
        "A2R": ("descending_thoracic_aorta", "right_common_carotid"),
        "A3L": ("left_common_carotid", "left_internal_carotid"),
        "A3R": ("right_common_carotid", "right_internal_carotid"),
    }
    for name, vessels in expected.items():
        task = TASKS[name]
        assert (task.start_vessel, task.target_vessel) == vessels, (
            f"{name}: {task.start_vessel} -> {task.target_vessel}"
        )
    assert (
        TASKS["A1"].target_window
        == TOP_OF_DESCENDING_AORTA
        == TASKS["A2L"].start_window
        == TASKS["A2R"].start_window
    )
    assert TASKS["A1"].start_window == (0.0, 1.0) and TASKS["A3L"].target_window == (0.0, 1.0)


def test_bad_task_names_and_definitions():
    with pytest.raises(ValueError, match=r"unknown task 'A4'; valid tasks are A1, A2L, A2R, A3L, A3R"):
        get_task("A4")
    with pytest.raises(ValueError, match="start_vessel '' is not a vessel name"):
        Task("X", 5, "", "left_internal_carotid")
    with pytest.raises(ValueError, match=r"target_window \(0.6, 0.2\) must satisfy 0 <= low < high <= 1"):
        Task("X", 5, "left_common_carotid", "left_internal_carotid", target_window=(0.6, 0.2))
    with pytest.raises(ValueError, match="start and target vessel are both"):
        Task("X", 5, "left_common_carotid", "left_common_carotid")


def test_tasks_given_by_their_vessels_are_indexed_by_position_and_read_back():
    lva = {"name": "LVA", "start": "aortic_arch", "target": "left_vertebral", "target_window": [0.5, 1.0]}
    tasks = resolve_tasks(["A3L", lva])
    assert [(t.name, t.index) for t in tasks] == [("A3L", 0), ("LVA", 1)]
    assert tasks[1].target_window == (0.5, 1.0) and tasks[1].start_vessel == "aortic_arch"
    assert TASKS["A3L"].index == 3  # the shipped list keeps the paper's order
    specs = [task_spec(t) for t in tasks]
    assert specs[0] == "A3L" and specs[1]["name"] == "LVA"
    assert resolve_tasks(specs) == tasks


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"name": "X", "start": "aortic_arch"}, r"missing key\(s\) \['target'\]"),
        ({"name": "X", "start": "a", "target": "b", "goal": 1}, r"unknown key\(s\) \['goal'\]"),
        ({"name": "a2l", "start": "aortic_arch", "target": "left_vertebral"}, "is a shipped task's name"),
        (3, "give a task name"),
    ],
)
def test_bad_task_specs_are_named(spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_tasks([spec])


def test_repeated_task_names_are_refused():
    with pytest.raises(ValueError, match=r"repeat \['A1'\]"):
        resolve_tasks(["A1", "A1"])


def test_a_custom_task_on_a_vessel_the_patient_lacks_fails_when_bound(tree):
    (task,) = resolve_tasks([{"name": "X", "start": "aortic_arch", "target": "basilar"}])
    with pytest.raises(VasculatureError, match="task X needs 'basilar'"):
        task.check(tree)


# --------------------------------------------------------------------------- binding
def test_all_tasks_bind_to_a_full_tree_and_a2r_passes_the_bct(tree):
    for task in TASKS.values():
        task.check(tree)
    assert "brachiocephalic_trunk" in tree.ancestry("right_common_carotid"), tree.ancestry(
        "right_common_carotid"
    )


def test_check_names_a_missing_vessel(tree):
    vessels = {
        n: v
        for n, v in tree.vessels.items()
        if n not in ("left_common_carotid", "left_internal_carotid", "left_external_carotid")
    }
    partial = Vasculature("no_lcca", vessels, source="no_lcca.json")
    with pytest.raises(
        VasculatureError,
        match=r"no_lcca.json: task A2L needs 'left_common_carotid', which vasculature 'no_lcca' lacks",
    ):
        TASKS["A2L"].check(partial)
    TASKS["A2R"].check(partial)  # the right side is still complete


def test_check_requires_a_forward_route_through_the_start(tree):
    """Rooted at the left femoral, the right iliac hangs off the bifurcation and is not on the way up."""
    curves = [Curve(n, v.points_mm, v.radii_mm, f"test: {n}") for n, v in tree.vessels.items()]
    left_access = vasculature_from_curves(
        curves, name="left", source="left.mrk.json", root="left_common_femoral"
    )
    assert left_access.root == "left_common_femoral"
    with pytest.raises(
        VasculatureError,
        match=r"task A1 needs a forward route from the access through 'right_common_iliac'.*"
        r"left_common_femoral -> ",
    ):
        TASKS["A1"].check(left_access)
    TASKS["A2L"].check(left_access)  # reaching the arch from the left femoral is fine


def test_check_rejects_a_branch_that_lies_inside_its_parent():
    """A 6 mm LCCA stub leaving a 12 mm-radius arch never leaves the arch lumen: nothing to sample."""
    arch = _straight("aortic_arch", None, (0, 0, 0), (1, 0, 0), 80.0, 12.0)
    stub = _straight("left_common_carotid", "aortic_arch", (40, 0, 0), (0, 0, 1), 6.0, 4.0)
    ica = _straight("left_internal_carotid", "left_common_carotid", (40, 0, 6), (0, 0, 1), 80.0, 2.5)
    vasculature = Vasculature("stub", {v.name: v for v in (arch, stub, ica)}, source="stub.json")
    with pytest.raises(
        VasculatureError, match=r"task A3L: only 0.00 mm of 'left_common_carotid' in window \(0.0, 1.0\)"
    ):
        TASKS["A3L"].check(vasculature)


# --------------------------------------------------------------------------- sampling
def test_sampling_is_seeded(tree):
    for task in TASKS.values():
        a = task.sample_start(tree, np.random.default_rng(42))
        b = task.sample_start(tree, np.random.default_rng(42))
        c = task.sample_start(tree, np.random.default_rng(43))
        assert a.arc_mm == b.arc_mm and np.array_equal(a.route_mm, b.route_mm), (
            f"{task.name}: same seed differs"
        )
        assert a.arc_mm != c.arc_mm, f"{task.name}: seeds 42 and 43 gave the same start {a.arc_mm}"
        t1, t2 = task.sample_target(tree, 7), task.sample_target(tree, 7)
        assert t1.arc_mm == t2.arc_mm and np.array_equal(t1.point_mm, t2.point_mm), (
            f"{task.name}: target differs"
        )
    with pytest.raises(TypeError, match="rng must be a numpy Generator or an int seed"):
        TASKS["A1"].sample_start(tree, "seed")


@pytest.mark.parametrize("name", TASK_NAMES)
def test_samples_respect_windows_and_lie_in_their_vessel(tree, name):
    task = TASKS[name]
    finder = Pathfinder.for_vasculature(tree)
    for role, vessel, (lo, hi) in (
        ("start", task.start_vessel, task.start_window),
        ("target", task.target_vessel, task.target_window),
    ):
        length = finder.length_mm[finder.index_of(vessel)]
        arcs = task.sample_arcs(tree, role, np.random.default_rng(0), 500)
        assert arcs.min() >= lo * length - 1e-9 and arcs.max() <= hi * length + 1e-9, (
            f"{name} {role}: arcs in [{arcs.min():.2f}, {arcs.max():.2f}] mm, "
            f"window [{lo * length:.2f}, {hi * length:.2f}]"
        )
        points, _ = finder.point_at(vessel, arcs)
        snapped, _ = finder.project(points)
        outside = np.mean(snapped != finder.index_of(vessel))
        assert outside == 0.0, f"{name} {role}: {100 * outside:.1f}% of samples snap to another vessel"


def test_sampling_is_uniform_in_arc_length(tree):
    task = TASKS["A2L"]
    (lo, hi), *rest = task.sampling_intervals(tree, "target")
    assert not rest, f"LCCA should have one sampling interval, got {len(rest) + 1}"
    arcs = task.sample_arcs(tree, "target", np.random.default_rng(1), 4000)
    statistic = kstest((arcs - lo) / (hi - lo), "uniform").statistic
    assert statistic < 0.031, (
        f"KS distance to uniform {statistic:.4f} (critical 0.031 at p = 0.001, n = 4000)"
    )
    counts, _ = np.histogram(arcs, bins=10, range=(lo, hi))
    assert counts.min() > 300 and counts.max() < 500, f"bin counts {counts.tolist()}, expected ~400 each"


def test_sampling_spans_several_intervals_in_proportion():
    """A wide ICA leaving the middle of a thin CCA takes the CCA's middle: the start set has two parts."""
    cca = _straight("right_common_carotid", None, (0, 0, 0), (0, 0, 1), 100.0, 3.0)
    ica = _straight("right_internal_carotid", "right_common_carotid", (0, 0, 40), (1, 0, 0.2), 60.0, 5.0)
    vasculature = Vasculature("split", {"right_common_carotid": cca, "right_internal_carotid": ica})
    intervals = TASKS["A3R"].sampling_intervals(vasculature, "start")
    assert len(intervals) == 2, (
        f"expected two start intervals around the ICA origin, got {intervals.tolist()}"
    )
    arcs = TASKS["A3R"].sample_arcs(vasculature, "start", np.random.default_rng(5), 20000)
    in_first = np.mean(arcs <= intervals[0, 1])
    lengths = intervals[:, 1] - intervals[:, 0]
    expected = lengths[0] / lengths.sum()
    assert abs(in_first - expected) < 0.02, (
        f"{in_first:.3f} of samples in the first part, expected {expected:.3f}"
    )
    gap = (arcs > intervals[0, 1]) & (arcs < intervals[1, 0])
    assert not gap.any(), f"{gap.sum()} samples fell in the part owned by the ICA"


def test_sample_carries_point_radius_and_route_from_access(tree):
    finder = Pathfinder.for_vasculature(tree)
    rng = np.random.default_rng(9)
    for task in TASKS.values():
        for sample in (task.sample_start(tree, rng), task.sample_target(tree, rng)):
            point, radius = finder.point_at(sample.vessel, sample.arc_mm)
            assert np.allclose(sample.point_mm, point[0]) and sample.radius_mm == pytest.approx(radius[0])
            root_start = tree.vessels[tree.root].points_mm[0]
            assert np.allclose(sample.route_mm[0], root_start), (
                f"{task.name}: route starts at {sample.route_mm[0]}"
            )
            assert np.allclose(sample.route_mm[-1], sample.point_mm), (
                f"{task.name}: route ends at {sample.route_mm[-1]}"
            )
            expected = finder.distance_from_access_mm(sample.vessel, sample.arc_mm)[0]
            assert sample.route_length_mm == pytest.approx(expected, abs=1e-6), (
                f"{task.name}: route {sample.route_length_mm:.3f} mm, distance from access {expected:.3f} mm"
            )


def test_start_to_target_path_lengths_are_plausible(tree):
    """A2 from the top of the descending aorta to a carotid: tens to a few hundred mm, never zero."""
    finder = Pathfinder.for_vasculature(tree)
    rng = np.random.default_rng(3)
    for name in ("A1", "A2L", "A2R", "A3L", "A3R"):
        task = TASKS[name]
        lengths = []
        for _ in range(20):
            start, target = task.sample_start(tree, rng), task.sample_target(tree, rng)
            lengths.append(finder.path_length(start.point_mm, target.point_mm)[0])
        assert 1.0 < min(lengths) and max(lengths) < 600.0, (
            f"{name}: path lengths {min(lengths):.1f}-{max(lengths):.1f} mm"
        )


# --------------------------------------------------------------------------- target reached
def test_target_reached_is_the_cross_section_ball():
    rng = np.random.default_rng(0)
    target, radius = np.array([10.0, -4.0, 300.0]), 3.2
    direction = rng.normal(size=(200, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    inside = target + direction * (radius - 1e-6)
    outside = target + direction * (radius + 1e-6)
    assert target_reached(inside, target, radius).all(), "tips just inside the radius must count as reached"
    assert not target_reached(outside, target, radius).any(), "tips just outside the radius must not"
    tips = np.stack([target + [1.0, 0, 0], target + [3.0, 0, 0]])
    per_env = target_reached(tips, np.stack([target, target]), np.array([1.5, 2.5]))
    assert per_env.tolist() == [True, False], per_env
    with pytest.raises(ValueError, match="target_radius_mm must be a positive"):
        target_reached(tips, target, -1.0)
    with pytest.raises(ValueError, match=r"target_point_mm must have shape \(3,\) or \(2, 3\)"):
        target_reached(tips, np.zeros((3, 3)), 1.0)


# --------------------------------------------------------------------------- the shipped patients
@pytest.mark.parametrize("path", PATIENT_FILES, ids=[p.stem for p in PATIENT_FILES])
def test_shipped_patients_serve_every_task(path):
    from envs.anatomy.loaders import load_vasculature

    vasculature = load_vasculature(path)
    finder = Pathfinder.for_vasculature(vasculature)
    rng = np.random.default_rng(0)
    for task in TASKS.values():
        task.check(vasculature, finder)
        start, target = (
            task.sample_start(vasculature, rng, finder),
            task.sample_target(vasculature, rng, finder),
        )
        for sample in (start, target):
            snapped, _ = finder.project(sample.point_mm)
            assert finder.vessel_names[snapped[0]] == sample.vessel, (
                f"{path.name} {task.name}: sample leaves its vessel"
            )
        length = finder.path_length(start.point_mm, target.point_mm)[0]
        assert length > 1.0, f"{path.name} {task.name}: start-target path {length:.2f} mm"
