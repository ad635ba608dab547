"""Clip to the mesh (issue 31): centerlines that run past a trimmed, capped lumen mesh.

The fixture is made from `tests/envs/data/carotid_open.{json,ply}` (the carotid bifurcation of
shipped patient P01, `scripts/make_mesh_fixture.py`): the mesh stays as it is, trimmed at the
outlets where its centerlines ended and capped on load, and each distal centerline is extended
5-10 mm straight on past its outlet; an unnamed side branch leaves the common carotid and lies
mostly outside. That is the pattern of a clinical export whose curves come from a fuller
segmentation than its collision mesh.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from envs.anatomy.loaders import load_vasculature
from envs.anatomy.mesh_clip import clip_to_mesh, default_margin_mm
from envs.anatomy.mesh_walls import (
    ENCLOSURE_STEP_MM,
    ENCLOSURE_TOLERANCE_MM,
    check_encloses,
    closed_lumen_mesh,
    load_lumen_mesh,
    mesh_signed_distance,
)
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel
from envs.tasks.tasks import Task

DATA = Path(__file__).resolve().parent / "data"
#: How far each distal end is extended past its outlet, mm (the issue's 5-10 mm).
EXTENSIONS_MM = {"right_internal_carotid": 6.0, "right_external_carotid": 9.0}
SIDE_BRANCH = "Centerline curve (7)"
#: The cut lies where the centerline is last at least the margin inside: within one sample step,
#: plus the facet error of the capped marching-cubes outlet, of the margin past the old end.
CUT_TOLERANCE_MM = ENCLOSURE_STEP_MM + 0.75


def _extended(vessel: Vessel, extra_mm: float) -> Vessel:
    tangent = vessel.points_mm[-1] - vessel.points_mm[-3]
    tangent /= np.linalg.norm(tangent)
    steps = np.arange(1, int(extra_mm) + 1, dtype=np.float64)[:, None] * (extra_mm / int(extra_mm))
    points = np.concatenate([vessel.points_mm, vessel.points_mm[-1] + steps * tangent])
    radii = np.concatenate([vessel.radii_mm, np.full(len(steps), vessel.radii_mm[-1])])
    return Vessel(vessel.name, points, radii, vessel.parent)


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> Path:
    """Patient JSON of the pattern above, beside nothing but a reference to the shipped mesh."""
    base = Vasculature.load_json(DATA / "carotid_open.json")
    vessels = {n: _extended(v, EXTENSIONS_MM[n]) if n in EXTENSIONS_MM else v for n, v in base.vessels.items()}
    trunk = base.vessels["right_common_carotid"]
    start = trunk.points_mm[20]
    tangent = trunk.points_mm[21] - trunk.points_mm[19]
    across = np.cross(tangent, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    points = start + np.linspace(0.0, 16.0, 17)[:, None] * across
    vessels[SIDE_BRANCH] = Vessel(SIDE_BRANCH, points, np.full(17, 1.0), "right_common_carotid")
    patient = Vasculature("clip_fixture", vessels, source="<clip fixture>", wall_mesh=(DATA / "carotid_open.ply"))
    path = tmp_path_factory.mktemp("clip") / "clip_fixture.json"
    patient.save_json(path)
    return path


def test_without_the_flag_the_import_fails_with_todays_message(export):
    patient = load_vasculature(export)
    with pytest.raises(VasculatureError, match="runs on past an outlet of the mesh: trim the centerline or extend"):
        load_lumen_mesh(patient)


def test_clip_cuts_what_was_extended_and_drops_the_side_branch(export, capsys):
    original = Vasculature.load_json(DATA / "carotid_open.json")
    clipped = load_vasculature(export, clip_to_mesh=True)
    report = capsys.readouterr().out
    margin = default_margin_mm()
    assert abs(margin - (0.5 * 0.100 * 25.4 + ENCLOSURE_TOLERANCE_MM)) < 1e-9  # catheter radius + tolerance
    changes = {c["vessel"]: c for c in clipped.metadata["clip_to_mesh"]["changes"]}
    assert set(changes) == {*EXTENSIONS_MM, SIDE_BRANCH}, changes
    assert changes[SIDE_BRANCH]["action"] == "dropped" and SIDE_BRANCH not in clipped.vessels
    assert changes[SIDE_BRANCH]["outside_fraction"] > 0.7
    lumen = closed_lumen_mesh(clipped.wall_mesh, clipped.name)
    for name, extra in EXTENSIONS_MM.items():
        change = changes[name]
        assert change["action"] == "clipped"
        # The old end sat at its outlet: removed = extension + about the margin.
        assert abs(change["removed_mm"] - (extra + margin)) <= CUT_TOLERANCE_MM, (name, change, margin)
        kept = clipped.vessels[name]
        assert abs(kept.length_mm - original.vessels[name].length_mm + margin) <= CUT_TOLERANCE_MM
        end_depth = mesh_signed_distance(lumen, kept.points_mm[-1:])[0]
        assert end_depth <= -margin + 1e-3, f"{name} ends {end_depth:.2f} mm from the wall"
        assert f"{name}: clipped {change['removed_mm']:.1f} mm" in report
    assert f"{SIDE_BRANCH}: dropped" in report
    assert clipped.vessels["right_common_carotid"] is not None
    check_encloses(clipped, lumen)  # the clipped patient passes today's check
    # Recorded in the patient file, so that the result can be reviewed.
    written = export.with_name("clipped.json")
    clipped.save_json(written)
    assert Vasculature.load_json(written).metadata["clip_to_mesh"]["changes"] == clipped.metadata["clip_to_mesh"][
        "changes"
    ]


def test_a_named_vessel_leaving_the_mesh_in_its_middle_is_refused(export):
    patient = load_vasculature(export)
    trunk = patient.vessels["right_common_carotid"]
    bent = trunk.points_mm.copy()
    bent[15:18] += np.array([12.0, 0.0, 0.0])  # a kink out of the wall and back
    vessels = dict(patient.vessels, right_common_carotid=dataclasses.replace(trunk, points_mm=bent))
    moved = dataclasses.replace(patient, vessels=vessels)
    with pytest.raises(VasculatureError, match=r"vessel 'right_common_carotid' leaves the mesh .* at arc \d"):
        clip_to_mesh(moved, closed_lumen_mesh(patient.wall_mesh, patient.name))


def test_a_task_whose_window_no_longer_fits_is_refused_by_name(export):
    patient = load_vasculature(export)
    lumen = closed_lumen_mesh(patient.wall_mesh, patient.name)
    tip = Task("TIP", 9, "right_common_carotid", "right_external_carotid", target_window=(0.97, 1.0))
    with pytest.raises(VasculatureError, match="task TIP no longer fits: 'right_external_carotid' was clipped"):
        clip_to_mesh(patient, lumen, tasks=[tip])
    clip_to_mesh(patient, lumen, tasks=[dataclasses.replace(tip, name="WIDE", target_window=(0.0, 1.0))])


#: A task inside the fixture's sub-tree: common carotid -> internal carotid (the clipped vessel).
RICA = "{name: RICA, start: right_common_carotid, target: right_internal_carotid}"


def test_a_smoke_sac_trains_and_is_evaluated_in_the_clipped_patient(export, tmp_path):
    """The clipped patient is usable as it is written: a smoke SAC trains in it, between its mesh
    walls, on a task whose target vessel was clipped, and is evaluated there."""
    from algos.study.report import run_evaluation
    from algos.training import compose_config, train

    clipped = tmp_path / "clipped.json"
    load_vasculature(export, clip_to_mesh=True).save_json(clipped)
    run_dir = tmp_path / "run"
    overrides = ["algo=sac", "experiment=smoke", f"run_dir={run_dir}", f"env.patients=[{clipped}]"]
    overrides += [f"task=[{RICA}]", "env.options.max_start_target_path_mm=null", "env.options.start_within_path_mm=30"]
    overrides += ["training.total_steps=40", "training.steps_per_collect=10", "training.eval_episodes=2"]
    overrides += ["logger.tensorboard=false", "logger.console=false"]
    result = train(compose_config(overrides))
    assert result["counters"]["env_steps"] == 40, result["counters"]
    report = run_evaluation(tmp_path / "eval", [str(run_dir / "checkpoints" / "best.pt")], episodes=2, num_envs=2)
    records = report["records"]["sac"]
    assert len(records) == 2 and {r["task"] for r in records} == {"RICA"}, records
    assert all(np.isfinite(r["episode_path_ratio"]) and r["episode_fault"] == 0 for r in records), records
