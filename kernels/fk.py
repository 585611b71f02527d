"""Forward kinematics of every body of a dual-arm system, batched over rows (the two arms in parallel)."""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.struct
class Chain:
    """The combined body tree of both arms (topological order, parents first).

    Attributes:
        parent: (L,) parent body, -1 for a base (its origin is the base pose in world).
        origin: (L,) body frame in the parent frame at q = 0.
        jtype: (L,) 0 fixed, 1 revolute, 2 prismatic.
        axis: (L,) joint axis in the body frame.
        dof: (L,) actuated joint index into q, or -1.
        q0: (L,) value of a frozen movable joint (where dof == -1).
        dof_body: (dof,) body whose joint is actuated joint i.
        ref_tcp, tool_tcp: body indices of the two TCPs.
        num_ref_dof: reference joints come first in q.
        tool_first: first body of the tool arm: bodies ``[0, tool_first)`` are the reference arm's tree and
            ``[tool_first, L)`` the tool arm's, no parent crosses it, so the two arms' kinematics run in
            parallel threads (``L`` for a single chain).
    """

    parent: wp.array(dtype=wp.int32)
    origin: wp.array(dtype=wp.transform)
    jtype: wp.array(dtype=wp.int32)
    axis: wp.array(dtype=wp.vec3)
    dof: wp.array(dtype=wp.int32)
    q0: wp.array(dtype=wp.float32)
    dof_body: wp.array(dtype=wp.int32)
    num_bodies: wp.int32
    ref_tcp: wp.int32
    tool_tcp: wp.int32
    num_ref_dof: wp.int32
    tool_first: wp.int32


@wp.func
def arm_bodies(chain: Chain, arm: int):
    """Body range ``[first, last)`` of arm 0 (reference) or 1 (tool)."""
    if arm == 0:
        return 0, chain.tool_first
    return chain.tool_first, chain.num_bodies


@wp.func
def arm_dofs(chain: Chain, arm: int):
    """Joint range ``[first, last)`` of arm 0 (reference) or 1 (tool)."""
    if arm == 0:
        return 0, chain.num_ref_dof
    return chain.num_ref_dof, chain.dof_body.shape[0]


@wp.func
def body_local(
    chain: Chain,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    row: int,
    b: int,
):
    """Body ``b``'s frame in its parent's frame at the row's joint values (the origin times the joint motion)."""
    local = chain.origin[b]
    jt = chain.jtype[b]
    if jt != 0:
        d = chain.dof[b]
        v = chain.q0[b]
        if d >= 0:
            v = q[row, d]
        a = chain.axis[b]
        if jt == 1:
            local = local * wp.transform(wp.vec3(0.0), wp.quat_from_axis_angle(a, v))
        else:
            local = local * wp.transform(a * v, wp.quat_identity())
    return local


@wp.func
def body_world(
    chain: Chain,
    X: wp.array2d(dtype=wp.transform),  # (R, L) world transforms of the bodies before b
    row: int,
    first: int,  # first body of the range being walked
    b: int,
    prev: wp.transform,  # world transform of body b - 1 (when b > first)
    local: wp.transform,  # body b in its parent's frame
):
    """World transform of body ``b``: a serial link (parent ``b - 1`` within the walk) multiplies the previous
    body's transform from registers; a branch or the walk's first body reads its parent from ``X``."""
    p = chain.parent[b]
    if p < 0:
        return local
    if p == b - 1 and b > first:
        return prev * local
    return X[row, p] * local


@wp.func
def fk_bodies(
    chain: Chain,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    row: int,
    first: int,
    last: int,
    # outputs
    X: wp.array2d(dtype=wp.transform),  # (R, L) world transforms
):
    """World transforms of bodies ``first .. last - 1`` (a whole subtree range in topological order).

    The previous body's transform stays in registers: in a serial chain (parent ``b - 1``) a body's
    parent is not read back from ``X`` right after it was stored, which would put a global-memory
    round trip on the chain's critical path; branches read their parent from ``X``.
    """
    prev = wp.transform_identity()
    for b in range(first, last):
        prev = body_world(chain, X, row, first, b, prev, body_local(chain, q, row, b))
        X[row, b] = prev


@wp.func
def joint_motion_world(chain: Chain, X: wp.array2d(dtype=wp.transform), row: int, j: int, point: wp.vec3):
    """Linear velocity of world ``point`` and angular velocity per unit speed of actuated joint j.

    The point is assumed to move with joint j (a descendant). Returns (v, w) in world frame.
    """
    b = chain.dof_body[j]
    xb = X[row, b]
    a = wp.transform_vector(xb, chain.axis[b])
    if chain.jtype[b] == 2:
        return a, wp.vec3(0.0)
    return wp.cross(a, point - wp.transform_get_translation(xb)), a


@wp.kernel
def fk_kernel(
    chain: Chain,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    # outputs
    X: wp.array2d(dtype=wp.transform),  # (R, L)
):
    """Launch dim (R, 2): thread (row, arm) computes that arm's bodies (dim (R, 1) for a single chain)."""
    row, arm = wp.tid()
    first, last = arm_bodies(chain, arm)
    fk_bodies(chain, q, row, first, last, X)
