"""Tests of walls from a lumen mesh: `envs.anatomy.mesh_walls` and `kernels.sdf.mesh_sdf_eval`.

The fixture `tests/envs/data/carotid_open.{json,ply}` (`scripts/make_mesh_fixture.py`) is a
carotid bifurcation of shipped patient P01: a marching-cubes lumen with its three outlets cut
open, and centerlines whose radii are 0.8 of the mesh's. Ground truth is float64 and independent
of the kernel: trimesh's point-triangle distance with a solid-angle winding-number sign
(`reference_signed_distance`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from envs.anatomy.field_data import LumenMesh
from envs.anatomy.mesh_walls import (
    ENCLOSURE_TOLERANCE_MM,
    cap_open_outlets,
    load_lumen_mesh,
    lumen_bounds_mm,
    mesh_signed_distance,
    read_mesh_file,
    reference_signed_distance,
)
from envs.anatomy.sdf import build_sdf_field
from envs.anatomy.vasculature import Vasculature, VasculatureError, Vessel
from kernels.sdf import MESH_BAND_MM
from tests.kernels.test_sdf import carotid_y

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "carotid_open.json"
DEVICE = "cpu"
#: Accuracy bound of the issue: p99 of |kernel - reference| within 2 mm of the wall.
P99_TOLERANCE_MM = 0.05
#: Scaled wall, within 1 mm of it: the kernel is exact there up to float32 rounding of coordinates
#: of ~400 mm (measured worst 8e-5 mm over the scales below); the bound leaves 12x margin.
SCALED_NEAR_WALL_TOLERANCE_MM = 1e-3
SCALES = [(0.7, 1.3), (1.3, 0.7), (1.3, 1.3), (0.7, 0.7)]


@pytest.fixture(scope="module")
def patient() -> Vasculature:
    return Vasculature.load_json(FIXTURE)


@pytest.fixture(scope="module")
def lumen(patient) -> LumenMesh:
    return load_lumen_mesh(patient)


def near_wall_points(lumen: LumenMesh, count: int, reach_mm: float, seed: int = 0) -> np.ndarray:
    """Random points within about `reach_mm` of the wall, on both sides (uniform over the offset)."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    surface, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return surface + mesh.face_normals[face] * rng.uniform(-reach_mm, reach_mm, count)[:, None]


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    data = trimesh.Trimesh(vertices, faces, process=False).export(file_type=path.suffix[1:])
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def with_mesh(patient: Vasculature, mesh_path: Path) -> Vasculature:
    return Vasculature(patient.name, dict(patient.vessels), source=str(mesh_path), wall_mesh=mesh_path)


# --------------------------------------------------------------------------- accuracy and scaling
def test_distance_matches_trimesh_within_2mm_of_the_wall(lumen):
    points = near_wall_points(lumen, 1200, 2.0)
    reference = reference_signed_distance(lumen.vertices, lumen.faces, points)
    near = np.abs(reference) <= 2.0
    assert near.sum() > 1000, f"only {near.sum()} points within 2 mm of the wall"
    error = np.abs(mesh_signed_distance(lumen, points[near], device=DEVICE) - reference[near])
    p99 = float(np.percentile(error, 99))
    assert p99 <= P99_TOLERANCE_MM, f"p99 error {p99:.4f} mm > {P99_TOLERANCE_MM} mm (max {error.max():.4f})"
    # Sign: every point farther than float32 rounding from the wall is on the right side.
    sure = np.abs(reference[near]) > 1e-3
    signs = np.sign(mesh_signed_distance(lumen, points[near][sure], device=DEVICE)) == np.sign(reference[near][sure])
    assert np.all(signs), f"{np.sum(~signs)} points with the wrong sign"


@pytest.mark.parametrize("scale", SCALES)
def test_scaled_distance_matches_trimesh_on_the_scaled_mesh(lumen, scale):
    w, h = scale
    factors = np.array([w, w, h])
    points = near_wall_points(lumen, 600, 2.0, seed=1) * factors
    reference = reference_signed_distance(lumen.vertices * factors, lumen.faces, points)
    got = mesh_signed_distance(lumen, points, scale, device=DEVICE)
    near = np.abs(reference) <= 1.0
    assert near.sum() > 200
    error = np.abs(got - reference)
    assert error[near].max() <= SCALED_NEAR_WALL_TOLERANCE_MM, (
        f"scale {scale}: error up to {error[near].max():.2e} mm within 1 mm of the scaled wall "
        f"(tolerance {SCALED_NEAR_WALL_TOLERANCE_MM} mm)"
    )
    within_2mm = np.abs(reference) <= 2.0
    p99 = float(np.percentile(error[within_2mm], 99))
    assert p99 <= P99_TOLERANCE_MM, f"scale {scale}: p99 error {p99:.4f} mm within 2 mm of the scaled wall"
    sure = np.abs(reference) > 1e-3
    assert np.all(np.sign(got[sure]) == np.sign(reference[sure])), f"scale {scale}: wrong signs"


@pytest.mark.parametrize("scale", [(1.0, 1.0), (1.3, 0.7)])
def test_narrow_band_is_exact_near_the_wall_and_a_signed_lower_bound_beyond(patient, lumen, scale):
    """The simulator's mesh field (narrow band B = MESH_BAND_MM) against the float64 reference.

    Near the wall (|reference| < B) it must be exact; beyond, on both sides, it must read +-B:
    the right sign and never more than the true distance, so the solver's skip stays safe.
    """
    field = build_sdf_field([patient], device=DEVICE)
    band = field.data.mesh_band_mm
    assert band == MESH_BAND_MM < field.band_mm
    w, h = scale
    factors = np.array([w, w, h])
    rng = np.random.default_rng(7)
    mesh = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    surface, face = trimesh.sample.sample_surface(mesh, 900, seed=7)
    offset = np.concatenate([rng.uniform(-2.5, 2.5, 600), rng.uniform(2.5, 6.0, 300)])  # near; far outside
    centerline = np.concatenate([v.points_mm for v in patient.vessels.values()])  # far inside (deep lumen)
    points = np.concatenate([surface + mesh.face_normals[face] * offset[:, None], centerline]) * factors
    reference = reference_signed_distance(lumen.vertices * factors, lumen.faces, points)
    got, normal = field.query(points, 0, scale)
    near = np.abs(reference) < band - 1e-3
    far = np.abs(reference) > band + 1e-3
    assert near.sum() > 300 and (far & (reference < 0)).sum() > 50 and (far & (reference > 0)).sum() > 50
    error = np.abs(got - reference)
    assert error[near].max() <= SCALED_NEAR_WALL_TOLERANCE_MM, (
        f"scale {scale}: error up to {error[near].max():.2e} mm within the {band} mm band "
        f"(tolerance {SCALED_NEAR_WALL_TOLERANCE_MM} mm)"
    )
    assert np.allclose(np.linalg.norm(normal[near], axis=1), 1.0, atol=1e-5)
    sure = np.abs(reference) > 1e-3
    assert np.all(np.sign(got[sure]) == np.sign(reference[sure])), f"scale {scale}: wrong signs"
    excess = np.abs(got) - np.abs(reference)
    assert excess.max() <= 1e-4, f"scale {scale}: |field| exceeds the true distance by {excess.max():.2e} mm"
    assert np.allclose(np.abs(got[far]), band, atol=1e-5), f"scale {scale}: far points must read +-{band} mm"


def test_mixed_batch_leaves_the_analytic_patient_unchanged(patient):
    analytic = carotid_y()
    rng = np.random.default_rng(2)
    lo, hi = analytic.bounds_mm()
    points = rng.uniform(lo - 2.0, hi + 2.0, size=(3000, 3))
    alone = build_sdf_field([analytic], device=DEVICE)
    mixed = build_sdf_field([patient, analytic], device=DEVICE)
    for scale in [(1.0, 1.0), *SCALES]:
        d0, n0 = alone.query(points * [scale[0], scale[0], scale[1]], 0, scale)
        d1, n1 = mixed.query(points * [scale[0], scale[0], scale[1]], 1, scale)
        assert np.array_equal(d0, d1) and np.array_equal(n0, n1), f"analytic values changed at scale {scale}"
    lumen = load_lumen_mesh(patient)
    mesh_points = near_wall_points(lumen, 500, 2.0, seed=3)
    d_mixed, _ = mixed.query(mesh_points, 0, (1.0, 1.0))
    assert np.array_equal(d_mixed, mesh_signed_distance(lumen, mesh_points, device=DEVICE))


def test_normals_are_unit_and_point_out_of_the_lumen(patient, lumen):
    field = build_sdf_field([patient], device=DEVICE)
    scale = (0.8, 1.2)
    points = near_wall_points(lumen, 500, 1.0, seed=4) * [0.8, 0.8, 1.2]
    base, normal = field.query(points, 0, scale)
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    step = 0.05
    ahead, _ = field.query(points + step * normal, 0, scale)
    rise = ahead - base
    assert np.median(rise) > 0.95 * step, (
        f"stepping {step} mm along the normal raises the field by {np.median(rise):.4f}"
    )


# --------------------------------------------------------------------------- open outlets
def test_open_outlets_are_capped_and_the_field_is_positive_past_them(patient, lumen):
    raw_vertices, raw_faces = read_mesh_file(patient.wall_mesh)
    raw = trimesh.Trimesh(raw_vertices, raw_faces, process=False)
    assert not raw.is_watertight, "the fixture should be open at its outlets"
    assert lumen.num_caps == 3, f"{lumen.num_caps} outlets capped, expected 3"
    closed = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    assert closed.is_watertight and closed.is_winding_consistent and closed.volume > 0.0
    ends = [(patient.vessels["right_common_carotid"], 0)]
    ends += [(patient.vessels[n], -1) for n in ("right_internal_carotid", "right_external_carotid")]
    for vessel, index in ends:
        end = vessel.points_mm[index]
        outward = end - vessel.points_mm[1 if index == 0 else -2]
        outward /= np.linalg.norm(outward)
        # 3 mm past the terminal point: past the cut (1 mm beyond it), on the centerline's line.
        beyond = mesh_signed_distance(lumen, (end + 3.0 * outward)[None], device=DEVICE)[0]
        before = mesh_signed_distance(lumen, (end - 3.0 * outward)[None], device=DEVICE)[0]
        assert beyond > 1.0, f"{vessel.name}: {beyond:.2f} mm 3 mm beyond its outlet (expected outside)"
        assert before < 0.0, f"{vessel.name}: {before:.2f} mm 3 mm before its outlet (expected inside)"
        # Through the outlet the field is continuous (1-Lipschitz) and turns positive at the cap, about
        # 1 mm past the terminal point. An open rim instead jumps from -R to +R at the opening.
        step = 0.05
        line = end + np.arange(-3.0, 3.0 + step / 2, step)[:, None] * outward
        along = mesh_signed_distance(lumen, line, device=DEVICE)
        jump = float(np.abs(np.diff(along)).max())
        assert jump <= 1.01 * step + 1e-4, f"{vessel.name}: the field jumps by {jump:.3f} mm across the outlet"
        crossing = -3.0 + step * int(np.argmax(along > 0.0))
        assert 0.0 < crossing < 2.0, f"{vessel.name}: the wall is {crossing:.2f} mm past the terminal point"


def test_cap_winds_like_the_surface():
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    top = np.flatnonzero(box.face_normals[:, 2] > 0.5)
    opened = np.delete(box.faces, top, axis=0)
    vertices, faces, loops = cap_open_outlets(box.vertices, opened)
    closed = trimesh.Trimesh(vertices, faces, process=False)
    assert loops == 1 and closed.is_watertight and closed.is_winding_consistent
    assert closed.volume == pytest.approx(8.0)


def open_tube(tmp_path: Path) -> Vasculature:
    """A straight vessel, 60 mm long, radius 3 mm, open at both ends; centerline radii 2.4 mm, 1 mm short."""
    tube = trimesh.creation.cylinder(radius=3.0, height=60.0, sections=48)
    tube.apply_translation([0.0, 0.0, 30.0])
    side = np.abs(tube.face_normals[:, 2]) < 0.5
    path = write_mesh(tmp_path / "tube.stl", tube.vertices, tube.faces[side])
    z = np.linspace(1.0, 59.0, 59)
    points = np.stack([0.0 * z, 0.0 * z, z], axis=1)
    vessel = Vessel("right_common_carotid", points, np.full(len(z), 2.4))
    return Vasculature("tube", {vessel.name: vessel}, source="open tube", wall_mesh=path)


def test_devices_pushed_into_an_outlet_stop_there(tmp_path):
    import torch

    from envs.simulation import BatchSimulator, EpisodeStart

    tube = open_tube(tmp_path)
    assert load_lumen_mesh(tube).num_caps == 2
    sim = BatchSimulator([tube], num_envs=1, device="cpu")
    route = tube.vessels["right_common_carotid"].points_mm
    sim.reset(np.array([0]), [EpisodeStart(0, 1.0, 1.0, route, catheter_inserted_mm=10.0, wire_inserted_mm=30.0)], None)
    # Feed the wire 80 mm in 2 s: its tip would end 50 mm past the outlet at z = 60 mm.
    push = torch.tensor([[0.0, 40.0]], dtype=torch.float64)
    deepest, highest = -np.inf, -np.inf
    for _ in range(20):
        sim.step(push, torch.zeros(1, 2, dtype=torch.float64), 0.1)
        deepest = max(deepest, float(sim.wall_penetration_mm()[0]))
        highest = max(highest, float(sim.x[0, :, 2].max()))
    assert int(sim.fault[0]) == 0, "solver fault"
    assert float(sim.inserted[0, 1]) > 100.0, "the wire was not fed"
    assert float(sim.wire_tip()[0, 2]) > 55.0, "the tip never reached the outlet: the test would prove nothing"
    assert highest <= 60.0, f"a node reached z = {highest:.2f} mm, past the capped outlet at z = 60 mm"
    assert deepest < 0.25, f"nodes penetrated the wall by up to {deepest:.3f} mm"


# --------------------------------------------------------------------------- bad input
def test_shifted_mesh_names_the_vessel_and_the_arc(tmp_path, patient, lumen):
    shifted = write_mesh(tmp_path / "shifted.stl", lumen.vertices + [50.0, 0.0, 0.0], lumen.faces)
    with pytest.raises(VasculatureError, match=r"vessel 'right_common_carotid'.* arc 0\.0 mm") as info:
        build_sdf_field([with_mesh(patient, shifted)], device=DEVICE)
    assert "shifted.stl" in str(info.value) and "frame" in str(info.value)


@pytest.mark.parametrize(
    ("name", "matrix", "hint"),
    [("ras.stl", np.diag([-1.0, -1.0, 1.0]), "LPS"), ("cm.stl", np.eye(3) * 0.1, "cm, not mm")],
)
def test_frame_mistakes_are_named(tmp_path, patient, lumen, name, matrix, hint):
    path = write_mesh(tmp_path / name, lumen.vertices @ matrix.T, lumen.faces)
    with pytest.raises(VasculatureError, match=hint):
        load_lumen_mesh(with_mesh(patient, path))


def test_centerline_past_an_outlet_is_named(tmp_path, patient, lumen):
    mesh = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    ica = patient.vessels["right_internal_carotid"]
    keep = ~np.any(((mesh.vertices - ica.points_mm[-10]) @ (ica.points_mm[-1] - ica.points_mm[-2]) > 0)[mesh.faces], 1)
    path = write_mesh(tmp_path / "short.ply", mesh.vertices, mesh.faces[keep])
    with pytest.raises(VasculatureError, match=r"'right_internal_carotid'.*runs on past an outlet") as info:
        load_lumen_mesh(with_mesh(patient, path))
    # The cut lies at the 10th point from the end, 9 mm before it (points 1 mm apart); the first sample
    # more than ENCLOSURE_TOLERANCE_MM past the ragged cap is at most a voxel (0.7 mm) either side.
    arc, length = (float(x) for x in re.search(r"arc ([\d.]+) mm of ([\d.]+) mm", str(info.value)).groups())
    gap = float(np.linalg.norm(np.diff(ica.points_mm[-10:], axis=0), axis=1).sum())
    assert abs(length - arc - gap) < 0.7 + ENCLOSURE_TOLERANCE_MM, (
        f"arc {arc} of {length} mm, cut {gap:.1f} mm from the end"
    )


def test_corrupt_file_names_the_file(tmp_path, patient):
    path = tmp_path / "lumen.stl"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    before = sorted(tmp_path.iterdir())
    with pytest.raises(VasculatureError, match=r"lumen\.stl.*valid: .*\.stl, \.obj, \.ply, \.vtp"):
        build_sdf_field([with_mesh(patient, path)], device=DEVICE)
    assert sorted(tmp_path.iterdir()) == before, "a failed load left files behind"


def test_unsupported_suffix_and_empty_mesh(tmp_path):
    (tmp_path / "lumen.off").write_text("OFF\n0 0 0\n")
    with pytest.raises(VasculatureError, match=r"lumen\.off.*suffix '\.off'"):
        read_mesh_file(tmp_path / "lumen.off")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(VasculatureError, match=r"empty\.obj"):
        read_mesh_file(tmp_path / "empty.obj")


def test_formats_read_alike(tmp_path, lumen):
    for suffix in (".stl", ".obj"):
        vertices, faces = read_mesh_file(write_mesh(tmp_path / f"lumen{suffix}", lumen.vertices, lumen.faces))
        assert len(faces) == len(lumen.faces) and np.allclose(
            np.sort(vertices, axis=0), np.sort(lumen.vertices, axis=0), atol=1e-4
        )
    vtk = pytest.importorskip("vtkmodules.vtkIOXML")
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    poly = vtkPolyData()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(lumen.vertices, deep=True))
    cells = vtkCellArray()
    offsets = np.arange(0, 3 * len(lumen.faces) + 1, 3, dtype=np.int64)
    cells.SetData(
        numpy_to_vtkIdTypeArray(offsets, deep=True),
        numpy_to_vtkIdTypeArray(lumen.faces.reshape(-1).astype(np.int64), deep=True),
    )
    poly.SetPoints(points)
    poly.SetPolys(cells)
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetFileName(str(tmp_path / "lumen.vtp"))
    writer.SetInputData(poly)
    assert writer.Write() == 1
    vertices, faces = read_mesh_file(tmp_path / "lumen.vtp")
    assert len(faces) == len(lumen.faces) and np.allclose(vertices[faces], lumen.vertices[lumen.faces], atol=1e-9)


def test_inconsistent_and_inward_winding_is_repaired(tmp_path, patient, lumen):
    raw_vertices, raw_faces = read_mesh_file(patient.wall_mesh)
    flipped = raw_faces[:, ::-1].copy()  # wound inwards
    flipped[::7] = flipped[::7, ::-1]  # and every 7th face against its neighbours
    path = write_mesh(tmp_path / "flipped.ply", raw_vertices, flipped)
    repaired = load_lumen_mesh(with_mesh(patient, path))
    assert repaired.num_caps == 3
    points = near_wall_points(lumen, 300, 2.0, seed=5)
    expected = mesh_signed_distance(lumen, points, device=DEVICE)
    got = mesh_signed_distance(repaired, points, device=DEVICE)
    assert np.abs(got - expected).max() < 1e-4, f"repaired mesh differs by {np.abs(got - expected).max():.2e} mm"


def test_scaled_copy_of_a_mesh_patient_is_refused_and_bounds_cover_the_mesh(patient, lumen):
    with pytest.raises(VasculatureError, match="cannot scale the wall mesh"):
        patient.scaled(1.1, 0.9)
    lo, hi = lumen_bounds_mm(patient)
    assert np.all(lo <= lumen.vertices.min(axis=0)) and np.all(hi >= lumen.vertices.max(axis=0))


# --------------------------------------------------------------------------- device
def test_enclosure_check_launches_on_the_device_the_field_is_built_for(monkeypatch, patient):
    """Issue 31: on a GPU machine without a CPU compiler, a launch hard-coded to "cpu" fails.

    The device is passed as a Warp `Device` object, so a launch that ignored it and used the
    string "cpu" is told apart from one that got it, on the CPU alone.
    """
    import warp as wp

    from envs.anatomy import derived, mesh_walls

    device = wp.get_device(DEVICE)
    seen = []
    real = mesh_walls.mesh_signed_distance

    def recording(lumen, points_mm, scale=(1.0, 1.0), device=None):
        seen.append(device)
        return real(lumen, points_mm, scale, device=device)

    monkeypatch.setattr(mesh_walls, "mesh_signed_distance", recording)
    derived.clear()  # the checked mesh is remembered: force the check to run again
    try:
        build_sdf_field([patient], device=device)
        assert seen and all(d is device for d in seen), f"enclosure check launched on {seen}, not {device}"
        seen.clear()
        mesh_walls.check_wall_mesh(patient.wall_mesh, patient, device=device)
        assert seen and all(d is device for d in seen), f"check_wall_mesh launched on {seen}, not {device}"
    finally:
        derived.clear()
