"""Watertight lumen surface mesh of a vasculature: marching cubes over its analytic SDF.

The signed distance of `envs.anatomy.sdf` (round cones between centerline points, with smooth
blends at bifurcations) is sampled on a regular lattice of `voxel_mm`, only near the wall. The
zero level set is then extracted with the marching cubes of Lewiner et al. (2003, "Efficient
implementation of marching cubes' cases with topological guarantees", J. Graphics Tools 8(2)),
as implemented in `skimage.measure.marching_cubes`. This is preferred over sweeping tubes, which
self-intersect where the centerline bends more tightly than its radius, and over stEVE's stamped
spheres, which scallop the wall.

Sampling only near the wall. The lattice is cut into tiles of 8^3 samples. A tile is sampled
only if |SDF| at its centre is at most its half diagonal plus one voxel diagonal. The SDF is
1-Lipschitz, so every lattice edge that the surface crosses has both ends in sampled tiles, and
every tile left out has one sign throughout. Tiles left out are filled with that sign.
Marching cubes then runs over chunks of 64^3 cells that share their boundary sample layers, so
vertices on a shared face come out bit-identical and are merged. The result is a single
watertight, consistently wound surface with outward normals.

Cost. A full patient (~1 m of centerline, ~25 vessels) at the default 0.5 mm voxel samples a
few million points (one Warp launch per million) and meshes in seconds. Memory grows with the
wall area, not the bounding box.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from envs.anatomy.mesh_walls import lumen_bounds_mm
from envs.anatomy.sdf import DEFAULT_BLEND_FACTOR, DEFAULT_SIMPLIFY_TOLERANCE_MM, build_sdf_field
from envs.anatomy.vasculature import Vasculature
from envs.io_utils import atomic_write_bytes

#: Default lattice spacing, mm (its wall error and cost: BENCHMARKS.md, "Design measurements moved from
#: module docstrings").
DEFAULT_VOXEL_MM = 0.5
#: Samples along each edge of a tile (the unit of "near the wall" sampling).
TILE_SAMPLES = 8
#: Tiles along each edge of a marching-cubes chunk.
CHUNK_TILES = 8
#: Points per SDF launch, to bound host memory.
_QUERY_BATCH = 1 << 20


def lumen_surface_mesh(
    vasculature: Vasculature,
    voxel_mm: float = DEFAULT_VOXEL_MM,
    *,
    blend_factor: float = DEFAULT_BLEND_FACTOR,
    simplify_tolerance_mm: float = DEFAULT_SIMPLIFY_TOLERANCE_MM,
    device=None,
) -> trimesh.Trimesh:
    """The lumen wall of `vasculature` (unscaled, mm) as a watertight `trimesh.Trimesh`.

    `voxel_mm` is the sampling lattice spacing, in [0.05, 5] mm. The wall error falls with its
    square. `blend_factor` and `simplify_tolerance_mm` are passed to the SDF build. `device` is
    the Warp device that evaluates the SDF (default: Warp's default device).
    """
    if not isinstance(vasculature, Vasculature):
        raise TypeError(f"expected a Vasculature, got {type(vasculature).__name__}")
    if not (isinstance(voxel_mm, int | float) and 0.05 <= voxel_mm <= 5.0):
        raise ValueError(f"voxel_mm {voxel_mm!r} must be in [0.05, 5] mm")
    voxel_mm = float(voxel_mm)
    tile_reach = (0.5 * TILE_SAMPLES + 1.0) * math.sqrt(3.0) * voxel_mm
    field = build_sdf_field(
        vasculature,
        width_range=(1.0, 1.0),
        height_range=(1.0, 1.0),
        band_mm=1.5 * tile_reach + 1.0,
        blend_factor=blend_factor,
        simplify_tolerance_mm=simplify_tolerance_mm,
        device=device,
    )

    def sdf(points: np.ndarray) -> np.ndarray:
        out = np.empty(len(points), dtype=np.float32)
        for i in range(0, len(points), _QUERY_BATCH):
            out[i : i + _QUERY_BATCH], _ = field.query(points[i : i + _QUERY_BATCH], 0, (1.0, 1.0))
        return out

    lo, hi = lumen_bounds_mm(vasculature, device=device)
    origin = lo - 2.0 * voxel_mm
    tiles = np.ceil((hi + 2.0 * voxel_mm - origin) / (voxel_mm * TILE_SAMPLES)).astype(np.int64) + 1
    tile_ijk = np.stack(np.meshgrid(*[np.arange(n) for n in tiles], indexing="ij"), axis=-1).reshape(-1, 3)
    centre_d = sdf(origin + (tile_ijk * TILE_SAMPLES + 0.5 * TILE_SAMPLES) * voxel_mm)
    active = np.abs(centre_d) <= tile_reach

    # Value tile per lattice tile: 0 = all outside, 1 = all inside, 2 + i = the i-th sampled tile.
    tile_value = np.where(centre_d > 0.0, 0, 1).astype(np.int64)
    tile_value[active] = 2 + np.arange(int(active.sum()))
    tile_value = tile_value.reshape(tuple(tiles))
    local = np.stack(np.meshgrid(*[np.arange(TILE_SAMPLES)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    samples = (tile_ijk[active, None, :] * TILE_SAMPLES + local[None]).reshape(-1, 3)
    values = sdf(origin + samples * voxel_mm).reshape(-1, TILE_SAMPLES, TILE_SAMPLES, TILE_SAMPLES)
    # No sample exactly on the wall: it would give zero-area triangles.
    values[values == 0.0] = 1e-6 * voxel_mm
    fill = np.float32(tile_reach)
    values = np.concatenate(
        [np.full((1,) + values.shape[1:], fill), np.full((1,) + values.shape[1:], -fill), values]
    )

    vertices, faces, num_vertices = [], [], 0
    edge = CHUNK_TILES * TILE_SAMPLES
    for chunk in np.ndindex(*[int(math.ceil((n - 1) / CHUNK_TILES)) for n in tiles]):
        t0 = np.array(chunk) * CHUNK_TILES
        # The chunk's tiles plus the next tile along each axis, for the shared sample layer.
        ids = np.zeros((CHUNK_TILES + 1,) * 3, dtype=np.int64)
        view = tile_value[
            t0[0] : t0[0] + CHUNK_TILES + 1, t0[1] : t0[1] + CHUNK_TILES + 1, t0[2] : t0[2] + CHUNK_TILES + 1
        ]
        ids[: view.shape[0], : view.shape[1], : view.shape[2]] = view
        if ids.max() < 2:
            continue
        grid = (
            values[ids]
            .transpose(0, 3, 1, 4, 2, 5)
            .reshape((CHUNK_TILES + 1) * TILE_SAMPLES, -1, (CHUNK_TILES + 1) * TILE_SAMPLES)
        )
        grid = grid[: edge + 1, : edge + 1, : edge + 1]
        if grid.min() > 0.0 or grid.max() < 0.0:
            continue
        verts, tris, _, _ = marching_cubes(grid, level=0.0, allow_degenerate=False)
        vertices.append(origin + (verts.astype(np.float64) + t0 * TILE_SAMPLES) * voxel_mm)
        faces.append(tris + num_vertices)
        num_vertices += len(verts)
    if not faces:
        raise ValueError(f"{vasculature.source}: the lumen of {vasculature.name!r} produced no surface")
    mesh = trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0.0:
        mesh.invert()
    return mesh


#: File suffixes `export_mesh` writes, and the trimesh exporter for each.
EXPORT_FORMATS: dict[str, str] = {".stl": "stl", ".obj": "obj", ".glb": "glb"}


def export_mesh(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write `mesh` (mm) to `path` as STL, OBJ or GLB, chosen by the suffix; written atomically."""
    path = Path(path)
    file_type = EXPORT_FORMATS.get(path.suffix.lower())
    if file_type is None:
        raise ValueError(
            f"cannot export a mesh to {str(path)!r}: suffix {path.suffix!r} is not one of "
            f"{', '.join(EXPORT_FORMATS)}"
        )
    data = mesh.export(file_type=file_type)
    atomic_write_bytes(path, data.encode("utf-8") if isinstance(data, str) else data)
    return path
