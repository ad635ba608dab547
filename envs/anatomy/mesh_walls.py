"""Vessel walls from a patient's lumen surface mesh: load, check, close the outlets, test enclosure.

A `Vasculature` may name a lumen mesh (`wall_mesh`: STL, OBJ, PLY or VTP, in the patient frame
and in mm, like its centerlines). Its wall field is then the signed distance to that mesh,
evaluated in Warp by `kernels.sdf.mesh_sdf_eval` from the mesh's BVH (nearest triangle within
a narrow band), signed by the side of the nearest face or, where that is ambiguous, by axis rays.
BENCHMARKS.md ("Mesh walls") measures this against a grid sampled trilinearly, and says why the
direct query won.

Reading. STL, OBJ and PLY go through trimesh (https://trimesh.org), VTP through VTK's
`vtkXMLPolyDataReader` (the optional `vtk` package). Any failure, and any mesh that is empty,
non-finite or not made of triangles, is a `VasculatureError` that names the file, what is wrong
and what is valid. Reading never writes anything. Faces wound against their neighbours are
turned (`trimesh.repair.fix_winding`), and a surface wound inwards is flipped.

Open outlets. Segmented lumens are usually open where the vessels were cut. An open boundary
would let a device leave the lumen: across the hole the field changes sign with no wall between.
Each boundary loop is therefore closed by a fan of triangles from the loop's centroid, wound
like its neighbours, so an outlet becomes a flat wall (an end cap). A device that reaches it
stops, as it stops at the ball that closes a centerline's end in the analytic field. A fan is
exact for the planar, star-shaped loops that a cut through a vessel leaves; a folded loop still
closes the surface, so the sign stays right, only the cap's shape is rough.

Enclosure. Every vessel's centerline must lie inside the closed mesh. Each centerline is
sampled every `ENCLOSURE_STEP_MM`; the first sample more than `ENCLOSURE_TOLERANCE_MM` outside
is reported with the vessel and its arc length. The usual causes (another frame: LPS against
RAS negates x and y; cm against mm scales by 10) are tried, and one that fits is named.

Scaling augmentation needs no rebuild: the kernel maps each query back to the unscaled mesh and
is exact near the wall at every scale (see `kernels.sdf.mesh_sdf_eval`). The scaled wall is the
affine image S M of the mesh, S =
diag(w, w, h); for the analytic field radii scale by w, so the two agree exactly only for
w = h, and otherwise differ by under |w - h| r sin(tilt) for a vessel of radius r whose axis
tilts from z.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import trimesh

from envs.anatomy.derived import derived
from envs.anatomy.field_data import DEFAULT_BAND_MM, LumenMesh, single_mesh_field
from envs.anatomy.vasculature import Vasculature, VasculatureError

#: File suffixes a lumen mesh may have, and the reader of each.
MESH_FORMATS: dict[str, str] = {".stl": "trimesh", ".obj": "trimesh", ".ply": "trimesh", ".vtp": "vtk"}
#: Spacing of the centerline samples the enclosure check tests, mm.
ENCLOSURE_STEP_MM = 0.5
#: A centerline sample may lie this far outside the mesh (a cap cut through a centerline's last
#: point, facet error of a coarse mesh) before the mesh is said not to enclose it, mm.
ENCLOSURE_TOLERANCE_MM = 0.25
#: Frame mistakes the enclosure error tries, as (description, matrix applied to the centerlines).
_FRAME_GUESSES = (
    ("the centerlines in LPS and the mesh in RAS, or the reverse (x and y negated)", np.diag([-1.0, -1.0, 1.0])),
    ("the mesh in cm, not mm (a factor of 10)", np.eye(3) * 0.1),
    ("the mesh in m, not mm (a factor of 1000)", np.eye(3) * 1e-3),
    ("the centerlines in cm, not mm", np.eye(3) * 10.0),
)


# --------------------------------------------------------------------------- reading
def read_mesh_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a mesh file, duplicate vertices merged.

    Raises `VasculatureError` naming the file for an unknown suffix, an unreadable file, and a
    mesh that is empty, has non-finite coordinates, is not made of triangles, or whose triangles
    all have zero area.
    """
    path = Path(path)
    valid = f"a triangle surface mesh in mm, one of {', '.join(MESH_FORMATS)}"
    reader = MESH_FORMATS.get(path.suffix.lower())
    if reader is None:
        raise VasculatureError(f"{path}: wall mesh suffix {path.suffix!r} is not supported; valid: {valid}")
    if not path.is_file():
        raise VasculatureError(f"{path}: wall mesh file does not exist; valid: {valid}")
    try:
        if reader == "vtk":
            vertices, faces = _read_vtp(path)
        else:
            loaded = trimesh.load(str(path), file_type=path.suffix.lower()[1:], force="mesh", process=False)
            vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
            faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))))
    except VasculatureError:
        raise
    except Exception as err:  # readers raise anything from ValueError to struct.error on bad bytes
        raise VasculatureError(
            f"{path}: cannot read the wall mesh ({type(err).__name__}: {err}); valid: {valid}"
        ) from err
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise VasculatureError(
            f"{path}: wall mesh has faces of shape {faces.shape}; valid: {valid} with >= 4 triangles"
        )
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise VasculatureError(f"{path}: wall mesh has vertices of shape {vertices.shape}; valid: (V >= 4, 3)")
    bad = ~np.all(np.isfinite(vertices), axis=1)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise VasculatureError(f"{path}: wall mesh vertex {i} is {vertices[i].tolist()}; coordinates must be finite mm")
    faces = faces.astype(np.int64)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise VasculatureError(f"{path}: wall mesh faces index vertices outside [0, {len(vertices)})")
    mesh = trimesh.Trimesh(vertices, faces, process=True, validate=False)
    mesh.update_faces(mesh.nondegenerate_faces(height=1e-9))
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) < 4:
        raise VasculatureError(
            f"{path}: wall mesh has {len(mesh.faces)} triangles of non-zero area; valid: a surface of >= 4"
        )
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _read_vtp(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of a VTK XML PolyData file (polygons are triangulated by `vtkTriangleFilter`)."""
    try:
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.vtkFiltersCore import vtkTriangleFilter
        from vtkmodules.vtkIOXML import vtkXMLPolyDataReader
    except ImportError as err:
        raise VasculatureError(
            f"{path}: reading VTP needs the optional 'vtk' package (pip install vtk), or convert the mesh "
            f"to STL, OBJ or PLY"
        ) from err
    reader = vtkXMLPolyDataReader()
    if not reader.CanReadFile(str(path)):
        raise VasculatureError(f"{path}: not a VTK XML PolyData (.vtp) file")
    reader.SetFileName(str(path))
    reader.Update()
    triangles = vtkTriangleFilter()
    triangles.SetInputConnection(reader.GetOutputPort())
    triangles.PassLinesOff()
    triangles.PassVertsOff()
    triangles.Update()
    poly = triangles.GetOutput()
    if poly is None or poly.GetNumberOfPoints() == 0 or poly.GetPolys().GetNumberOfCells() == 0:
        raise VasculatureError(f"{path}: VTP file holds no polygons")
    vertices = vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)
    connectivity = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).astype(np.int64)
    return vertices, connectivity.reshape(-1, 3)


# --------------------------------------------------------------------------- outlets
def cap_open_outlets(vertices: np.ndarray, faces: np.ndarray, source: str = "<mesh>"):
    """Close every boundary loop by a fan from its centroid; return (vertices, faces, loops).

    A boundary edge is a directed edge (a, b) of a face whose reverse (b, a) no face has. The
    cap triangle (b, a, centroid) holds the reverse, so caps are wound like the surface. A
    vertex with two outgoing boundary edges (a pinched boundary) cannot be chained into loops
    and is an error naming it.
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * len(vertices) + directed[:, 1]
    reverse = directed[:, 1] * len(vertices) + directed[:, 0]
    boundary = directed[~np.isin(reverse, key)]
    if len(boundary) == 0:
        return vertices, faces, 0
    starts, counts = np.unique(boundary[:, 0], return_counts=True)
    if np.any(counts > 1):
        v = int(starts[np.flatnonzero(counts > 1)[0]])
        raise VasculatureError(
            f"{source}: wall mesh boundary is pinched at vertex {v} ({vertices[v].tolist()} mm): two open "
            "edges leave it; valid: open outlets that are simple loops"
        )
    following = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist(), strict=True))
    new_vertices, new_faces, loops = [vertices], [faces], 0
    next_index = len(vertices)
    while following:
        first = next(iter(following))
        loop = [first]
        while True:
            nxt = following.pop(loop[-1], None)
            if nxt is None:
                raise VasculatureError(f"{source}: wall mesh boundary at vertex {loop[-1]} does not close into a loop")
            if nxt == first:
                break
            loop.append(nxt)
        ring = np.array(loop)
        new_vertices.append(vertices[ring].mean(axis=0, keepdims=True))
        new_faces.append(np.stack([np.roll(ring, -1), ring, np.full(len(ring), next_index)], axis=1))
        next_index += 1
        loops += 1
    return np.concatenate(new_vertices), np.concatenate(new_faces), loops


# --------------------------------------------------------------------------- patient meshes
def load_lumen_mesh(vasculature: Vasculature, device=None) -> LumenMesh:
    """The checked, capped wall mesh of a vasculature with `wall_mesh`, remembered by content.

    Raises `VasculatureError` for a bad file (see `read_mesh_file`) and for a mesh that does not
    enclose the centerlines (see `check_encloses`). The enclosure check is a Warp launch on
    `device` (Warp's default when None): pass the device the field is built for, since a GPU
    machine may have no CPU compiler. The product is host arrays, the same on every device.
    """
    if vasculature.wall_mesh is None:
        raise ValueError(f"{vasculature.source}: vasculature {vasculature.name!r} has no wall_mesh")
    return derived("wall_mesh", vasculature, (), lambda: _build_lumen_mesh(vasculature, device))


def lumen_bounds_mm(vasculature: Vasculature, device=None) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box of the lumen: the centerlines inflated by their radii, and the wall mesh."""
    lo, hi = vasculature.bounds_mm()
    if vasculature.wall_mesh is not None:
        mesh_lo, mesh_hi = load_lumen_mesh(vasculature, device=device).bounds_mm()
        lo, hi = np.minimum(lo, mesh_lo), np.maximum(hi, mesh_hi)
    return lo, hi


def check_wall_mesh(mesh_path: str | Path, vasculature: Vasculature, device=None) -> None:
    """Raise `VasculatureError` unless `mesh_path` is a readable lumen mesh enclosing `vasculature`'s
    centerlines (what `scripts/import_patient.py --mesh` checks before writing anything)."""
    candidate = dataclasses.replace(vasculature, wall_mesh=Path(mesh_path))
    _build_lumen_mesh(candidate, device)


def _build_lumen_mesh(vasculature: Vasculature, device) -> LumenMesh:
    lumen = closed_lumen_mesh(vasculature.wall_mesh, vasculature.name)
    check_encloses(vasculature, lumen, device=device)
    return lumen


def closed_lumen_mesh(path: str | Path, name: str) -> LumenMesh:
    """The mesh file read, wound consistently outwards and with its open outlets capped; not checked
    against any centerline (`load_lumen_mesh` does that; `envs.anatomy.mesh_clip` clips to it)."""
    vertices, faces = read_mesh_file(path)
    surface = trimesh.Trimesh(vertices, faces, process=False)
    if not surface.is_winding_consistent:  # a flipped face would make its edges look open
        trimesh.repair.fix_winding(surface)
        faces = np.asarray(surface.faces, dtype=np.int64)
    vertices, faces, caps = cap_open_outlets(vertices, faces, str(path))
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if mesh.volume < 0.0:  # inward wound: the winding number would call the lumen outside
        faces = faces[:, ::-1].copy()
    return LumenMesh(name, str(path), vertices, faces, caps)


def centerline_samples(vasculature: Vasculature) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every ENCLOSURE_STEP_MM along each vessel: (points, vessel index, arc mm)."""
    points, owner, arcs = [], [], []
    for k, vessel in enumerate(vasculature.vessels.values()):
        arc = vessel.arc_length_mm
        samples = np.linspace(0.0, arc[-1], max(2, int(math.ceil(arc[-1] / ENCLOSURE_STEP_MM)) + 1))
        xyz = np.stack([np.interp(samples, arc, vessel.points_mm[:, i]) for i in range(3)], axis=1)
        points.append(xyz)
        owner.append(np.full(len(samples), k))
        arcs.append(samples)
    return np.concatenate(points), np.concatenate(owner), np.concatenate(arcs)


def check_encloses(vasculature: Vasculature, lumen: LumenMesh, device=None) -> None:
    """Raise `VasculatureError` if a centerline leaves the mesh: vessel, arc (mm), point, likely cause.

    The distances are a Warp launch on `device` (Warp's default when None).
    """
    points, owner, arcs = centerline_samples(vasculature)
    distance = mesh_signed_distance(lumen, points, device=device)
    outside = distance > ENCLOSURE_TOLERANCE_MM
    if not np.any(outside):
        return
    names = list(vasculature.vessels)
    # The first vessel in file order, and its first arc, where the centerline is outside.
    i = int(np.flatnonzero(outside)[0])
    vessel = names[owner[i]]
    length = float(arcs[owner == owner[i]][-1])
    hint = "check that mesh and centerlines share one frame (LPS or RAS) and one unit (mm)"
    mine = np.flatnonzero(owner == owner[i])
    if np.all(outside[mine[mine >= i]]) and not vasculature.children(vessel):
        hint = "the centerline runs on past an outlet of the mesh: trim the centerline or extend the mesh"
    for description, matrix in _FRAME_GUESSES:
        moved = mesh_signed_distance(lumen, points @ matrix.T, device=device)
        if np.mean(moved <= ENCLOSURE_TOLERANCE_MM) > 0.95:
            hint = f"the mesh does enclose them if {description}"
            break
    # The field is clamped at the band.
    depth = f"{distance[i]:.2f} mm" if distance[i] < DEFAULT_BAND_MM - 1e-3 else f"at least {DEFAULT_BAND_MM:g} mm"
    raise VasculatureError(
        f"{vasculature.source}: wall mesh {lumen.source} does not enclose the centerline of vessel {vessel!r}: "
        f"it leaves the mesh at arc {arcs[i]:.1f} mm of {length:.1f} mm, point {np.round(points[i], 2).tolist()} "
        f"is {depth} outside ({outside.mean():.0%} of all centerline samples are outside; "
        f"valid: every centerline inside, within {ENCLOSURE_TOLERANCE_MM} mm); {hint}"
    )


def mesh_signed_distance(lumen: LumenMesh, points_mm, scale=(1.0, 1.0), device=None):
    """Signed distance (N,) mm to the wall of `lumen` scaled by S = diag(w, w, h), via the Warp kernel.

    Negative inside, clamped to +`envs.anatomy.field_data.DEFAULT_BAND_MM`. Builds a one-patient
    field per call (`single_mesh_field`) on `device`: for checks and tests; the simulator uses
    `envs.anatomy.sdf.build_sdf_field`.
    """
    field = single_mesh_field(lumen, scale, device=device)
    distance, _ = field.query(np.asarray(points_mm, dtype=np.float64), 0, scale)
    return distance


def reference_signed_distance(vertices: np.ndarray, faces: np.ndarray, points_mm, chunk: int = 64) -> np.ndarray:
    """Float64 reference: trimesh's exact point-triangle distance, with a winding-number sign.

    The nearest point is `trimesh.triangles.closest_point` over every triangle (brute force, no
    spatial index needed); the sign is the generalised winding number summed over the triangles
    by the solid-angle formula of Van Oosterom & Strackee (1983, "The solid angle of a plane
    triangle", IEEE Trans. Biomed. Eng. 30(2)): inside where it exceeds 1/2. For tests and the
    benchmark; cost O(points x triangles).
    """
    points = np.asarray(points_mm, dtype=np.float64)
    tri = vertices[faces]
    centroid = tri.mean(axis=1)
    spread = np.linalg.norm(tri - centroid[:, None, :], axis=2).max(axis=1)
    out = np.empty(len(points))
    for start in range(0, len(points), chunk):
        block = points[start : start + chunk]
        m = len(block)
        # Only triangles whose bounding ball can hold the nearest point: exact, and much faster.
        to_centroid = np.linalg.norm(block[:, None, :] - centroid[None], axis=2)
        upper = (to_centroid + spread[None]).min(axis=1)
        row, face = np.nonzero(to_centroid - spread[None] <= upper[:, None])
        foot = trimesh.triangles.closest_point(tri[face], block[row])
        unsigned = np.full(m, np.inf)
        np.minimum.at(unsigned, row, np.linalg.norm(foot - block[row], axis=1))
        a = tri[None, :, 0, :] - block[:, None, :]
        b = tri[None, :, 1, :] - block[:, None, :]
        c = tri[None, :, 2, :] - block[:, None, :]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        numerator = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
        denominator = (
            la * lb * lc
            + np.einsum("mfi,mfi->mf", a, b) * lc
            + np.einsum("mfi,mfi->mf", b, c) * la
            + np.einsum("mfi,mfi->mf", c, a) * lb
        )
        winding = np.arctan2(numerator, denominator).sum(axis=1) / (2.0 * np.pi)
        out[start : start + m] = np.where(winding > 0.5, -unsigned, unsigned)
    return out
