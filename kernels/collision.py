"""Sphere-based self- and world-collision: signed distances, smooth hinge cost and gradient.

Every body carries spheres; the checked pairs (self) and sphere-obstacle pairs
(world) are precomputed on the host. A pair's signed distance is
``d = |c_i - c_j| - r_i - r_j`` (self) or ``sdf_obstacle(c_i) - r_i`` (world);
negative means penetration. The cost of a pair is ``hinge(margin - d)`` where
``hinge(x) = 0`` for x <= 0, ``x^2 / (2 beta)`` below ``beta`` and ``x - beta / 2``
above: smooth, with a bounded slope of 1.
"""

import warp as wp

from .fk import Chain, arm_bodies

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

OBSTACLE_SPHERE = wp.constant(0)
OBSTACLE_BOX = wp.constant(1)
OBSTACLE_CAPSULE = wp.constant(2)


@wp.struct
class Spheres:
    """Collision spheres and the pairs to check.

    Attributes:
        body: (S,) body of each sphere.
        center: (S,) centre in the body frame [m].
        radius: (S,) radius [m].
        pairs: (N,) sphere index pairs for self-collision, sorted by body pair.
        world: (M,) (sphere, obstacle) pairs, sorted by (body, obstacle).
        body_center: (L,) centre of each body's bounding sphere in the body frame [m].
        body_radius: (L,) radius of the bounding sphere of all the body's spheres [m].
        groups: (Gs,) (body_a, body_b, first pair, pair count): runs of ``pairs``, one per body pair.
        world_groups: (Gw,) (body, obstacle, first pair, pair count): runs of ``world``.
        groups_split, world_groups_split: the same runs cut into pieces of at most 8 pairs, for many
            threads per row (see ``collision_kernel``).
        obs_type: (O,) 0 sphere, 1 box, 2 capsule.
        obs_xform: (O,) obstacle pose in world.
        obs_size: (O,) sphere (r, 0, 0); box half extents; capsule (r, half length, 0), axis z.
    """

    body: wp.array(dtype=wp.int32)
    center: wp.array(dtype=wp.vec3)
    radius: wp.array(dtype=wp.float32)
    pairs: wp.array(dtype=wp.vec2i)
    world: wp.array(dtype=wp.vec2i)
    obs_type: wp.array(dtype=wp.int32)
    obs_xform: wp.array(dtype=wp.transform)
    obs_size: wp.array(dtype=wp.vec3)
    body_center: wp.array(dtype=wp.vec3)
    body_radius: wp.array(dtype=wp.float32)
    groups: wp.array(dtype=wp.vec4i)
    world_groups: wp.array(dtype=wp.vec4i)
    groups_split: wp.array(dtype=wp.vec4i)
    world_groups_split: wp.array(dtype=wp.vec4i)


@wp.func
def obstacle_sdf(kind: int, xform: wp.transform, size: wp.vec3, p_world: wp.vec3):
    """Signed distance of a world point to an obstacle and its world-frame gradient.

    Both shapes are evaluated and the obstacle's is selected (``wp.where``, no branches): a sphere is a capsule of
    half length 0 (the same arithmetic, bit for bit), and a box's inside and outside distances are both formed.
    Branches here diverged across a warp's lanes (each lane its own obstacle) and their joins spilled the values
    live across them to local memory (``tools/kernel_resources.py --sass``)."""
    p = wp.transform_point(wp.transform_inverse(xform), p_world)
    hz = wp.where(kind == OBSTACLE_CAPSULE, size[1], 0.0)  # a sphere: the segment is its centre
    v = p - wp.vec3(0.0, 0.0, wp.clamp(p[2], -hz, hz))
    n = wp.length(v)
    round_d = n - size[0]
    round_g = wp.where(n > 1.0e-9, v / wp.where(n > 1.0e-9, n, 1.0), wp.vec3(0.0, 0.0, 1.0))
    q = wp.vec3(wp.abs(p[0]) - size[0], wp.abs(p[1]) - size[1], wp.abs(p[2]) - size[2])
    qmax = wp.max(q[0], wp.max(q[1], q[2]))
    sg = wp.vec3(wp.sign(p[0]), wp.sign(p[1]), wp.sign(p[2]))
    o = wp.vec3(wp.max(q[0], 0.0), wp.max(q[1], 0.0), wp.max(q[2], 0.0))
    out_d = wp.length(o)
    out_g = wp.cw_mul(o / wp.where(qmax > 0.0, out_d, 1.0), sg)
    on_x = q[0] >= q[1] and q[0] >= q[2]
    in_g = wp.where(on_x, wp.vec3(sg[0], 0.0, 0.0),
                    wp.where(q[1] >= q[2], wp.vec3(0.0, sg[1], 0.0), wp.vec3(0.0, 0.0, sg[2])))
    box = kind != OBSTACLE_SPHERE and kind != OBSTACLE_CAPSULE
    d = wp.where(box, wp.where(qmax > 0.0, out_d, qmax), round_d)
    g = wp.where(box, wp.where(qmax > 0.0, out_g, in_g), round_g)
    return d, wp.transform_vector(xform, g)


@wp.func
def hinge(x: float, beta: float):
    """Smooth hinge value and slope."""
    if x <= 0.0:
        return 0.0, 0.0
    if x < beta:
        return 0.5 * x * x / beta, x / beta
    return x - 0.5 * beta, 1.0


@wp.func
def nonzero(v: wp.vec3):
    """Whether any component is not zero (a sum to add at all)."""
    return v[0] != 0.0 or v[1] != 0.0 or v[2] != 0.0


PAIR_BLOCK = 8
"""Self pairs read per block: a block's pair indices, then its sphere centres and radii, are all loaded before
any of its distances is used, so a thread waits for two memory round trips per block instead of two per pair."""
_block_i = wp.types.vector(length=PAIR_BLOCK, dtype=wp.int32)
_block_f = wp.types.vector(length=PAIR_BLOCK, dtype=wp.float32)
_block_c = wp.types.matrix(shape=(PAIR_BLOCK, 3), dtype=wp.float32)
PAD_RADIUS = wp.constant(-2.0e9)
"""The second radius of a block's padding pairs (past its group's end): their distance is about 2e9 m, above the
1e9 that a block's minimum starts from, so they add no cost, no gradient and no minimum."""


@wp.func
def self_pair_block(
    sph: Spheres,
    C: wp.array2d(dtype=wp.vec3),  # (R, S)
    row: int,
    k0: int,  # first pair of the block
    k1: int,  # end of the group's pairs (the block is k0 .. min(k0 + PAIR_BLOCK, k1) - 1)
    cost_in: float,  # the thread's cost so far (pairs are added to it one by one, in order)
    margin: float,
    beta: float,
    with_grad: int,
    fa_in: wp.vec3,  # the run's force on body a so far (the pairs' first spheres; body b gets its negative)
    ma_in: wp.vec3,  # its moment about the world origin on body a so far
    mb_in: wp.vec3,  # and on body b
):
    """``cost_in`` plus the hinge costs of up to PAIR_BLOCK self pairs, their smallest signed distance, and
    ``fa_in``, ``ma_in``, ``mb_in`` plus the pairs' gradient force and moments ``c x g``."""
    ii = _block_i()
    jj = _block_i()
    for u in range(wp.static(PAIR_BLOCK)):  # past the block's end its last pair is read again (and not counted)
        pr = sph.pairs[wp.min(k0 + u, k1 - 1)]
        ii[u] = pr[0]
        jj[u] = pr[1]
    ca = _block_c()
    cb = _block_c()
    ra = _block_f()
    rb = _block_f()
    for u in range(wp.static(PAIR_BLOCK)):
        ca[u] = C[row, ii[u]]
        cb[u] = C[row, jj[u]]
        ra[u] = sph.radius[ii[u]]
        rb[u] = wp.where(k0 + u < k1, sph.radius[jj[u]], PAD_RADIUS)
    cost = cost_in
    dmin = float(1.0e9)
    fa = fa_in
    ma = ma_in
    mb = mb_in
    grad = with_grad != 0
    for u in range(wp.static(PAIR_BLOCK)):  # no branches (a padding pair is 2e9 m apart; a pair out of the margin
        # adds a zero cost and a zero force): their joins spilled the sums carried along the pairs
        dv = wp.vec3(ca[u, 0] - cb[u, 0], ca[u, 1] - cb[u, 1], ca[u, 2] - cb[u, 2])
        n = wp.length(dv)
        d = n - ra[u] - rb[u]
        dmin = wp.min(dmin, d)
        h, slope = hinge(margin - d, beta)
        cost += h
        if grad:
            pulls = h > 0.0 and n > 1.0e-9
            g = wp.where(pulls, dv * (slope / wp.where(pulls, n, 1.0)), wp.vec3(0.0))
            fa = fa - g
            ma = ma - wp.cross(wp.vec3(ca[u, 0], ca[u, 1], ca[u, 2]), g)
            mb = mb + wp.cross(wp.vec3(cb[u, 0], cb[u, 1], cb[u, 2]), g)
    return cost, dmin, fa, ma, mb


@wp.func
def collision_groups(
    sph: Spheres,
    groups: wp.array(dtype=wp.vec4i),  # (Gs,) sph.groups or sph.groups_split
    world_groups: wp.array(dtype=wp.vec4i),  # (Gw,) the matching world table
    C: wp.array2d(dtype=wp.vec3),  # (R, S + L) sphere centres, then body bounding-sphere centres [m]
    row: int,
    first: int,
    stride: int,
    margin: float,
    beta: float,
    cull: float,
    with_grad: int,
    # outputs
    F: wp.array2d(dtype=wp.vec3),  # (R, L) += cost gradients w.r.t. the sphere centres, summed per body
    M: wp.array2d(dtype=wp.vec3),  # (R, L) += their moments c x g about the world origin
):
    """Hinge cost and smallest signed distance over the pair groups ``first, first + stride, ...`` of a row.

    Broad phase: a group whose bounding spheres (centres ``C[row, S + body]``, written by the kernel
    that writes the sphere centres) are at least ``cull`` apart (``cull >= margin``)
    cannot contribute cost or gradient and is skipped; its bound enters the minimum
    distance instead, so the returned minimum is exact whenever it is below ``cull``.
    A pair's gradient ``g`` on sphere ``s`` (centre ``c``) is summed into its body's force and moment
    (``g``, ``c x g``) over the group's pairs in registers; each group then adds them to ``F`` and ``M``
    atomically (one add per body and group, not per pair), so several threads may share a row.
    """
    cost = float(0.0)
    dmin = float(1.0e9)
    nb = sph.body.shape[0]  # body bounds follow the sphere centres in C
    ns = groups.shape[0]
    nw = world_groups.shape[0]
    for g in range(first, ns + nw, stride):
        if g < ns:
            grp = groups[g]
            ca = C[row, nb + grp[0]]
            cb = C[row, nb + grp[1]]
            bound = wp.length(ca - cb) - sph.body_radius[grp[0]] - sph.body_radius[grp[1]]
            if bound >= cull:
                dmin = wp.min(dmin, bound)
                continue
            k1 = grp[2] + grp[3]
            fa = wp.vec3(0.0)
            ma = wp.vec3(0.0)
            mb = wp.vec3(0.0)
            for k0 in range(grp[2], k1, PAIR_BLOCK):
                cost, d, fa, ma, mb = self_pair_block(sph, C, row, k0, k1, cost, margin, beta, with_grad, fa, ma, mb)
                dmin = wp.min(dmin, d)
            if with_grad != 0 and (nonzero(fa) or nonzero(ma) or nonzero(mb)):
                wp.atomic_add(F, row, grp[0], fa)
                wp.atomic_add(M, row, grp[0], ma)
                wp.atomic_add(F, row, grp[1], -fa)
                wp.atomic_add(M, row, grp[1], mb)
        else:
            grp = world_groups[g - ns]
            o = grp[1]
            cb = C[row, nb + grp[0]]
            sdb, gb = obstacle_sdf(sph.obs_type[o], sph.obs_xform[o], sph.obs_size[o], cb)
            bound = sdb - sph.body_radius[grp[0]]
            if bound >= cull:
                dmin = wp.min(dmin, bound)
                continue
            f = wp.vec3(0.0)
            m = wp.vec3(0.0)
            for k in range(grp[2], grp[2] + grp[3]):
                i = sph.world[k][0]
                ci = C[row, i]
                sd, gw = obstacle_sdf(sph.obs_type[o], sph.obs_xform[o], sph.obs_size[o], ci)
                d = sd - sph.radius[i]
                dmin = wp.min(dmin, d)
                h, slope = hinge(margin - d, beta)
                if h > 0.0:
                    cost += h
                    if with_grad != 0:
                        gs = -slope * gw
                        f = f + gs
                        m = m + wp.cross(ci, gs)
            if with_grad != 0 and (nonzero(f) or nonzero(m)):
                wp.atomic_add(F, row, grp[0], f)
                wp.atomic_add(M, row, grp[0], m)
    return cost, dmin


@wp.func
def subtree_joint_grad(
    chain: Chain,
    X: wp.array2d(dtype=wp.transform),
    row: int,
    arm: int,
    scale: float,
    # outputs (F, M hold per-body sums of sphere gradients / moments; summed over subtrees in place)
    F: wp.array2d(dtype=wp.vec3),  # (R, L)
    M: wp.array2d(dtype=wp.vec3),  # (R, L) moments about the world origin
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) accumulated
):
    """grad_j += scale * a_j . (sum_s (c_s - o_j) x g_s) over spheres below joint j of one arm (one tree pass).

    Children come after their parent, so walking the bodies backwards completes each subtree sum before its
    body is reached, and its joint is projected at once. A serial link's sum (parent ``b - 1``) is carried in
    registers, not added into ``F[row, p]`` and read back; a branch adds into its parent's sums in memory.
    The additions happen in the order of a plain pass (the carried child, ``b + 1``, is the last child summed).
    """
    first, last = arm_bodies(chain, arm)
    cf = wp.vec3(0.0)
    cm = wp.vec3(0.0)
    carried = int(-1)  # body whose sums include (cf, cm) from the body walked before it
    for bb in range(first, last):
        b = last - 1 - (bb - first)
        f = F[row, b]
        m = M[row, b]
        if carried == b:
            f = f + cf
            m = m + cm
        p = chain.parent[b]
        carried = -1
        if p >= 0:
            if p == b - 1 and b > first:
                cf = f
                cm = m
                carried = p
            else:
                F[row, p] = F[row, p] + f
                M[row, p] = M[row, p] + m
        j = chain.dof[b]
        if j >= 0:
            xb = X[row, b]
            a = wp.transform_vector(xb, chain.axis[b])
            val = wp.dot(a, f)
            if chain.jtype[b] == 1:
                o = wp.transform_get_translation(xb)
                val = wp.dot(a, m - wp.cross(o, f))
            grad[row, j] = grad[row, j] + scale * val
