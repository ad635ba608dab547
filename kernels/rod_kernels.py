"""Warp kernels of the coaxial rod solver (see `kernels/rod_solver.py` for the method and its sources).

Layout. Both devices share one flat node index: catheter nodes [0, n_cath), guidewire nodes
[n_cath, n_cath + n_wire), each numbered from its proximal end to its distal tip. Per-environment
arrays are (E, nodes) or (E, chain) so that consecutive threads touch consecutive memory.

The *chain* of an environment is the sequence of nodes the mechanics solves for, proximal to
distal: the two outermost sheath nodes of the catheter (clamped on the insertion axis), the
catheter's inserted nodes, then the guidewire nodes that lie beyond the catheter tip. Guidewire
nodes inside the catheter are slaved to the catheter centreline and carry no degrees of freedom.
When the catheter is not inserted, the chain starts with the guidewire's own sheath nodes.

Sequential per-environment work (frames, the twist solve, the banded Cholesky) runs one thread per
environment; per-node work (placement, gathering, contact) runs over (environment, node). The
Cholesky's scratch blocks and right-hand side, the bulk of the sequential kernels' memory traffic,
are (chain, E) instead, so that the 32 threads of a warp (32 environments) touch consecutive blocks.
Mechanics run in float64; the solve is a stiff direct factorisation, and float32 positions would
put ~1e-5 mm of round-off into springs of ~5e4 kg/s^2 stiffness.
"""

import warp as wp

from kernels.sdf import SdfField, sdf_eval

wp.set_module_options({"enable_backward": False})

UNKNOWN_GAP = wp.constant(wp.float64(-1.0e30))  # "no valid wall query yet": forces one

F0 = wp.constant(wp.float64(0.0))
F1 = wp.constant(wp.float64(1.0))
NO_REST_TURNING = wp.constant(wp.vec3d(1.0e30, 0.0, 0.0))  # "no rest turning from the last sub-step"


# ----------------------------------------------------------------------------------------- records
@wp.struct
class ChainInfo:
    """One environment's chain: the nodes the Newton solve moves, catheter run first, then wire run.

    Positions are chain indices 0 .. count-1; catheter chain node k is catheter node c_start + k, wire
    chain node c_count + k is wire node w_start + k (device-local indices).
    """

    count: wp.int32  # chain nodes in all (c_count + w_count)
    c_start: wp.int32  # first catheter node in the chain
    c_count: wp.int32  # catheter nodes in the chain (0 without an inserted catheter)
    w_start: wp.int32  # first wire node in the chain
    w_count: wp.int32  # wire nodes in the chain (those beyond the catheter tip)
    first_free: wp.int32  # first chain position not clamped by the sheath
    w_first_free: wp.int32  # first wire node beyond the catheter tip; those before it are slaved to the catheter


@wp.struct
class RodParams:
    """The two devices' per-node parameters on the device (`kernels.rod_solver.RodModel.params`)."""

    n_cath: int  # catheter nodes; guidewire nodes follow them in the flat node index
    n_wire: int
    node_s: wp.array(dtype=wp.float64)  # material coordinate from the proximal end, mm
    lengths: wp.array(dtype=wp.float64)  # (2,) device lengths, mm
    max_inserted: wp.array(dtype=wp.float64)  # (2,) most each device can be inserted, mm
    node_lin_density: wp.array(dtype=wp.float64)  # kg/mm
    node_radius: wp.array(dtype=wp.float32)  # outer radius, mm
    node_EI: wp.array(dtype=wp.float64)  # bending stiffness, kg mm^3/s^2
    node_kappa: wp.array(dtype=wp.float64)  # rest curvature, 1/mm
    edge_GJ: wp.array(dtype=wp.float64)  # torsional stiffness, kg mm^3/s^2
    edge_EA: wp.array(dtype=wp.float64)  # axial stiffness, kg mm/s^2


@wp.struct
class RodStateArrays:
    """A batch's time-varying arrays as one record (`kernels.rod_solver.RodState.arrays`), (E, nodes)
    unless noted; units as `RodState` states them."""

    fault: wp.array(dtype=wp.int32)  # (E,) 1 = diverged or frozen: kernels leave the environment alone
    inserted: wp.array2d(dtype=wp.float64)  # (E, 2) inserted length per device, mm
    base_roll: wp.array2d(dtype=wp.float64)  # (E, 2) proximal rotation per device, rad
    x: wp.array2d(dtype=wp.vec3d)  # positions, mm
    v: wp.array2d(dtype=wp.vec3d)  # velocities, mm/s
    phi: wp.array2d(dtype=wp.float64)  # roll of the material frame, rad
    force: wp.array2d(dtype=wp.float32)  # wall normal force magnitude, kg mm/s^2
    node_class: wp.array2d(dtype=wp.int32)  # 0 in the sheath, 1 wire inside the catheter, 2 free
    wall_qgap: wp.array2d(dtype=wp.float64)  # wall clearance where the wall was last queried, mm
    wall_qpos: wp.array2d(dtype=wp.vec3d)  # that query point, mm
    wall_normal: wp.array2d(dtype=wp.vec3d)  # outward wall normal there
    rest_turning: wp.array2d(dtype=wp.vec3d)  # last sub-step's rest turning vector


@wp.struct
class Chain:
    """Per-environment chain arrays, (E, chain position) unless noted (`RodScratch.chain`)."""

    info: wp.array(dtype=ChainInfo)  # (E,) which nodes form the chain
    x: wp.array2d(dtype=wp.vec3d)  # positions being solved for, mm
    x0: wp.array2d(dtype=wp.vec3d)  # positions at the start of the sub-step, mm
    v0: wp.array2d(dtype=wp.vec3d)  # velocities at the start of the sub-step, mm/s
    depth: wp.array2d(dtype=wp.float64)  # inserted depth along the device, mm
    edge_len: wp.array2d(dtype=wp.float64)  # rest length of the edge to the next chain node, mm
    mass: wp.array2d(dtype=wp.float64)  # lumped mass, kg
    radius: wp.array2d(dtype=wp.float64)  # contact radius, mm
    free: wp.array2d(dtype=wp.int32)  # 1 = a degree of freedom, 0 = clamped by the sheath
    force0: wp.array2d(dtype=wp.float64)  # wall normal force at the start of the sub-step
    fext: wp.array2d(dtype=wp.vec3d)  # external load, kg mm/s^2
    gap: wp.array2d(dtype=wp.float64)  # wall clearance, mm
    normal: wp.array2d(dtype=wp.vec3d)  # outward wall normal
    qpos: wp.array2d(dtype=wp.vec3d)  # where the wall was queried
    qgap: wp.array2d(dtype=wp.float64)  # the clearance there, mm
    d1: wp.array2d(dtype=wp.vec3d)  # Bishop frame director of each edge
    B: wp.array2d(dtype=wp.float64)  # hinge bending weight (0 = no bending)
    dtbar: wp.array2d(dtype=wp.vec3d)  # rest turning vector of each hinge
    fn: wp.array2d(dtype=wp.float64)  # wall normal force after the solve
    projected: wp.array2d(dtype=wp.int32)  # 1 = moved back out of the wall this sub-step


@wp.struct
class TwistSystem:
    """One projected-Newton step of the twist chains, (E, nodes): gradient, Hessian and the tridiagonal
    solve's scratch (`RodScratch.twist`)."""

    grad: wp.array2d(dtype=wp.float64)
    hess: wp.array2d(dtype=wp.float64)
    c: wp.array2d(dtype=wp.float64)  # Thomas algorithm: modified super-diagonal
    d: wp.array2d(dtype=wp.float64)  # Thomas algorithm: modified right-hand side


@wp.struct
class NewtonParams:
    """Scalars of one Newton sub-step: time step, contact, friction and damping settings."""

    dt: wp.float64  # s
    contact_stiffness: wp.float64  # kg/s^2
    friction: wp.float64  # Coulomb coefficient
    friction_speed: wp.float64  # regularisation speed, mm/s
    velocity_damping: wp.float64  # 1/s
    stiffness_damping: wp.float64  # Rayleigh stiffness damping, s
    max_step: wp.float64  # largest node move per Newton step, mm


# ----------------------------------------------------------------------------------------- helpers
@wp.func
def upper_bound(values: wp.array(dtype=wp.float64), lo: int, hi: int, x: wp.float64):
    """First index in [lo, hi) whose value exceeds x (hi if none); values ascending."""
    a = lo
    b = hi
    while a < b:
        mid = (a + b) // 2
        if values[mid] > x:
            b = mid
        else:
            a = mid + 1
    return a


@wp.func
def upper_bound_row(values: wp.array2d(dtype=wp.float64), row: int, lo: int, hi: int, x: wp.float64):
    """`upper_bound` over one row of a 2D array."""
    a = lo
    b = hi
    while a < b:
        mid = (a + b) // 2
        if values[row, mid] > x:
            b = mid
        else:
            a = mid + 1
    return a


@wp.func
def device_range(
    dev: int,
    md: RodParams,
):
    if dev == 0:
        return 0, md.n_cath
    return md.n_cath, md.n_cath + md.n_wire


@wp.func
def outside_length(lengths: wp.array(dtype=wp.float64), inserted: wp.array2d(dtype=wp.float64), e: int, dev: int):
    return lengths[dev] - inserted[e, dev]


@wp.func
def axis_point(ins_point: wp.vec3d, ins_dir: wp.vec3d, depth: wp.float64):
    return ins_point + ins_dir * depth


@wp.func
def transport(u: wp.vec3d, t1: wp.vec3d, t2: wp.vec3d):
    """Parallel transport of u (perpendicular to t1) from tangent t1 to t2 (minimal rotation)."""
    c = wp.dot(t1, t2)
    if c < wp.float64(-0.999999):
        return u
    v = u - (t1 + t2) * (wp.dot(u, t2) / (F1 + c))
    v = v - t2 * wp.dot(v, t2)
    ln = wp.length(v)
    if ln > wp.float64(1e-12):
        return v / ln
    return u


@wp.func
def catheter_point_at_depth(
    x: wp.array2d(dtype=wp.vec3d),
    md: RodParams,
    e: int,
    outside_c: wp.float64,
    depth: wp.float64,
    ins_point: wp.vec3d,
    ins_dir: wp.vec3d,
):
    """Point of the catheter centreline at `depth` along the insertion path (extrapolated at the tip)."""
    if depth <= F0:
        return axis_point(ins_point, ins_dir, depth)
    s = depth + outside_c
    j = upper_bound(md.node_s, 0, md.n_cath, s) - 1
    j = wp.clamp(j, 0, md.n_cath - 2)
    s0 = md.node_s[j]
    s1 = md.node_s[j + 1]
    d0 = s0 - outside_c
    d1 = s1 - outside_c
    p0 = x[e, j]
    p1 = x[e, j + 1]
    if d0 <= F0:
        p0 = axis_point(ins_point, ins_dir, d0)
    if d1 <= F0:
        p1 = axis_point(ins_point, ins_dir, d1)
    a = (s - s0) / (s1 - s0)
    return p0 + (p1 - p0) * a


@wp.func
def interp_node_value(
    values: wp.array2d(dtype=wp.float64), node_s: wp.array(dtype=wp.float64), e: int, lo: int, hi: int, s: wp.float64
):
    j = wp.clamp(upper_bound(node_s, lo, hi, s) - 1, lo, hi - 2)
    a = wp.clamp((s - node_s[j]) / (node_s[j + 1] - node_s[j]), F0, F1)
    return values[e, j] * (F1 - a) + values[e, j + 1] * a


@wp.func
def interp_model_value(
    values: wp.array(dtype=wp.float64), node_s: wp.array(dtype=wp.float64), lo: int, hi: int, s: wp.float64
):
    j = wp.clamp(upper_bound(node_s, lo, hi, s) - 1, lo, hi - 2)
    a = wp.clamp((s - node_s[j]) / (node_s[j + 1] - node_s[j]), F0, F1)
    return values[j] * (F1 - a) + values[j + 1] * a


@wp.func
def chain_node(p: int, c_start: int, c_count: int, w_start: int, n_cath: int):
    if p < c_count:
        return c_start + p
    return n_cath + w_start + (p - c_count)


@wp.func
def dual_length(ch_len: wp.array2d(dtype=wp.float64), e: int, p: int, first_free: int):
    """Length of rod that bends at chain node p; at the sheath exit only the half outside the sheath."""
    if p == first_free - 1:
        return wp.float64(0.5) * ch_len[e, p]
    return wp.float64(0.5) * (ch_len[e, p - 1] + ch_len[e, p])


# ----------------------------------------------------------------------------------------- kernels
@wp.kernel
def advance_inserted(
    md: RodParams,
    trans_vel: wp.array2d(dtype=wp.float64),
    rot_vel: wp.array2d(dtype=wp.float64),
    dt: wp.float64,
    st: RodStateArrays,
    feed_vel: wp.array2d(dtype=wp.float64),
):
    """Move both proximal ends; keep each device in its sheath range and the wire's hub behind the catheter's."""
    e = wp.tid()
    if st.fault[e] != 0:
        feed_vel[e, 0] = F0
        feed_vel[e, 1] = F0
        return
    excess = md.lengths[1] - md.lengths[0]  # how far the wire may lead the catheter before its hub enters it
    lc_old = st.inserted[e, 0]
    lw_old = st.inserted[e, 1]
    lc = wp.clamp(lc_old + trans_vel[e, 0] * dt, F0, md.max_inserted[0])
    lw_max = md.max_inserted[1]
    if lc > F0:
        # The catheter may not be pulled back off the wire's hub (only ever tightens a violated bound).
        if lc < lw_old - excess and lc < lc_old:
            lc = wp.min(lc_old, lw_old - excess)
        lw_max = wp.min(lw_max, wp.max(lc + excess, wp.min(lw_old, lw_max)))
    lw = wp.clamp(lw_old + trans_vel[e, 1] * dt, F0, lw_max)
    st.inserted[e, 0] = lc
    st.inserted[e, 1] = lw
    feed_vel[e, 0] = (lc - lc_old) / dt
    feed_vel[e, 1] = (lw - lw_old) / dt
    st.base_roll[e, 0] = st.base_roll[e, 0] + rot_vel[e, 0] * dt
    st.base_roll[e, 1] = st.base_roll[e, 1] + rot_vel[e, 1] * dt


@wp.kernel
def plan_chain(
    md: RodParams,
    junction_fraction: wp.float64,
    inserted: wp.array2d(dtype=wp.float64),
    chain_info: wp.array(dtype=ChainInfo),
):
    """Which nodes form each environment's chain (`ChainInfo`)."""
    e = wp.tid()
    lc = inserted[e, 0]
    oc = md.lengths[0] - lc
    ow = md.lengths[1] - inserted[e, 1]
    c_start = 0
    c_count = 0
    first_free = 0
    if lc > F0:
        c_first_free = upper_bound(md.node_s, 0, md.n_cath, oc)  # first node with depth > 0
        c_start = wp.max(0, c_first_free - 2)
        c_count = md.n_cath - c_start
        first_free = c_first_free - c_start
    # Guidewire nodes beyond the catheter tip (or beyond the insertion point without a catheter).
    lo = md.n_cath
    hi = md.n_cath + md.n_wire
    w_first = hi
    j = hi - 1
    searching = int(1)
    while j >= lo and searching == 1:
        depth = md.node_s[j] - ow
        gap = depth
        if c_count > 0:
            gap = depth - lc
        h = md.node_s[wp.min(j + 1, hi - 1)] - md.node_s[j]
        if j == hi - 1:
            h = md.node_s[j] - md.node_s[j - 1]
        limit = F0
        if c_count > 0:
            limit = junction_fraction * h
        if gap > limit:
            w_first = j
            j = j - 1
        else:
            searching = 0
    w_start = w_first - lo
    w_count = hi - w_first
    if c_count == 0:
        w_start = wp.max(0, w_first - lo - 2)
        w_count = md.n_wire - w_start
        first_free = (w_first - lo) - w_start
    info = ChainInfo()
    info.count = c_count + w_count
    info.c_start = c_start
    info.c_count = c_count
    info.w_start = w_start
    info.w_count = w_count
    info.first_free = first_free
    info.w_first_free = w_first - lo
    chain_info[e] = info


@wp.kernel
def place_kinematic_nodes(
    md: RodParams,
    st: RodStateArrays,
    feed_vel: wp.array2d(dtype=wp.float64),
    chain_info: wp.array(dtype=ChainInfo),
    ins_point: wp.array(dtype=wp.vec3d),
    ins_dir: wp.array(dtype=wp.vec3d),
    x_start: wp.array2d(dtype=wp.vec3d),
):
    """Nodes in the sheath follow the insertion axis; guidewire nodes inside the catheter follow its centreline.

    `x_start` keeps every node's position from before this placement: the sub-step's displacement
    of a kinematic node (the feed), which the Rayleigh damping of its elastic terms must see. These
    nodes are off the chain, so their last rest turning (`fold_rest_turning_rate`) is forgotten.
    """
    e, g = wp.tid()
    if st.fault[e] != 0:  # frozen (another environment's relaxation) or faulted: left as it is
        return
    x_start[e, g] = st.x[e, g]
    dev = int(0)
    if g >= md.n_cath:
        dev = 1
    outside = md.lengths[dev] - st.inserted[e, dev]
    depth = md.node_s[g] - outside
    if depth <= F0:
        st.x[e, g] = axis_point(ins_point[e], ins_dir[e], depth)
        st.v[e, g] = ins_dir[e] * feed_vel[e, dev]
        st.phi[e, g] = st.base_roll[e, dev]
        st.force[e, g] = wp.float32(0.0)
        st.node_class[e, g] = 0
        st.wall_qgap[e, g] = UNKNOWN_GAP
        st.rest_turning[e, g] = NO_REST_TURNING
        return
    slaved = dev == 1 and chain_info[e].c_count > 0 and (g - md.n_cath) < chain_info[e].w_first_free
    was_slaved = st.node_class[e, g] == 1
    st.node_class[e, g] = 2
    if slaved:
        st.node_class[e, g] = 1
    # A wire node leaving the catheter tip starts on the catheter's tangent line, where it really is.
    if slaved or (dev == 1 and was_slaved):
        oc = md.lengths[0] - st.inserted[e, 0]
        st.x[e, g] = catheter_point_at_depth(st.x, md, e, oc, depth, ins_point[e], ins_dir[e])
        # Velocity of the catheter material at that depth (the wire's own sliding is along the axis).
        s = depth + oc
        j = wp.clamp(upper_bound(md.node_s, 0, md.n_cath, s) - 1, 0, md.n_cath - 2)
        a = wp.clamp((s - md.node_s[j]) / (md.node_s[j + 1] - md.node_s[j]), F0, F1)
        st.v[e, g] = st.v[e, j] * (F1 - a) + st.v[e, j + 1] * a
        st.force[e, g] = wp.float32(0.0)
        st.wall_qgap[e, g] = UNKNOWN_GAP
        st.rest_turning[e, g] = NO_REST_TURNING


@wp.kernel
def gather_chain(
    md: RodParams,
    st: RodStateArrays,
    ch: Chain,
    ext_force: wp.array2d(dtype=wp.vec3d),
    x_start: wp.array2d(dtype=wp.vec3d),
):
    e, p = wp.tid()
    n = ch.info[e].count
    if p >= n or st.fault[e] != 0:  # frozen or faulted: its chain is not read until it is reset
        return
    c_start = ch.info[e].c_start
    c_count = ch.info[e].c_count
    w_start = ch.info[e].w_start
    g = chain_node(p, c_start, c_count, w_start, md.n_cath)
    oc = md.lengths[0] - st.inserted[e, 0]
    ow = md.lengths[1] - st.inserted[e, 1]
    depth = md.node_s[g] - oc
    if g >= md.n_cath:
        depth = md.node_s[g] - ow
    ch.x0[e, p] = st.x[e, g]
    ch.v0[e, p] = st.v[e, g]
    ch.x[e, p] = st.x[e, g]
    ch.depth[e, p] = depth
    ch.force0[e, p] = wp.float64(st.force[e, g])
    ch.fext[e, p] = ext_force[e, g]
    ch.normal[e, p] = st.wall_normal[e, g]
    ch.qpos[e, p] = st.wall_qpos[e, g]
    ch.qgap[e, p] = st.wall_qgap[e, g]
    if st.wall_qgap[e, g] == UNKNOWN_GAP:
        ch.gap[e, p] = wp.float64(1.0e6)  # not queried since it entered the chain: no contact yet
    else:
        ch.gap[e, p] = st.wall_qgap[e, g] - wp.length(st.x[e, g] - st.wall_qpos[e, g])  # 1-Lipschitz lower bound
    free = int(1)
    if p < ch.info[e].first_free:
        free = 0
        ch.x0[e, p] = x_start[e, g]  # before placement: its feed is a displacement (damping, `stretch_term`)
    ch.free[e, p] = free
    # Rest length to the next chain node: material spacing inside a device, depth gap at the junction.
    if p < n - 1:
        g1 = chain_node(p + 1, c_start, c_count, w_start, md.n_cath)
        if (g < md.n_cath) == (g1 < md.n_cath):
            ch.edge_len[e, p] = md.node_s[g1] - md.node_s[g]
        else:
            ch.edge_len[e, p] = (md.node_s[g1] - ow) - depth
    # Lumped mass over the node's dual cell, from every device covering it.
    lo = depth
    hi = depth
    if p > 0:
        gm = chain_node(p - 1, c_start, c_count, w_start, md.n_cath)
        dm = md.node_s[gm] - oc
        if gm >= md.n_cath:
            dm = md.node_s[gm] - ow
        lo = wp.float64(0.5) * (dm + depth)
    if p < n - 1:
        g1 = chain_node(p + 1, c_start, c_count, w_start, md.n_cath)
        d1 = md.node_s[g1] - oc
        if g1 >= md.n_cath:
            d1 = md.node_s[g1] - ow
        hi = wp.float64(0.5) * (d1 + depth)
    density = md.node_lin_density[g]
    if g < md.n_cath and depth <= st.inserted[e, 1]:
        density = density + md.node_lin_density[md.n_cath]
    ch.mass[e, p] = density * (hi - lo)
    ch.radius[e, p] = wp.float64(md.node_radius[g])


@wp.func
def coverage(
    e: int,
    p: int,
    g: int,
    md: RodParams,
    c_count: int,
    depth: wp.float64,
    st: RodStateArrays,
    jw_from: int,
):
    """Bending stiffness, rest curvature and roll of each device at chain node p.

    Returns (B_cath, kappa_cath, psi_cath, B_wire, kappa_wire, psi_wire, wire_node, jw) where a
    device that has no bending at this node gets B = 0, wire_node is the guidewire node that takes
    the twist coupling (-1 if none), and jw the guidewire segment found under a catheter node.
    The segment search walks forward from `jw_from`, the previous node's result (chain nodes come
    in increasing depth, so the walk is a step or two, not a binary search per node); a `jw_from`
    beyond the answer restarts it from the wire's first node, so any order stays exact.
    """
    bc = F0
    kc = F0
    pc = F0
    bw = F0
    kw = F0
    pw = F0
    wnode = int(-1)
    jw = jw_from
    if g < md.n_cath:
        if g > 0 and g < md.n_cath - 1:
            bc = md.node_EI[g]
            kc = md.node_kappa[g]
            pc = st.phi[e, g]
        if depth <= st.inserted[e, 1]:
            ow = md.lengths[1] - st.inserted[e, 1]
            sw = depth + ow
            lo = md.n_cath
            hi = md.n_cath + md.n_wire
            jw = wp.clamp(jw_from, lo, hi - 2)
            if md.node_s[jw] > sw:
                jw = lo
            while jw < hi - 2 and md.node_s[jw + 1] <= sw:
                jw += 1
            a = wp.clamp((sw - md.node_s[jw]) / (md.node_s[jw + 1] - md.node_s[jw]), F0, F1)
            if sw < md.node_s[hi - 1]:
                bw = md.node_EI[jw] * (F1 - a) + md.node_EI[jw + 1] * a
                kw = md.node_kappa[jw] * (F1 - a) + md.node_kappa[jw + 1] * a
                pw = st.phi[e, jw] * (F1 - a) + st.phi[e, jw + 1] * a
                wnode = jw
                if a > wp.float64(0.5):
                    wnode = jw + 1
    else:
        if g < md.n_cath + md.n_wire - 1:
            bw = md.node_EI[g]
            kw = md.node_kappa[g]
            pw = st.phi[e, g]
            wnode = g
    return bc, kc, pc, bw, kw, pw, wnode, jw


@wp.func
def edge_bending_stiffness(
    e: int,
    q: int,
    first_free: int,
    c_start: int,
    c_count: int,
    ch_depth: wp.array2d(dtype=wp.float64),
    node_EI: wp.array(dtype=wp.float64),
    wire_EI: wp.float64,
    wire_tip_depth: wp.float64,
):
    """Combined bending stiffness of chain edge q (node q to q+1); effectively rigid inside the sheath."""
    if q + 1 < first_free:
        return wp.float64(1.0e30)
    if q + 1 < c_count:
        b = node_EI[c_start + q]
        d0 = ch_depth[e, q]
        d1 = ch_depth[e, q + 1]
        cover = wp.clamp((wire_tip_depth - d0) / (d1 - d0), F0, F1)
        return b + wire_EI * cover
    return wire_EI


@wp.func
def twist_coupling(
    e: int,
    p: int,
    g: int,
    md: RodParams,
    c_count: int,
    first_free: int,
    st: RodStateArrays,
    ch: Chain,
    jw_from: int,
):
    """Pull of the rest curvature on the roll at chain node p: (gradient drop, Hessian) of device node g
    and of guidewire node `wire_node`, each zero where that device has no rest curvature here.

    Returns (grad_c, hess_c, active_c, wire_node, grad_w, hess_w, active_w, jw); `TwistSystem.grad` loses grad_*
    and `TwistSystem.hess` gains hess_* (see `coverage` for wire_node and jw).
    """
    bc, kc, pc, bw, kw, pw, wnode, jw = coverage(e, p, g, md, c_count, ch.depth[e, p], st, jw_from)
    la = ch.edge_len[e, p - 1]
    lb = ch.edge_len[e, p]
    lbar = dual_length(ch.edge_len, e, p, first_free)
    dt_lin = (ch.x[e, p + 1] - ch.x[e, p]) / lb - (ch.x[e, p] - ch.x[e, p - 1]) / la
    t_in = wp.normalize(ch.x[e, p] - ch.x[e, p - 1])
    fd1 = ch.d1[e, p - 1]
    fd2 = wp.cross(t_in, fd1)
    a1 = wp.dot(dt_lin, fd1)
    a2 = wp.dot(dt_lin, fd2)
    grad_c = F0
    hess_c = F0
    active_c = int(0)
    if kc != F0 and bc > F0:
        c = bc / lbar * wp.sin(kc * lbar)
        grad_c = c * (-a1 * wp.sin(pc) + a2 * wp.cos(pc))
        hess_c = c * (a1 * wp.cos(pc) + a2 * wp.sin(pc))
        active_c = 1
    grad_w = F0
    hess_w = F0
    active_w = int(0)
    if kw != F0 and bw > F0 and wnode >= 0:
        c = bw / lbar * wp.sin(kw * lbar)
        grad_w = c * (-a1 * wp.sin(pw) + a2 * wp.cos(pw))
        hess_w = c * (a1 * wp.cos(pw) + a2 * wp.sin(pw))
        active_w = 1
    return grad_c, hess_c, active_c, wnode, grad_w, hess_w, active_w, jw


@wp.func
def twist_newton_step(
    e: int,
    dev: int,
    md: RodParams,
    st: RodStateArrays,
    tw: TwistSystem,
):
    """One projected-Newton step of one device's twist chain (tridiagonal, Thomas algorithm), in place in `st.phi`."""
    lo, hi = device_range(dev, md)
    outside = md.lengths[dev] - st.inserted[e, dev]
    j0 = upper_bound(md.node_s, lo, hi, outside)  # first node inside the patient
    if j0 < hi and j0 > lo:
        for j in range(j0, hi):
            k_prev = md.edge_GJ[j - 1] / (md.node_s[j] - md.node_s[j - 1])
            k_next = F0
            if j < hi - 1:
                k_next = md.edge_GJ[j] / (md.node_s[j + 1] - md.node_s[j])
            grad = k_prev * (st.phi[e, j] - st.phi[e, j - 1]) + tw.grad[e, j]
            if j < hi - 1:
                grad = grad - k_next * (st.phi[e, j + 1] - st.phi[e, j])
            diag = k_prev + k_next + wp.max(tw.hess[e, j], F0)
            sub = -k_prev
            cp_prev = F0
            dp_prev = F0
            if j > j0:
                cp_prev = tw.c[e, j - 1]
                dp_prev = tw.d[e, j - 1]
            denom = diag - sub * cp_prev
            tw.c[e, j] = -k_next / denom
            tw.d[e, j] = (-grad - sub * dp_prev) / denom
        step = F0
        for jj in range(hi - j0):
            j = hi - 1 - jj
            step = tw.d[e, j] - tw.c[e, j] * step
            st.phi[e, j] = st.phi[e, j] + step


@wp.func
def rest_turning(
    e: int,
    p: int,
    g: int,
    md: RodParams,
    c_start: int,
    c_count: int,
    first_free: int,
    st: RodStateArrays,
    ch: Chain,
    jw_from: int,
):
    """Combined bending stiffness B and rest turning vector at interior chain node p (B = 0: no bending).

    Returns (B, dtbar, jw).
    """
    bc, kc, pc, bw, kw, pw, wnode, jw = coverage(e, p, g, md, c_count, ch.depth[e, p], st, jw_from)
    btot = bc + bw
    if btot > F0:
        # Hinge weight: the half-cells either side act in series (sheath = rigid, catheter tip = stepped).
        wire_ei = md.node_EI[md.n_cath + md.n_wire - 2]
        lw_tip = st.inserted[e, 1]
        eb_l = edge_bending_stiffness(e, p - 1, first_free, c_start, c_count, ch.depth, md.node_EI, wire_ei, lw_tip)
        eb_r = edge_bending_stiffness(e, p, first_free, c_start, c_count, ch.depth, md.node_EI, wire_ei, lw_tip)
        compliance = wp.float64(0.5) * ch.edge_len[e, p - 1] / eb_l + wp.float64(0.5) * ch.edge_len[e, p] / eb_r
        lbar = dual_length(ch.edge_len, e, p, first_free)
        t_in = wp.normalize(ch.x[e, p] - ch.x[e, p - 1])
        fd1 = ch.d1[e, p - 1]
        fd2 = wp.cross(t_in, fd1)
        thc = kc * lbar
        thw = kw * lbar
        rest_c = t_in * (wp.cos(thc) - F1) + (fd1 * wp.cos(pc) + fd2 * wp.sin(pc)) * wp.sin(thc)
        rest_w = t_in * (wp.cos(thw) - F1) + (fd1 * wp.cos(pw) + fd2 * wp.sin(pw)) * wp.sin(thw)
        return F1 / compliance, (rest_c * bc + rest_w * bw) / btot, jw
    return F0, wp.vec3d(F0, F0, F0), jw


@wp.kernel
def frames_and_twist(
    md: RodParams,
    st: RodStateArrays,
    ch: Chain,
    ref_normal: wp.array(dtype=wp.vec3d),
    tw: TwistSystem,
):
    """Bishop frames along the chain, one Newton step of the quasi-static twist, then rest turning vectors."""
    e = wp.tid()
    if st.fault[e] != 0:
        return
    n = ch.info[e].count
    c_start = ch.info[e].c_start
    c_count = ch.info[e].c_count
    w_start = ch.info[e].w_start
    first_free = ch.info[e].first_free
    n_tot = md.n_cath + md.n_wire
    # Space-parallel (Bishop) frame of every chain edge, transported from the sheath.
    t_prev = wp.normalize(ch.x[e, 1] - ch.x[e, 0])
    d1 = ref_normal[e]
    d1 = wp.normalize(d1 - t_prev * wp.dot(d1, t_prev))
    ch.d1[e, 0] = d1
    for p in range(1, n - 1):
        t = wp.normalize(ch.x[e, p + 1] - ch.x[e, p])
        d1 = transport(d1, t_prev, t)
        ch.d1[e, p] = d1
        t_prev = t
    for g in range(n_tot):
        tw.grad[e, g] = F0
        tw.hess[e, g] = F0
    # Twist coupling: the rest curvature of a device pulls its roll toward the current bending plane.
    jw = md.n_cath
    for p in range(1, n - 1):
        g = chain_node(p, c_start, c_count, w_start, md.n_cath)
        grad_c, hess_c, active_c, wnode, grad_w, hess_w, active_w, jw = twist_coupling(
            e, p, g, md, c_count, first_free, st, ch, jw
        )
        if active_c == 1:
            tw.grad[e, g] = tw.grad[e, g] - grad_c
            tw.hess[e, g] = tw.hess[e, g] + hess_c
        if active_w == 1:
            tw.grad[e, wnode] = tw.grad[e, wnode] - grad_w
            tw.hess[e, wnode] = tw.hess[e, wnode] + hess_w
    for dev in range(2):
        twist_newton_step(e, dev, md, st, tw)
    # Combined stiffness and rest turning vector at every interior chain node.
    for p in range(n):
        ch.B[e, p] = F0
        ch.dtbar[e, p] = wp.vec3d(F0, F0, F0)
    jw = md.n_cath
    for p in range(1, n - 1):
        g = chain_node(p, c_start, c_count, w_start, md.n_cath)
        b, dtbar, jw = rest_turning(e, p, g, md, c_start, c_count, first_free, st, ch, jw)
        if b > F0:
            ch.B[e, p] = b
            ch.dtbar[e, p] = dtbar


@wp.func
def unload_gradient(
    ch: Chain,
    e: int,
    m: int,
    grad: wp.vec3d,
):
    """Add the load -grad to free chain node m (nodes below 0 or clamped take none)."""
    if m >= 0 and ch.free[e, m] == 1:
        ch.fext[e, m] = ch.fext[e, m] - grad


@wp.kernel
def holonomy_forces(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
):
    """The bending forces the lagged rest turning vectors leave out, added to each node's load.

    The position solve holds every rest turning vector rho_p fixed, but rho_p moves with the
    positions: with its incoming tangent u (locally, the frame turning minimally with u) and with
    the roll of the Bishop frame transported from the sheath, which every hinge upstream of p
    changes (the holonomy term of Bergou et al. 2008, section 7). Without those forces a curved tip
    under an out-of-plane load settled where the torque about the shaft was not balanced (3.6% of L
    from PyElastica; `validation/elastica_crosscheck.py`), and a rolled J-tip lagged its hub. With r_p
    the hinge's residual and B_p its stiffness:
    - local: dE/dx_p = -dE/dx_{p-1} = -B ((rho.u) r_perp - rho_perp (u.r)) / |e_in|;
    - holonomy: tau_p = dE_p/dpsi = -B r.(u x rho); hinge j (edges j-1, j) rolls the frames of every
      edge from j on by dpsi_j, whose gradient is kb_j / 2|e_{j-1}| on x_{j-1}, -kb_j / 2|e_j| on
      x_{j+1} and minus their sum on x_j, with kb_j = 2 e_{j-1} x e_j / (|e_{j-1}||e_j| + e_{j-1}.e_j);
      so hinge j passes T_j = sum over p > j of tau_p to its three nodes.
    The gradient was checked against finite differences of the energy with the frames recomputed
    (tests/kernels/test_holonomy.py). Both terms are evaluated at the sub-step's start and enter
    the Newton step as loads: their stiffness is the bending stiffness times the small turning
    angle of one hinge, so lagging them keeps the step stable, and a static equilibrium is exact.
    """
    e = wp.tid()
    if fault[e] != 0:
        return
    n = ch.info[e].count
    suffix = F0  # T_j: sum of tau_p over the hinges p > j
    # Hinge p loads nodes p - 1, p and p + 1, so walking tip first, node p + 1 is complete after
    # hinge p: two nodes' gradients wait in registers and each node's load is written once.
    grad_next = wp.vec3d()  # node p + 1
    grad_here = wp.vec3d()  # node p
    for pp in range(n - 2):
        p = n - 2 - pp  # hinges n - 2 ... 1, tip first
        grad_prev = wp.vec3d()  # node p - 1
        e_in = ch.x[e, p] - ch.x[e, p - 1]
        e_out = ch.x[e, p + 1] - ch.x[e, p]
        la = wp.length(e_in)
        if suffix != F0:
            lb = wp.length(e_out)
            kb = wp.cross(e_in, e_out) * (wp.float64(2.0) / (la * lb + wp.dot(e_in, e_out)))
            g_prev = kb * (suffix / (wp.float64(2.0) * la))
            g_next = kb * (-suffix / (wp.float64(2.0) * lb))
            grad_prev = grad_prev + g_prev
            grad_next = grad_next + g_next
            grad_here = grad_here - (g_prev + g_next)
        b = ch.B[e, p]
        if b > F0:
            rho = ch.dtbar[e, p]
            u = e_in / la
            r = e_out / ch.edge_len[e, p] - e_in / ch.edge_len[e, p - 1] - rho
            ur = wp.dot(u, r)
            urho = wp.dot(u, rho)
            g_loc = ((r - u * ur) * urho - (rho - u * urho) * ur) * (-b / la)
            grad_here = grad_here + g_loc
            grad_prev = grad_prev - g_loc
            suffix = suffix - b * wp.dot(r, wp.cross(u, rho))
        unload_gradient(ch, e, p + 1, grad_next)
        grad_next = grad_here
        grad_here = grad_prev
    unload_gradient(ch, e, 1, grad_next)
    unload_gradient(ch, e, 0, grad_here)


@wp.kernel
def fold_rest_turning_rate(
    ch: Chain,
    st: RodStateArrays,
    n_cath: int,
    damping: wp.float64,
):
    """Corotational bending damping (`RodSolverConfig.corotational_damping`): damp deformation only.

    The Rayleigh term damps the sub-step's change of the world turning vector, which a curved tip
    rolled by its hub changes without deforming. The residual's change is that minus the rest
    turning's own change; the latter is taken from the last sub-step (kept per device node in
    `st.rest_turning`), so with `damping` = beta / dt the solve's rest turning becomes
    rho + damping (rho - rho_prev). Runs after `holonomy_forces`, which needs the elastic rho.
    """
    e, p = wp.tid()
    if st.fault[e] != 0 or p < 1 or p >= ch.info[e].count - 1:
        return
    g = chain_node(p, ch.info[e].c_start, ch.info[e].c_count, ch.info[e].w_start, n_cath)
    if ch.B[e, p] <= F0:
        st.rest_turning[e, g] = NO_REST_TURNING
        return
    now = ch.dtbar[e, p]
    before = st.rest_turning[e, g]
    st.rest_turning[e, g] = now
    if before[0] != NO_REST_TURNING[0] and damping > F0:
        ch.dtbar[e, p] = now + (now - before) * damping


@wp.func
def add_block(
    diag: wp.array2d(dtype=wp.mat33d),
    sub1: wp.array2d(dtype=wp.mat33d),
    sub2: wp.array2d(dtype=wp.mat33d),
    e: int,
    p: int,
    q: int,
    h: wp.mat33d,
):
    """Accumulate the 3x3 block (p, q), p - q in {0, 1, 2}, of the symmetric block-banded matrix."""
    if p == q:
        diag[p, e] = diag[p, e] + h
    elif p == q + 1:
        sub1[p, e] = sub1[p, e] + h
    else:
        sub2[p, e] = sub2[p, e] + h


@wp.func
def add_rhs(rhs: wp.array2d(dtype=wp.vec3d), e: int, p: int, f: wp.vec3d):
    rhs[p, e] = rhs[p, e] + f


@wp.func
def chol3(a: wp.mat33d):
    """Lower Cholesky factor of a symmetric 3x3 block (its lower triangle is read)."""
    tiny = wp.float64(1e-30)
    l00 = wp.sqrt(wp.max(a[0, 0], tiny))
    l10 = a[1, 0] / l00
    l20 = a[2, 0] / l00
    l11 = wp.sqrt(wp.max(a[1, 1] - l10 * l10, tiny))
    l21 = (a[2, 1] - l20 * l10) / l11
    l22 = wp.sqrt(wp.max(a[2, 2] - l20 * l20 - l21 * l21, tiny))
    return wp.mat33d(l00, F0, F0, l10, l11, F0, l20, l21, l22)


@wp.func
def lower_solve(m: wp.mat33d, b: wp.vec3d):
    """m^-1 b for a lower-triangular m."""
    y0 = b[0] / m[0, 0]
    y1 = (b[1] - m[1, 0] * y0) / m[1, 1]
    y2 = (b[2] - m[2, 0] * y0 - m[2, 1] * y1) / m[2, 2]
    return wp.vec3d(y0, y1, y2)


@wp.func
def lower_t_solve(m: wp.mat33d, b: wp.vec3d):
    """m^-T b for a lower-triangular m."""
    x2 = b[2] / m[2, 2]
    x1 = (b[1] - m[2, 1] * x2) / m[1, 1]
    x0 = (b[0] - m[1, 0] * x1 - m[2, 0] * x2) / m[0, 0]
    return wp.vec3d(x0, x1, x2)


@wp.func
def right_lower_t_solve(b: wp.mat33d, m: wp.mat33d):
    """b m^-T for a lower-triangular m (each row of b solved against m)."""
    r0 = lower_solve(m, wp.vec3d(b[0, 0], b[0, 1], b[0, 2]))
    r1 = lower_solve(m, wp.vec3d(b[1, 0], b[1, 1], b[1, 2]))
    r2 = lower_solve(m, wp.vec3d(b[2, 0], b[2, 1], b[2, 2]))
    return wp.mat33d(r0[0], r0[1], r0[2], r1[0], r1[1], r1[2], r2[0], r2[1], r2[2])


@wp.func
def node_term(
    e: int,
    p: int,
    sp: NewtonParams,
    ch: Chain,
):
    """Gradient and Hessian of a free chain node's own terms: inertia, external load, wall contact, friction."""
    eye = wp.identity(n=3, dtype=wp.float64)
    inv_dt = F1 / sp.dt
    inv_dt2 = inv_dt * inv_dt
    damp = F1 / (F1 + sp.velocity_damping * sp.dt)
    mass = ch.mass[e, p]
    x_hat = ch.x0[e, p] + ch.v0[e, p] * (sp.dt * damp)
    grad = (ch.x[e, p] - x_hat) * (mass * inv_dt2) - ch.fext[e, p]
    hess = eye * (mass * inv_dt2)
    gap = ch.gap[e, p]
    nrm = ch.normal[e, p]
    if gap < F0:
        grad = grad - nrm * (sp.contact_stiffness * gap)
        hess = hess + wp.outer(nrm, nrm) * sp.contact_stiffness
    if ch.force0[e, p] > F0 and sp.friction > F0:
        # Coulomb friction as implicit viscous drag with the lagged slip speed: it only ever
        # opposes the new slip (no reversal chatter) and equals mu N while sliding steadily.
        proj = eye - wp.outer(nrm, nrm)
        speed = wp.length(proj * ch.v0[e, p])
        c_fric = sp.friction * ch.force0[e, p] / wp.max(speed, sp.friction_speed)
        grad = grad + proj * (ch.x[e, p] - ch.x0[e, p]) * (c_fric * inv_dt)
        hess = hess + proj * (c_fric * inv_dt)
    return grad, hess


@wp.func
def stretch_term(
    e: int,
    p: int,
    c_start: int,
    c_count: int,
    w_start: int,
    md: RodParams,
    ch: Chain,
    damping: wp.float64,
):
    """Force on node p and stiffness (projected spring Hessian: never indefinite) of chain edge p -> p + 1.

    `damping` = beta / dt adds Rayleigh stiffness-proportional damping (beta K v) as the dissipation
    potential (damping / 2) |d|^2_K of the sub-step's displacement d: the force gains -damping K d and
    the stiffness the factor (1 + damping). Zero leaves both unchanged, bit for bit.
    """
    eye = wp.identity(n=3, dtype=wp.float64)
    g = chain_node(p + 1, c_start, c_count, w_start, md.n_cath)
    ea = md.edge_EA[g - 1]
    if g == md.n_cath + w_start and c_count > 0:
        ea = md.edge_EA[md.n_cath]  # junction segment belongs to the guidewire
    rest = ch.edge_len[e, p]
    k_axial = ea / rest
    d = ch.x[e, p + 1] - ch.x[e, p]
    ln = wp.max(wp.length(d), wp.float64(1e-9))
    t = d / ln
    f = t * (k_axial * (ln - rest))
    tt = wp.outer(t, t)
    kmat = (tt + (eye - tt) * wp.max(F0, F1 - rest / ln)) * k_axial
    rel = (ch.x[e, p] - ch.x0[e, p]) - (ch.x[e, p + 1] - ch.x0[e, p + 1])
    return f - kmat * rel * damping, kmat * (F1 + damping)


@wp.func
def bending_residual(
    e: int,
    p: int,
    ch: Chain,
    damping: wp.float64,
):
    """Turning-vector residual at hinge p and its coefficients on nodes p - 1, p, p + 1 (energy (B/2)|res|^2).

    With `damping` = beta / dt the residual gains damping x (the turning of the sub-step's
    displacement): the gradient of the Rayleigh dissipation potential, as in `stretch_term`. The
    caller scales the hinge's Hessian by (1 + damping).
    """
    ia = F1 / ch.edge_len[e, p - 1]
    ib = F1 / ch.edge_len[e, p]
    res = (ch.x[e, p + 1] - ch.x[e, p]) * ib - (ch.x[e, p] - ch.x[e, p - 1]) * ia - ch.dtbar[e, p]
    d_prev = ch.x[e, p - 1] - ch.x0[e, p - 1]
    d_mid = ch.x[e, p] - ch.x0[e, p]
    d_next = ch.x[e, p + 1] - ch.x0[e, p + 1]
    turning = (d_next - d_mid) * ib - (d_mid - d_prev) * ia
    return res + turning * damping, wp.vec3d(ia, -(ia + ib), ib)


@wp.kernel
def assemble_and_solve(
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    sp: NewtonParams,
    md: RodParams,
    diag: wp.array2d(dtype=wp.mat33d),
    sub1: wp.array2d(dtype=wp.mat33d),
    sub2: wp.array2d(dtype=wp.mat33d),
    rhs: wp.array2d(dtype=wp.vec3d),
):
    """One Newton step of the backward-Euler incremental potential, solved by block-banded Cholesky.

    `sp.stiffness_damping` is the Rayleigh coefficient beta (s) of the elastic forces (SOFA's
    rayleighStiffness); the mass-proportional part is `sp.velocity_damping`.
    """
    e = wp.tid()
    if fault[e] != 0:
        return
    damping = sp.stiffness_damping / sp.dt
    n = ch.info[e].count
    c_start = ch.info[e].c_start
    c_count = ch.info[e].c_count
    w_start = ch.info[e].w_start
    eye = wp.identity(n=3, dtype=wp.float64)
    zero3 = wp.mat33d()
    for p in range(n):
        rhs[p, e] = wp.vec3d()
        diag[p, e] = zero3
        sub1[p, e] = zero3
        sub2[p, e] = zero3
    # Inertia, external load, wall contact and friction (node terms).
    for p in range(n):
        if ch.free[e, p] == 1:
            grad, hess = node_term(e, p, sp, ch)
            add_rhs(rhs, e, p, -grad)
            add_block(diag, sub1, sub2, e, p, p, hess)
    # Stretch springs along the chain (projected spring Hessian: never indefinite).
    for p in range(n - 1):
        f, kmat = stretch_term(e, p, c_start, c_count, w_start, md, ch, damping)
        fa = ch.free[e, p] == 1
        fb = ch.free[e, p + 1] == 1
        if fa:
            add_rhs(rhs, e, p, f)
            add_block(diag, sub1, sub2, e, p, p, kmat)
        if fb:
            add_rhs(rhs, e, p + 1, -f)
            add_block(diag, sub1, sub2, e, p + 1, p + 1, kmat)
        if fa and fb:
            add_block(diag, sub1, sub2, e, p + 1, p, -kmat)
    # Bending: quadratic in positions with a lagged rest turning vector (constant Hessian).
    for p in range(1, n - 1):
        w = ch.B[e, p]
        if w > F0:
            res, coef = bending_residual(e, p, ch, damping)
            w_hess = w * (F1 + damping)
            for a in range(3):
                na = p - 1 + a
                if ch.free[e, na] == 1:
                    add_rhs(rhs, e, na, -res * (w * coef[a]))
                    for b in range(a + 1):
                        nb = p - 1 + b
                        if ch.free[e, nb] == 1:
                            add_block(diag, sub1, sub2, e, na, nb, eye * (w_hess * coef[a] * coef[b]))
    # Clamped chain nodes: identity rows, zero increment (no other block touches them).
    for p in range(n):
        if ch.free[e, p] == 0:
            diag[p, e] = eye
            rhs[p, e] = wp.vec3d()
    # In-place block Cholesky of the block-pentadiagonal system (bending couples node p with
    # p +/- 2), in 3x3 blocks: L[p, p] -> diag, L[p, p - 1] -> sub1, L[p, p - 2] -> sub2. The two
    # previous block rows stay in registers, so each row reads only its own three blocks.
    d_prev = eye  # L[p - 1, p - 1]
    d_prev2 = eye  # L[p - 2, p - 2]
    s_prev = zero3  # L[p - 1, p - 2]
    for p in range(n):
        l2 = zero3
        l1 = zero3
        if p >= 2:
            l2 = right_lower_t_solve(sub2[p, e], d_prev2)
        if p >= 1:
            l1 = right_lower_t_solve(sub1[p, e] - l2 * wp.transpose(s_prev), d_prev)
        lp = chol3(diag[p, e] - l1 * wp.transpose(l1) - l2 * wp.transpose(l2))
        diag[p, e] = lp
        sub1[p, e] = l1
        sub2[p, e] = l2
        d_prev2 = d_prev
        d_prev = lp
        s_prev = l1
    # Forward (L y = b) and backward (L^T x = y) substitution, in place in rhs.
    y_prev = wp.vec3d()
    y_prev2 = wp.vec3d()
    for p in range(n):
        y = lower_solve(diag[p, e], rhs[p, e] - sub1[p, e] * y_prev - sub2[p, e] * y_prev2)
        rhs[p, e] = y
        y_prev2 = y_prev
        y_prev = y
    x_next = wp.vec3d()  # x[p + 1]
    x_next2 = wp.vec3d()  # x[p + 2]
    for pp in range(n):
        p = n - 1 - pp
        acc = rhs[p, e]
        if p + 1 < n:
            acc = acc - wp.transpose(sub1[p + 1, e]) * x_next
        if p + 2 < n:
            acc = acc - wp.transpose(sub2[p + 2, e]) * x_next2
        x = lower_t_solve(diag[p, e], acc)
        rhs[p, e] = x
        x_next2 = x_next
        x_next = x
    # Trust region: no node moves more than `sp.max_step` per Newton step, so contacts are met before
    # a node can jump through a wall (the step is scaled as a whole, keeping its direction).
    largest = F0
    for p in range(n):
        if ch.free[e, p] == 1:
            largest = wp.max(largest, wp.length(rhs[p, e]))
    shrink = F1
    if largest > sp.max_step:
        shrink = sp.max_step / largest
    for p in range(n):
        if ch.free[e, p] == 1:
            dx = rhs[p, e] * shrink
            ch.x[e, p] = ch.x[e, p] + dx
            # Normal force the solve applied: penalty on the linearised clearance at the new position.
            fn = F0
            if ch.gap[e, p] < F0:
                fn = wp.max(F0, -(ch.gap[e, p] - wp.dot(ch.normal[e, p], dx)) * sp.contact_stiffness)
            ch.fn[e, p] = fn


@wp.kernel
def finish_substep(
    ch: Chain,
    n_cath: int,
    dt: wp.float64,
    max_penetration: wp.float64,
    max_speed: wp.float64,
    st: RodStateArrays,
):
    """Projection of excess penetration, velocities, contact forces and fault flags.

    `ch.gap`/`ch.normal` must have been re-queried at the solved positions.
    """
    e, p = wp.tid()
    if p >= ch.info[e].count or ch.free[e, p] == 0 or st.fault[e] != 0:
        return
    g = chain_node(p, ch.info[e].c_start, ch.info[e].c_count, ch.info[e].w_start, n_cath)
    q = ch.x[e, p]
    gap = ch.gap[e, p]
    ch.projected[e, p] = 0
    if gap < -max_penetration:
        # Only the excess is removed: a resting contact keeps its small penalty depth, so it stays
        # active (and its normal force consistent) at the next linearisation.
        q = q + ch.normal[e, p] * (gap + max_penetration)
        ch.projected[e, p] = 1
    vel = (q - ch.x0[e, p]) / dt
    speed = wp.length(vel)
    lost = gap < F0 and wp.length(ch.normal[e, p]) < wp.float64(0.5)  # outside every wall's reach
    if not (speed <= max_speed) or lost:  # `not <=` catches NaN as well
        st.fault[e] = 1
        return
    st.x[e, g] = q
    st.v[e, g] = vel
    st.force[e, g] = wp.float32(ch.fn[e, p])
    st.wall_normal[e, g] = ch.normal[e, p]
    st.wall_qpos[e, g] = ch.qpos[e, p]
    st.wall_qgap[e, g] = ch.qgap[e, p]
    if ch.projected[e, p] == 1:
        st.wall_qpos[e, g] = q
        st.wall_qgap[e, g] = -max_penetration


@wp.kernel
def freeze_unmasked(mask: wp.array(dtype=wp.int32), fault: wp.array(dtype=wp.int32), saved: wp.array(dtype=wp.int32)):
    """Save every fault flag and freeze (flag 2) the environments outside `mask`."""
    e = wp.tid()
    saved[e] = fault[e]
    if mask[e] == 0:
        fault[e] = 2


@wp.kernel
def unfreeze_unmasked(mask: wp.array(dtype=wp.int32), fault: wp.array(dtype=wp.int32), saved: wp.array(dtype=wp.int32)):
    """Restore the saved fault flags of the environments outside `mask`."""
    e = wp.tid()
    if mask[e] == 0:
        fault[e] = saved[e]


@wp.kernel
def clear_contacts(
    ch: Chain,
):
    """No walls: every node is free of contact (used for reference beam cases)."""
    e, p = wp.tid()
    if p < ch.info[e].count:
        ch.gap[e, p] = wp.float64(1.0e6)


@wp.kernel
def place_along_route(
    md: RodParams,
    env_ids: wp.array(dtype=wp.int32),
    route: wp.array2d(dtype=wp.vec3d),
    route_arc: wp.array2d(dtype=wp.float64),
    route_count: wp.array(dtype=wp.int32),
    st: RodStateArrays,
):
    """Lay every inserted node of environment `env_ids[r]` on route r at its depth (straight past
    the route's end). Only the environments being reset are launched (dim = (resets, nodes))."""
    r, g = wp.tid()
    e = env_ids[r]
    dev = int(0)
    if g >= md.n_cath:
        dev = 1
    depth = md.node_s[g] - (md.lengths[dev] - st.inserted[e, dev])
    st.v[e, g] = wp.vec3d(F0, F0, F0)
    st.phi[e, g] = F0
    st.force[e, g] = wp.float32(0.0)
    st.node_class[e, g] = 2
    st.wall_qgap[e, g] = UNKNOWN_GAP
    st.rest_turning[e, g] = NO_REST_TURNING
    m = route_count[r]
    if depth <= F0 or m < 2:
        return
    j = wp.clamp(upper_bound_row(route_arc, r, 0, m, depth) - 1, 0, m - 2)
    a = (depth - route_arc[r, j]) / (route_arc[r, j + 1] - route_arc[r, j])
    st.x[e, g] = route[r, j] + (route[r, j + 1] - route[r, j]) * a


@wp.kernel
def query_walls(
    field: SdfField,
    ch: Chain,
    fault: wp.array(dtype=wp.int32),
    patient: wp.array(dtype=wp.int32),
    scale: wp.array2d(dtype=wp.float32),
    skip_margin: wp.float64,
):
    """Wall clearance (SDF distance minus device radius; < 0 = penetrating) and outward normal per free node.

    The field is 1-Lipschitz, so the clearance at x is at least the clearance at the last queried
    point minus the distance moved since. While that bound exceeds `skip_margin` the node cannot
    touch a wall and is not queried again (most of a device sits far from the aortic wall).
    """
    e, p = wp.tid()
    if p >= ch.info[e].count or fault[e] != 0:
        return
    if ch.free[e, p] == 0:
        ch.gap[e, p] = wp.float64(1.0e6)
        return
    q = ch.x[e, p]
    bound = ch.qgap[e, p] - wp.length(q - ch.qpos[e, p])
    if bound > skip_margin:
        ch.gap[e, p] = bound
        return
    r = sdf_eval(
        field, patient[e], scale[e, 0], scale[e, 1], wp.vec3(wp.float32(q[0]), wp.float32(q[1]), wp.float32(q[2]))
    )
    gap = -wp.float64(r[3]) - ch.radius[e, p]
    ch.gap[e, p] = gap
    ch.normal[e, p] = wp.vec3d(wp.float64(r[0]), wp.float64(r[1]), wp.float64(r[2]))
    ch.qpos[e, p] = q
    ch.qgap[e, p] = gap


@wp.kernel
def refine_projection(
    field: SdfField,
    ch: Chain,
    n_cath: int,
    patient: wp.array(dtype=wp.int32),
    scale: wp.array2d(dtype=wp.float32),
    iterations: int,
    max_penetration: wp.float64,
    dt: wp.float64,
    st: RodStateArrays,
):
    """Repeat the wall projection on the final positions: one first-order step can fall short on
    curved or blended walls, so re-query and project again until within `max_penetration`."""
    e, p = wp.tid()
    if p >= ch.info[e].count or ch.free[e, p] == 0 or st.fault[e] != 0 or ch.projected[e, p] == 0:
        return
    g = chain_node(p, ch.info[e].c_start, ch.info[e].c_count, ch.info[e].w_start, n_cath)
    q = st.x[e, g]
    moved = int(0)
    for _ in range(iterations):
        r = sdf_eval(
            field, patient[e], scale[e, 0], scale[e, 1], wp.vec3(wp.float32(q[0]), wp.float32(q[1]), wp.float32(q[2]))
        )
        gap = -wp.float64(r[3]) - ch.radius[e, p]
        # Back to exactly the allowed depth (not shallower): the result stays continuous in the input.
        if gap < -max_penetration * wp.float64(1.0 + 1.0e-6):
            q = q + wp.vec3d(wp.float64(r[0]), wp.float64(r[1]), wp.float64(r[2])) * (gap + max_penetration)
            moved = 1
        else:
            break
    if moved == 1:
        st.x[e, g] = q
        st.v[e, g] = (q - ch.x0[e, p]) / dt
        st.wall_qpos[e, g] = q
        st.wall_qgap[e, g] = -max_penetration
