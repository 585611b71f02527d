"""Pose polish: velocity-weighted minimum-norm Levenberg-Marquardt on the pose residual of each row."""

import warp as wp

from .fk import Chain, fk_row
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
def _polish_normal(
    chain: Chain,
    X: wp.array2d(dtype=wp.transform),  # (R, L)
    row: int,
    j0: int,
    j1: int,
    mode: int,
    jinv: wp.mat33,
    metric: wp.array(dtype=wp.float32),  # (dof,)
    locked: int,  # bit j set: joint j left out
    damping: float,
):
    """``J W J^T + damping I`` over the free joints ``j0 <= j < j1`` (pose rows: position, rotation vector)."""
    a = wp.spatial_matrix()
    for j in range(j0, j1):
        if (locked >> j) & 1 == 0:
            dp, dw = joint_pose_derivative(chain, X, row, j, mode)
            col = wp.spatial_vector(dp, jinv * dw)
            a += metric[j] * wp.outer(col, col)
    for k in range(6):
        a[k, k] = a[k, k] + damping
    return a


@wp.func
def _polish_arm_step(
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
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, dof), joints j0..j1-1 moved in place
):
    """One damped minimum-weighted-norm step of joints ``j0..j1-1`` on the residual ``(e_p, phi)``.

    Joints that the step would push through a limit are locked and the step is solved again without
    them; a step longer than ``max_step`` [rad] in some joint is scaled down as a whole (its direction
    kept).
    """
    jinv = right_jacobian_inv(phi)
    r = wp.spatial_vector(e_p, phi)
    y = solve6(_polish_normal(chain, X, row, j0, j1, mode, jinv, metric, 0, damping), r)
    locked = int(0)  # bit j: joint j does not move in this step
    longest = float(0.0)
    for j in range(j0, j1):
        dp, dw = joint_pose_derivative(chain, X, row, j, mode)
        step = -metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)
        if q[row, j] + step > upper[j] or q[row, j] + step < lower[j]:
            locked = locked | (1 << j)
        else:
            longest = wp.max(longest, wp.abs(step))
    if locked != 0:
        y = solve6(_polish_normal(chain, X, row, j0, j1, mode, jinv, metric, locked, damping), r)
        longest = float(0.0)
        for j in range(j0, j1):
            if (locked >> j) & 1 == 0:
                dp, dw = joint_pose_derivative(chain, X, row, j, mode)
                longest = wp.max(longest, wp.abs(metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)))
    scale = float(1.0)
    if longest > max_step:
        scale = max_step / longest
    for j in range(j0, j1):
        if (locked >> j) & 1 == 0:
            dp, dw = joint_pose_derivative(chain, X, row, j, mode)
            step = -scale * metric[j] * wp.dot(wp.spatial_vector(dp, jinv * dw), y)
            q[row, j] = wp.clamp(q[row, j] + step, lower[j], upper[j])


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


@wp.func
def _restore(
    q_prev: wp.array2d(dtype=wp.float32),  # (R, dof)
    row: int,
    j0: int,
    j1: int,
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
):
    """Undo a step of joints ``j0..j1-1``."""
    for j in range(j0, j1):
        q[row, j] = q_prev[row, j]


@wp.func  # inlined at its one call site: as a call it took the chain and eight arrays by value through the fused
def polish_row(  # kernel's stack, 888 of its 2,224-byte frame a thread (sm_90, tools/kernel_resources.py)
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
    scaled down as a whole.
    """
    ndof = q.shape[1]
    nref = chain.num_ref_dof
    fk_row(chain, q, row, X)
    e_p, phi, e_pb, phi_b = row_residual(chain, X, row, target, problem, mode)
    j1 = ndof  # joints of the first residual: all of them, or (absolute mode) the reference arm's
    if mode != MODE_RELATIVE:
        j1 = nref
    lam_a = damping_start
    lam_b = damping_start
    for _it in range(iterations):
        for j in range(ndof):
            q_prev[row, j] = q[row, j]
        _polish_arm_step(chain, X, row, 0, j1, mode, e_p, phi, lower, upper, metric, lam_a, max_step, q)
        if mode != MODE_RELATIVE:
            _polish_arm_step(chain, X, row, nref, ndof, mode, e_pb, phi_b, lower, upper, metric, lam_b, max_step, q)
        fk_row(chain, q, row, X)
        n_p, n_phi, n_pb, n_phib = row_residual(chain, X, row, target, problem, mode)
        kept_a = _lowers(n_p, n_phi, e_p, phi)
        if kept_a:
            e_p = n_p
            phi = n_phi
        else:
            _restore(q_prev, row, 0, j1, q)
        lam_a = _next_damping(kept_a, lam_a, damping, damping_factor)
        kept_b = True
        if mode != MODE_RELATIVE:
            kept_b = _lowers(n_pb, n_phib, e_pb, phi_b)
            if kept_b:
                e_pb = n_pb
                phi_b = n_phib
            else:
                _restore(q_prev, row, nref, ndof, q)
            lam_b = _next_damping(kept_b, lam_b, damping, damping_factor)
        if not (kept_a and kept_b):  # X back at the current configuration (the residuals kept are its own)
            fk_row(chain, q, row, X)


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
    polish_row(chain, target, lower, upper, metric, row, row // rows_per_problem, mode, iterations, damping_start,
               damping, damping_factor, max_step, X, q_prev, q)
