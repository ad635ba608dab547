"""The README's "Your own patients" workflow: an imported Slicer export and a task given by its vessels,
trained, evaluated and refused where they do not match."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from algos.checkpoint import load_checkpoint
from algos.study.report import run_evaluation
from algos.training import compose_config, env_config_from_config, train
from envs.anatomy.loaders import load_vasculature
from envs.anatomy.patients import load_patient_spec, patient_label, patient_path
from envs.config import EnvConfig
from envs.thrombonav_env import ThromboNavEnv

EXPORT = Path(__file__).resolve().parents[1] / "envs" / "data" / "slicer_export"
#: A task on vessels the five shipped tasks never use: subclavian -> vertebral.
LVA = "{name: LVA, start: left_subclavian, target: left_vertebral}"


@pytest.fixture(scope="module")
def patient_file(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("own_patient")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the fixture's vertebral loop is named in a warning
        vasculature = load_vasculature(EXPORT, names=EXPORT / "labels.yaml", name="imported")
    vasculature.save_json(folder / "imported.json")
    return folder / "imported.json"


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
