"""Tests for envs/anatomy/loaders.py: Slicer markups, VTK centerline models, our JSON, tree inference."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.anatomy.loaders import (
    VESSEL_ALIASES,
    canonical_vessel_name,
    load_vasculature,
)
from envs.anatomy.pathfinder import Pathfinder
from envs.anatomy.vasculature import VESSEL_NAMES, Vasculature, VasculatureError
from envs.io_utils import atomic_write_text
from tests.envs.test_pathfinder import make_tree

RAS_FLIP = np.array([-1.0, -1.0, 1.0])
SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#"


@pytest.fixture(scope="module")
def tree() -> Vasculature:
    """The test tree with unambiguous parents (the LCIA hangs from the right common iliac)."""
    return make_tree(lcia_parent="right_common_iliac")


def curve_markup(label, points_lps, radii, *, system="LPS", units=None, key="name", radius_units="mm"):
    """A Slicer-style Curve markup (positions in `system`, in `units` if given)."""
    factor = {"mm": 1.0, "cm": 0.1, None: 1.0}[units]
    points = np.asarray(points_lps) * (RAS_FLIP if system == "RAS" else 1.0) * factor
    markup = {
        "type": "Curve",
        "coordinateSystem": system,
        "locked": False,
        "labelFormat": "%N-%d",
        "controlPoints": [
            {"id": str(i + 1), "label": f"C-{i + 1}", "position": p.tolist(), "positionStatus": "defined"}
            for i, p in enumerate(points)
        ],
        "measurements": [
            {"name": "length", "enabled": True, "value": 1.0, "units": "mm"},
            {"name": "Radius", "enabled": False, "controlPointValues": (np.asarray(radii) * factor).tolist()},
        ],
        "display": {"visibility": True, "color": [0.4, 1.0, 1.0]},
    }
    if radius_units is not None and units is None:
        markup["measurements"][1]["units"] = radius_units
    if units is not None:
        markup["coordinateUnits"] = units
    if key is not None:
        markup[key] = label
    return markup


def write_markups(path, markups):
    atomic_write_text(path, json.dumps({"@schema": SCHEMA, "markups": markups}))
    return path


def tree_markups(tree, **kwargs):
    return [curve_markup(n, v.points_mm, v.radii_mm, **kwargs) for n, v in tree.vessels.items()]


def assert_same_tree(loaded: Vasculature, expected: Vasculature, atol_mm: float = 1e-9, radii: dict | None = None):
    """Same vessels, points, radii (or the given `radii` per vessel) and parents."""
    assert set(loaded.vessels) == set(expected.vessels), f"vessels {sorted(loaded.vessels)}"
    for name, vessel in expected.vessels.items():
        got = loaded.vessels[name]
        assert got.points_mm.shape == vessel.points_mm.shape, f"{name}: {got.points_mm.shape} points"
        err = np.abs(got.points_mm - vessel.points_mm).max()
        assert err <= atol_mm, f"{name}: points differ by up to {err:.3g} mm (tolerance {atol_mm:g})"
        want = vessel.radii_mm if radii is None else radii[name]
        err = np.abs(got.radii_mm - want).max()
        assert err <= atol_mm, f"{name}: radii differ by up to {err:.3g} mm (tolerance {atol_mm:g})"
        assert got.parent == vessel.parent, f"{name}: parent {got.parent!r}, expected {vessel.parent!r}"


# --------------------------------------------------------------------------- Slicer markups
@pytest.mark.parametrize("system", ["LPS", "RAS"])
def test_markups_round_trip_in_both_frames(tmp_path, tree, system):
    path = write_markups(tmp_path / "patient.mrk.json", tree_markups(tree, system=system))
    loaded = load_vasculature(path)
    assert_same_tree(loaded, tree)
    assert loaded.name == "patient" and loaded.root == "right_common_femoral"
    assert loaded.metadata["reversed_vessels"] == [], loaded.metadata


def test_ras_means_x_right_and_y_anterior(tmp_path):
    """A point 10 mm to the patient's right and 5 mm anterior is RAS (10, 5, 0) = our (-10, -5, 0)."""
    femoral = curve_markup("right_common_femoral", [[10.0, 5.0, 0.0], [10.0, 5.0, 20.0]], [3.0, 3.0], system="LPS")
    femoral["coordinateSystem"] = "RAS"  # positions written as given, read as RAS
    loaded = load_vasculature(write_markups(tmp_path / "one.mrk.json", [femoral]))
    first = loaded.vessels["right_common_femoral"].points_mm[0]
    assert np.allclose(first, [-10.0, -5.0, 0.0]), f"RAS (10, 5, 0) loaded as {first}, expected (-10, -5, 0)"


def test_reversed_curves_are_turned_to_run_away_from_the_access(tmp_path, tree):
    flipped = [
        "right_common_femoral",
        "right_external_iliac",
        "left_common_carotid",
        "right_internal_carotid",
    ]
    markups = []
    for name, vessel in tree.vessels.items():
        step = -1 if name in flipped else 1
        markups.append(curve_markup(name, vessel.points_mm[::step], vessel.radii_mm[::step]))
    loaded = load_vasculature(write_markups(tmp_path / "flipped.mrk.json", markups))
    assert_same_tree(loaded, tree)
    assert loaded.metadata["reversed_vessels"] == sorted(flipped), loaded.metadata["reversed_vessels"]


def test_ambiguous_parents_give_an_equivalent_tree(tmp_path):
    """The LCIA starts where the right iliac ends and the aorta begins: either parent gives the same paths."""
    original = make_tree(lcia_parent="abdominal_aorta")
    loaded = load_vasculature(write_markups(tmp_path / "p.mrk.json", tree_markups(original)))
    a, b = Pathfinder(original), Pathfinder(loaded)
    for name in original.vessel_names:
        expected = a.distance_from_access_mm(name, [0.0, 1e9])
        measured = b.distance_from_access_mm(name, [0.0, 1e9])
        assert np.allclose(measured, expected, atol=1e-9), f"{name}: {measured} mm from access, expected {expected}"


def test_units_label_and_radius_fallbacks(tmp_path, tree):
    markups = tree_markups(tree, units="cm", key="label")
    rcca = markups[list(tree.vessels).index("right_common_carotid")]
    rcca["measurements"][1]["controlPointValues"] = [[v] for v in rcca["measurements"][1]["controlPointValues"]]
    lcca = markups[list(tree.vessels).index("left_common_carotid")]
    values = lcca["measurements"].pop(1)["controlPointValues"]
    for cp, radius in zip(lcca["controlPoints"], values, strict=True):
        cp["radius"] = radius
    loaded = load_vasculature(write_markups(tmp_path / "cm.json", markups), name="renamed")
    assert loaded.name == "renamed"
    for name, vessel in tree.vessels.items():
        err = np.abs(loaded.vessels[name].points_mm - vessel.points_mm).max()
        assert err < 1e-9, f"{name}: cm positions off by {err:.3g} mm after conversion"
        assert np.allclose(loaded.vessels[name].radii_mm, vessel.radii_mm), f"{name}: cm radii not converted"


def test_folder_of_files_named_by_alias(tmp_path, tree):
    aliases = {
        "right_common_carotid": "RCCA",
        "left_internal_carotid": "Left ICA",
        "brachiocephalic_trunk": "BCT",
    }
    for name, vessel in tree.vessels.items():
        label = aliases.get(name, name)
        write_markups(
            tmp_path / f"{label}.mrk.json", [curve_markup(label, vessel.points_mm, vessel.radii_mm, key=None)]
        )
    (tmp_path / "notes.txt").write_text("ignored")
    loaded = load_vasculature(tmp_path)
    assert_same_tree(loaded, tree)
    assert len(loaded.metadata["files"]) == 21, loaded.metadata["files"]


def test_root_option_for_an_arch_only_model(tmp_path, tree):
    keep = [
        "descending_thoracic_aorta",
        "aortic_arch",
        "brachiocephalic_trunk",
        "right_common_carotid",
        "left_common_carotid",
    ]
    markups = [curve_markup(n, tree.vessels[n].points_mm, tree.vessels[n].radii_mm) for n in keep]
    path = write_markups(tmp_path / "arch.mrk.json", markups)
    with pytest.raises(VasculatureError, match="no right_common_femoral.*root="):
        load_vasculature(path)
    loaded = load_vasculature(path, root="DTA")
    assert loaded.root == "descending_thoracic_aorta"
    assert loaded.vessels["right_common_carotid"].parent == "brachiocephalic_trunk"


@pytest.mark.parametrize(
    ("label", "expected"),
    [
        ("RCCA", "right_common_carotid"),
        ("lcca", "left_common_carotid"),
        ("BCT", "brachiocephalic_trunk"),
        ("innominate artery", "brachiocephalic_trunk"),
        ("LSA", "left_subclavian"),
        ("RSA", "right_subclavian"),
        ("R ICA", "right_internal_carotid"),
        ("Left ICA", "left_internal_carotid"),
        ("ICA_L", "left_internal_carotid"),
        ("Right-Internal-Carotid Artery", "right_internal_carotid"),
        ("right_vertebral", "right_vertebral"),
        ("Descending aorta", "descending_thoracic_aorta"),
        ("Rt. CFA", "right_common_femoral"),
    ],
)
def test_vessel_aliases(label, expected):
    assert canonical_vessel_name(label) == expected, f"{label!r} -> {canonical_vessel_name(label)!r}"


def test_alias_table_covers_only_canonical_vessels():
    assert set(VESSEL_ALIASES) <= set(VESSEL_NAMES), set(VESSEL_ALIASES) - set(VESSEL_NAMES)
    for name in VESSEL_NAMES:
        assert canonical_vessel_name(name) == name


def _bad_markups(tree, change):
    markups = tree_markups(tree)
    change(markups, {m["name"]: m for m in markups})
    return markups


def _set_radius(markups, by, name, index, value):
    by[name]["measurements"][1]["controlPointValues"][index] = value


def _shift(markups, by, name, offset):
    for cp in by[name]["controlPoints"]:
        cp["position"] = (np.array(cp["position"]) + offset).tolist()


BAD_MARKUPS = {
    "missing radius": (
        lambda m, by: by["right_common_carotid"]["measurements"].pop(1),
        r"'right_common_carotid'.*no per-point radius.*'Radius'",
    ),
    "radius length": (
        lambda m, by: by["aortic_arch"]["measurements"][1]["controlPointValues"].pop(),
        r"'aortic_arch'.*44 values for 45 control points",
    ),
    "zero radius": (
        lambda m, by: _set_radius(m, by, "left_vertebral", 3, 0.0),
        r"'left_vertebral'.*radius at point 3 is 0.0",
    ),
    "nan radius": (
        lambda m, by: _set_radius(m, by, "left_vertebral", 5, float("nan")),
        r"'left_vertebral'.*radius at point 5 is nan",
    ),
    "one point": (
        lambda m, by: by["right_vertebral"].update(
            controlPoints=by["right_vertebral"]["controlPoints"][:1],
            measurements=[{"name": "Radius", "controlPointValues": [1.0]}],
        ),
        r"'right_vertebral'.*at least 2 distinct centerline points, got 1",
    ),
    "duplicate": (
        lambda m, by: by["right_common_carotid"].update(name="LCCA"),
        r"duplicated vessel 'left_common_carotid'.*markups\[\d+\].*markups\[\d+\]",
    ),
    "disconnected": (
        lambda m, by: _shift(m, by, "left_subclavian", (0.0, 0.0, 80.0)),
        r"disconnected vessels.*'left_subclavian'.*mm from",
    ),
    "closed curve": (
        lambda m, by: by["aortic_arch"].update(type="ClosedCurve"),
        r"markup type 'ClosedCurve' is not supported \(a closed curve",
    ),
    "frame": (
        lambda m, by: by["aortic_arch"].update(coordinateSystem="XYZ"),
        r"coordinateSystem 'XYZ' is not supported",
    ),
    "units": (
        lambda m, by: by["aortic_arch"].update(coordinateUnits="inch"),
        r"coordinateUnits 'inch' is not supported",
    ),
    "position": (
        lambda m, by: by["aortic_arch"]["controlPoints"][2].update(position=[1.0, 2.0]),
        r"controlPoints\[2\] has no 3-number 'position'",
    ),
    "no name": (
        lambda m, by: by["aortic_arch"].pop("name"),
        r"markups\[\d+\]: curve has no 'name' or 'label'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_MARKUPS))
def test_bad_markups_are_reported_with_file_and_element(tmp_path, tree, case):
    change, message = BAD_MARKUPS[case]
    path = write_markups(tmp_path / "bad.mrk.json", _bad_markups(tree, change))
    with pytest.raises(VasculatureError, match=message) as info:
        load_vasculature(path)
    assert "bad.mrk.json" in str(info.value), f"error does not name the file: {info.value}"


def test_bad_files_and_options(tmp_path, tree):
    garbage = tmp_path / "garbage.mrk.json"
    garbage.write_text("{not json")
    with pytest.raises(VasculatureError, match="garbage.mrk.json: not valid JSON"):
        load_vasculature(garbage)
    stl = tmp_path / "surface.stl"
    stl.write_text("solid x")
    with pytest.raises(VasculatureError, match="surface.stl: unsupported file type"):
        load_vasculature(stl)
    with pytest.raises(VasculatureError, match="no such file"):
        load_vasculature(tmp_path / "missing.mrk.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VasculatureError, match="folder holds no .mrk.json files"):
        load_vasculature(tmp_path / "empty")
    good = write_markups(tmp_path / "good.mrk.json", tree_markups(tree))
    with pytest.raises(VasculatureError, match="units='cm' does not apply"):
        load_vasculature(good, units="cm")
    with pytest.raises(VasculatureError, match="units 'inch' is not supported"):
        load_vasculature(good, units="inch")
    write_markups(tmp_path / "fiducials.mrk.json", [{"type": "Fiducial", "controlPoints": []}])
    with pytest.raises(VasculatureError, match="markup type 'Fiducial' is not supported"):
        load_vasculature(tmp_path / "fiducials.mrk.json")


def test_duplicate_across_files_of_a_folder(tmp_path, tree):
    for name, vessel in tree.vessels.items():
        write_markups(tmp_path / f"{name}.mrk.json", [curve_markup(name, vessel.points_mm, vessel.radii_mm)])
    vessel = tree.vessels["left_vertebral"]
    write_markups(tmp_path / "LVA.mrk.json", [curve_markup("LVA", vessel.points_mm, vessel.radii_mm)])
    with pytest.raises(
        VasculatureError,
        match=r"duplicated vessel 'left_vertebral': in (?=.*LVA\.mrk\.json)(?=.*left_vertebral\.mrk\.json)",
    ):
        load_vasculature(tmp_path)


# --------------------------------------------------------------------------- our JSON
def test_thrombonav_json_round_trip(tmp_path, tree):
    tree.save_json(tmp_path / "P99.json")
    loaded = load_vasculature(tmp_path / "P99.json")
    assert_same_tree(loaded, tree, atol_mm=1e-4)  # the format stores 4 decimals
    assert loaded.arch_type == tree.arch_type and loaded.branching == tree.branching
    with pytest.raises(VasculatureError, match="root='aortic_arch' does not apply"):
        load_vasculature(tmp_path / "P99.json", root="aortic_arch")
    atomic_write_text(tmp_path / "other.json", json.dumps({"format": "something.else", "version": 1}))
    with pytest.raises(VasculatureError, match="other.json: 'format' is 'something.else'"):
        load_vasculature(tmp_path / "other.json")


# --------------------------------------------------------------------------- VTK centerline models
def write_vtp(path, curves, *, space="LPS", names=True, radius_name="Radius", share_points=True, polys=False, split=()):
    """Write curves [(label, points_lps, radii)] as a polyline polydata like Slicer's centerline model.

    `share_points`: a point that repeats an earlier one exactly reuses its id (VMTK-style shared
    bifurcation points), so it keeps the radius written first. `split`: labels whose polyline is
    written as two consecutive cells. Returns the path and the radii as stored, per label.
    """
    from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints, vtkStringArray
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    flip = RAS_FLIP if space == "RAS" else np.ones(3)
    points, radius, lines, cell_names = vtkPoints(), vtkDoubleArray(), vtkCellArray(), vtkStringArray()
    radius.SetName(radius_name)
    cell_names.SetName("Name")
    points.SetDataTypeToDouble()
    ids: dict[tuple, int] = {}
    stored: dict[int, float] = {}
    stored_radii: dict[str, np.ndarray] = {}
    for label, pts, radii in curves:
        cell = []
        for p, r in zip(pts, radii, strict=True):
            key = tuple(np.round(p, 9))
            if share_points and key in ids:
                cell.append(ids[key])
                continue
            ids[key] = points.InsertNextPoint(*(p * flip))
            radius.InsertNextValue(r)
            stored[ids[key]] = r
            cell.append(ids[key])
        stored_radii[label] = np.array([stored[i] for i in cell])
        pieces = [cell[: len(cell) // 2 + 1], cell[len(cell) // 2 :]] if label in split else [cell]
        for piece in pieces:
            lines.InsertNextCell(len(piece), piece)
            cell_names.InsertNextValue(label)
    polydata = vtkPolyData()
    polydata.SetPoints(points)
    polydata.SetLines(lines)
    polydata.GetPointData().AddArray(radius)
    if names:
        polydata.GetCellData().AddArray(cell_names)
    if space is not None:
        tag = vtkStringArray()
        tag.SetName("SPACE")
        tag.InsertNextValue(space)
        polydata.GetFieldData().AddArray(tag)
    if polys:
        triangles = vtkCellArray()
        triangles.InsertNextCell(3, [0, 1, 2])
        polydata.SetPolys(triangles)
        cell_names.InsertNextValue("surface")  # cell data covers lines, then polygons
    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(polydata)
    assert writer.Write() == 1, f"vtk could not write {path}"
    return path, stored_radii


def tree_curves(tree):
    return [(n, v.points_mm, v.radii_mm) for n, v in tree.vessels.items()]


@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_vtp_round_trip_with_shared_points_and_split_cells(tmp_path, tree, space):
    path, radii = write_vtp(
        tmp_path / "centerlines.vtp", tree_curves(tree), space=space, split=("aortic_arch", "left_subclavian")
    )
    loaded = load_vasculature(path)
    assert_same_tree(loaded, tree, radii=radii)
    assert loaded.metadata["coordinate_system"] == space, loaded.metadata


def test_vtp_names_from_sidecar_with_units_and_frame(tmp_path, tree):
    curves = [(n, p / 10.0, r / 10.0) for n, p, r in tree_curves(tree)]  # written in cm
    path, radii_cm = write_vtp(
        tmp_path / "vmr.vtp", curves, space=None, names=False, radius_name="MaximumInscribedSphereRadius"
    )
    sidecar = {"names": [n for n, _, _ in curves], "units": "cm"}
    atomic_write_text(tmp_path / "vmr.names.json", json.dumps(sidecar))
    loaded = load_vasculature(path)
    assert_same_tree(loaded, tree, atol_mm=1e-9, radii={n: r * 10.0 for n, r in radii_cm.items()})
    assert loaded.metadata["units"] == "cm" and loaded.metadata["coordinate_system"] == "LPS", loaded.metadata
    untagged, radii = write_vtp(tmp_path / "untagged.vtp", tree_curves(tree), space=None)
    assert_same_tree(load_vasculature(untagged), tree, radii=radii)  # no SPACE tag, no option: LPS
    flipped, radii = write_vtp(
        tmp_path / "flip.vtp", [(n, p * RAS_FLIP, r) for n, p, r in tree_curves(tree)], space=None
    )
    assert_same_tree(load_vasculature(flipped, coordinate_system="RAS"), tree, radii=radii)


def test_bad_vtp_files(tmp_path, tree):
    curves = tree_curves(tree)
    cases = {
        "no names": (dict(names=False), r"vessel names not found; add a cell-data string array"),
        "no radius": (dict(radius_name="Thickness"), r"no radius point array.*present: Thickness"),
        "surface": (dict(polys=True), r"has polygons or strips"),
    }
    for case, (options, message) in cases.items():
        path, _ = write_vtp(tmp_path / f"{case.replace(' ', '_')}.vtp", curves, **options)
        with pytest.raises(VasculatureError, match=message):
            load_vasculature(path)
    repeated = [*curves, ("RCFA", curves[0][1] + 200.0, curves[0][2])]
    path, _ = write_vtp(tmp_path / "repeated.vtp", repeated)
    with pytest.raises(
        VasculatureError,
        match=r"duplicated vessel 'right_common_femoral': in .*line cell 0 .* line cell 21 \('RCFA'",
    ):
        load_vasculature(path)
    extra = [("right_common_femoral", curves[0][1], curves[0][2]), ("aorta", curves[1][1], curves[1][2])]
    path, _ = write_vtp(tmp_path / "extra_name.vtp", extra)
    assert load_vasculature(path).extra_vessels == ["aorta"]  # outside the vocabulary: an extra vessel
    with pytest.raises(
        VasculatureError, match=r"extra_name.vtp: label map: entry 'aorta'.*unknown vessel name 'aortta'"
    ):
        load_vasculature(path, names={"aorta": "aortta"})
    tagged, _ = write_vtp(tmp_path / "tagged.vtp", curves, space="RAS")
    with pytest.raises(VasculatureError, match="declares RAS but coordinate_system='LPS'"):
        load_vasculature(tagged, coordinate_system="LPS")
    write_vtp(tmp_path / "count.vtp", curves, names=False)
    atomic_write_text(tmp_path / "count.names.json", json.dumps({"names": ["aortic_arch"]}))
    with pytest.raises(
        VasculatureError, match=r"count.names.json: 'names' must list one vessel name per line cell \(21"
    ):
        load_vasculature(tmp_path / "count.vtp")
    (tmp_path / "noise.vtp").write_bytes(b"\x00\x01 not xml")
    with pytest.raises(VasculatureError, match="noise.vtp: not a readable VTK XML PolyData"):
        load_vasculature(tmp_path / "noise.vtp")


def test_split_cells_must_join_end_to_start(tmp_path, tree):
    arch = tree.vessels["aortic_arch"]
    curves = tree_curves(tree)
    index = [n for n, _, _ in curves].index("aortic_arch")
    curves.insert(index + 1, ("aortic_arch", arch.points_mm[10:20] + 30.0, arch.radii_mm[10:20]))
    path, _ = write_vtp(tmp_path / "gap.vtp", curves)
    with pytest.raises(VasculatureError, match=r"line cell \d+ \('aortic_arch'.*does not start where it ends"):
        load_vasculature(path)


def test_missing_vtk_names_the_extra(tmp_path, tree, monkeypatch):
    path, _ = write_vtp(tmp_path / "c.vtp", tree_curves(tree))
    for module in [m for m in sys.modules if m == "vtkmodules" or m.startswith("vtkmodules.")]:
        monkeypatch.setitem(sys.modules, module, None)
    monkeypatch.setitem(sys.modules, "vtkmodules", None)
    with pytest.raises(ImportError, match=r'pip install "thrombonav\[vtk\]"'):
        load_vasculature(path)


# --------------------------------------------------------------------------- the shipped patients
PATIENT_FILES = sorted((Path(__file__).resolve().parents[2] / "envs" / "anatomy" / "data").glob("P*.json"))


@pytest.mark.parametrize("path", PATIENT_FILES, ids=[p.stem for p in PATIENT_FILES])
def test_shipped_patient_survives_a_slicer_round_trip(tmp_path, path):
    """Exported as RAS markups in shuffled order with some curves reversed, the tree is inferred back."""
    patient = load_vasculature(path)
    rng = np.random.default_rng(0)
    markups = []
    for name in rng.permutation(patient.vessel_names):
        vessel = patient.vessels[name]
        step = -1 if rng.random() < 0.3 else 1
        markups.append(curve_markup(name, vessel.points_mm[::step], vessel.radii_mm[::step], system="RAS"))
    loaded = load_vasculature(write_markups(tmp_path / f"{path.stem}.mrk.json", markups))
    original, inferred = Pathfinder(patient), Pathfinder(loaded)
    for name, vessel in patient.vessels.items():
        err = np.abs(loaded.vessels[name].points_mm - vessel.points_mm).max()
        assert err < 1e-9, f"{path.name} {name}: points differ by {err:.3g} mm"
        expected = original.distance_from_access_mm(name, [0.0, 1e9])
        measured = inferred.distance_from_access_mm(name, [0.0, 1e9])
        assert np.allclose(measured, expected, atol=1e-6), (
            f"{path.name} {name}: {measured} mm from the access after inference, expected {expected}"
        )
