"""The Gauss-Newton initial matrix of L-BFGS for at most ``LANES`` variables, with a row's vectors in registers.

``H0 = (J^T J + sigma I)^-1`` from the pose terms' factor ``J`` (6 rows) instead of ``gamma I``: :func:`gn_apply`
applies it (Woodbury, one 6 x 6 Cholesky solve a block), :func:`gn_sigma` picks ``sigma`` from the newest curvature
pair (``docs/design.md``, "L-BFGS with a Gauss-Newton initial matrix"). ``lane_vec`` holds a row of at most ``LANES``
variables, zero-padded (:func:`load_lanes`, :func:`store_lanes`).
"""

import warp as wp

from .policy import LANES

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

lane_vec = wp.types.vector(length=LANES, dtype=wp.float32)


@wp.func
def load_lanes(a: wp.array(dtype=wp.float32)):
    """A vector of at most LANES entries (a row view such as ``q[row]`` or ``s_hist[row, i]``), zero-padded."""
    v = lane_vec()
    for j in range(wp.static(LANES)):
        if j < a.shape[0]:
            v[j] = a[j]
    return v


@wp.func
def store_lanes(v: lane_vec, a: wp.array(dtype=wp.float32)):
    """Write the first ``a.shape[0]`` lanes of ``v`` into ``a`` (a row view)."""
    for j in range(wp.static(LANES)):
        if j < a.shape[0]:
            a[j] = v[j]


GN_ROWS = 6
"""Rows of the pose terms' Gauss-Newton factor (``EvalBuffers.jac``): position, then orientation."""
gn_vec = wp.types.vector(length=GN_ROWS, dtype=wp.float32)
SIGMA_FLOOR = 1.0e-3
"""The curvature left to L-BFGS along ``s`` is at least this fraction of the whole, ``s . y`` (see :func:`gn_sigma`)."""


@wp.func
def chol_solve(A: wp.spatial_matrix, b: gn_vec, n: int):
    """``A^-1 b`` for a symmetric positive-definite ``n x n`` (n <= 6) ``A`` (Cholesky; loops not unrolled, to
    keep the build small)."""
    L = wp.spatial_matrix()
    for j in range(n):
        sj = A[j, j]
        for k in range(j):
            sj -= L[j, k] * L[j, k]
        L[j, j] = wp.sqrt(wp.max(sj, 1.0e-30))
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    y = gn_vec()
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * y[k]
        y[i] = t / L[i, i]
    x = gn_vec()
    for ii in range(n):
        i = n - 1 - ii
        t = y[i]
        for k in range(i + 1, n):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]
    return x


@wp.func
def lanes_between(v: lane_vec, first: int, last: int):
    """``v`` with the lanes outside ``first <= j < last`` zeroed."""
    out = lane_vec()
    for j in range(wp.static(LANES)):
        if j >= first and j < last:
            out[j] = v[j]
    return out


@wp.func
def gn_block_apply(jac: wp.array2d(dtype=wp.float32), sigma: float, v: lane_vec, first: int, last: int):
    """``(sigma I + Jb^T Jb)^-1 vb`` on the variables ``first <= j < last`` (zero elsewhere), ``Jb``, ``vb`` the
    columns of the factor ``jac`` (a ``(6, n)`` row view) and the entries of ``v`` in that block: by Woodbury,
    ``(vb - Jb^T (sigma I + Jb Jb^T)^-1 Jb vb) / sigma``, one 6 x 6 solve. The factor's rows are read from memory
    as needed rather than held (few registers)."""
    rows = jac.shape[0]
    vb = lanes_between(v, first, last)
    A = wp.spatial_matrix()
    u = gn_vec()
    for i in range(rows):
        ji = lanes_between(load_lanes(jac[i]), first, last)
        u[i] = wp.dot(ji, vb)
        A[i, i] = wp.dot(ji, ji) + sigma
        for k in range(i):
            a = wp.dot(ji, lanes_between(load_lanes(jac[k]), first, last))
            A[i, k] = a
            A[k, i] = a
    x = chol_solve(A, u, rows)
    for i in range(rows):
        vb = vb - x[i] * lanes_between(load_lanes(jac[i]), first, last)
    return vb / sigma


@wp.func
def gn_apply(jac: wp.array2d(dtype=wp.float32), sigma: float, v: lane_vec, n: int, arm_split: int):
    """``H0 v = (sigma I + G)^-1 v``, ``G = J^T J`` the Gauss-Newton matrix of the pose terms' factor ``J`` (``jac``,
    a ``(6, n)`` row view). With ``arm_split`` > 0 (absolute mode) the columns before and after it belong to
    different arms' residuals, so ``G`` is block diagonal (the cross blocks are dropped) and each block is solved
    alone."""
    if arm_split <= 0:
        return gn_block_apply(jac, sigma, v, 0, n)
    return gn_block_apply(jac, sigma, v, 0, arm_split) + gn_block_apply(jac, sigma, v, arm_split, n)


@wp.func
def gn_sigma(jac: wp.array2d(dtype=wp.float32), sv: lane_vec, yv: lane_vec, gv: lane_vec, n_pairs: int, n: int,
             arm_split: int):
    """The scalar part ``sigma`` of ``H0 = (G + sigma I)^-1`` (``G`` as in :func:`gn_apply`): the curvature along the
    newest step ``s`` that ``G`` does not explain, ``(s . y - s^T G s) / s . s``, at least :data:`SIGMA_FLOOR` of
    ``s . y / s . s``; before the first pair ``|g| / 0.1`` (a 0.1 rad first step where ``G`` is small, as
    without it)."""
    if n_pairs == 0:
        return wp.max(wp.sqrt(wp.dot(gv, gv)) / 0.1, 1.0e-12)
    sy = wp.dot(sv, yv)
    sa = sv
    sb = lane_vec()
    if arm_split > 0:  # block diagonal: the two arms' parts of s separately
        sa = lanes_between(sv, 0, arm_split)
        sb = lanes_between(sv, arm_split, n)
    sgs = float(0.0)
    for i in range(jac.shape[0]):
        ji = load_lanes(jac[i])
        ua = wp.dot(ji, sa)
        ub = wp.dot(ji, sb)
        sgs += ua * ua + ub * ub
    return wp.max(sy - sgs, SIGMA_FLOOR * sy) / wp.max(wp.dot(sv, sv), 1.0e-30)
