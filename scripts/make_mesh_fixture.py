"""Write the open-outlet carotid lumen-mesh fixture of `tests/envs/test_mesh_walls.py`.

    python scripts/make_mesh_fixture.py [--out tests/envs/data]

A small sub-tree of shipped patient P01 (generator-made, not patient data): the last 40 mm of the
right common carotid and the first 40 mm and 30 mm of its internal and external branches. Its
analytic lumen is meshed by marching cubes (`envs.anatomy.mesh.lumen_surface_mesh`, 0.7 mm
voxels). The three outlets are then opened the way a segmentation's cuts leave them: every
triangle with a vertex beyond a plane normal to the centerline, `CUT_BEYOND_END_MM` past its
terminal point, is removed. The curves are saved with radii shrunk by `RADIUS_FACTOR` so that
the mesh is wider than they are (the mesh, not the radii, is the wall). Success: two files,
`carotid_open.ply` (binary PLY) and `carotid_open.json` (the patient, `wall_mesh` relative).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

from envs.anatomy.mesh import lumen_surface_mesh
from envs.anatomy.patients import load_patient
from envs.anatomy.vasculature import Vasculature, Vessel
from envs.io_utils import atomic_write_bytes

#: Radii of the saved curves, as a fraction of the radii the mesh was made from.
RADIUS_FACTOR = 0.8
VOXEL_MM = 0.7
#: The cuts lie this far beyond the terminal points, so that the ragged cut clears them (mm).
CUT_BEYOND_END_MM = 1.0
#: (vessel, keep from arc, keep to arc) in mm; None = the vessel's end.
PIECES = (
    ("right_common_carotid", -40.0, None),
    ("right_internal_carotid", 0.0, 40.0),
    ("right_external_carotid", 0.0, 30.0),
)


def carotid_subtree() -> Vasculature:
    """The three-vessel carotid sub-tree of P01 at full radii (unsaved)."""
    source = load_patient("P01")
    vessels = {}
    for name, start, end in PIECES:
        vessel = source.vessels[name]
        arc = vessel.arc_length_mm
        lo = arc[-1] + start if start < 0 else start
        hi = arc[-1] if end is None else end
        keep = (arc >= lo) & (arc <= hi)
        parent = None if name == "right_common_carotid" else "right_common_carotid"
        vessels[name] = Vessel(name, vessel.points_mm[keep], vessel.radii_mm[keep], parent)
    return Vasculature("carotid_fixture", vessels, source="P01 carotid sub-tree")


def open_outlets(mesh: trimesh.Trimesh, vasculature: Vasculature) -> trimesh.Trimesh:
    """Remove the triangles beyond the plane at each terminal centerline point (the cut)."""
    keep = np.ones(len(mesh.faces), dtype=bool)
    ends = [(vasculature.vessels["right_common_carotid"], 0)]
    ends += [(vasculature.vessels[n], -1) for n in ("right_internal_carotid", "right_external_carotid")]
    for vessel, index in ends:
        point = vessel.points_mm[index]
        inward = vessel.points_mm[1 if index == 0 else -2] - point
        normal = -inward / np.linalg.norm(inward)
        beyond = (mesh.vertices - point) @ normal > CUT_BEYOND_END_MM
        near = np.linalg.norm(mesh.vertices - point, axis=1) < 3.0 * float(vessel.radii_mm[index])
        keep &= ~np.any((beyond & near)[mesh.faces], axis=1)
    opened = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    opened.remove_unreferenced_vertices()
    return opened


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("tests/envs/data"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    tree = carotid_subtree()
    mesh = open_outlets(lumen_surface_mesh(tree, VOXEL_MM, device="cpu"), tree)
    mesh_path = args.out / "carotid_open.ply"
    atomic_write_bytes(mesh_path, mesh.export(file_type="ply", encoding="binary"))
    shrunk = Vasculature(
        tree.name,
        {n: Vessel(n, v.points_mm, v.radii_mm * RADIUS_FACTOR, v.parent) for n, v in tree.vessels.items()},
        source=tree.source,
        metadata={"made_by": "scripts/make_mesh_fixture.py", "radius_factor": RADIUS_FACTOR, "voxel_mm": VOXEL_MM},
        wall_mesh=mesh_path,
    )
    shrunk.save_json(args.out / "carotid_open.json")
    print(
        f"wrote {mesh_path} ({mesh_path.stat().st_size / 1024:.0f} kB, {len(mesh.faces)} triangles, "
        f"{len(mesh.outline().entities)} open outlets) and {args.out / 'carotid_open.json'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
