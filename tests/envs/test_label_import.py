"""Labelling a Slicer export: label maps, merged pieces, extra vessels, cycles, descriptors, import_patient.py."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from envs.anatomy.loaders import load_vasculature, read_curves
from envs.anatomy.pathfinder import Pathfinder, cycle_junctions
from envs.anatomy.patients import list_patients, load_patient
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel
from envs.io_utils import atomic_write_text
from tests.envs.slicer_export import HAND_NAMES, UNMAPPED, export_curves, label_map, markup_document, write_export

EXPORT = Path(__file__).parent / "data" / "slicer_export"
LABELS = EXPORT / "labels.yaml"
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "import_patient.py"
#: The export's loop warns on every load; the warning itself is tested with pytest.warns.
pytestmark = pytest.mark.filterwarnings("ignore:.*closes a cycle:UserWarning")


def load_export(folder=EXPORT, **kwargs) -> Vasculature:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the loop's warning, tested on its own
        return load_vasculature(folder, **kwargs)


@pytest.fixture(scope="module")
def imported() -> Vasculature:
    return load_export(names=LABELS)


def curve_of(vessel: str) -> str:
    return next(name for name, v, _, _ in export_curves() if v == vessel)


def test_shipped_export_is_what_the_writer_makes(tmp_path):
    write_export(tmp_path)
    shipped = sorted(p.name for p in EXPORT.iterdir())
    assert shipped == sorted(p.name for p in tmp_path.iterdir())
    for name in shipped:
        assert (EXPORT / name).read_text() == (tmp_path / name).read_text(), f"{name}: rerun slicer_export"


def test_label_map_names_curves_and_merges_the_split_subclavian(imported):
    p01 = load_patient("P01")
    named = set(p01.vessels) - set(UNMAPPED)
    assert set(imported.vessels) - set(imported.extra_vessels) == named
    for name in named:
        expected, got = p01.vessels[name], imported.vessels[name]
        count = len(expected.points_mm)  # the vertebrals run on to the confluence past P01's end
        assert np.abs(got.points_mm[:count] - expected.points_mm).max() < 2e-3, name
        assert np.abs(got.radii_mm[:count] - expected.radii_mm).max() < 2e-3, name
        assert got.parent == expected.parent or name == "left_common_iliac", (name, got.parent)
    assert len(imported.vessels["left_subclavian"].points_mm) == len(p01.vessels["left_subclavian"].points_mm)
    assert " + " in imported.metadata["curves"]["left_subclavian"]
    assert imported.metadata["curves"]["left_common_carotid"] == HAND_NAMES["left_common_carotid"]


def test_unmapped_and_unknown_curves_stay_as_extra_vessels(imported):
    extras = imported.extra_vessels
    assert len(extras) == 5 and all(name.startswith("Centerline curve (") for name in extras)
    for vessel in UNMAPPED:
        assert curve_of(vessel) in extras
        assert imported.vessels[curve_of(vessel)].parent == load_patient("P01").vessels[vessel].parent
    basilar = next(n for n in extras if np.isclose(imported.vessels[n].radii_mm[0], 1.5))
    pcas = [n for n in extras if imported.vessels[n].parent == basilar]
    assert len(pcas) == 2 and imported.vessels[basilar].parent in ("left_vertebral", "right_vertebral")


def test_pathfinder_routes_through_extra_vessels(imported):
    finder = Pathfinder(imported)
    basilar = next(n for n in imported.extra_vessels if np.isclose(imported.vessels[n].radii_mm[0], 1.5))
    pca = next(n for n in imported.extra_vessels if imported.vessels[n].parent == basilar)
    vertebral = imported.vessels[basilar].parent
    tip = imported.vessels[pca].points_mm[-1]
    vessel, arc = finder.project(tip)
    assert finder.vessel_names[int(vessel[0])] == pca
    route = finder.route_from_access(pca, float(finder.length_mm[finder.index_of(pca)]))
    assert np.allclose(route[-1], tip)
    length = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())
    expected = (
        finder.distance_from_access_mm(vertebral, 1e9)[0]
        + imported.vessels[basilar].length_mm
        + imported.vessels[pca].length_mm
    )
    assert abs(length - expected) < 1e-6, (length, expected)
    assert abs(float(finder.distance_from_access_mm(pca, 1e9)[0]) - expected) < 1e-6


def test_cycle_closing_junction_is_warned_about_and_recorded():
    with pytest.warns(UserWarning, match=r"the junction where '(left|right)_vertebral' \(last point\).*closes a cycle"):
        vasculature = load_vasculature(EXPORT, names=LABELS)
    (junction,) = vasculature.metadata["cycle_junctions"]
    other = {"left_vertebral", "right_vertebral"} - {junction["vessel"]}
    assert other <= set(junction["touches"]) and junction["gap_mm"] < 0.01 and junction["path_mm"] > 300.0
    assert Pathfinder(vasculature).cycle_junctions == [junction]
    assert vasculature.statistics()["cycle_junctions"] == [junction]


def test_no_cycle_in_a_tree(tmp_path):
    """Without the confluence (one vertebral cut short) nothing is reported; nor for shipped patients."""
    folder = write_export(tmp_path / "export")
    name = HAND_NAMES["left_vertebral"]
    points, radii = next((p, r) for n, _, p, r in export_curves() if n == name)
    atomic_write_text(folder / f"{name}.mrk.json", json.dumps(markup_document(name, points[:-12], radii[:-12])))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        vasculature = load_vasculature(folder, names=folder / "labels.yaml")
    assert vasculature.metadata["cycle_junctions"] == []
    for patient_id in ("P01", "P03"):
        assert cycle_junctions(load_patient(patient_id)) == []


def test_descriptors_are_measured_or_say_why(imported):
    assert imported.arch_type == load_patient("P01").measured_arch_type() == "I"
    assert imported.branching == "normal"
    stats = imported.statistics()
    assert stats["right_tortuosity"] == pytest.approx(load_patient("P01").tortuosity("right"), abs=1e-4)
    assert stats["why_not"] == {}
    without_bct = {k: v for k, v in label_map().items() if v != "brachiocephalic_trunk"}
    partial = load_export(names=without_bct)
    assert partial.arch_type is None and partial.branching is None
    why = partial.metadata["descriptors"]["why_not"]
    assert "brachiocephalic_trunk" in why["arch_type"] and "brachiocephalic_trunk" in why["branching"]
    stats = partial.statistics()
    assert stats["arch_type"] is None and "brachiocephalic_trunk" in stats["why_not"]["elevation_ratio"]
    assert stats["right_tortuosity"] is not None  # the carotids are still named
    no_ica = load_export(names={k: v for k, v in label_map().items() if v != "right_internal_carotid"})
    assert "right_internal_carotid" in no_ica.statistics()["why_not"]["right_tortuosity"]


def test_bovine_branching_is_measured_from_the_tree():
    p03 = load_patient("P03")
    assert p03.branching == "bovine" and p03.measured_branching() == "bovine"
    vessels = dict(p03.vessels)
    lcca = vessels["left_common_carotid"]
    # Hang the LCCA from the arch instead: same geometry, normal branching.
    arch = vessels["aortic_arch"]
    k = int(np.argmin(np.linalg.norm(arch.points_mm - lcca.points_mm[0], axis=1)))
    moved = np.concatenate([arch.points_mm[k : k + 1], lcca.points_mm[1:]])
    vessels["left_common_carotid"] = Vessel(lcca.name, moved, lcca.radii_mm, "aortic_arch")
    assert Vasculature("normal", vessels).measured_branching() == "normal"


def write_curve(folder: Path, name: str, points, radii):
    atomic_write_text(folder / f"{name}.mrk.json", json.dumps(markup_document(name, np.asarray(points), radii)))


@pytest.fixture()
def export(tmp_path) -> Path:
    return write_export(tmp_path / "export")


def test_label_map_errors_name_the_file_the_entry_and_what_is_valid(export, tmp_path):
    labels = export / "labels.yaml"
    with pytest.raises(
        VasculatureError, match=r"entry 'Centerline curve \(99\)' names no curve of .*export.*curves are"
    ):
        load_export(export, names={**label_map(), "Centerline curve (99)": "left_subclavian"})
    with pytest.raises(
        VasculatureError, match=r"labels.yaml: entry 'Centerline curve \(0\)': unknown vessel name 'femoral"
    ):
        bad = tmp_path / "labels.yaml"
        atomic_write_text(bad, labels.read_text().replace(": right_common_femoral", ": femoral artery of the right"))
        load_export(export, names=bad)
    with pytest.raises(VasculatureError, match=r"broken.yaml: not valid YAML"):
        atomic_write_text(tmp_path / "broken.yaml", '"a": [b\n')
        load_export(export, names=tmp_path / "broken.yaml")
    with pytest.raises(VasculatureError, match=r"map.txt: label map must be .json, .yaml or .yml"):
        atomic_write_text(tmp_path / "map.txt", "{}")
        load_export(export, names=tmp_path / "map.txt")
    assert yaml.safe_load(labels.read_text()) == label_map()


def test_pieces_that_do_not_touch_are_rejected(export):
    first, second = (n for n, v, _, _ in export_curves() if v == "left_subclavian")
    points, radii = next((p, r) for n, _, p, r in export_curves() if n == second)
    write_curve(export, second, points + np.array([0.0, 0.0, 30.0]), radii)
    with pytest.raises(
        VasculatureError,
        match=rf"labels.yaml: curves mapped to 'left_subclavian' do not touch: .*{re.escape(second)}.* ends 30.00 mm "
        rf"from the nearest end of .*{re.escape(first)}.*within 1 lumen radius",
    ):
        load_export(export, names=export / "labels.yaml")


def test_a_curve_in_cm_is_named(export):
    name = curve_of("right_subclavian")
    points, radii = next((p, r) for n, _, p, r in export_curves() if n == name)
    write_curve(export, name, points / 10.0, radii / 10.0)  # written in cm, declared mm
    with pytest.raises(
        VasculatureError,
        match=rf"disconnected.*{re.escape(name)}.mrk.json.*x10 it would touch.*looks like cm.*coordinateUnits to 'cm'",
    ):
        load_export(export, names=export / "labels.yaml")


def test_a_whole_export_in_cm_is_rejected(export, tmp_path):
    folder = tmp_path / "cm"
    folder.mkdir()
    for name, _, points, radii in export_curves():
        write_curve(folder, name, points / 10.0, radii / 10.0)
    with pytest.raises(
        VasculatureError, match=r"median lumen radius is 0.\d+ mm \(largest 1.4 mm.*look like cm or m declared as mm"
    ):
        load_export(folder, names=export / "labels.yaml")


def test_an_empty_folder_is_rejected(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(VasculatureError, match=r"empty: folder holds no .mrk.json files \(it holds nothing\)"):
        load_vasculature(tmp_path / "empty", names=LABELS)


# --------------------------------------------------------------------------- scripts/import_patient.py
def import_script():
    spec = importlib.util.spec_from_file_location("import_patient", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_import_patient_without_a_map_draws_and_stops(tmp_path, capsys):
    out = tmp_path / "out" / "patient.json"
    assert import_script().main([str(EXPORT), "--out", str(out)]) == 2
    text = capsys.readouterr().out
    assert "21 curves have no vessel name" in text and "vessels not named by any curve: right_common_femoral" in text
    assert (tmp_path / "out" / "patient.tree.png").stat().st_size > 10_000
    assert not out.exists()


def test_import_patient_writes_the_patient_and_its_mesh(tmp_path, capsys):
    mesh = tmp_path / "lumen.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "out" / "patient.json"
    checked = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rc = import_script().main(
            [str(EXPORT), "--names", str(LABELS), "--mesh", str(mesh), "--out", str(out)],
            check_mesh=lambda path, vasculature: checked.append((path, len(vasculature.vessels))),
        )
    assert rc == 0 and checked == [(mesh, 24)]
    text = capsys.readouterr().out
    assert "arch type: I (elevation ratio" in text and "branching: normal" in text
    assert "cycle: " in text and "(extra)" in text and "left_subclavian" in text
    patient = Vasculature.load_json(out)
    assert patient.wall_mesh == out.parent / "patient.lumen.obj"
    assert patient.wall_mesh.read_bytes() == mesh.read_bytes()
    assert json.loads(out.read_text())["wall_mesh"] == "patient.lumen.obj"
    assert len(patient.extra_vessels) == 5 and patient.arch_type == "I"


def test_import_patient_leaves_nothing_behind_on_bad_input(tmp_path, capsys, export):
    mesh = tmp_path / "lumen.obj"
    mesh.write_text("v 0 0 0\n")
    out = tmp_path / "out" / "patient.json"

    def reject(path, vasculature):
        raise VasculatureError(f"{path}: not the lumen of {vasculature.name}")

    rc = import_script().main(
        [str(EXPORT), "--names", str(LABELS), "--mesh", str(mesh), "--out", str(out)], check_mesh=reject
    )
    assert rc == 1 and "lumen.obj: not the lumen of patient" in capsys.readouterr().err
    assert sorted(p.name for p in out.parent.iterdir()) == ["patient.tree.png"]
    bad = tmp_path / "bad.yaml"
    atomic_write_text(bad, (export / "labels.yaml").read_text() + '"Centerline curve (77)": LSA\n')
    assert import_script().main([str(export), "--names", str(bad), "--out", str(out)]) == 1
    assert "entry 'Centerline curve (77)' names no curve" in capsys.readouterr().err
    assert sorted(p.name for p in out.parent.iterdir()) == ["patient.tree.png"]
    shutil.rmtree(out.parent)
    assert import_script().main([str(tmp_path / "nothing"), "--out", str(out)]) == 1
    assert "no such file or folder" in capsys.readouterr().err


def test_every_shipped_patient_has_its_declared_descriptors_measured():
    for patient_id in list_patients():
        stats = load_patient(patient_id).statistics()
        assert stats["arch_type"] == stats["declared_arch_type"], patient_id
        assert stats["branching"] == stats["declared_branching"], patient_id


def test_extra_vessels_and_the_loop_are_walls(imported):
    """The wall primitives hold every vessel, so the basilar, the PCAs and the cycle junction are lumen."""
    from envs.anatomy.sdf import lumen_primitives, vessel_distance_np

    primitives = lumen_primitives(imported)
    assert set(imported.extra_vessels) <= set(primitives.vessel_names)
    (junction,) = imported.metadata["cycle_junctions"]
    end = imported.vessels[junction["vessel"]].points_mm[-1]
    for name in junction["touches"]:
        assert float(vessel_distance_np(imported.vessels[name], end[None])[0]) < 0.0, name


def test_a_folder_reads_in_slicers_numbering_order():
    labels = [curve.label for curve in read_curves(EXPORT)[0]]
    numbered = [label for label in labels if label.startswith("Centerline curve (")]
    numbers = [int(label.split("(")[1].rstrip(")")) for label in numbered]
    assert numbers == sorted(numbers) and len(numbers) > 10, labels
