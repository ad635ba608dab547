"""Assembles the flat arrays of a Warp wall field (`kernels.sdf.SdfFieldData`) from its patients.

A field serves several patients at once. Each patient contributes either round cones with their
junction blends (`LumenPrimitives`, built from centerlines by `envs.anatomy.sdf`) or a closed
lumen surface (`LumenMesh`, read and checked by `envs.anatomy.mesh_walls`). This module is the
layer both build on and imports neither, so that the single-mesh field of the enclosure check
(`single_mesh_field`) and the simulator's many-patient field come from the same code, and
imports run one way: sdf -> mesh_walls -> field_data -> kernels.sdf.

Candidate lists. Each patient gets a sparse grid of cells in unscaled coordinates with a list
per (cell, aspect bin). Write gamma = height/width. In unscaled coordinates q, a segment's
scaled distance is w * d_gamma(q), with d_gamma(q) = min_t |M_gamma (q - c(t))| - r(t) and
M_gamma = diag(1, 1, gamma). d_gamma rises monotonically with gamma and is Lipschitz in q, so
over a cell of centre c and an aspect bin [g0, g1] each segment is bounded below by
d_g0(c) - rho_c(g0) and above by d_g1(c) + rho_c(g1), where rho_c is the stretched half
diagonal. A segment is kept for two reasons (the proof is in `_keep_mask`). It can be the
hard minimum within the band: its lower bound is at most min(U, band/w_min), where U is the
least upper bound in the cell. Or it can be the nearest segment of a blend group where that
group's blend differs from the hard min: its lower bound plus the partner group's lower bound
is below 2 rho. The bounds are evaluated by a Warp kernel (`segment_cell_bounds`), first per
block of 4^3 cells to prune, then per cell.

Source: the conservative culling uses the Lipschitz bounds of sphere tracing (Hart 1996,
"Sphere tracing", The Visual Computer 12(10)).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kernels.sdf import (
    BLOCK_CELLS,
    CELLS_PER_BLOCK,
    MESH_BAND_MM,
    NUM_SLOTS,
    SLOT_BITS,
    SdfFieldData,
    SignedDistanceField,
    segment_cell_bounds,
)

#: The paper's augmentation: width and height each scaled by a factor in 0.7-1.3.
DEFAULT_SCALE_RANGE = (0.7, 1.3)
#: Beyond this distance outside the wall (scaled mm) the field returns +band.
DEFAULT_BAND_MM = 5.0
#: Grid cell edge (unscaled mm). Smaller cells give shorter lists and use more memory.
DEFAULT_CELL_MM = 2.0
#: Bins of height/width over its range; each has its own, tighter, candidate lists.
DEFAULT_ASPECT_BINS = 4
#: Slack added to every bound, covering float32 rounding in the kernel (mm).
_BOUND_SLACK_MM = 2e-3
#: Bounded work per chunk of the list build: (block, segment) rows, 64 cells x bins each.
_CHUNK_ROWS = 16384


# --------------------------------------------------------------------------- patients
@dataclass(frozen=True)
class LumenPrimitives:
    """One patient's lumen as round cones (unscaled mm) plus the blends between them.

    `segment_start`/`segment_end` (S, 4): (x, y, z, radius). `segment_vessel` (S,) indexes
    `vessel_names`. `segment_group` (S,) indexes `group_names`, or is -1 for a segment in no
    blend. `blend_groups` (B, 2) are group pairs joined by rolling-ball fillets of radius `blend_mm` (B,).
    """

    name: str
    segment_start: np.ndarray
    segment_end: np.ndarray
    segment_vessel: np.ndarray
    segment_group: np.ndarray
    vessel_names: tuple[str, ...]
    group_names: tuple[str, ...]
    blend_groups: np.ndarray
    blend_mm: np.ndarray

    @property
    def num_segments(self) -> int:
        return len(self.segment_start)


@dataclass(frozen=True)
class LumenMesh:
    """A closed, outward-wound lumen surface (unscaled mm), ready for `kernels.sdf`.

    `vertices` (V, 3) float64, `faces` (F, 3) int64; `num_caps` outlets were closed by fans
    (`cap_open_outlets`); `source` is the file it came from.
    """

    name: str
    source: str
    vertices: np.ndarray
    faces: np.ndarray
    num_caps: int

    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


# --------------------------------------------------------------------------- candidate lists
def _check_range(name: str, value) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}") from err
    if not (0.0 < low <= high and math.isfinite(high)):
        raise ValueError(f"{name} {value!r} must satisfy 0 < low <= high")
    return low, high


def _aspect_edges(width_range, height_range, bins: int) -> np.ndarray:
    """Geometric bin edges of gamma = height/width over the reachable range."""
    low = height_range[0] / width_range[1]
    high = height_range[1] / width_range[0]
    return low * (high / low) ** (np.arange(bins + 1) / bins)


@dataclass
class _PatientLists:
    origin: np.ndarray
    blocks: np.ndarray
    block_table: np.ndarray
    num_blocks: int
    item_list: np.ndarray
    item_value: np.ndarray
    pair_list: np.ndarray
    pair_slots: np.ndarray
    pair_blend_mm: np.ndarray


def _box_pairs(box_lo, box_hi, seg_index, origin, block_mm, blocks) -> np.ndarray:
    """Linear block index * num_segments + segment of every block meeting each segment's box."""
    lo = np.clip(np.floor((box_lo - origin) / block_mm).astype(np.int64), 0, blocks - 1)
    hi = np.clip(np.floor((box_hi - origin) / block_mm).astype(np.int64), -1, blocks - 1)
    span = np.maximum(hi - lo + 1, 0)
    counts = np.prod(span, axis=1)
    owner = np.repeat(np.arange(len(lo)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = span[owner, 0], span[owner, 1]
    ijk = lo[owner] + np.column_stack([offset % sx, (offset // sx) % sy, offset // (sx * sy)])
    linear = (ijk[:, 2] * blocks[1] + ijk[:, 1]) * blocks[0] + ijk[:, 0]
    return linear, seg_index[owner]


def _patient_lists(
    prim: LumenPrimitives, width_range, height_range, band_mm: float, cell_mm: float, bins: int, device
) -> _PatientLists:
    """Sparse grid and candidate lists of one patient (segment indices local to the patient)."""
    edges = _aspect_edges(width_range, height_range, bins)
    start, end = prim.segment_start, prim.segment_end
    num_segments = len(start)
    seg_radius = np.maximum(start[:, 3], end[:, 3])
    band = band_mm / width_range[0]  # the band in units of d_gamma (scaled mm / width)
    block_mm = cell_mm * BLOCK_CELLS
    cell_radius = _stretched_half_diagonal(cell_mm, edges[-1])
    stretch = np.array([1.0, 1.0, 1.0 / edges[0]])
    axis_lo = np.minimum(start[:, :3], end[:, :3])
    axis_hi = np.maximum(start[:, :3], end[:, :3])

    # Boxes of the cell centres each segment can be kept at (see _keep_mask). Rule 1 reaches
    # the band; rule 2 reaches 2 rho past the partner group, but only near that group.
    extent = (seg_radius + band + cell_radius)[:, None] * stretch
    boxes = [(axis_lo - extent, axis_hi + extent, np.arange(num_segments))]
    for (ga, gb), radius in zip(prim.blend_groups, prim.blend_mm, strict=True):
        for mine, other in ((ga, gb), (gb, ga)):
            members = np.flatnonzero(prim.segment_group == mine)
            partner = prim.segment_group == other
            reach = 2.0 * radius + cell_radius
            extra = (seg_radius[members] + reach + seg_radius[partner].max())[:, None] * stretch
            near_lo = axis_lo[partner].min(axis=0) - (reach + 2.0 * seg_radius[partner].max()) * stretch
            near_hi = axis_hi[partner].max(axis=0) + (reach + 2.0 * seg_radius[partner].max()) * stretch
            lo = np.maximum(axis_lo[members] - extra, near_lo)
            hi = np.minimum(axis_hi[members] + extra, near_hi)
            boxes.append((lo, hi, members))
    origin = np.floor(boxes[0][0].min(axis=0) / cell_mm) * cell_mm
    blocks = np.maximum(np.ceil((boxes[0][1].max(axis=0) - origin) / block_mm).astype(np.int64), 1)
    keys = np.unique(
        np.concatenate(
            [
                linear * num_segments + seg
                for linear, seg in (_box_pairs(lo, hi, s, origin, block_mm, blocks) for lo, hi, s in boxes)
            ]
        )
    )
    linear, seg = keys // num_segments, keys % num_segments

    # Block-level cull first (a block's bounds are looser than any of its cells'), then cells.
    block_ijk = np.column_stack(
        [linear % blocks[0], (linear // blocks[0]) % blocks[1], linear // (blocks[0] * blocks[1])]
    )
    block_first = np.flatnonzero(np.diff(np.concatenate([[-1], linear])))
    lower, upper = segment_cell_bounds(
        start,
        end,
        seg,
        origin + block_ijk * block_mm,
        block_mm,
        1,
        edges,
        _stretched_half_diagonal(block_mm, edges),
        device,
    )
    keep = _keep_mask(prim, lower, upper, seg, block_first, band).any(axis=(1, 2))
    linear, seg, block_ijk = linear[keep], seg[keep], block_ijk[keep]
    block_linear, block_first = np.unique(linear, return_index=True)
    block_end = np.append(block_first[1:], len(linear))

    cell_radii = _stretched_half_diagonal(cell_mm, edges)
    kept_block, kept_cell, kept_bin, kept_seg = [], [], [], []
    b0 = 0
    while b0 < len(block_first):
        # Whole blocks per chunk, about _CHUNK_ROWS (block, segment) rows at a time.
        b1 = max(int(np.searchsorted(block_end, block_first[b0] + _CHUNK_ROWS, side="right")), b0 + 1)
        p0, p1 = block_first[b0], block_end[b1 - 1]
        chunk_first = block_first[b0:b1] - p0
        lower, upper = segment_cell_bounds(
            start,
            end,
            seg[p0:p1],
            origin + block_ijk[p0:p1] * block_mm,
            cell_mm,
            BLOCK_CELLS,
            edges,
            cell_radii,
            device,
        )
        keep = _keep_mask(prim, lower, upper, seg[p0:p1], chunk_first, band)
        pair_idx, cell_idx, bin_idx = np.nonzero(keep)
        kept_block.append(b0 + np.searchsorted(chunk_first, pair_idx, side="right") - 1)
        kept_cell.append(cell_idx)
        kept_bin.append(bin_idx)
        kept_seg.append(seg[p0:p1][pair_idx])
        b0 = b1
    block = np.concatenate(kept_block)
    cell = np.concatenate(kept_cell)
    aspect_bin = np.concatenate(kept_bin)
    seg = np.concatenate(kept_seg)

    # Drop blocks whose cells kept nothing; number the rest.
    used, block = np.unique(block, return_inverse=True)
    table = np.full(int(np.prod(blocks)), -1, dtype=np.int32)
    table[block_linear[used]] = np.arange(len(used), dtype=np.int32)
    list_key = (block * CELLS_PER_BLOCK + cell) * bins + aspect_bin

    slot, pair_list, pair_slots, pair_blend = _blend_slots(prim, list_key, seg)
    return _PatientLists(
        origin=origin,
        blocks=blocks,
        block_table=table,
        num_blocks=len(used),
        item_list=list_key,
        item_value=(seg.astype(np.int64) << SLOT_BITS) | slot,
        pair_list=pair_list,
        pair_slots=pair_slots,
        pair_blend_mm=pair_blend,
    )


def _stretched_half_diagonal(edge_mm: float, gamma):
    """Half diagonal of a cube of edge `edge_mm` after stretching z by gamma, plus float slack."""
    return 0.5 * edge_mm * np.sqrt(2.0 + np.asarray(gamma) ** 2) + _BOUND_SLACK_MM


def _keep_mask(prim: LumenPrimitives, lower, upper, seg, block_first, band) -> np.ndarray:
    """(P, cells, bins) mask of the (segment, cell, aspect bin) entries a list must hold.

    `lower`/`upper` (P, cells, bins) bound each row's segment `seg` (P,) over each cell and bin
    (`kernels.sdf.segment_cell_bounds`); rows are sorted into blocks starting at `block_first`.
    Bounds: for q in a cell and gamma in a bin [g0, g1], each segment obeys
    lower_s = d_g0(c) - r(g0) <= d_gamma(q) <= d_g1(c) + r(g1) = upper_s. So the hard min F_h,
    and the minimum g_G of a group G, are at most U = min_s upper_s and U_G = min_{s in G} upper_s.
    Blend terms: a pair (A, B) of radius rho, with group minima a <= b, gives min(a, b) unless
    a + b < 2 rho. Otherwise the foot of x on A's rho-offset, at distance rho - a, has
    d_B >= b - (rho - a) >= rho by the Lipschitz bound, so it is not hidden.
    Rule 1 (hard min): keep s if lower_s <= min(U, band). Wherever the field is within the band
    and no blend wins, the hard argmin s* passes: lower_s* <= F_h <= U and F_h <= band.
    Rule 2 (blends): keep s in group A if lower_s <= U_A (it can be A's minimum) and
    lower_s + min_{s' in B} lower_s' < 2 rho. Wherever a blend differs from min(a, b), both
    groups' nearest segments pass, since then d_sA + d_sB < 2 rho. Their group minima and the
    blend are then exact. A blend that wins below F_h is exact whether or not s* passes.
    Dropped entries can only raise terms: that matters nowhere, or where the result is clamped.
    """
    num_rows = len(seg)
    block_of = np.repeat(np.arange(len(block_first)), np.diff(np.append(block_first, num_rows)))
    least_upper = np.minimum.reduceat(upper, block_first, axis=0)
    keep = lower <= np.minimum(least_upper[block_of], band) + _BOUND_SLACK_MM

    groups = prim.segment_group[seg]
    group_rows, group_lower, group_upper = {}, {}, {}
    for g in np.unique(groups[groups >= 0]):
        rows = np.flatnonzero(groups == g)
        blocks_of_rows, first = np.unique(block_of[rows], return_index=True)
        lowest = np.full((len(block_first),) + lower.shape[1:], np.inf, dtype=lower.dtype)
        lowest[blocks_of_rows] = np.minimum.reduceat(lower[rows], first, axis=0)
        least = np.full_like(lowest, np.inf)
        least[blocks_of_rows] = np.minimum.reduceat(upper[rows], first, axis=0)
        group_rows[int(g)], group_lower[int(g)], group_upper[int(g)] = rows, lowest, least
    for (ga, gb), radius in zip(prim.blend_groups, prim.blend_mm, strict=True):
        for mine, other in ((int(ga), int(gb)), (int(gb), int(ga))):
            if mine not in group_rows or other not in group_rows:
                continue
            rows = group_rows[mine]
            blocks_of_rows = block_of[rows]
            can_be_min = lower[rows] <= group_upper[mine][blocks_of_rows] + _BOUND_SLACK_MM
            can_blend = (
                lower[rows] + group_lower[other][blocks_of_rows] < 2.0 * radius + 2.0 * _BOUND_SLACK_MM
            )
            keep[rows] |= can_be_min & can_blend
    return keep


def _blend_slots(prim: LumenPrimitives, list_key: np.ndarray, seg: np.ndarray):
    """Per item its blend slot; per list the blend pairs among the groups it holds."""
    num_groups = max(len(prim.group_names), 1)
    group = prim.segment_group[seg].astype(np.int64)
    slot = np.zeros(len(seg), dtype=np.int64)
    blended = group >= 0
    codes = np.unique(list_key[blended] * num_groups + group[blended])
    code_list, code_group = codes // num_groups, codes % num_groups
    rank = np.arange(len(codes)) - np.searchsorted(code_list, code_list, side="left")
    code_slot = rank + 1
    if len(codes) and code_slot.max() >= NUM_SLOTS:
        worst = int(np.argmax(code_slot))
        raise ValueError(
            f"patient {prim.name!r}: a grid cell sees {int(code_slot[worst])} blend groups, more than the "
            f"{NUM_SLOTS - 1} slots a list has; use a smaller cell_mm"
        )
    slot[blended] = code_slot[np.searchsorted(codes, list_key[blended] * num_groups + group[blended])]
    pair_list, pair_slots, pair_blend = [], [], []
    for (ga, gb), width in zip(prim.blend_groups, prim.blend_mm, strict=True):
        lists_a = code_list[code_group == ga]
        lists_b = code_list[code_group == gb]
        common = np.intersect1d(lists_a, lists_b, assume_unique=True)
        if not len(common):
            continue
        slot_a = code_slot[np.searchsorted(codes, common * num_groups + ga)]
        slot_b = code_slot[np.searchsorted(codes, common * num_groups + gb)]
        pair_list.append(common)
        pair_slots.append(slot_a | (slot_b << SLOT_BITS))
        pair_blend.append(np.full(len(common), width))
    if pair_list:
        return slot, np.concatenate(pair_list), np.concatenate(pair_slots), np.concatenate(pair_blend)
    return slot, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)


def _mesh_patient_lists() -> _PatientLists:
    """The analytic part of a mesh patient: one empty block, so its lookups never find a list."""
    empty = np.zeros(0, np.int64)
    return _PatientLists(
        origin=np.zeros(3),
        blocks=np.ones(3, np.int64),
        block_table=np.full(1, -1, np.int32),
        num_blocks=0,
        item_list=empty,
        item_value=empty,
        pair_list=empty,
        pair_slots=empty,
        pair_blend_mm=np.zeros(0),
    )


def build_field_data(
    primitives: Sequence[LumenPrimitives | LumenMesh],
    *,
    width_range=DEFAULT_SCALE_RANGE,
    height_range=DEFAULT_SCALE_RANGE,
    band_mm: float = DEFAULT_BAND_MM,
    cell_mm: float = DEFAULT_CELL_MM,
    aspect_bins: int = DEFAULT_ASPECT_BINS,
    mesh_band_mm: float | None = None,
    device=None,
) -> SdfFieldData:
    """Concatenate the segments, grids and candidate lists of several patients into one field.

    `device` is the Warp device that evaluates the bounds of the list build. A `LumenMesh`
    patient contributes its mesh and no segments (`kernels.sdf.SdfFieldData`); the analytic
    patients' arrays are the same as without it, up to the offsets of their block tables.
    `mesh_band_mm` is the narrow band of the mesh walls (exact within it, +-band beyond it;
    default `kernels.sdf.MESH_BAND_MM`, at most `band_mm`).
    """
    if not primitives:
        raise ValueError("build_field_data needs at least one patient")
    width_range = _check_range("width_range", width_range)
    height_range = _check_range("height_range", height_range)
    if not (math.isfinite(band_mm) and band_mm > 0.0):
        raise ValueError(f"band_mm {band_mm!r} must be > 0 mm")
    if not (math.isfinite(cell_mm) and 0.1 <= cell_mm <= 50.0):
        raise ValueError(f"cell_mm {cell_mm!r} must be in [0.1, 50] mm")
    if not (isinstance(aspect_bins, int) and 1 <= aspect_bins <= 64):
        raise ValueError(f"aspect_bins {aspect_bins!r} must be an int in [1, 64]")
    if height_range[0] / width_range[1] == height_range[1] / width_range[0]:
        aspect_bins = 1

    is_mesh = [isinstance(p, LumenMesh) for p in primitives]
    per_patient = [
        _mesh_patient_lists()
        if mesh
        else _patient_lists(p, width_range, height_range, band_mm, cell_mm, aspect_bins, device)
        for p, mesh in zip(primitives, is_mesh, strict=True)
    ]
    lists_per_block = CELLS_PER_BLOCK * aspect_bins
    analytic = [p for p, mesh in zip(primitives, is_mesh, strict=True) if not mesh]
    seg_offset = np.cumsum([0] + [0 if mesh else p.num_segments for p, mesh in zip(primitives, is_mesh, strict=True)])
    block_offset = np.cumsum([0] + [p.num_blocks for p in per_patient])
    table_offset = np.cumsum([0] + [len(p.block_table) for p in per_patient])
    num_lists = int(block_offset[-1]) * lists_per_block

    tables, item_list, item_value, pair_list, pair_slots, pair_blend = [], [], [], [], [], []
    for i, lists in enumerate(per_patient):
        tables.append(np.where(lists.block_table >= 0, lists.block_table + block_offset[i], -1))
        item_list.append(lists.item_list + block_offset[i] * lists_per_block)
        item_value.append(lists.item_value + (int(seg_offset[i]) << SLOT_BITS))
        pair_list.append(lists.pair_list + block_offset[i] * lists_per_block)
        pair_slots.append(lists.pair_slots)
        pair_blend.append(lists.pair_blend_mm)
    item_list, item_value = np.concatenate(item_list), np.concatenate(item_value)
    order = np.lexsort((item_value, item_list))
    pair_list = np.concatenate(pair_list)
    pair_order = np.argsort(pair_list, kind="stable")

    def starts(keys: np.ndarray) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(np.bincount(keys, minlength=num_lists))]).astype(np.int32)

    no_segments = np.zeros((0, 4))
    data = SdfFieldData(
        segment_start=np.concatenate([no_segments] + [p.segment_start for p in analytic]),
        segment_end=np.concatenate([no_segments] + [p.segment_end for p in analytic]),
        block_table=np.concatenate(tables).astype(np.int32),
        patient_grid_origin=np.array([p.origin for p in per_patient]),
        patient_grid_blocks=np.array([p.blocks for p in per_patient], dtype=np.int32),
        patient_block_table_start=table_offset[:-1].astype(np.int32),
        list_start=starts(item_list),
        list_items=item_value[order].astype(np.int32),
        list_pair_start=starts(pair_list),
        pair_slots=np.concatenate(pair_slots)[pair_order].astype(np.int32),
        pair_blend_mm=np.concatenate(pair_blend)[pair_order],
        cell_mm=float(cell_mm),
        band_mm=float(band_mm),
        width_range=width_range,
        height_range=height_range,
        num_aspect_bins=aspect_bins,
        patient_names=tuple(p.name for p in primitives),
        patient_mesh_vertices=tuple(p.vertices if m else None for p, m in zip(primitives, is_mesh, strict=True))
        if any(is_mesh)
        else (),
        patient_mesh_faces=tuple(p.faces if m else None for p, m in zip(primitives, is_mesh, strict=True))
        if any(is_mesh)
        else (),
        mesh_band_mm=min(float(band_mm), MESH_BAND_MM) if mesh_band_mm is None else float(mesh_band_mm),
    )
    data.validate()
    return data


def single_mesh_field(
    lumen: LumenMesh, scale=(1.0, 1.0), band_mm: float = DEFAULT_BAND_MM, mesh_band_mm: float | None = None, device=None
):
    """A `SignedDistanceField` of one mesh at one fixed scale (width, height), built on `device`.

    What the enclosure check (`envs.anatomy.mesh_walls.check_encloses`) and the mesh tests
    query; the simulator builds its many-patient field with `envs.anatomy.sdf.build_sdf_field`.
    Its narrow band is the whole band unless `mesh_band_mm` says otherwise: the checks report
    how far outside a centerline runs, up to `band_mm`, and cost little next to a simulation.
    """
    w, h = scale
    data = build_field_data(
        [lumen],
        width_range=(w, w),
        height_range=(h, h),
        band_mm=band_mm,
        mesh_band_mm=band_mm if mesh_band_mm is None else mesh_band_mm,
        device=device,
    )
    return SignedDistanceField(data, device=device)
