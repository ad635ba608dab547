"""Signed distance to the vessel lumen wall, evaluated inside Warp kernels (CPU or CUDA).

The rod simulator calls `sdf_eval` from its own kernels for every device node at every sub-step,
for a batch of environments that each have their own patient and their own augmentation scale.
One `SdfField` struct holds every patient of the batch, so one launch serves them all.

Geometry. The lumen is a union of round cones, one per pair of consecutive centerline points
(a, r_a), (b, r_b): the convex hull of the two balls, also the union of the balls whose centre and
radius are interpolated linearly between them. Its signed distance is exact inside and outside:
d(p) = min over t in [0, 1] of |p - c(t)| - r(t). The minimiser, clamped to the segment, gives the
nearest ball (`round_cone_nearest_ball`); the gradient is the unit vector from its centre to p.

Combining segments. Segments of a vessel, and vessels that continue each other almost straight, are
combined by a hard min: exact outside the lumen and on its wall, and inside it under-estimates the
depth near the inner crease of a bend by under 1 % of the depth for smooth centerlines. At a junction
(a branch with its parent, or two branches leaving the same point) a hard min has a sharp crotch, and
the hidden parts of each tube's wall act as phantom walls inside the lumen. Such pairs of branch groups
are combined by a rolling-ball blend of radius rho (Rossignac & Requicha 1984, "Constant-radius
blending in solid modeling"): the complement W of the two tubes is replaced by its morphological
opening by a ball (Serra 1982, "Image Analysis and Mathematical Morphology", Academic Press). With
a, b the exact SDFs of the tubes and W' = {a >= rho} and {b >= rho} the eroded complement,

    F = min(a, b)             where a >= rho and b >= rho,
    F = rho - dist(x, W')     elsewhere.

dist(x, W'), with a <= b: if the foot x + (rho - a) grad a of x on {a = rho} has b >= rho, then
F = a. Otherwise the nearest point of W' lies on the rim {a = rho, b = rho}, found by a few
Gauss-Newton projections onto the rim, each followed by a slide along its tangent towards x
(`_fillet_rim_point`), from four starts around the circle where the two offset nearest balls cross
(the rim is a closed curve with several local minima). F < min(a, b) needs a + b < 2 rho, so the rim
search runs only within about one blend radius of a seam. At a joint turning by theta the ball adds
rho (1 / cos(theta / 2) - 1), 0.01 rho at 18 degrees, so near-straight joints do not bulge.

Scaling. The augmentation scales x, y and the radii by `width` and z by `height` (S = diag(w, w, h)),
so the scaled lumen keeps circular cross-sections and is not an affine image of the unscaled one. The
kernel transforms the few candidate segments on the fly, so the field is exact at every scale, up to
float32 rounding and the builder's centerline simplification (0.02 mm by default).

Acceleration. Each patient has a sparse uniform grid in unscaled coordinates: a dense table of blocks
of 4^3 cells (empty blocks are -1), and per (cell, aspect bin) a CSR list of the segments that can
decide the field there. With gamma = height/width, d_scaled(S q) = w * d_gamma(q), where d_gamma is the
distance with z stretched by gamma; d_gamma rises monotonically with gamma and is Lipschitz in q, so a
list built for a range of gamma bounds every scale in it, and the kernel picks its list from the env's
gamma. `envs.anatomy.sdf` builds the lists and proves them conservative: wherever the true field is
below +band_mm (every point inside the lumen included), the field over the list equals the field over
all segments. Beyond the band, and outside every block, the result is clamped to +band_mm. The sign
is right everywhere: a point inside the lumen always has a segment containing it on its list.

Blend slots. Each list item packs a segment index with a 4-bit slot: 0 is "hard min only"; 1 to 15
collect the minimum, and its segment, of one blend group (a branch head, or a parent's head or body).
Each list names its blend pairs (two slots and a radius). After the candidate loop the kernel
evaluates each pair's rolling-ball term from the two groups' nearest segments and takes the normal of
the winning term: the nearest ball's, or the direction to the rim point.

Mesh patients. A patient whose `Vasculature.wall_mesh` names a lumen mesh has no segments; its
`patient_mesh` entry is the id of a `wp.Mesh` of the closed, outward-wound surface that
`envs.anatomy.mesh_walls` makes, and `sdf_eval` hands its queries to `mesh_sdf_eval` (nearest
point from the BVH within a narrow band of `mesh_band_mm`, exact scaled distance inside it, the
band's value with the right sign beyond it). The analytic patients of the same batch take the same
code path as before, bit for bit. Why direct mesh queries rather than a grid of their values, and
why the narrow band: BENCHMARKS.md, "Mesh walls".

Design choices (analytic field rather than a baked `wp.Volume`, rolling ball rather than a smooth
min): docs/design.md. Units are millimetres. Coordinates are in the patient frame (+z cranial,
+x patient-left, -y anterior), scaled about its origin as `Vasculature.scaled` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

#: Cells along each edge of a grid block; a block holds BLOCK_CELLS**3 cells.
BLOCK_CELLS = 4
CELLS_PER_BLOCK = BLOCK_CELLS**3
#: Bits of a list item that hold the blend slot; the segment index is stored above them.
SLOT_BITS = 4
NUM_SLOTS = 1 << SLOT_BITS
MAX_SEGMENTS = (1 << (31 - SLOT_BITS)) - 1

_BLOCK_CELLS = wp.constant(BLOCK_CELLS)
_CELLS_PER_BLOCK = wp.constant(CELLS_PER_BLOCK)
_SLOT_BITS = wp.constant(SLOT_BITS)
_SLOT_MASK = wp.constant(NUM_SLOTS - 1)
_FAR = wp.constant(1.0e30)
#: Default narrow band of a mesh wall (scaled mm): within it the field is exact, beyond it it is
#: +-MESH_BAND_MM (`mesh_sdf_eval`). 2 mm covers the accuracy checks (within 2 mm of the wall)
#: and leaves a device node of radius up to 1 mm 1 mm of provable clearance for the solver's skip.
MESH_BAND_MM = 2.0
#: Rim search (see `_fillet_rim_point`): start points, Gauss-Newton steps from each, the largest
#: step (in offset-ball radii) and the convergence tolerance (mm per mm of radius). The host
#: twin in `envs.anatomy.sdf` uses the same numbers.
RIM_STARTS = 4
RIM_STEPS = 4
RIM_MAX_STEP = 0.5
RIM_TOLERANCE_MM = 2.0e-3
_RIM_STARTS = wp.constant(RIM_STARTS)
_RIM_STEPS = wp.constant(RIM_STEPS)
_RIM_MAX_STEP = wp.constant(RIM_MAX_STEP)
_RIM_TOLERANCE_MM = wp.constant(RIM_TOLERANCE_MM)

_slot_floats = wp.types.vector(length=NUM_SLOTS, dtype=wp.float32)
_slot_ints = wp.types.vector(length=NUM_SLOTS, dtype=wp.int32)


@wp.struct
class SdfField:
    """Device arrays of the lumen SDF of a batch of patients (see `SdfFieldData` for each field)."""

    segment_start: wp.array(dtype=wp.vec4)
    segment_end: wp.array(dtype=wp.vec4)
    block_table: wp.array(dtype=wp.int32)
    patient_grid_origin: wp.array(dtype=wp.vec3)
    patient_grid_blocks: wp.array(dtype=wp.vec3i)
    patient_block_table_start: wp.array(dtype=wp.int32)
    list_start: wp.array(dtype=wp.int32)
    list_items: wp.array(dtype=wp.int32)
    list_pair_start: wp.array(dtype=wp.int32)
    pair_slots: wp.array(dtype=wp.int32)
    pair_blend_mm: wp.array(dtype=wp.float32)
    patient_mesh: wp.array(dtype=wp.uint64)
    cell_mm: wp.float32
    band_mm: wp.float32
    mesh_band_mm: wp.float32
    log_aspect_min: wp.float32
    aspect_bins_per_log: wp.float32
    num_aspect_bins: wp.int32


# --------------------------------------------------------------------------- geometry funcs
@wp.func
def round_cone_nearest_ball(p: wp.vec3, a: wp.vec3, radius_a: float, b: wp.vec3, radius_b: float) -> wp.vec4:
    """The ball of the round cone (a, radius_a)-(b, radius_b) nearest p: (p - centre, radius).

    The signed distance is |p - centre| - radius; its gradient is (p - centre) normalised.
    """
    axis = b - a
    length_sq = wp.dot(axis, axis)
    pa = p - a
    centre = a
    radius = radius_a
    if length_sq > 1.0e-12:
        length = wp.sqrt(length_sq)
        slope = (radius_a - radius_b) / length
        if wp.abs(slope) < 1.0:
            along = wp.dot(pa, axis) / length
            across = wp.sqrt(wp.max(wp.dot(pa, pa) - along * along, 0.0))
            t = wp.clamp(along - slope * across / wp.sqrt(1.0 - slope * slope), 0.0, length)
            centre = a + axis * (t / length)
            radius = radius_a - slope * t
        elif wp.length(p - b) - radius_b < wp.length(pa) - radius_a:
            # One ball contains the other: the cone is the bigger ball.
            centre = b
            radius = radius_b
    elif radius_b > radius_a:
        centre = b
        radius = radius_b
    delta = p - centre
    return wp.vec4(delta[0], delta[1], delta[2], radius)


@wp.func
def _scaled_segment_ball(field: SdfField, segment: int, scale: wp.vec3, p: wp.vec3) -> wp.vec4:
    """Nearest ball of a segment after scaling its endpoints by `scale` and its radii by scale.x."""
    s = field.segment_start[segment]
    e = field.segment_end[segment]
    a = wp.cw_mul(wp.vec3(s[0], s[1], s[2]), scale)
    b = wp.cw_mul(wp.vec3(e[0], e[1], e[2]), scale)
    return round_cone_nearest_ball(p, a, s[3] * scale[0], b, e[3] * scale[0])


@wp.func
def _candidate_list(field: SdfField, patient: int, aspect: float, q: wp.vec3) -> int:
    """Index of the candidate list for unscaled point q and aspect h/w, or -1 outside every block."""
    origin = field.patient_grid_origin[patient]
    blocks = field.patient_grid_blocks[patient]
    rel = (q - origin) / field.cell_mm
    in_grid = (
        rel[0] >= 0.0
        and rel[1] >= 0.0
        and rel[2] >= 0.0
        and rel[0] < float(blocks[0] * _BLOCK_CELLS)
        and rel[1] < float(blocks[1] * _BLOCK_CELLS)
        and rel[2] < float(blocks[2] * _BLOCK_CELLS)
    )
    if not in_grid:
        return -1
    cx = wp.min(int(rel[0]), blocks[0] * _BLOCK_CELLS - 1)
    cy = wp.min(int(rel[1]), blocks[1] * _BLOCK_CELLS - 1)
    cz = wp.min(int(rel[2]), blocks[2] * _BLOCK_CELLS - 1)
    bx = cx // _BLOCK_CELLS
    by = cy // _BLOCK_CELLS
    bz = cz // _BLOCK_CELLS
    table = field.patient_block_table_start[patient] + (bz * blocks[1] + by) * blocks[0] + bx
    block = field.block_table[table]
    if block < 0:
        return -1
    local = ((cz - bz * _BLOCK_CELLS) * _BLOCK_CELLS + (cy - by * _BLOCK_CELLS)) * _BLOCK_CELLS + (
        cx - bx * _BLOCK_CELLS
    )
    aspect_bin = int(wp.floor((wp.log(aspect) - field.log_aspect_min) * field.aspect_bins_per_log))
    aspect_bin = wp.clamp(aspect_bin, 0, field.num_aspect_bins - 1)
    return (block * _CELLS_PER_BLOCK + local) * field.num_aspect_bins + aspect_bin


@wp.func
def _ball_distance_normal(field: SdfField, segment: int, scale: wp.vec3, ball: wp.vec4) -> wp.vec4:
    """`_segment_distance_normal` from the segment's nearest ball at p, already computed."""
    delta = wp.vec3(ball[0], ball[1], ball[2])
    length = wp.length(delta)
    normal = wp.vec3(0.0, 0.0, 0.0)
    if length > 1.0e-9:
        normal = delta / length
    else:
        s = field.segment_start[segment]
        e = field.segment_end[segment]
        axis = wp.cw_mul(wp.vec3(e[0] - s[0], e[1] - s[1], e[2] - s[2]), scale)
        side = wp.cross(axis, wp.vec3(1.0, 0.0, 0.0))
        if wp.length(side) < 1.0e-6 * wp.length(axis):
            side = wp.cross(axis, wp.vec3(0.0, 1.0, 0.0))
        normal = wp.normalize(side)
    return wp.vec4(normal[0], normal[1], normal[2], length - ball[3])


@wp.func
def _segment_distance_normal(field: SdfField, segment: int, scale: wp.vec3, p: wp.vec3) -> wp.vec4:
    """Signed distance (w) of one scaled segment at p and its outward unit normal (xyz).

    On the segment's axis, where the gradient is undefined, any unit normal to the axis is used.
    """
    return _ball_distance_normal(field, segment, scale, _scaled_segment_ball(field, segment, scale, p))


@wp.func
def _rim_descend(
    field: SdfField,
    segment_a: int,
    segment_b: int,
    scale: wp.vec3,
    radius: float,
    x: wp.vec3,
    start: wp.vec3,
    max_step: float,
    steps: int,
) -> wp.vec4:
    """From `start`, a rim point {d_a = radius, d_b = radius} locally nearest x; w = 1 if converged.

    Each step projects onto the rim (Gauss-Newton on both offset constraints, at most `max_step`
    long), then slides along the rim tangent towards x. At the fixed point x - y is normal to
    the rim. Two more projections finish the restoration.
    """
    y = start
    ok = wp.int32(1)
    for step in range(steps + 2):  # a run-time count: not unrolled
        ea = _segment_distance_normal(field, segment_a, scale, y)
        eb = _segment_distance_normal(field, segment_b, scale, y)
        na = wp.vec3(ea[0], ea[1], ea[2])
        nb = wp.vec3(eb[0], eb[1], eb[2])
        c = wp.dot(na, nb)
        det = 1.0 - c * c
        if det > 1.0e-4:
            ra = radius - ea[3]
            rb = radius - eb[3]
            move = na * ((ra - c * rb) / det) + nb * ((rb - c * ra) / det)
            if step < steps:
                length = wp.length(move)
                if length > max_step:
                    move = move * (max_step / length)
                y = y + move
                tangent = wp.cross(na, nb) / wp.sqrt(det)
                y = y + tangent * wp.dot(x - y, tangent)
            else:
                y = y + move
        else:
            ok = wp.int32(0)
    residual = wp.abs(_segment_distance_normal(field, segment_a, scale, y)[3] - radius) + wp.abs(
        _segment_distance_normal(field, segment_b, scale, y)[3] - radius
    )
    converged = wp.float32(0.0)
    if ok == 1 and residual < _RIM_TOLERANCE_MM * (1.0 + radius):
        converged = 1.0
    return wp.vec4(y[0], y[1], y[2], converged)


@wp.func
def _fillet_rim_point(
    field: SdfField, segment_a: int, segment_b: int, scale: wp.vec3, radius: float, x: wp.vec3, steps: int
) -> wp.vec4:
    """The rim point {d_a = radius, d_b = radius} nearest x (xyz), and 1 in w if one was found.

    The rim is a closed curve, and a local search can settle on the wrong stretch of it. So the
    search starts from four points, 90 degrees apart, on the circle where the two offset
    nearest balls at x cross, and keeps the nearest converged result.
    """
    ball_a = _scaled_segment_ball(field, segment_a, scale, x)
    ball_b = _scaled_segment_ball(field, segment_b, scale, x)
    centre_a = x - wp.vec3(ball_a[0], ball_a[1], ball_a[2])
    centre_b = x - wp.vec3(ball_b[0], ball_b[1], ball_b[2])
    radius_a = ball_a[3] + radius
    radius_b = ball_b[3] + radius
    axis = centre_b - centre_a
    gap = wp.length(axis)
    best = wp.vec4(x[0], x[1], x[2], 0.0)
    if gap >= radius_a + radius_b or gap <= wp.abs(radius_a - radius_b) or gap < 1.0e-9:
        return best
    e = axis / gap
    along = (gap * gap + radius_a * radius_a - radius_b * radius_b) / (2.0 * gap)
    ring = wp.sqrt(wp.max(radius_a * radius_a - along * along, 0.0))
    centre = centre_a + e * along
    v = x - centre
    v = v - e * wp.dot(v, e)
    u = wp.cross(e, wp.vec3(1.0, 0.0, 0.0))
    if wp.length(u) < 1.0e-3:
        u = wp.cross(e, wp.vec3(0.0, 1.0, 0.0))
    if wp.length(v) > 1.0e-9:
        u = v
    u = wp.normalize(u)
    w = wp.cross(e, u)
    max_step = _RIM_MAX_STEP * (wp.min(ball_a[3], ball_b[3]) + radius)
    best_distance = wp.float32(_FAR)
    for k in range(_RIM_STARTS):
        angle = float(k) * (2.0 * wp.pi / float(_RIM_STARTS))
        start = centre + (u * wp.cos(angle) + w * wp.sin(angle)) * ring
        found = _rim_descend(field, segment_a, segment_b, scale, radius, x, start, max_step, steps)
        point = wp.vec3(found[0], found[1], found[2])
        distance = wp.length(point - x)
        if found[3] > 0.5 and distance < best_distance:
            best_distance = distance
            best = found
    return best


@wp.func
def closest_point_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """The point of triangle abc nearest p, by its Voronoi regions (Ericson 2005, "Real-Time
    Collision Detection", section 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def _mesh_side_by_rays(mesh: wp.uint64, q: wp.vec3) -> float:
    """-1 if q is inside the closed, outward-wound mesh, +1 outside.

    Three rays along +x, +y and +z each vote "inside" when the first face they hit is hit from
    behind; two votes decide. The same test as Warp's own ray-tracing sign (what
    `mesh_query_point_sign_winding_number` falls back to for a mesh built without winding-number
    support), but with no nearest-point search: what a node with no wall within the band needs.
    """
    votes = wp.int32(0)
    hit = wp.mesh_query_ray(mesh, q, wp.vec3(1.0, 0.0, 0.0), _FAR)
    if hit.result and hit.sign < 0.0:
        votes += 1
    hit = wp.mesh_query_ray(mesh, q, wp.vec3(0.0, 1.0, 0.0), _FAR)
    if hit.result and hit.sign < 0.0:
        votes += 1
    hit = wp.mesh_query_ray(mesh, q, wp.vec3(0.0, 0.0, 1.0), _FAR)
    if hit.result and hit.sign < 0.0:
        votes += 1
    if votes >= 2:
        return -1.0
    return 1.0


@wp.func
def mesh_sdf_eval(field: SdfField, mesh: wp.uint64, scale_w: float, scale_h: float, p: wp.vec3) -> wp.vec4:
    """`sdf_eval` for a patient whose wall is a triangle mesh (unscaled mm, outward wound).

    Narrow band. The field is exact within `mesh_band_mm` (scaled mm, B) of the wall and is
    sign * B beyond it: a clamped signed distance, continuous, whose magnitude never exceeds the
    true distance. So the rod solver's Lipschitz skip (`query_walls`) stays safe: a node deep in
    the lumen reads a clearance that is a lower bound, and is queried again before it can touch.
    Why: the nearest-point search costs about as many triangle tests as there are triangles
    within the distance it finds, so a node near the axis of a vessel costs several times a node
    near its wall (BENCHMARKS.md, "Mesh walls"); capping the search radius at B bounds that.

    Scaling by S = diag(w, w, h), q = S^-1 p. A wall point within scaled distance B of p is
    within B / min(w, h) of q, so the BVH search (`wp.mesh_query_point_no_sign`) uses that radius;
    no hit means the scaled distance is at least B. For w = h the distance is w times the
    unscaled one, exactly. Otherwise, with f the unscaled foot, S f is a point of the scaled
    wall, so r = |p - S f| bounds the scaled distance, and every triangle whose box meets the
    unscaled box q +- (r'/w, r'/w, r'/h), r' = min(r, B), is scaled and its nearest point found
    (`closest_point_on_triangle`): exact wherever the scaled distance is below B.

    Sign. Where the foot lies inside a face and q - f is along that face's normal (the usual
    case on the lumen side, where the wall is concave), the side of that face is the side of the
    closed surface: nothing of the surface lies between q and its nearest point. Elsewhere (feet
    on edges or vertices, and nodes with no wall within the band) three axis rays vote
    (`_mesh_side_by_rays`), as Warp's ray-tracing sign does. S preserves inside and outside, so
    the sign is taken once, at q.
    """
    inv = wp.vec3(1.0 / scale_w, 1.0 / scale_w, 1.0 / scale_h)
    scale = wp.vec3(scale_w, scale_w, scale_h)
    band = field.mesh_band_mm
    q = wp.cw_mul(p, inv)
    # A relative slack of 1e-4 keeps "no hit" a proof of "at least B" through float32 rounding.
    hit = wp.mesh_query_point_no_sign(mesh, q, band / wp.min(scale_w, scale_h) * 1.0001)
    if not hit.result:
        return wp.vec4(0.0, 0.0, 0.0, _mesh_side_by_rays(mesh, q) * band)
    foot = wp.mesh_eval_position(mesh, hit.face, hit.u, hit.v)
    delta = q - foot
    length = wp.length(delta)
    face_normal = wp.mesh_eval_face_normal(mesh, hit.face)
    along = wp.dot(delta, face_normal)
    sign = wp.float32(0.0)
    interior = hit.u > 0.0 and hit.v > 0.0 and 1.0 - hit.u - hit.v > 0.0
    if interior and length > 1.0e-6 and wp.abs(along) >= 0.999 * length:
        sign = wp.sign(along)
    else:
        sign = _mesh_side_by_rays(mesh, q)
    gradient = face_normal * sign
    if length > 1.0e-6:
        gradient = delta * (sign / length)
    scaled_gradient = wp.cw_mul(gradient, inv)
    normal = scaled_gradient / wp.length(scaled_gradient)
    distance = length * scale_w
    if scale_w != scale_h:
        best = wp.length(p - wp.cw_mul(foot, scale))
        radius = wp.min(best, band)
        box = wp.cw_mul(wp.vec3(radius, radius, radius), inv)
        query = wp.mesh_query_aabb(mesh, q - box, q + box)
        face = wp.int32(0)
        best_point = wp.cw_mul(foot, scale)
        best_face = hit.face
        while wp.mesh_query_aabb_next(query, face):
            a = wp.cw_mul(wp.mesh_get_point(mesh, face * 3 + 0), scale)
            b = wp.cw_mul(wp.mesh_get_point(mesh, face * 3 + 1), scale)
            c = wp.cw_mul(wp.mesh_get_point(mesh, face * 3 + 2), scale)
            point = closest_point_on_triangle(p, a, b, c)
            gap = wp.length(p - point)
            if gap < best:
                best = gap
                best_point = point
                best_face = face
        distance = best
        if best > 1.0e-6:
            normal = (p - best_point) * (sign / best)
        else:
            normal = wp.normalize(wp.cw_mul(wp.mesh_eval_face_normal(mesh, best_face), inv))
    return wp.vec4(normal[0], normal[1], normal[2], sign * wp.min(distance, band))


@wp.func
def sdf_eval(field: SdfField, patient: int, scale_w: float, scale_h: float, p: wp.vec3) -> wp.vec4:
    """Signed distance (w) in mm and outward unit normal (xyz) at p, for one patient and scale.

    `p` is in the scaled patient frame: the frame of `Vasculature.scaled(scale_w, scale_h)`.
    The scales must lie in the ranges the field was built for; kernels assume that
    (`SignedDistanceField.check_scales` validates them at the boundary). The distance is negative
    inside the lumen and clamped to +band_mm beyond the band. The normal is (0, 0, 0) only where
    no segment lies within the band. Patients with a wall mesh (`patient_mesh` non-zero) are
    served by `mesh_sdf_eval`.
    """
    mesh = field.patient_mesh[patient]
    if mesh != wp.uint64(0):
        return mesh_sdf_eval(field, mesh, scale_w, scale_h, p)
    scale = wp.vec3(scale_w, scale_w, scale_h)
    q = wp.vec3(p[0] / scale_w, p[1] / scale_w, p[2] / scale_h)
    list_index = _candidate_list(field, patient, scale_h / scale_w, q)
    if list_index < 0:
        return wp.vec4(0.0, 0.0, 0.0, field.band_mm)

    best = wp.float32(_FAR)
    best_segment = wp.int32(-1)
    best_ball = wp.vec4(0.0, 0.0, 0.0, 0.0)
    slot_min = _slot_floats(_FAR)
    slot_segment = _slot_ints(0)
    for i in range(field.list_start[list_index], field.list_start[list_index + 1]):
        item = field.list_items[i]
        segment = item >> _SLOT_BITS
        slot = item & _SLOT_MASK
        ball = _scaled_segment_ball(field, segment, scale, p)
        distance = wp.length(wp.vec3(ball[0], ball[1], ball[2])) - ball[3]
        if distance < best:
            best = distance
            best_segment = segment
            best_ball = ball
        if slot > 0 and distance < slot_min[slot]:
            slot_min[slot] = distance
            slot_segment[slot] = segment
    if best_segment < 0:
        return wp.vec4(0.0, 0.0, 0.0, field.band_mm)

    # Rolling-ball blends: only pairs with d_a + d_b < 2 rho can differ from the hard min.
    blend_normal = wp.vec3(0.0, 0.0, 0.0)
    blended = wp.int32(0)
    for j in range(field.list_pair_start[list_index], field.list_pair_start[list_index + 1]):
        slots = field.pair_slots[j]
        slot_a = slots & _SLOT_MASK
        slot_b = slots >> _SLOT_BITS
        radius = field.pair_blend_mm[j] * scale_w
        near = slot_segment[slot_a]
        far = slot_segment[slot_b]
        d_near = slot_min[slot_a]
        d_far = slot_min[slot_b]
        if d_far < d_near:
            near = slot_segment[slot_b]
            far = slot_segment[slot_a]
            d_near = slot_min[slot_b]
            d_far = slot_min[slot_a]
        if d_near + d_far < 2.0 * radius and d_near < radius:
            en = _segment_distance_normal(field, near, scale, p)
            foot = p + wp.vec3(en[0], en[1], en[2]) * (radius - d_near)
            if _segment_distance_normal(field, far, scale, foot)[3] < radius - _RIM_TOLERANCE_MM:
                rim = _fillet_rim_point(field, near, far, scale, radius, p, _RIM_STEPS)
                if rim[3] > 0.5:
                    to_rim = wp.vec3(rim[0], rim[1], rim[2]) - p
                    value = radius - wp.max(wp.length(to_rim), radius - d_near)
                    if value < best:
                        best = value
                        blend_normal = wp.normalize(to_rim)
                        blended = wp.int32(1)

    normal = blend_normal
    if blended == 0:
        en = _ball_distance_normal(field, best_segment, scale, best_ball)
        normal = wp.vec3(en[0], en[1], en[2])
    return wp.vec4(normal[0], normal[1], normal[2], wp.min(best, field.band_mm))


@wp.kernel
def sdf_query_kernel(
    field: SdfField,
    points_mm: wp.array2d(dtype=wp.vec3),
    env_patient: wp.array(dtype=wp.int32),
    env_scale: wp.array(dtype=wp.vec2),
    distance_mm: wp.array2d(dtype=wp.float32),
    normal: wp.array2d(dtype=wp.vec3),
):
    """One thread per (env, point): distance and normal for that env's patient and (w, h) scale."""
    env, i = wp.tid()
    scale = env_scale[env]
    result = sdf_eval(field, env_patient[env], scale[0], scale[1], points_mm[env, i])
    distance_mm[env, i] = result[3]
    normal[env, i] = wp.vec3(result[0], result[1], result[2])


@wp.kernel
def segment_cell_bounds_kernel(
    segment_start: wp.array(dtype=wp.vec4),
    segment_end: wp.array(dtype=wp.vec4),
    row_segment: wp.array(dtype=wp.int32),
    row_corner: wp.array(dtype=wp.vec3),
    cell_mm: float,
    cells_per_edge: int,
    aspect_edges: wp.array(dtype=wp.float32),
    cell_radius: wp.array(dtype=wp.float32),
    lower: wp.array3d(dtype=wp.float32),
    upper: wp.array3d(dtype=wp.float32),
):
    """Bounds of one segment's d_gamma over one cell and one aspect bin (the list build's work).

    d_gamma is the unscaled distance with z stretched by gamma = height/width. Over a cell of
    centre c and a bin [g0, g1] it lies in [d_g0(c) - r(g0), d_g1(c) + r(g1)], where r is the
    cell's stretched half diagonal: d_gamma rises with gamma and is 1-Lipschitz in stretched
    space.
    """
    row, cell, k = wp.tid()
    n = cells_per_edge
    local = wp.vec3(float(cell % n), float((cell // n) % n), float(cell // (n * n)))
    centre = row_corner[row] + (local + wp.vec3(0.5, 0.5, 0.5)) * cell_mm
    s = segment_start[row_segment[row]]
    e = segment_end[row_segment[row]]
    for side in range(2):
        gamma = aspect_edges[k + side]
        stretch = wp.vec3(1.0, 1.0, gamma)
        ball = round_cone_nearest_ball(
            wp.cw_mul(centre, stretch),
            wp.cw_mul(wp.vec3(s[0], s[1], s[2]), stretch),
            s[3],
            wp.cw_mul(wp.vec3(e[0], e[1], e[2]), stretch),
            e[3],
        )
        distance = wp.length(wp.vec3(ball[0], ball[1], ball[2])) - ball[3]
        if side == 0:
            lower[row, cell, k] = distance - cell_radius[k]
        else:
            upper[row, cell, k] = distance + cell_radius[k + 1]


def segment_cell_bounds(
    segment_start: np.ndarray,
    segment_end: np.ndarray,
    row_segment: np.ndarray,
    row_corner: np.ndarray,
    cell_mm: float,
    cells_per_edge: int,
    aspect_edges: np.ndarray,
    cell_radius: np.ndarray,
    device: wp.context.Devicelike = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (rows, cells_per_edge**3, bins) of d_gamma, for the list build.

    Row i is segment `row_segment[i]` over the cells_per_edge**3 cells of edge `cell_mm`, whose
    block has its minimum corner at `row_corner[i]` (unscaled mm). The bins lie between
    consecutive `aspect_edges`. `cell_radius` holds the cells' stretched half diagonals at the
    edges.
    """
    rows, cells, bins = len(row_segment), cells_per_edge**3, len(aspect_edges) - 1
    with wp.ScopedDevice(device):
        lower = wp.empty((rows, cells, bins), dtype=wp.float32)
        upper = wp.empty((rows, cells, bins), dtype=wp.float32)
        if rows:
            wp.launch(
                segment_cell_bounds_kernel,
                dim=(rows, cells, bins),
                inputs=[
                    wp.array(np.asarray(segment_start, np.float32), dtype=wp.vec4),
                    wp.array(np.asarray(segment_end, np.float32), dtype=wp.vec4),
                    wp.array(np.asarray(row_segment, np.int32), dtype=wp.int32),
                    wp.array(np.asarray(row_corner, np.float32), dtype=wp.vec3),
                    float(cell_mm),
                    int(cells_per_edge),
                    wp.array(np.asarray(aspect_edges, np.float32), dtype=wp.float32),
                    wp.array(np.asarray(cell_radius, np.float32), dtype=wp.float32),
                ],
                outputs=[lower, upper],
            )
        return lower.numpy(), upper.numpy()


# --------------------------------------------------------------------------- host side
@dataclass
class SdfFieldData:
    """Host (numpy) arrays of an `SdfField`, filled by `envs.anatomy.sdf` and checked by `validate`.

    Segments (all patients concatenated, unscaled mm): `segment_start`/`segment_end` (S, 4) hold
    (x, y, z, ball radius) of each round cone's two ends.
    Grid: patient i's block table is `block_table[patient_block_table_start[i]:][:nx*ny*nz]`
    (x fastest) with (nx, ny, nz) = `patient_grid_blocks[i]`, origin `patient_grid_origin[i]`.
    Entries are a global block number or -1 (empty). Cell (block, local) with aspect bin k owns
    list `(block * CELLS_PER_BLOCK + local) * num_aspect_bins + k`. Items are
    `list_items[list_start[l]:list_start[l + 1]]`, each `segment << SLOT_BITS | slot`. Pairs are
    `list_pair_start[l]:list_pair_start[l + 1]` into `pair_slots` (`slot_a | slot_b << SLOT_BITS`)
    and `pair_blend_mm` (blend width, unscaled mm).
    Mesh patients: `patient_mesh_vertices[i]` (V, 3) float mm and `patient_mesh_faces[i]` (F, 3)
    int, a closed, outward-wound lumen surface (`envs.anatomy.mesh_walls`), or None for an
    analytic patient; an empty tuple means every patient is analytic. A mesh patient owns no
    segments and a 1 x 1 x 1 block table of -1. Within `mesh_band_mm` (scaled mm, at most
    `band_mm`) of a mesh wall the scaled distance is exact; beyond it the field is
    +-`mesh_band_mm`, never more than the true distance (`mesh_sdf_eval`).
    """

    segment_start: np.ndarray
    segment_end: np.ndarray
    block_table: np.ndarray
    patient_grid_origin: np.ndarray
    patient_grid_blocks: np.ndarray
    patient_block_table_start: np.ndarray
    list_start: np.ndarray
    list_items: np.ndarray
    list_pair_start: np.ndarray
    pair_slots: np.ndarray
    pair_blend_mm: np.ndarray
    cell_mm: float
    band_mm: float
    width_range: tuple[float, float]
    height_range: tuple[float, float]
    num_aspect_bins: int
    patient_names: tuple[str, ...]
    patient_mesh_vertices: tuple = ()
    patient_mesh_faces: tuple = ()
    mesh_band_mm: float = MESH_BAND_MM

    def mesh_of(self, patient: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(vertices, faces) of a mesh patient, None for an analytic one."""
        if not self.patient_mesh_vertices or self.patient_mesh_vertices[patient] is None:
            return None
        return self.patient_mesh_vertices[patient], self.patient_mesh_faces[patient]

    @property
    def aspect_range(self) -> tuple[float, float]:
        """Range of height/width covered by the candidate lists."""
        return self.height_range[0] / self.width_range[1], self.height_range[1] / self.width_range[0]

    @property
    def num_lists(self) -> int:
        return len(self.list_start) - 1

    def validate(self) -> None:
        """Raise ValueError naming the first inconsistent array; kernels assume a valid layout."""
        num_segments = len(self.segment_start)
        num_patients = len(self.patient_names)
        _expect_shape("segment_start", self.segment_start, (num_segments, 4))
        _expect_shape("segment_end", self.segment_end, (num_segments, 4))
        if num_patients == 0:
            raise ValueError("SDF field needs at least one patient")
        if self.patient_mesh_vertices or self.patient_mesh_faces:
            for name in ("patient_mesh_vertices", "patient_mesh_faces"):
                if len(getattr(self, name)) != num_patients:
                    raise ValueError(f"{name} has {len(getattr(self, name))} entries for {num_patients} patients")
            for i, (vertices, faces) in enumerate(
                zip(self.patient_mesh_vertices, self.patient_mesh_faces, strict=True)
            ):
                if (vertices is None) != (faces is None):
                    raise ValueError(f"patient {i}: mesh vertices and faces must both be set or both None")
                if vertices is None:
                    continue
                if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
                    raise ValueError(f"patient {i}: mesh vertices have shape {vertices.shape}, expected (V >= 4, 3)")
                if not np.all(np.isfinite(vertices)):
                    raise ValueError(f"patient {i}: mesh vertices must be finite")
                if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) < 4:
                    raise ValueError(f"patient {i}: mesh faces have shape {faces.shape}, expected (F >= 4, 3)")
                if faces.min() < 0 or faces.max() >= len(vertices):
                    raise ValueError(f"patient {i}: mesh faces index vertices outside [0, {len(vertices)})")
        num_analytic = sum(self.mesh_of(i) is None for i in range(num_patients))
        if num_analytic and num_segments == 0:
            raise ValueError(f"SDF field has {num_analytic} analytic patients but no segments")
        if not (0.0 < self.mesh_band_mm <= self.band_mm):
            raise ValueError(
                f"mesh_band_mm {self.mesh_band_mm!r} must be in (0, band_mm = {self.band_mm!r}] mm"
            )
        if num_segments > MAX_SEGMENTS:
            raise ValueError(f"{num_segments} segments exceed the {MAX_SEGMENTS} a list item can index")
        for name in ("segment_start", "segment_end"):
            arr = getattr(self, name)
            if not np.all(np.isfinite(arr)) or np.any(arr[:, 3] <= 0.0):
                raise ValueError(f"{name} must be finite with radii > 0 mm")
        _expect_shape("patient_grid_origin", self.patient_grid_origin, (num_patients, 3))
        _expect_shape("patient_grid_blocks", self.patient_grid_blocks, (num_patients, 3))
        _expect_shape("patient_block_table_start", self.patient_block_table_start, (num_patients,))
        if np.any(self.patient_grid_blocks < 1):
            raise ValueError(f"patient_grid_blocks must be >= 1, got {self.patient_grid_blocks.tolist()}")
        table_end = self.patient_block_table_start + np.prod(
            self.patient_grid_blocks.astype(np.int64), axis=1
        )
        if np.any(self.patient_block_table_start < 0) or np.any(table_end > len(self.block_table)):
            raise ValueError(f"patient block tables run outside block_table (length {len(self.block_table)})")
        num_lists = self.num_lists
        if num_lists % (CELLS_PER_BLOCK * self.num_aspect_bins):
            raise ValueError(f"{num_lists} lists are not a whole number of blocks x aspect bins")
        num_blocks = num_lists // (CELLS_PER_BLOCK * self.num_aspect_bins)
        if np.any(self.block_table < -1) or np.any(self.block_table >= num_blocks):
            raise ValueError(f"block_table entries must be -1 or in [0, {num_blocks})")
        _expect_csr("list_start", self.list_start, len(self.list_items))
        _expect_csr("list_pair_start", self.list_pair_start, len(self.pair_slots))
        _expect_shape("list_pair_start", self.list_pair_start, (num_lists + 1,))
        segments = self.list_items >> SLOT_BITS
        if np.any(self.list_items < 0) or np.any(segments >= num_segments):
            raise ValueError(f"list_items name segments outside [0, {num_segments})")
        _expect_shape("pair_blend_mm", self.pair_blend_mm, (len(self.pair_slots),))
        if np.any(self.pair_slots < 0) or np.any(self.pair_slots >= NUM_SLOTS * NUM_SLOTS):
            raise ValueError(f"pair_slots must pack two slots below {NUM_SLOTS}")
        if np.any(~(self.pair_blend_mm > 0.0)):
            raise ValueError("pair_blend_mm must be > 0 mm")
        if not (self.cell_mm > 0.0 and self.band_mm > 0.0):
            raise ValueError(f"cell_mm {self.cell_mm!r} and band_mm {self.band_mm!r} must be > 0")
        for name in ("width_range", "height_range"):
            low, high = getattr(self, name)
            if not (0.0 < low <= high and math.isfinite(high)):
                raise ValueError(f"{name} {(low, high)!r} must satisfy 0 < low <= high")
        if not (isinstance(self.num_aspect_bins, int) and self.num_aspect_bins >= 1):
            raise ValueError(f"num_aspect_bins must be an int >= 1, got {self.num_aspect_bins!r}")


def _expect_shape(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> None:
    if np.shape(arr) != shape:
        raise ValueError(f"{name} has shape {np.shape(arr)}, expected {shape}")


def _expect_csr(name: str, starts: np.ndarray, num_items: int) -> None:
    if starts.ndim != 1 or len(starts) < 1 or starts[0] != 0 or starts[-1] != num_items:
        raise ValueError(f"{name} must run from 0 to {num_items} (the item count)")
    if np.any(np.diff(starts) < 0):
        raise ValueError(f"{name} must be non-decreasing")


class SignedDistanceField:
    """Owns the device arrays of an `SdfField` and answers batched queries.

    Other kernels take `.field` as an argument and call `sdf_eval` on it. `query` is the
    host-side entry point for numpy arrays or Warp arrays on any device.
    """

    def __init__(self, data: SdfFieldData, device: wp.context.Devicelike = None):
        data.validate()
        self.data = data
        self.device = wp.get_device(device)
        low, high = data.aspect_range
        field = SdfField()
        with wp.ScopedDevice(self.device):
            field.segment_start = wp.array(data.segment_start.astype(np.float32), dtype=wp.vec4)
            field.segment_end = wp.array(data.segment_end.astype(np.float32), dtype=wp.vec4)
            field.block_table = wp.array(data.block_table.astype(np.int32), dtype=wp.int32)
            field.patient_grid_origin = wp.array(data.patient_grid_origin.astype(np.float32), dtype=wp.vec3)
            field.patient_grid_blocks = wp.array(data.patient_grid_blocks.astype(np.int32), dtype=wp.vec3i)
            field.patient_block_table_start = wp.array(
                data.patient_block_table_start.astype(np.int32), dtype=wp.int32
            )
            field.list_start = wp.array(data.list_start.astype(np.int32), dtype=wp.int32)
            field.list_items = wp.array(data.list_items.astype(np.int32), dtype=wp.int32)
            field.list_pair_start = wp.array(data.list_pair_start.astype(np.int32), dtype=wp.int32)
            field.pair_slots = wp.array(data.pair_slots.astype(np.int32), dtype=wp.int32)
            field.pair_blend_mm = wp.array(data.pair_blend_mm.astype(np.float32), dtype=wp.float32)
            # The BVHs must outlive the field: `field.patient_mesh` holds only their ids.
            self._meshes: list[wp.Mesh | None] = []
            for i in range(self.num_patients):
                mesh = data.mesh_of(i)
                self._meshes.append(
                    None
                    if mesh is None
                    else wp.Mesh(
                        points=wp.array(mesh[0].astype(np.float32), dtype=wp.vec3),
                        indices=wp.array(mesh[1].astype(np.int32).reshape(-1), dtype=wp.int32),
                    )
                )
            field.patient_mesh = wp.array(
                np.array([0 if m is None else m.id for m in self._meshes], dtype=np.uint64), dtype=wp.uint64
            )
        field.cell_mm = float(data.cell_mm)
        field.band_mm = float(data.band_mm)
        field.mesh_band_mm = float(data.mesh_band_mm)
        field.log_aspect_min = math.log(low)
        field.aspect_bins_per_log = data.num_aspect_bins / math.log(high / low) if high > low else 0.0
        field.num_aspect_bins = data.num_aspect_bins
        self.field = field

    @property
    def num_patients(self) -> int:
        return len(self.data.patient_names)

    @property
    def patient_names(self) -> tuple[str, ...]:
        return self.data.patient_names

    @property
    def band_mm(self) -> float:
        return float(self.data.band_mm)

    def check_scales(self, scales) -> np.ndarray:
        """Validate (E, 2) or (2,) (width, height) scales against the built ranges; return (E, 2)."""
        arr = np.asarray(scales, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(
                f"scales must have shape (2,) or (E, 2) as (width, height), got {np.shape(scales)}"
            )
        for column, name, (low, high) in (
            (0, "width", self.data.width_range),
            (1, "height", self.data.height_range),
        ):
            # A relative tolerance lets values that round-trip through float32 pass.
            bad = ~((arr[:, column] >= low * (1 - 1e-6)) & (arr[:, column] <= high * (1 + 1e-6)))
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"{name} scale {float(arr[i, column])!r} (env {i}) is outside the range [{low}, {high}] "
                    "this SDF field was built for"
                )
        return arr

    def check_patients(self, patient_index) -> np.ndarray:
        """Validate patient indices (scalar or (E,)) against the field's patients; return int32 (E,)."""
        arr = np.atleast_1d(np.asarray(patient_index))
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(
                f"patient_index must be an int or a 1-D int array, got {np.asarray(patient_index)!r}"
            )
        bad = (arr < 0) | (arr >= self.num_patients)
        if np.any(bad):
            raise ValueError(
                f"patient index {int(arr[np.flatnonzero(bad)[0]])} is outside [0, {self.num_patients}) "
                f"(patients: {', '.join(self.patient_names)})"
            )
        return arr.astype(np.int32)

    def query(self, points_mm, patient_index, scales=(1.0, 1.0), validate: bool = True):
        """Signed distance (mm) and outward unit normal at points, in the scaled patient frame.

        Shapes: `points_mm` (E, N, 3) with `patient_index` (E,) and `scales` (E, 2); or (M, 3)
        with one patient and one scale for all points, or with (M,) and (M, 2) per point.
        numpy inputs give numpy outputs, float64 distances (E, N) or (M,) and normals (..., 3).
        Warp inputs must be `points_mm` vec3 (E, N), `patient_index` int32 (E,) and `scales` vec2
        (E,) on the field's device. They give Warp outputs, without a host copy unless `validate`.
        """
        if isinstance(points_mm, wp.array):
            return self._query_warp(points_mm, patient_index, scales, validate)
        points = np.asarray(points_mm, dtype=np.float64)
        if points.ndim not in (2, 3) or points.shape[-1] != 3:
            raise ValueError(f"points_mm must have shape (M, 3) or (E, N, 3), got {points.shape}")
        flat = points.ndim == 2
        patients = self.check_patients(patient_index)
        env_scales = self.check_scales(scales)
        if flat:
            num_envs = max(len(patients), len(env_scales))
            if num_envs > 1:
                if num_envs != len(points):
                    raise ValueError(
                        f"per-point patient_index/scales need one entry per point: {len(points)} points, "
                        f"{len(patients)} patients, {len(env_scales)} scales"
                    )
                points = points[:, None, :]
            else:
                points = points[None, :, :]
        num_envs = points.shape[0]
        patients = _broadcast_rows("patient_index", patients, num_envs)
        env_scales = _broadcast_rows("scales", env_scales, num_envs)
        with wp.ScopedDevice(self.device):
            distance, normal = self._launch(
                wp.array(points.astype(np.float32), dtype=wp.vec3),
                wp.array(patients, dtype=wp.int32),
                wp.array(env_scales.astype(np.float32), dtype=wp.vec2),
            )
            distance_np = distance.numpy().astype(np.float64)
            normal_np = normal.numpy().astype(np.float64)
        if flat:
            return distance_np.reshape(-1), normal_np.reshape(-1, 3)
        return distance_np, normal_np

    def _query_warp(self, points, patient_index, scales, validate: bool):
        if points.dtype != wp.vec3 or points.ndim != 2:
            raise ValueError(
                f"warp points_mm must be a 2-D vec3 array (E, N), got {points.dtype} ndim {points.ndim}"
            )
        for name, arr, dtype in (("patient_index", patient_index, wp.int32), ("scales", scales, wp.vec2)):
            if not isinstance(arr, wp.array) or arr.dtype != dtype or arr.shape != (points.shape[0],):
                raise ValueError(
                    f"warp {name} must be a {dtype.__name__} array of shape ({points.shape[0]},)"
                )
            if arr.device != self.device or points.device != self.device:
                raise ValueError(f"warp inputs must live on the field's device {self.device}")
        if validate:
            self.check_patients(patient_index.numpy())
            self.check_scales(scales.numpy())
        return self._launch(points, patient_index, scales)

    def _launch(self, points, patients, scales):
        distance = wp.empty(points.shape, dtype=wp.float32, device=self.device)
        normal = wp.empty(points.shape, dtype=wp.vec3, device=self.device)
        wp.launch(
            sdf_query_kernel,
            dim=points.shape,
            inputs=[self.field, points, patients, scales],
            outputs=[distance, normal],
            device=self.device,
        )
        return distance, normal


def _broadcast_rows(name: str, arr: np.ndarray, rows: int) -> np.ndarray:
    if len(arr) == rows:
        return arr
    if len(arr) == 1:
        return np.repeat(arr, rows, axis=0)
    raise ValueError(f"{name} has {len(arr)} entries for {rows} envs")
