"""Tests of `envs.anatomy.mesh`: the marching-cubes lumen surface and its export."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from envs.anatomy.mesh import EXPORT_FORMATS, export_mesh, lumen_surface_mesh
from envs.anatomy.sdf import signed_distance
from envs.anatomy.vasculature import Vasculature, Vessel
from tests.kernels.test_sdf import carotid_y, tapered_tube

DEVICE = "cpu"
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def y_mesh() -> trimesh.Trimesh:
    return lumen_surface_mesh(carotid_y(), 0.3, device=DEVICE)


def test_mesh_is_one_watertight_outward_oriented_volume(y_mesh):
    assert y_mesh.is_watertight, "lumen mesh has open edges"
    assert y_mesh.is_winding_consistent, "lumen mesh winding is inconsistent"
    assert y_mesh.is_volume, "lumen mesh is not a volume"
    assert y_mesh.volume > 0.0, f"volume {y_mesh.volume:.1f} mm^3: normals point inwards"
    parts = len(y_mesh.split(only_watertight=False))
    assert parts == 1, f"lumen mesh has {parts} connected components, expected 1"
    # Outward: stepping along a vertex normal leaves the lumen.
    probe = y_mesh.vertices[::50] + 0.2 * y_mesh.vertex_normals[::50]
    outside = signed_distance(carotid_y(), probe, device=DEVICE)
    assert np.mean(outside > 0.0) > 0.99, f"only {np.mean(outside > 0):.1%} of outward probes are outside"


def test_vertices_lie_on_the_zero_level_set(y_mesh):
    distance = np.abs(signed_distance(carotid_y(), y_mesh.vertices, device=DEVICE))
    p99, worst = np.percentile(distance, 99), distance.max()
    assert p99 < 0.01 and worst < 0.05, f"|SDF| at 0.3 mm mesh vertices: p99 {p99:.4f}, max {worst:.4f} mm"


def test_tube_volume_matches_the_round_cone():
    vasculature = tapered_tube()
    mesh = lumen_surface_mesh(vasculature, 0.25, device=DEVICE)
    vessel = vasculature.vessels["right_common_carotid"]
    a, b = vessel.points_mm[0], vessel.points_mm[-1]
    ra, rb = vessel.radii_mm[0], vessel.radii_mm[-1]
    length = np.linalg.norm(b - a)
    sin = (ra - rb) / length
    # Hull of two balls: a frustum between the tangent circles plus the two spherical caps.
    ha, hb = ra * (1 - sin), rb * (1 + sin)  # cap heights beyond the tangent planes
    ta, tb = ra * np.sqrt(1 - sin * sin), rb * np.sqrt(1 - sin * sin)  # tangent circle radii
    frustum_height = length + ra * sin - rb * sin
    frustum = np.pi * frustum_height / 3.0 * (ta * ta + ta * tb + tb * tb)
    caps = np.pi * ha * ha * (3 * ra - ha) / 3.0 + np.pi * hb * hb * (3 * rb - hb) / 3.0
    expected = frustum + caps
    assert abs(mesh.volume - expected) / expected < 0.005, f"volume {mesh.volume:.1f} vs {expected:.1f} mm^3"


@pytest.mark.parametrize("suffix", sorted(EXPORT_FORMATS))
def test_export_round_trip(y_mesh, tmp_path, suffix):
    path = export_mesh(y_mesh, tmp_path / f"lumen{suffix}")
    loaded = trimesh.load(path, force="mesh")
    assert len(loaded.faces) == len(y_mesh.faces), (
        f"{suffix}: {len(loaded.faces)} faces, wrote {len(y_mesh.faces)}"
    )
    assert loaded.is_watertight, f"{suffix}: reloaded mesh is not watertight"
    assert abs(loaded.volume - y_mesh.volume) < 1e-3 * y_mesh.volume, f"{suffix}: volume {loaded.volume:.2f}"
    assert np.abs(loaded.bounds - y_mesh.bounds).max() < 1e-3, f"{suffix}: bounds moved"


def test_bad_suffix_and_voxel_raise_clear_errors(y_mesh, tmp_path):
    with pytest.raises(ValueError, match=r"suffix '\.ply' is not one of \.stl, \.obj, \.glb"):
        export_mesh(y_mesh, tmp_path / "lumen.ply")
    assert not (tmp_path / "lumen.ply").exists()
    with pytest.raises(ValueError, match=r"voxel_mm 0\.01 must be in \[0\.05, 5\] mm"):
        lumen_surface_mesh(carotid_y(), 0.01)


def test_export_script_writes_the_file_and_rejects_unknown_suffixes(tmp_path):
    source = tmp_path / "tube.json"
    points = np.column_stack([np.zeros(21), np.zeros(21), np.linspace(0, 20, 21)])
    Vasculature("tube", {"abdominal_aorta": Vessel("abdominal_aorta", points, np.full(21, 4.0))}).save_json(
        source
    )
    script = [
        sys.executable,
        str(REPO / "scripts" / "export_mesh.py"),
        "--file",
        str(source),
        "--device",
        DEVICE,
    ]
    done = subprocess.run(
        [*script, "--out", str(tmp_path / "tube.stl"), "--voxel-mm", "1.0"], capture_output=True
    )
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    assert "watertight" in done.stdout.decode() and (tmp_path / "tube.stl").stat().st_size > 0
    failed = subprocess.run([*script, "--out", str(tmp_path / "tube.xyz")], capture_output=True)
    assert failed.returncode != 0 and b"is not one of .stl, .obj, .glb" in failed.stderr
