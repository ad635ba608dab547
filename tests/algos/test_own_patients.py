"""The README's "Your own patients" workflow: an imported Slicer export and a task given by its vessels,
trained, evaluated and refused where they do not match."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from algos.checkpoint import load_checkpoint
from algos.study.report import run_evaluation
from algos.training import compose_config, env_config_from_config, train
from envs.anatomy.loaders import load_vasculature
from envs.anatomy.mesh import lumen_surface_mesh
from envs.anatomy.patients import load_patient_spec, patient_label, patient_path
from envs.anatomy.sdf import signed_distance
from envs.config import EnvConfig
from envs.thrombonav_env import ThromboNavEnv

EXPORT = Path(__file__).resolve().parents[1] / "envs" / "data" / "slicer_export"
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "import_patient.py"
#: Slicer's curve radius is the maximum inscribed sphere, narrower than the segmented lumen.
INSCRIBED_FRACTION = 0.7
#: A task on vessels the five shipped tasks never use: subclavian -> vertebral.
LVA = "{name: LVA, start: left_subclavian, target: left_vertebral}"


def _quietly(function, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the fixture's vertebral loop is named in a warning
        return function(*args, **kwargs)


def _import_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("import_patient", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> tuple[Path, Path, object]:
    """The issue's case: unnamed curves whose radii are narrower than the lumen, plus the lumen surface
    (the marching-cubes lumen at the full radii). Returns (curve folder, mesh, full-radius tree)."""
    folder = tmp_path_factory.mktemp("export")
    full = _quietly(load_vasculature, EXPORT, names=EXPORT / "labels.yaml")
    lumen = folder / "lumen.stl"
    lumen_surface_mesh(full, voxel_mm=0.8).export(lumen)
    narrow = folder / "curves"
    narrow.mkdir()
    for curve in EXPORT.glob("*.mrk.json"):
        document = json.loads(curve.read_text())
        for markup in document["markups"]:
            for measurement in markup["measurements"]:
                values = measurement["controlPointValues"]
                measurement["controlPointValues"] = [v * INSCRIBED_FRACTION for v in values]
        (narrow / curve.name).write_text(json.dumps(document))
    return narrow, lumen, full


@pytest.fixture(scope="module")
def patient_file(export, tmp_path_factory) -> Path:
    """`scripts/import_patient.py CURVES --names labels.yaml --mesh lumen.stl --out imported.json`."""
    curves, lumen, _ = export
    out = tmp_path_factory.mktemp("own_patient") / "imported.json"
    argv = [str(curves), "--names", str(EXPORT / "labels.yaml"), "--mesh", str(lumen), "--out", str(out)]
    assert _quietly(_import_script().main, argv) == 0
    return out


def test_patients_are_shipped_ids_files_or_folders_mixed(patient_file):
    by_file = EnvConfig(patients=("P02", str(patient_file)))
    by_folder = EnvConfig(patients=("P02", str(patient_file.parent)))
    assert by_file.patients == by_folder.patients == ("P02", str(patient_file.resolve()))
    config = by_folder
    with pytest.raises(ValueError, match="repeat"):
        EnvConfig(patients=(str(patient_file), str(patient_file.parent)))
    assert patient_label(config.patients[1]) == "imported"
    assert load_patient_spec(config.patients[1]).has("left_vertebral", "Centerline curve (3)")
    with pytest.raises(ValueError, match=r"unknown patient 'nowhere\.json': not a shipped id"):
        EnvConfig(patients=("nowhere.json",))
    with pytest.raises(ValueError, match="must hold exactly one patient .json file"):
        patient_path(str(EXPORT))  # a folder of curves, not of an imported patient


def test_a_custom_task_on_an_imported_patient_trains_evaluates_and_is_checked_by_name(patient_file, tmp_path):
    run_dir = tmp_path / "run"
    overrides = ["algo=sac", "experiment=smoke", f"run_dir={run_dir}", f"env.patients=[{patient_file}]"]
    overrides += [f"task=[{LVA}]", "env.options.max_start_target_path_mm=null", "env.options.start_within_path_mm=40"]
    overrides += ["training.total_steps=40", "training.steps_per_collect=10", "training.eval_episodes=2"]
    overrides += ["logger.tensorboard=false", "logger.console=false"]
    cfg = compose_config(overrides)
    env_config = env_config_from_config(cfg)
    assert env_config.task_names == ("LVA",) and [t.start_vessel for t in env_config.task_list] == ["left_subclavian"]
    env = ThromboNavEnv(batch_size=[2], config=env_config, seed=0)
    assert env.observation_spec["task_index"].space.n == 1  # one task: one embedding row
    train(cfg)

    payload = load_checkpoint(run_dir / "checkpoints" / "best.pt")
    assert payload["env_config"]["tasks"][0]["name"] == "LVA"
    assert list(payload["env_config"]["patients"]) == [str(patient_file.resolve())]
    result = run_evaluation(
        tmp_path / "eval", [str(run_dir / "checkpoints" / "best.pt"), "random"], episodes=2, num_envs=2
    )
    table = (tmp_path / "eval" / "table.md").read_text()
    assert "| LVA |" in table and "Patients: imported. Tasks: LVA." in table, table
    assert {r["patient"] for r in result["records"]["sac"]} == {"imported"}
    with pytest.raises(ValueError, match=r"task\(s\) \['A3L'\] are not in task_space \['LVA'\]"):
        run_evaluation(tmp_path / "eval2", [str(run_dir / "checkpoints" / "best.pt")], episodes=2, tasks=["A3L"])


def test_the_imported_walls_are_the_mesh_and_a_mesh_in_another_frame_is_refused(export, patient_file, tmp_path, capsys):
    patient = load_patient_spec(str(patient_file))
    assert patient.wall_mesh == patient_file.with_name("imported.lumen.stl").resolve() and patient.wall_mesh.is_file()

    # the walls are the mesh's: 90% of the full radius out from a carotid's axis is inside the lumen,
    # though 1.3 curve radii away from it
    vessel = patient.vessels["left_common_carotid"]
    k = len(vessel.points_mm) // 2
    axis = vessel.points_mm[k + 1] - vessel.points_mm[k - 1]
    side = np.cross(axis, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    radius = vessel.radii_mm[k] / INSCRIBED_FRACTION
    points = vessel.points_mm[k] + np.outer([0.9, 1.15], side * radius)
    inside, outside = signed_distance(patient, points)
    assert inside < -0.05 and outside > 0.05, (inside, outside, radius)

    # a mesh in another frame is refused, naming a vessel, and nothing is written
    curves, _, full = export
    moved = tmp_path / "moved.stl"
    shifted = lumen_surface_mesh(full, voxel_mm=0.8)
    shifted.apply_translation([0.0, 0.0, 50.0])
    shifted.export(moved)
    bad_out = tmp_path / "bad" / "p2.json"
    argv = [str(curves), "--names", str(EXPORT / "labels.yaml"), "--mesh", str(moved), "--out", str(bad_out)]
    capsys.readouterr()
    assert _quietly(_import_script().main, argv) == 1
    error = capsys.readouterr().err
    assert "moved.stl" in error and "vessel 'right_common_femoral'" in error and " mm" in error, error
    assert not bad_out.exists() and not bad_out.with_name("p2.lumen.stl").exists()
