"""The Newton step of `kernels/rod_kernels.assemble_and_solve`, as parallel work within each environment.

Why. The sequential kernel gives one thread to each environment: it assembles the system and then
factorises it, 280 block rows one after another. On a GPU the step is therefore latency-bound:
at E = 4,096 the batch is about one warp per SM, and each thread waits on its own chain of
dependent loads (BENCHMARKS.md, "Profile"). Here the same linear system is split across threads:

1. `assemble_pairs`, one thread per (environment, pair of chain nodes): each thread builds its two
   block rows from the terms of the sequential kernel (`node_term`, `stretch_term`,
   `bending_residual`, added in the same order), so the assembled system is the same.
2. Block cyclic reduction (Hockney 1965; Heller 1976 for the block form). The system is
   block-pentadiagonal in 3x3 node blocks, since bending couples a node with its second neighbours.
   Grouping nodes in pairs makes it block-tridiagonal in 6x6 blocks, M = ceil(nodes / 2) rows.
   Each level `cr_reduce(s)` eliminates, for every row i with (i + 1) % 2s == 0, its neighbours
   i - s and i + s by their Schur complements. All of a level's rows run in parallel, and the
   system stays symmetric positive definite. log2(M) levels leave one row. `cr_substitute(s)`
   then recovers the eliminated rows, coarsest level first. The one-thread chain of 280 dependent
   block rows becomes 2 log2(M) = 16 short parallel launches; replayed in a CUDA graph, each costs
   a few microseconds. Each elimination works through its neighbours' 6x6 Cholesky factors. The
   price is several times the arithmetic of the sequential factorisation, which is why the CPU
   keeps that one. `RodSolverConfig.linear_solver` selects the path.
3. `newton_shrink` and `apply_newton_step`: the trust region (no node moves more than
   `max_node_step_mm`) and the update of positions and normal forces, as in the sequential kernel.

A row's coupling to the row above it is overwritten when that row is updated. So each reduction
also saves the pre-update coupling in the slot of the eliminated row below (`cr_up`), which
substitution reads, with that row's Cholesky factor (`cr_factor`). Rows at or beyond an
environment's chain length are identity rows with a zero right-hand side, so every environment
solves the same M rows.

The results equal the sequential solve to rounding, not bit for bit: the elimination order
differs. `tests/kernels/test_parallel_solvers.py` checks both against a dense solve and against each
other. Units as in `kernels/rod_kernels.py`.
"""

import warp as wp

from kernels.rod_kernels import F0, F1, Chain, NewtonParams, RodParams, bending_residual, node_term, stretch_term

wp.set_module_options({"enable_backward": False})

mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)
vec6d = wp.types.vector(length=6, dtype=wp.float64)


@wp.struct
class PairSystem:
    """The block-tridiagonal system of node pairs, (pairs, E) each: 6x6 blocks and right-hand side."""

    diag: wp.array2d(dtype=mat66d)  # diagonal blocks
    low: wp.array2d(dtype=mat66d)  # coupling of pair k to pair k - 1
    up: wp.array2d(dtype=mat66d)  # that coupling, kept for the back-substitution
    factor: wp.array2d(dtype=mat66d)  # Cholesky factor of each eliminated row
    rhs: wp.array2d(dtype=vec6d)  # right-hand side, then the solution


@wp.func
def cholesky6(a: mat66d):
    """Lower Cholesky factor c of a symmetric positive definite 6x6 matrix (a = c c^T; its lower triangle is read)."""
    low = mat66d()
    for j in range(6):
        d = a[j, j]
        for k in range(j):
            d = d - low[j, k] * low[j, k]
        d = wp.sqrt(wp.max(d, wp.float64(1.0e-300)))
        low[j, j] = d
        for i in range(j + 1, 6):
            t = a[i, j]
            for k in range(j):
                t = t - low[i, k] * low[j, k]
            low[i, j] = t / d
    return low


@wp.func
def lower_solve6(c: mat66d, m: mat66d):
    """c^-1 m for a lower-triangular c (forward substitution, column by column)."""
    y = mat66d()
    for col in range(6):
        for i in range(6):
            t = m[i, col]
            for k in range(i):
                t = t - c[i, k] * y[k, col]
            y[i, col] = t / c[i, i]
    return y


@wp.func
def lower_solve6v(c: mat66d, v: vec6d):
    """c^-1 v for a lower-triangular c."""
    y = vec6d()
    for i in range(6):
        t = v[i]
        for k in range(i):
            t = t - c[i, k] * y[k]
        y[i] = t / c[i, i]
    return y


@wp.func
def cholesky_solve6v(c: mat66d, v: vec6d):
    """a^-1 v given the Cholesky factor c of a (a = c c^T)."""
    y = lower_solve6v(c, v)
    x = vec6d()
    for ii in range(6):
        i = 5 - ii
        t = y[i]
        for k in range(i + 1, 6):
            t = t - c[k, i] * x[k]
        x[i] = t / c[i, i]
    return x


@wp.func
def blocks6(a00: wp.mat33d, a01: wp.mat33d, a10: wp.mat33d, a11: wp.mat33d):
    """The 6x6 matrix [[a00, a01], [a10, a11]]."""
    m = mat66d()
    for i in range(3):
        for j in range(3):
            m[i, j] = a00[i, j]
            m[i, j + 3] = a01[i, j]
            m[i + 3, j] = a10[i, j]
            m[i + 3, j + 3] = a11[i, j]
    return m


@wp.func
def assembled_row(
    e: int,
    p: int,
    n: int,
    c_start: int,
    c_count: int,
    w_start: int,
    md: RodParams,
    sp: NewtonParams,
    ch: Chain,
):
    """Block row p of the Newton system: blocks (p, p), (p, p - 1), (p, p - 2) and the right-hand side.

    The terms are added in the order the sequential kernel adds them. Clamped nodes and rows
    beyond the chain are identity rows with a zero right-hand side.
    """
    eye = wp.identity(n=3, dtype=wp.float64)
    d = wp.mat33d()
    s1 = wp.mat33d()
    s2 = wp.mat33d()
    r = wp.vec3d()
    if p >= n:
        return eye, s1, s2, r
    if ch.free[e, p] == 0:
        return eye, s1, s2, r
    grad, hess = node_term(e, p, sp, ch)
    r = r + (-grad)
    d = d + hess
    damping = sp.stiffness_damping / sp.dt
    if p >= 1:  # the edge from the node before: this node is its far end
        f, kmat = stretch_term(e, p - 1, c_start, c_count, w_start, md, ch, damping)
        r = r + (-f)
        d = d + kmat
        if ch.free[e, p - 1] == 1:
            s1 = s1 + (-kmat)
    if p + 1 < n:  # the edge to the next node
        f, kmat = stretch_term(e, p, c_start, c_count, w_start, md, ch, damping)
        r = r + f
        d = d + kmat
    for q in range(p - 1, p + 2):  # hinges whose three nodes include p
        if q >= 1 and q <= n - 2:
            w = ch.B[e, q]
            if w > F0:
                res, coef = bending_residual(e, q, ch, damping)
                w_hess = w * (F1 + damping)
                a = p - q + 1
                r = r + (-res * (w * coef[a]))
                for b in range(a + 1):
                    nb = q - 1 + b
                    if ch.free[e, nb] == 1:
                        h = eye * (w_hess * coef[a] * coef[b])
                        if nb == p:
                            d = d + h
                        elif nb == p - 1:
                            s1 = s1 + h
                        else:
                            s2 = s2 + h
    return d, s1, s2, r


@wp.kernel
def assemble_pairs(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    sp: NewtonParams,
    md: RodParams,
    cr: PairSystem,
):
    """Pair k of chain nodes (2k, 2k + 1) as one 6x6 block row: diagonal, coupling to pair k - 1, rhs."""
    e, k = wp.tid()
    if fault[e] != 0:
        return
    n = ch.info[e].count
    c_start = ch.info[e].c_start
    c_count = ch.info[e].c_count
    w_start = ch.info[e].w_start
    d0, s10, s20, r0 = assembled_row(e, 2 * k, n, c_start, c_count, w_start, md, sp, ch)
    d1, s11, s21, r1 = assembled_row(e, 2 * k + 1, n, c_start, c_count, w_start, md, sp, ch)
    cr.diag[k, e] = blocks6(d0, wp.transpose(s11), s11, d1)
    # Node 2k couples to 2k - 2 (s20) and 2k - 1 (s10); node 2k + 1 only to 2k - 1 (s21).
    cr.low[k, e] = blocks6(s20, s10, wp.mat33d(), s21)
    cr.rhs[k, e] = vec6d(r0[0], r0[1], r0[2], r1[0], r1[1], r1[2])


@wp.kernel
def cr_reduce(
    stride: int,
    num_rows: int,
    fault: wp.array(dtype=wp.int32),
    cr: PairSystem,
):
    """One level of cyclic reduction: row i ((i + 1) % 2 stride == 0) absorbs rows i -/+ stride."""
    e, i = wp.tid()
    if fault[e] != 0 or (i + 1) % (2 * stride) != 0:
        return
    lo = i - stride
    hi = i + stride
    low_i = cr.low[i, e]  # coupling (i, lo)
    cr.up[lo, e] = low_i  # kept for substitution: this slot is overwritten below
    # With D_lo = c c^T and y = c^-1 low_i^T: low_i D_lo^-1 x = y^T (c^-1 x).
    c = cholesky6(cr.diag[lo, e])
    cr.factor[lo, e] = c  # row lo is eliminated at this level: substitution reuses its factor
    y = lower_solve6(c, wp.transpose(low_i))
    yt = wp.transpose(y)
    diag = cr.diag[i, e] - yt * y
    rhs = cr.rhs[i, e] - yt * lower_solve6v(c, cr.rhs[lo, e])
    new_low = -(yt * lower_solve6(c, cr.low[lo, e]))  # coupling (i, lo - stride)
    if hi < num_rows:
        low_hi = cr.low[hi, e]  # coupling (hi, i); low_hi^T D_hi^-1 x = w^T (c_hi^-1 x)
        c_hi = cholesky6(cr.diag[hi, e])
        w = lower_solve6(c_hi, low_hi)
        wt = wp.transpose(w)
        diag = diag - wt * w
        rhs = rhs - wt * lower_solve6v(c_hi, cr.rhs[hi, e])
    cr.diag[i, e] = diag
    cr.low[i, e] = new_low
    cr.rhs[i, e] = rhs


@wp.kernel
def cr_substitute(
    stride: int,
    num_rows: int,
    fault: wp.array(dtype=wp.int32),
    cr: PairSystem,
):
    """Solve the rows eliminated at this level from their already solved neighbours (in place in rhs)."""
    e, j = wp.tid()
    if fault[e] != 0 or (j + 1) % stride != 0 or (j + 1) % (2 * stride) == 0:
        return
    r = cr.rhs[j, e]
    if j - stride >= 0:
        r = r - cr.low[j, e] * cr.rhs[j - stride, e]
    c = mat66d()
    if j + stride < num_rows:
        r = r - wp.transpose(cr.up[j, e]) * cr.rhs[j + stride, e]
        c = cr.factor[j, e]  # factored by row j + stride when it eliminated this row
    else:
        c = cholesky6(cr.diag[j, e])  # the last row, or one without a row above: never factored
    cr.rhs[j, e] = cholesky_solve6v(c, r)


@wp.func
def pair_component(cr_rhs: wp.array2d(dtype=vec6d), e: int, p: int):
    """The 3-vector of chain node p in the paired solution."""
    v = cr_rhs[p // 2, e]
    o = 3 * (p % 2)
    return wp.vec3d(v[o], v[o + 1], v[o + 2])


@wp.kernel
def newton_shrink(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    max_step: wp.float64,
    cr_rhs: wp.array2d(dtype=vec6d),
    shrink: wp.array(dtype=wp.float64),
):
    """Trust region: the factor that keeps every free node's step within max_step (the step's direction kept)."""
    e = wp.tid()
    if fault[e] != 0:
        return
    largest = F0
    for p in range(ch.info[e].count):
        if ch.free[e, p] == 1:
            largest = wp.max(largest, wp.length(pair_component(cr_rhs, e, p)))
    s = F1
    if largest > max_step:
        s = max_step / largest
    shrink[e] = s


@wp.kernel
def apply_newton_step(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    contact_stiffness: wp.float64,
    cr_rhs: wp.array2d(dtype=vec6d),
    shrink: wp.array(dtype=wp.float64),
):
    """Move each free node by its (shrunk) step; the normal force is the penalty at the new position."""
    e, p = wp.tid()
    if fault[e] != 0 or p >= ch.info[e].count or ch.free[e, p] == 0:
        return
    dx = pair_component(cr_rhs, e, p) * shrink[e]
    ch.x[e, p] = ch.x[e, p] + dx
    fn = F0
    if ch.gap[e, p] < F0:
        fn = wp.max(F0, -(ch.gap[e, p] - wp.dot(ch.normal[e, p], dx)) * contact_stiffness)
    ch.fn[e, p] = fn
