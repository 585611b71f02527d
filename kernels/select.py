"""Pose polish (velocity-weighted minimum-norm Levenberg-Marquardt on the pose residual) and seed selection."""

import warp as wp

from .fk import Chain, fk_row
from .pose import MODE_RELATIVE, joint_pose_derivative, right_jacobian_inv, row_residual

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

SELECT_POSE = wp.constant(0)
SELECT_COST = wp.constant(1)
SELECT_TIME = wp.constant(2)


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
    """Levenberg-Marquardt on the pose: steps dq = -W J^T (J W J^T + lambda I)^-1 r, W = diag(metric).

    ``lambda`` starts at ``damping_start``. A step is kept only if it lowers ``|e_p|^2 + |phi|^2`` (per
    arm in absolute mode, where each arm moves only its own joints); then ``lambda`` is divided by
    ``damping_factor`` (down to ``damping``), else the step is undone and ``lambda`` multiplied by it.
    Joints that a step would push through a limit are locked and the step is solved again without them,
    so a seed resting on a limit still converges; a step longer than ``max_step`` in some joint is
    scaled down as a whole.
    """
    row = wp.tid()
    problem = row / rows_per_problem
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
def select_kernel(
    pos_err: wp.array(dtype=wp.float32),  # (R,)
    rot_err: wp.array(dtype=wp.float32),  # (R,)
    min_dist: wp.array(dtype=wp.float32),  # (R,)
    cost: wp.array(dtype=wp.float32),  # (R,)
    time_value: wp.array(dtype=wp.float32),  # (R,)
    rows_per_problem: int,
    chunk: int,  # seeds per thread
    pos_tol: float,
    rot_tol: float,
    select: int,
    # outputs
    success: wp.array(dtype=wp.int32),  # (R,)
    metric: wp.array(dtype=wp.float32),  # (R,)
    chunk_best: wp.array2d(dtype=wp.int32),  # (P, C) best row of each chunk
):
    """Launch dim (P, C): success and metric of seeds ``c * chunk .. c * chunk + chunk - 1`` of problem p, and
    their best row (the first of equal metrics).

    Failed seeds get an offset of 1e6 (the paper's offset) plus their pose error and penetration, so a
    problem without a successful seed returns its closest attempt.
    """
    p, c = wp.tid()
    s0 = c * chunk
    s1 = wp.min(s0 + chunk, rows_per_problem)
    bi = int(-1)
    bm = float(1.0e30)
    for s in range(s0, s1):
        r = p * rows_per_problem + s
        ok = int(0)
        if pos_err[r] <= pos_tol and rot_err[r] <= rot_tol and min_dist[r] >= 0.0:
            ok = 1
        m = pos_err[r] / pos_tol + rot_err[r] / rot_tol
        if select == SELECT_COST:
            m = cost[r]
        elif select == SELECT_TIME:
            m = time_value[r]
        if ok == 0:
            m = 1.0e6 + pos_err[r] / pos_tol + rot_err[r] / rot_tol + 1000.0 * wp.max(-min_dist[r], 0.0)
        success[r] = ok
        metric[r] = m
        if m < bm or bi < 0:
            bm = m
            bi = r
    chunk_best[p, c] = bi


@wp.kernel
def select_finish_kernel(
    metric: wp.array(dtype=wp.float32),  # (R,)
    chunk_best: wp.array2d(dtype=wp.int32),  # (P, C)
    # outputs
    best: wp.array(dtype=wp.int32),  # (P,) best row of each problem
):
    """Launch dim P: the best of the chunks' best rows (the first of equal metrics)."""
    p = wp.tid()
    bi = chunk_best[p, 0]
    for c in range(1, chunk_best.shape[1]):
        r = chunk_best[p, c]
        if r >= 0 and metric[r] < metric[bi]:
            bi = r
    best[p] = bi


@wp.kernel
def seed_rows_kernel(
    seeds: wp.array2d(dtype=wp.float32),  # (S, dof) seeds of every problem
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof)
    include_start: int,  # 1: seed 0 of problem p is q_start[p]
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (P * S, dof)
):
    r, j = wp.tid()
    S = seeds.shape[0]
    s = r % S
    if include_start != 0 and s == 0:
        q[r, j] = q_start[r / S, j]
    else:
        q[r, j] = seeds[s, j]


@wp.kernel
def gather_best_kernel(
    best: wp.array(dtype=wp.int32),  # (P,)
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    success: wp.array(dtype=wp.int32),  # (R,)
    pos_err: wp.array(dtype=wp.float32),  # (R,)
    rot_err: wp.array(dtype=wp.float32),  # (R,)
    min_dist: wp.array(dtype=wp.float32),  # (R,)
    cost: wp.array(dtype=wp.float32),  # (R,)
    terms: wp.array2d(dtype=wp.float32),  # (R, 4)
    time_value: wp.array(dtype=wp.float32),  # (R,)
    # outputs
    out: wp.array2d(dtype=wp.float32),  # (P, dof + 11): q, success, pos, rot, dist, cost, 4 terms, time, row
):
    """Everything the host reads about each problem's best seed, in one array (one copy back)."""
    p, j = wp.tid()
    r = best[p]
    n = q.shape[1]
    if j < n:
        out[p, j] = q[r, j]
    elif j == n:
        out[p, j] = float(success[r])
    elif j == n + 1:
        out[p, j] = pos_err[r]
    elif j == n + 2:
        out[p, j] = rot_err[r]
    elif j == n + 3:
        out[p, j] = min_dist[r]
    elif j == n + 4:
        out[p, j] = cost[r]
    elif j < n + 9:
        out[p, j] = terms[r, j - n - 5]
    elif j == n + 9:
        out[p, j] = time_value[r]
    else:
        out[p, j] = float(r)


