"""Pose polish: velocity-weighted minimum-norm Levenberg-Marquardt on the pose residual of each row."""

import types

import warp as wp

from .fk import Chain, arm_bodies, body_local, body_world
from .lanes import CUDA_LANES, lane_max16, lane_sum16, lane_sync16
from .pose import MODE_RELATIVE, joint_pose_derivative, right_jacobian_inv, row_residual

#: The solver's polish settings: the first and the smallest damping of the (6, 6) normal matrix J W J^T
#: (W = v_max^2), its factor after an undone (x) or a kept (/) step, and the longest joint step [rad] (a longer
#: step is scaled down as a whole).
POLISH_DAMPING_START = 0.1
POLISH_DAMPING = 1e-3
POLISH_DAMPING_FACTOR = 10.0
POLISH_MAX_STEP = 1.0

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.func
def solve6(a: wp.spatial_matrix, b: wp.spatial_vector) -> wp.spatial_vector:
    """Solve a (6, 6) symmetric positive-definite system by Gaussian elimination."""
    for c in range(6):
        piv = a[c, c]
        for r in range(c + 1, 6):
            f = a[r, c] / piv
            for k in range(c, 6):
                a[r, k] = a[r, k] - f * a[c, k]
            b[r] = b[r] - f * b[c]
    x = wp.spatial_vector()
    for cc in range(6):
        c = 5 - cc
        s = b[c]
        for k in range(c + 1, 6):
            s -= a[c, k] * x[k]
        x[c] = s / a[c, c]
    return x


@wp.func
def _lowers(n_p: wp.vec3, n_phi: wp.vec3, e_p: wp.vec3, phi: wp.vec3) -> bool:
    """Whether the new residual ``(n_p, n_phi)`` is no larger (squared norm) than ``(e_p, phi)``."""
    return wp.dot(n_p, n_p) + wp.dot(n_phi, n_phi) <= wp.dot(e_p, e_p) + wp.dot(phi, phi)


@wp.func
def _next_damping(kept: bool, lam: float, damping: float, factor: float) -> float:
    """Levenberg-Marquardt damping after a kept (divided, down to ``damping``) or an undone step (multiplied)."""
    if kept:
        return wp.max(lam / factor, damping)
    return lam * factor


_FUNCS: dict = {}


def polish_funcs(lanes: int):
    """The pose polish of one row over ``lanes`` threads (1, or :data:`kernels.lanes.CUDA_LANES`: a half warp's
    aligned threads on CUDA), built once per count: a namespace with ``polish_row`` (``polish_row(lane, ...)``, called
    by the row's ``lanes`` threads together, ``0 <= lane < lanes``) and ``lanes``.

    Joint ``j`` belongs to lane ``j % lanes``: a lane moves, saves and restores only its own joints, and its joints'
    columns of the normal matrix ``J W J^T`` are summed over the lanes (:func:`kernels.lanes.lane_sum16`, the same
    bits on every lane, so every lane solves the same 6 x 6 system and takes the same branches); the bodies' joint
    motions are spread over the lanes too, then each arm's chain of products is one lane's; a half-warp barrier
    (:func:`kernels.lanes.lane_sync16`) separates a lane's writes of the joints or the body transforms from the
    other lanes' reads. With one lane (the CPU, and the staged path's ``polish_kernel``: a thread a row) it is the
    one-thread polish, the same arithmetic in the same order (the forward kinematics' joint motions are stored
    and read back instead of kept in registers: the same bits)."""
    L = int(lanes)
    hit = _FUNCS.get(L)
    if hit is not None:
        return hit
    if L not in (1, CUDA_LANES):
        raise ValueError(f"lanes must be 1 or {CUDA_LANES}, got {lanes}")
    SPLIT = L > 1
    tag = f"l{L}"

    @wp.func(name=f"polish_sync_{tag}")
    def sync():
        """The lanes' barrier (nothing for one lane)."""
        if wp.static(SPLIT):
            lane_sync16(0)

    @wp.func(name=f"polish_first_{tag}")
    def first_joint(j0: int, lane: int):
        """The lane's first joint from ``j0`` on (joint j is lane j % L's)."""
        return j0 + (lane - j0 % wp.static(L) + wp.static(L)) % wp.static(L)

    @wp.func(name=f"polish_fk_{tag}")
    def fk(
        chain: Chain,
        q: wp.array2d(dtype=wp.float32),  # (R, dof)
        row: int,
        lane: int,
        # outputs
        X: wp.array2d(dtype=wp.transform),  # (R, L) world transforms
    ):
        """The row's world transforms of every body over the lanes: every body's joint motion (a body a lane), then
        each arm's chain of products (``kernels.fk.body_world``; arm k on lane k, both on one lane)."""
        sync()  # the lanes' joints are written, the last reads of X done
        for b in range(lane, chain.num_bodies, wp.static(L)):
            X[row, b] = body_local(chain, q, row, b)
        sync()
        for arm in range(lane, 2, wp.static(L)):
            first, last_body = arm_bodies(chain, arm)
            prev = wp.transform_identity()
            for b in range(first, last_body):
                prev = body_world(chain, X, row, first, b, prev, X[row, b])
                X[row, b] = prev
        sync()

    @wp.func(name=f"polish_normal_{tag}")
    def normal(
        chain: Chain,
        X: wp.array2d(dtype=wp.transform),  # (R, L)
        row: int,
        j0: int,
        j1: int,
        mode: int,
        jinv: wp.mat33,
        metric: wp.array(dtype=wp.float32),  # (dof,)
        locked: int,  # bit j set: joint j left out (the lane's own joints)
        damping: float,
        lane: int,
    ):
        """``J W J^T + damping I`` over the free joints ``j0 <= j < j1`` (pose rows: position, rotation vector)."""
        a = wp.spatial_matrix()
        for j in range(first_joint(j0, lane), j1, wp.static(L)):
            if (locked >> j) & 1 == 0:
                dp, dw = joint_pose_derivative(chain, X, row, j, mode)
                col = wp.spatial_vector(dp, jinv * dw)
                a += metric[j] * wp.outer(col, col)
        if wp.static(SPLIT):  # the lanes' sums (each lane's a is exactly symmetric: sum one triangle)
            for r in range(6):
                for c in range(6):
                    if c >= r:
                        s = lane_sum16(a[r, c])
                        a[r, c] = s
                        a[c, r] = s
        for k in range(6):
            a[k, k] = a[k, k] + damping
        return a

    @wp.func(name=f"polish_arm_step_{tag}")
    def arm_step(
        chain: Chain,
        X: wp.array2d(dtype=wp.transform),  # (R, L) at the current configuration
        row: int,
        j0: int,
        j1: int,
        mode: int,
        e_p: wp.vec3,
        phi: wp.vec3,
        lower: wp.array(dtype=wp.float32),  # (dof,)
        upper: wp.array(dtype=wp.float32),  # (dof,)
        metric: wp.array(dtype=wp.float32),  # (dof,)
        damping: float,
        max_step: float,
        lane: int,
        # outputs
        q: wp.array2d(dtype=wp.float32),  # (R, dof), the lane's joints of j0..j1-1 moved in place
    ):
        """One damped minimum-weighted-norm step of joints ``j0..j1-1`` on the residual ``(e_p, phi)``.

        Joints that the step would push through a limit are locked and the step is solved again without
        them; a step longer than ``max_step`` [rad] in some joint is scaled down as a whole (its direction
        kept).
        """
        jinv = right_jacobian_inv(phi)
        r = wp.spatial_vector(e_p, phi)
        y = solve6(normal(chain, X, row, j0, j1, mode, jinv, metric, 0, damping, lane), r)
        locked = int(0)  # bit j: the lane's joint j does not move in this step
        longest = float(0.0)
        j_first = first_joint(j0, lane)
        for j in range(j_first, j1, wp.static(L)):
            dp, dw = joint_pose_derivative(chain, X, row, j, mode)
            step = -metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)
            if q[row, j] + step > upper[j] or q[row, j] + step < lower[j]:
                locked = locked | (1 << j)
            else:
                longest = wp.max(longest, wp.abs(step))
        any_locked = wp.where(locked != 0, 1.0, 0.0)
        if wp.static(SPLIT):
            any_locked = lane_max16(any_locked)
        if any_locked > 0.0:
            y = solve6(normal(chain, X, row, j0, j1, mode, jinv, metric, locked, damping, lane), r)
            longest = float(0.0)
            for j in range(j_first, j1, wp.static(L)):
                if (locked >> j) & 1 == 0:
                    dp, dw = joint_pose_derivative(chain, X, row, j, mode)
                    longest = wp.max(longest, wp.abs(metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)))
        if wp.static(SPLIT):
            longest = lane_max16(longest)
        scale = float(1.0)
        if longest > max_step:
            scale = max_step / longest
        for j in range(j_first, j1, wp.static(L)):
            if (locked >> j) & 1 == 0:
                dp, dw = joint_pose_derivative(chain, X, row, j, mode)
                step = -scale * metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)
                q[row, j] = wp.clamp(q[row, j] + step, lower[j], upper[j])

    @wp.func(name=f"polish_copy_{tag}")
    def copy_joints(
        src: wp.array2d(dtype=wp.float32),  # (R, dof)
        row: int,
        j0: int,
        j1: int,
        lane: int,
        # outputs
        dst: wp.array2d(dtype=wp.float32),  # (R, dof)
    ):
        """The lane's joints of ``j0..j1-1``: ``dst[row] = src[row]`` (a step saved, or undone)."""
        for j in range(first_joint(j0, lane), j1, wp.static(L)):
            dst[row, j] = src[row, j]

    @wp.func(name=f"polish_row_{tag}")  # inlined at its one fused call site: as a call it took the chain and eight
    def polish_row(  # arrays by value through the fused kernel's stack, 888 of its 2,224-byte frame a thread (sm_90)
        lane: int,  # 0 <= lane < lanes, the row's lanes together
        chain: Chain,
        target: wp.array2d(dtype=wp.transform),  # (P, 2)
        lower: wp.array(dtype=wp.float32),  # (dof,)
        upper: wp.array(dtype=wp.float32),  # (dof,)
        metric: wp.array(dtype=wp.float32),  # (dof,) joint weights of the minimum-norm step (v_max^2)
        row: int,  # the row of q, q_prev and X
        problem: int,  # its problem (its target)
        mode: int,
        iterations: int,
        damping_start: float,
        damping: float,
        damping_factor: float,
        max_step: float,
        # outputs
        X: wp.array2d(dtype=wp.transform),  # (R, L) scratch
        q_prev: wp.array2d(dtype=wp.float32),  # (R, dof) scratch
        q: wp.array2d(dtype=wp.float32),  # (R, dof), updated in place
    ):
        """Levenberg-Marquardt on the pose: steps dq = -W J^T (J W J^T + lambda I)^-1 r, W = diag(metric).

        ``lambda`` starts at ``damping_start``. A step is kept only if it lowers ``|e_p|^2 + |phi|^2`` (per
        arm in absolute mode, where each arm moves only its own joints); then ``lambda`` is divided by
        ``damping_factor`` (down to ``damping``), else the step is undone and ``lambda`` multiplied by it.
        Joints that a step would push through a limit are locked and the step is solved again without them,
        so a seed resting on a limit still converges; a step longer than ``max_step`` in some joint is
        scaled down as a whole. The lanes' joints of ``q`` must be written before the call (its first barrier
        orders them); afterwards each lane may read back its own joints.
        """
        ndof = q.shape[1]
        nref = chain.num_ref_dof
        fk(chain, q, row, lane, X)
        e_p, phi, e_pb, phi_b = row_residual(chain, X, row, target, problem, mode)
        j1 = ndof  # joints of the first residual: all of them, or (absolute mode) the reference arm's
        if mode != MODE_RELATIVE:
            j1 = nref
        lam_a = damping_start
        lam_b = damping_start
        for _it in range(iterations):
            copy_joints(q, row, 0, ndof, lane, q_prev)
            arm_step(chain, X, row, 0, j1, mode, e_p, phi, lower, upper, metric, lam_a, max_step, lane, q)
            if mode != MODE_RELATIVE:
                arm_step(chain, X, row, nref, ndof, mode, e_pb, phi_b, lower, upper, metric, lam_b, max_step, lane,
                         q)
            fk(chain, q, row, lane, X)
            n_p, n_phi, n_pb, n_phib = row_residual(chain, X, row, target, problem, mode)
            kept_a = _lowers(n_p, n_phi, e_p, phi)
            if kept_a:
                e_p = n_p
                phi = n_phi
            else:
                copy_joints(q_prev, row, 0, j1, lane, q)
            lam_a = _next_damping(kept_a, lam_a, damping, damping_factor)
            kept_b = True
            if mode != MODE_RELATIVE:
                kept_b = _lowers(n_pb, n_phib, e_pb, phi_b)
                if kept_b:
                    e_pb = n_pb
                    phi_b = n_phib
                else:
                    copy_joints(q_prev, row, nref, ndof, lane, q)
                lam_b = _next_damping(kept_b, lam_b, damping, damping_factor)
            if not (kept_a and kept_b):  # X back at the current configuration (the residuals kept are its own)
                fk(chain, q, row, lane, X)

    ns = types.SimpleNamespace(polish_row=polish_row, lanes=L)
    _FUNCS[L] = ns
    return ns


_ONE_LANE = polish_funcs(1)
polish_row = _ONE_LANE.polish_row
"""The one-thread polish (:func:`polish_funcs` with one lane; ``polish_row(0, ...)``)."""


@wp.kernel
def polish_kernel(
    chain: Chain,
    target: wp.array2d(dtype=wp.transform),  # (P, 2)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    metric: wp.array(dtype=wp.float32),  # (dof,) joint weights of the minimum-norm step (v_max^2)
    rows_per_problem: int,
    mode: int,
    iterations: int,
    damping_start: float,
    damping: float,
    damping_factor: float,
    max_step: float,
    # outputs
    X: wp.array2d(dtype=wp.transform),  # (R, L) scratch
    q_prev: wp.array2d(dtype=wp.float32),  # (R, dof) scratch
    q: wp.array2d(dtype=wp.float32),  # (R, dof), updated in place
):
    """:func:`polish_row` for every row (one thread a row)."""
    row = wp.tid()
    polish_row(0, chain, target, lower, upper, metric, row, row // rows_per_problem, mode, iterations, damping_start,
               damping, damping_factor, max_step, X, q_prev, q)
