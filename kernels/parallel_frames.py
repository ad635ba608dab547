"""`kernels/rod_kernels.frames_and_twist` as parallel work within each environment (for GPUs).

The sequential kernel walks each environment's chain in one thread: Bishop frames, the twist
coupling, the twist solve, then the rest turning vectors. On a GPU that thread's chain of
dependent loads sets the step time (BENCHMARKS.md, "Profile"). Here each part that does not need
the walk runs over (environment, chain node):

1. Frames. Each chain edge's Bishop frame is the sheath frame carried through every hinge's
   minimal rotation, so the frames are a prefix product of rotations. `pf_hinge_rotations` writes
   each hinge's rotation as a quaternion (identity where the chain folds back on itself, as the
   sequential transport leaves the frame there). log2(chain) launches of `pf_scan_rotations`
   (Hillis and Steele 1986) compose them. `pf_frames` rotates the sheath's frame by the result.
   This is the same minimal rotation as `transport`, in another order of rounding.
2. Twist coupling. `pf_coupling` evaluates every hinge's pull on the roll (`twist_coupling`).
   `pf_gather_twist` sums it per device node. The guidewire node under a run of catheter hinges
   receives the run's pulls in chain order, found by binary search. So the sums match the
   sequential kernel bit for bit.
3. The twist solve stays a Thomas sweep, one thread per (environment, device)
   (`pf_twist_solve`, shared with the sequential kernel).
4. Rest turning vectors, `pf_rest_turning`: every hinge on its own. The guidewire segment under a
   catheter node is found by binary search instead of the sequential walk; the result is the same.

`RodSolverConfig.frames_solver = "parallel_scan"` selects this path. Units as in `kernels/rod_kernels.py`.
"""

import warp as wp

from kernels.rod_kernels import (
    F0,
    F1,
    Chain,
    ChainInfo,
    RodParams,
    RodStateArrays,
    TwistSystem,
    chain_node,
    rest_turning,
    twist_coupling,
    twist_newton_step,
    upper_bound,
)

wp.set_module_options({"enable_backward": False})


@wp.struct
class HingeCoupling:
    """Each hinge's pull on the roll, (E, chain position): what `pf_gather_twist` sums per device node."""

    grad: wp.array2d(dtype=wp.vec2d)  # (gradient drop, Hessian) for the hinge's own device node
    active: wp.array2d(dtype=wp.vec2i)  # 1 where the own-node and the guidewire pull exist
    wire_node: wp.array2d(dtype=wp.int32)  # the guidewire node of the second pull
    wire: wp.array2d(dtype=wp.vec2d)  # (gradient drop, Hessian) for that guidewire node


#: Below this cosine between consecutive tangents the chain folds back: no minimal rotation exists
#: and the frame is carried unchanged, as `rod_kernels.transport` does.
_FOLD_COS = wp.constant(wp.float64(-0.999999))


@wp.func
def wire_segment_under(
    depth: wp.float64,
    md: RodParams,
    inserted: wp.array2d(dtype=wp.float64),
    e: int,
):
    """The guidewire segment at chain depth `depth` (the answer `coverage`'s forward walk reaches)."""
    sw = depth + md.lengths[1] - inserted[e, 1]
    lo = md.n_cath
    hi = md.n_cath + md.n_wire
    return wp.clamp(upper_bound(md.node_s, lo, hi, sw) - 1, lo, hi - 2)


@wp.kernel
def pf_hinge_rotations(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    rotation: wp.array2d(dtype=wp.quatd),
):
    """Minimal rotation at hinge p taking edge p - 1's tangent to edge p's (identity at p = 0 and beyond)."""
    e, p = wp.tid()
    if fault[e] != 0:
        return
    n = ch.info[e].count
    q = wp.quatd(F0, F0, F0, F1)
    if p >= 1 and p < n - 1:
        t1 = wp.normalize(ch.x[e, p] - ch.x[e, p - 1])
        t2 = wp.normalize(ch.x[e, p + 1] - ch.x[e, p])
        c = wp.dot(t1, t2)
        if c >= _FOLD_COS:
            axis = wp.cross(t1, t2)
            q = wp.normalize(wp.quatd(axis[0], axis[1], axis[2], F1 + c))
    rotation[e, p] = q


@wp.kernel
def pf_scan_rotations(
    offset: int,
    fault: wp.array(dtype=wp.int32),
    src: wp.array2d(dtype=wp.quatd),
    dst: wp.array2d(dtype=wp.quatd),
):
    """One Hillis-Steele step: dst[p] = src[p] * src[p - offset] (later rotations on the left)."""
    e, p = wp.tid()
    if fault[e] != 0:
        return
    q = src[e, p]
    if p >= offset:
        q = wp.mul(q, src[e, p - offset])
    dst[e, p] = q


@wp.kernel
def pf_frames(
    ch: Chain,
    ref_normal: wp.array(dtype=wp.vec3d),
    fault: wp.array(dtype=wp.int32),
    prefix: wp.array2d(dtype=wp.quatd),
):
    """Bishop frame (first director) of chain edge p: the sheath frame carried by the composed rotations."""
    e, p = wp.tid()
    if fault[e] != 0 or p >= ch.info[e].count - 1:
        return
    t0 = wp.normalize(ch.x[e, 1] - ch.x[e, 0])
    d = ref_normal[e]
    d = wp.normalize(d - t0 * wp.dot(d, t0))
    if p > 0:
        t = wp.normalize(ch.x[e, p + 1] - ch.x[e, p])
        d = wp.quat_rotate(prefix[e, p], d)
        d = wp.normalize(d - t * wp.dot(d, t))
    ch.d1[e, p] = d


@wp.kernel
def pf_coupling(
    md: RodParams,
    st: RodStateArrays,
    ch: Chain,
    cp: HingeCoupling,
):
    """Hinge p's pull on the roll: (gradient drop, Hessian) for its own device node and its guidewire node."""
    e, p = wp.tid()
    if st.fault[e] != 0:
        return
    n = ch.info[e].count
    cp.active[e, p] = wp.vec2i(0, 0)
    cp.wire_node[e, p] = -1
    if p < 1 or p >= n - 1:
        return
    g = chain_node(p, ch.info[e].c_start, ch.info[e].c_count, ch.info[e].w_start, md.n_cath)
    jw = wire_segment_under(ch.depth[e, p], md, st.inserted, e)
    grad_c, hess_c, active_c, wnode, grad_w, hess_w, active_w, jw = twist_coupling(
        e, p, g, md, ch.info[e].c_count, ch.info[e].first_free, st, ch, jw
    )
    cp.grad[e, p] = wp.vec2d(grad_c, hess_c)
    cp.active[e, p] = wp.vec2i(active_c, active_w)
    cp.wire_node[e, p] = wnode  # kept where inactive too: the search needs the whole ordered sequence
    cp.wire[e, p] = wp.vec2d(grad_w, hess_w)


@wp.func
def first_hinge_at_or_after(cp_wire_node: wp.array2d(dtype=wp.int32), e: int, lo: int, hi: int, node: int):
    """First hinge in [lo, hi) whose guidewire node is >= node; those without one (-1) come last."""
    a = lo
    b = hi
    while a < b:
        mid = (a + b) // 2
        w = cp_wire_node[e, mid]
        if w >= node or w < 0:
            b = mid
        else:
            a = mid + 1
    return a


@wp.kernel
def pf_gather_twist(
    n_cath: int,
    chain_info: wp.array(dtype=ChainInfo),
    fault: wp.array(dtype=wp.int32),
    cp: HingeCoupling,
    tw: TwistSystem,
):
    """Twist gradient and Hessian of device node j: its hinges' pulls, summed in chain order.

    Along the chain, hinges map to guidewire nodes in non-decreasing order (those past the wire's
    tip, -1, come last). So the pulls on one wire node are a contiguous run, found by binary search.
    A catheter node has at most one hinge of its own.
    """
    e, j = wp.tid()
    if fault[e] != 0:
        return
    n = chain_info[e].count
    c_start = chain_info[e].c_start
    c_count = chain_info[e].c_count
    grad = F0
    hess = F0
    if j < n_cath:
        p = j - c_start
        if p >= 1 and p < c_count and p < n - 1:
            if cp.active[e, p][0] == 1:
                grad = grad - cp.grad[e, p][0]
                hess = hess + cp.grad[e, p][1]
    else:
        p = first_hinge_at_or_after(cp.wire_node, e, 1, n - 1, j)
        while p < n - 1 and cp.wire_node[e, p] == j:
            if cp.active[e, p][1] == 1:
                grad = grad - cp.wire[e, p][0]
                hess = hess + cp.wire[e, p][1]
            p += 1
    tw.grad[e, j] = grad
    tw.hess[e, j] = hess


@wp.kernel
def pf_twist_solve(
    md: RodParams,
    st: RodStateArrays,
    tw: TwistSystem,
):
    """One projected-Newton twist step per (environment, device)."""
    e, dev = wp.tid()
    if st.fault[e] != 0:
        return
    twist_newton_step(e, dev, md, st, tw)


@wp.kernel
def pf_rest_turning(
    md: RodParams,
    st: RodStateArrays,
    ch: Chain,
):
    """Combined bending stiffness and rest turning vector of chain node p (zero at the chain's ends)."""
    e, p = wp.tid()
    if st.fault[e] != 0:
        return
    n = ch.info[e].count
    if p >= n:
        return
    b = F0
    dtbar = wp.vec3d(F0, F0, F0)
    if p >= 1 and p < n - 1:
        c_start = ch.info[e].c_start
        c_count = ch.info[e].c_count
        g = chain_node(p, c_start, c_count, ch.info[e].w_start, md.n_cath)
        jw = wire_segment_under(ch.depth[e, p], md, st.inserted, e)
        b, dtbar, jw = rest_turning(e, p, g, md, c_start, c_count, ch.info[e].first_free, st, ch, jw)
    ch.B[e, p] = b
    ch.dtbar[e, p] = dtbar
