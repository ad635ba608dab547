"""Tests for `envs.anatomy.patients`: the ten shipped vasculatures match the paper's cohort statistics."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import envs.anatomy
from envs.anatomy.generator import GENERATOR_VERSION, find_lumen_overlaps
from envs.anatomy.patients import (
    PATIENT_SPECS,
    list_patients,
    load_patient,
    patient_file,
    shipped_differences,
)
from envs.anatomy.vasculature import VESSEL_NAMES, Vasculature

PATIENT_IDS = [f"P{i:02d}" for i in range(1, 11)]
#: Insertion for the "descending aorta -> supra-aortic branch ends" check (stEVE's arches: 250-340
#: mm): the descending thoracic aorta 80 mm of centerline below the isthmus (about T6), to the end
#: of each CCA (the carotid bifurcation; the CCAs are the A2 targets). The shipped ten measure
#: 260-336 mm; generated patients in general spread wider (bifurcation height, tortuosity).
INSERTION_BELOW_ISTHMUS_MM = 80.0
INSERTION_TO_CCA_END_MM = (250.0, 340.0)


@functools.cache
def patient(patient_id: str) -> Vasculature:
    return load_patient(patient_id)


def _path_mm(vasculature: Vasculature, start: str, end: str) -> float:
    route = vasculature.route_points(start, end)
    return float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())


def test_list_patients():
    assert list_patients() == PATIENT_IDS


@pytest.mark.parametrize("bad", ["P11", "p01", "P1", "", 1, None, ["P01"]])
def test_load_patient_rejects_unknown_ids_naming_them_and_the_valid_ids(bad):
    with pytest.raises(ValueError) as error:
        load_patient(bad)
    message = str(error.value)
    assert repr(bad) in message and "P01" in message and "P10" in message, f"message: {message!r}"


def test_package_exports():
    for name in (
        "list_patients",
        "load_patient",
        "load_vasculature",
        "Vasculature",
        "Vessel",
        "VasculatureError",
    ):
        assert hasattr(envs.anatomy, name), f"envs.anatomy does not export {name}"
    assert envs.anatomy.load_vasculature(patient_file("P02")).vessel_names == patient("P02").vessel_names


def test_every_patient_loads_as_a_complete_named_tree():
    for patient_id in PATIENT_IDS:
        vasculature = patient(patient_id)
        assert vasculature.name == patient_id
        assert set(vasculature.vessel_names) == set(VESSEL_NAMES), f"{patient_id}: {vasculature.vessel_names}"
        assert vasculature.root == "right_common_femoral"


def test_shipped_files_equal_regeneration():
    for patient_id in PATIENT_IDS:
        differences = shipped_differences(patient_id)
        assert differences == [], f"{patient_id}: run `python scripts/generate_patients.py`; {differences}"


def test_shipped_differences_reports_a_changed_number(tmp_path):
    text = patient_file("P05").read_text()
    changed = text.replace('"seed": 105', '"seed": 999', 1)
    assert changed != text
    path = tmp_path / "P05.json"
    path.write_text(changed)
    differences = shipped_differences("P05", path)
    assert any("seed" in line and "999" in line for line in differences), f"differences: {differences}"


def test_files_record_generator_version_seed_and_parameters():
    for patient_id, spec in PATIENT_SPECS.items():
        meta = patient(patient_id).metadata
        assert meta["generator_version"] == GENERATOR_VERSION
        assert meta["seed"] == spec.seed and meta["patient_id"] == patient_id
        assert meta["parameters"] == spec.params.to_dict(), f"{patient_id}: {meta['parameters']}"
        assert patient_file(patient_id).stat().st_size < 1_000_000, f"{patient_id}: file is 1 MB or more"


# ---------------------------------------------------------------------------- cohort statistics
def test_eight_type_one_and_two_type_two_arches_by_measurement():
    measured = {pid: patient(pid).measured_arch_type() for pid in PATIENT_IDS}
    declared = {pid: patient(pid).arch_type for pid in PATIENT_IDS}
    assert measured == declared, f"measured {measured}, declared {declared}"
    counts = {t: list(measured.values()).count(t) for t in ("I", "II", "III")}
    assert counts == {"I": 8, "II": 2, "III": 0}, f"arch types {counts}, paper 8 x I, 2 x II"
    ratios = [patient(pid).elevation_ratio() for pid in PATIENT_IDS]
    assert all(0.0 < r < 2.0 for r in ratios), f"elevation ratios {np.round(ratios, 2)}"


def test_at_least_one_bovine_arch_with_its_topology():
    bovine = [pid for pid in PATIENT_IDS if patient(pid).branching == "bovine"]
    assert bovine, "no bovine patient"
    for pid in PATIENT_IDS:
        parent = patient(pid).vessels["left_common_carotid"].parent
        expected = "brachiocephalic_trunk" if pid in bovine else "aortic_arch"
        assert parent == expected, (
            f"{pid} ({patient(pid).branching}): LCCA parent {parent}, expected {expected}"
        )


@pytest.mark.parametrize("side, mean, sd", [("right", 1.19, 0.07), ("left", 1.14, 0.05)])
def test_tortuosity_statistics_match_the_paper(side, mean, sd):
    values = np.array([patient(pid).tortuosity(side) for pid in PATIENT_IDS])
    assert values.mean() == pytest.approx(mean, abs=0.01), f"{side} mean {values.mean():.4f}, paper {mean}"
    assert values.std(ddof=1) == pytest.approx(sd, abs=0.02), (
        f"{side} sd {values.std(ddof=1):.4f}, paper {sd}"
    )
    targets = np.array([getattr(PATIENT_SPECS[pid].params, f"{side}_tortuosity") for pid in PATIENT_IDS])
    assert np.abs(values - targets).max() < 0.002, (
        f"{side}: measured {np.round(values, 4)}, targets {targets}"
    )


# ---------------------------------------------------------------------------- geometry
def test_every_vessel_starts_on_its_parent():
    for pid in PATIENT_IDS:
        vasculature = patient(pid)
        for vessel in vasculature.vessels.values():
            if vessel.parent is None:
                continue
            parent = vasculature.vessels[vessel.parent].points_mm
            gap = float(np.min(np.linalg.norm(parent - vessel.points_mm[0], axis=1)))
            assert gap == 0.0, f"{pid}: {vessel.name} starts {gap:.3f} mm off its parent {vessel.parent}"


def test_femoral_access_to_right_ica_end_is_about_0_8_m():
    lengths = {
        pid: _path_mm(patient(pid), "right_common_femoral", "right_internal_carotid") for pid in PATIENT_IDS
    }
    assert all(650.0 <= v <= 950.0 for v in lengths.values()), f"access -> right ICA end (mm): {lengths}"
    assert 750.0 <= np.mean(list(lengths.values())) <= 880.0, f"mean {np.mean(list(lengths.values())):.0f} mm"


def test_descending_aorta_insertion_to_cca_ends():
    low, high = INSERTION_TO_CCA_END_MM
    for pid in PATIENT_IDS:
        vasculature = patient(pid)
        descending_mm = vasculature.vessels["descending_thoracic_aorta"].length_mm
        for side in ("right", "left"):
            full = _path_mm(vasculature, "descending_thoracic_aorta", f"{side}_common_carotid")
            length = full - (descending_mm - INSERTION_BELOW_ISTHMUS_MM)
            assert low <= length <= high, (
                f"{pid}: insertion -> {side} CCA end {length:.0f} mm, expected {low}-{high}"
            )


def test_no_lumen_shortcuts_in_shipped_patients():
    for pid in PATIENT_IDS:
        overlaps = find_lumen_overlaps(patient(pid))
        assert overlaps == [], f"{pid}: lumens touch away from junctions: {overlaps}"
