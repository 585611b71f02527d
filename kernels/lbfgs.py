"""L-BFGS for every row at once: two-loop direction and the line-search points, acceptance.

History is a per-row ring buffer of ``m`` (s, y) pairs; a pair with non-positive
curvature ``s . y`` is skipped. The line search evaluates ``K`` step scales in one
batched cost evaluation and takes the lowest-cost trial that satisfies Armijo's
condition; if none does, the row keeps its point and drops its history.

``lbfgs_step_kernel`` has two implementations of the same steps, in the same arithmetic order (the
tests check them bit for bit): for at most ``LANES`` variables (the solver's joints) the kernel
keeps a row's vectors in registers (:func:`step_row`: the fused kernel's step of
:mod:`kernels.step_lanes` on one lane); for more (trajectory optimisation) ``accept_row`` and
``direction_row`` walk the variables in global memory.

Given the pose terms' Gauss-Newton factor of each point (``jac``), the step kernels for at most ``LANES``
variables start the two-loop recursion from ``(J^T J + sigma I)^-1`` instead of ``gamma I`` (:func:`gn_apply`,
:func:`gn_sigma`; ``docs/design.md``, "L-BFGS with a Gauss-Newton initial matrix").
"""

import warp as wp

from .gauss_newton import GN_ROWS, gn_apply, gn_sigma, lane_vec, load_lanes, store_lanes
from .policy import LANES
from .step_lanes import step_funcs

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

_ONE_LANE = step_funcs(LANES, 1)  # a row's step with its vectors in registers, up to LANES variables


@wp.func
def push_pair(
    qa: wp.array2d(dtype=wp.float32),  # new point rows
    ga: wp.array2d(dtype=wp.float32),  # their gradients
    ia: int,
    qb: wp.array2d(dtype=wp.float32),  # old point rows
    gb: wp.array2d(dtype=wp.float32),  # their gradients
    ib: int,
    row: int,
    # outputs
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,)
):
    """Push ``s = qa[ia] - qb[ib]``, ``y = ga[ia] - gb[ib]`` into ``row``'s ring buffer if ``s . y > 0``."""
    ndof = qa.shape[1]
    m = rho.shape[1]
    sy = float(0.0)
    for j in range(ndof):
        sy += (qa[ia, j] - qb[ib, j]) * (ga[ia, j] - gb[ib, j])
    if sy > 1.0e-10:
        h = (head[row] + 1) % m
        for j in range(ndof):
            s_hist[row, h, j] = qa[ia, j] - qb[ib, j]
            y_hist[row, h, j] = ga[ia, j] - gb[ib, j]
        rho[row, h] = 1.0 / sy
        head[row] = h
        count[row] = wp.min(count[row] + 1, m)


@wp.func
def direction_row(
    row: int,
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,) slot of the newest pair
    max_step: float,
    q: wp.array2d(dtype=wp.float32),  # (R, dof) current points
    scales: wp.array(dtype=wp.float32),  # (K,) line-search step scales
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    # outputs
    alpha: wp.array2d(dtype=wp.float32),  # (R, m) scratch
    d: wp.array2d(dtype=wp.float32),  # (R, dof)
    q_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof) line-search points, trial t = row * K + k
):
    """Two-loop L-BFGS direction of one row (capped at ``max_step``), then its K clamped trial points."""
    ndof = grad.shape[1]
    m = rho.shape[1]
    n = count[row]
    for j in range(ndof):
        d[row, j] = grad[row, j]
    for k in range(n):
        i = (head[row] - k + m) % m
        a = float(0.0)
        for j in range(ndof):
            a += s_hist[row, i, j] * d[row, j]
        a *= rho[row, i]
        alpha[row, i] = a
        for j in range(ndof):
            d[row, j] = d[row, j] - a * y_hist[row, i, j]
    gamma = float(1.0)
    if n > 0:
        i = head[row]
        sy = float(0.0)
        yy = float(0.0)
        for j in range(ndof):
            sy += s_hist[row, i, j] * y_hist[row, i, j]
            yy += y_hist[row, i, j] * y_hist[row, i, j]
        gamma = sy / wp.max(yy, 1.0e-20)
    else:
        gn = float(0.0)
        for j in range(ndof):
            gn += grad[row, j] * grad[row, j]
        gamma = 0.1 / wp.max(wp.sqrt(gn), 1.0e-12)
    for j in range(ndof):
        d[row, j] = d[row, j] * gamma
    for kk in range(n):
        k = n - 1 - kk
        i = (head[row] - k + m) % m
        b = float(0.0)
        for j in range(ndof):
            b += y_hist[row, i, j] * d[row, j]
        b *= rho[row, i]
        for j in range(ndof):
            d[row, j] = d[row, j] + s_hist[row, i, j] * (alpha[row, i] - b)
    dg = float(0.0)
    dmax = float(0.0)
    for j in range(ndof):
        d[row, j] = -d[row, j]
        dg += d[row, j] * grad[row, j]
    if dg >= 0.0:
        gn = float(0.0)
        for j in range(ndof):
            gn += grad[row, j] * grad[row, j]
        sc = 0.1 / wp.max(wp.sqrt(gn), 1.0e-12)
        for j in range(ndof):
            d[row, j] = -sc * grad[row, j]
    for j in range(ndof):
        dmax = wp.max(dmax, wp.abs(d[row, j]))
    sc = float(1.0)
    if dmax > max_step:
        sc = max_step / dmax
    k_count = scales.shape[0]
    for j in range(ndof):
        dj = d[row, j] * sc
        d[row, j] = dj
        qj = q[row, j]
        for k in range(k_count):
            q_trial[row * k_count + k, j] = wp.clamp(qj + scales[k] * dj, lower[j], upper[j])


@wp.func
def accept_row(
    row: int,
    q_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof)
    cost_trial: wp.array(dtype=wp.float32),  # (R * K,)
    grad_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof)
    c1: float,
    update_history: int,
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,)
):
    """Take the row's lowest-cost trial that satisfies Armijo's condition (and push its curvature pair),
    or keep the point and drop the history when none does."""
    ndof = q.shape[1]
    k_count = cost_trial.shape[0] / q.shape[0]
    c0 = cost[row]
    best = int(-1)
    best_c = c0
    for k in range(k_count):
        t = row * k_count + k
        dec = float(0.0)
        for j in range(ndof):
            dec += grad[row, j] * (q_trial[t, j] - q[row, j])
        ct = cost_trial[t]
        if ct <= c0 + c1 * dec and ct < best_c:
            best = t
            best_c = ct
    if best < 0:
        count[row] = 0
    else:
        if update_history != 0:
            push_pair(q_trial, grad_trial, best, q, grad, row, row, s_hist, y_hist, rho, count, head)
        for j in range(ndof):
            q[row, j] = q_trial[best, j]
            grad[row, j] = grad_trial[best, j]
        cost[row] = best_c


#: ``step_row(0, row, trial0, cost_trial, grad_trial, scales, lower, upper, c1, max_step, accept, update_history,
#: direction, jac_trial, use_jac, arm_split, q, cost, grad, jac, s_hist, y_hist, rho, count, head, alpha, d, q_trial)``:
#: one row's end of an L-BFGS iteration and the start of the next (see :data:`lbfgs_step_kernel`), with the row's point,
#: gradient and direction in registers (at most LANES variables, the lanes past ``n`` zeros): every history pair is
#: read once per loop, all its lanes at once; the row's K line-search points are ``trial0 .. trial0 + K - 1``. It is
#: the fused kernel's step (:mod:`kernels.step_lanes`) on one lane (the first argument) for LANES variables.
step_row = _ONE_LANE.step


@wp.kernel
def lbfgs_step_kernel(
    cost_trial: wp.array(dtype=wp.float32),  # (R * K,) costs of the last line-search points
    grad_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof) their gradients
    scales: wp.array(dtype=wp.float32),  # (K,) line-search step scales
    lower: wp.array(dtype=wp.float32),  # (n,) variable bounds
    upper: wp.array(dtype=wp.float32),  # (n,)
    c1: float,  # Armijo constant
    max_step: float,  # largest step component
    accept: int,  # 1: first accept the last line search's best trial
    update_history: int,  # 1: the acceptance pushes the curvature pair (exact trial gradients)
    direction: int,  # 1: then the next direction and its line-search points
    jac_trial: wp.array3d(dtype=wp.float32),  # (R * K, 6, n) the trials' Gauss-Newton factors, or (0, 6, n)
    arm_split: int,  # Gauss-Newton blocks: variables before / from this index (absolute mode), 0: one block
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, n) current points
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, n)
    jac: wp.array3d(dtype=wp.float32),  # (R, 6, n) the points' Gauss-Newton factors, or (0, 6, n): plain L-BFGS
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, n)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, n)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,) slot of the newest pair
    alpha: wp.array2d(dtype=wp.float32),  # (R, m) scratch
    d: wp.array2d(dtype=wp.float32),  # (R, n) direction
    q_trial: wp.array2d(dtype=wp.float32),  # (R * K, n) line-search points, trial t = row * K + k (read, then written)
):
    """One row's end of an L-BFGS iteration and the start of the next: acceptance, then direction and
    line-search points, in one launch (either part can be switched off).

    With a ``jac`` of R rows (at most LANES variables) the initial inverse Hessian of the two-loop recursion is
    ``(J^T J + sigma I)^-1`` instead of ``gamma I``: ``J = jac[row]`` the pose terms' Gauss-Newton factor at the
    point (an accepted trial's ``jac_trial`` is copied there when the trials have gradients), ``sigma`` from
    :func:`gn_sigma`. The stiff pose directions then get Gauss-Newton steps from the first iteration on, and the
    curvature pairs model the rest (time, limits, collision)."""
    row = wp.tid()
    if q.shape[1] > LANES:  # the generic path, variable by variable in global memory
        if accept != 0:
            accept_row(row, q_trial, cost_trial, grad_trial, c1, update_history, q, cost, grad, s_hist, y_hist, rho,
                       count, head)
        if direction != 0:
            direction_row(row, grad, s_hist, y_hist, rho, count, head, max_step, q, scales, lower, upper, alpha, d,
                          q_trial)
        return
    # the same steps in the same order with the row's vectors in registers (step_row)
    step_row(0, row, row * scales.shape[0], cost_trial, grad_trial, scales, lower, upper, c1, max_step, accept,
             update_history, direction, jac_trial, int(jac.shape[0] > 0), arm_split, q, cost, grad, jac, s_hist, y_hist,
             rho, count, head, alpha, d, q_trial)


@wp.func
def tile_dot(a: wp.tile(dtype=wp.float32, shape=(LANES,)), b: wp.tile(dtype=wp.float32, shape=(LANES,))):
    """``a . b`` of two row tiles, the same value in every thread of the block."""
    return wp.tile_extract(wp.tile_sum(wp.tile_map(wp.mul, a, b)), 0)


@wp.func
def block_barrier():
    """A barrier of the whole block (``tile_scatter_masked`` on a shared tile ends with one); global-memory
    writes before it are visible to the block's threads after it."""
    flag = wp.tile_zeros(shape=1, dtype=wp.int32, storage="shared")
    wp.tile_scatter_masked(flag, 0, 0, False)


@wp.kernel(module="unique", module_options={"enable_backward": False})
def lbfgs_step_block_kernel(
    cost_trial: wp.array(dtype=wp.float32),  # (R * K,) costs of the last line-search points
    grad_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof) their gradients
    scales: wp.array(dtype=wp.float32),  # (K,) line-search step scales
    lower: wp.array(dtype=wp.float32),  # (n,) variable bounds
    upper: wp.array(dtype=wp.float32),  # (n,)
    c1: float,  # Armijo constant
    max_step: float,  # largest step component
    accept: int,  # 1: first accept the last line search's best trial
    update_history: int,  # 1: the acceptance pushes the curvature pair (exact trial gradients)
    direction: int,  # 1: then the next direction and its line-search points
    jac_trial: wp.array3d(dtype=wp.float32),  # (R * K, 6, n) or (0, 6, n)
    arm_split: int,  # Gauss-Newton blocks (see lbfgs_step_kernel)
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, n) current points, n <= LANES
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, n)
    jac: wp.array3d(dtype=wp.float32),  # (R, 6, n) or (0, 6, n)
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, n)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, n)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,) slot of the newest pair
    alpha: wp.array2d(dtype=wp.float32),  # (R, m) scratch
    d: wp.array2d(dtype=wp.float32),  # (R, n) direction
    q_trial: wp.array2d(dtype=wp.float32),  # (R * K, n) line-search points (read, then written)
):
    """:data:`lbfgs_step_kernel`'s steps, in the same order, with one block of threads per row
    (``wp.launch_tiled(dim=[R], block_dim=policy.STEP_BLOCK)``): a row's vectors are tiles of LANES lanes
    (zero-padded past n), spread over the block's threads, and every dot product is a tile reduction.
    A thread's chain of dependent instructions is a lane's instead of a whole row's. Every thread
    writes the same scalars (count, head, rho, alpha, cost), computed from values it read itself. With the
    Gauss-Newton initial matrix every thread applies it to the whole row in registers (the 6 x 6 solve is
    the same in every thread) and lane 0 hands the result back through ``d``."""
    row, lane = wp.tid()
    m = rho.shape[1]
    cnt = count[row]
    hd = head[row]
    qv = wp.tile_load(q[row], shape=LANES)
    gv = wp.tile_load(grad[row], shape=LANES)
    if accept != 0:
        k_count = cost_trial.shape[0] / q.shape[0]
        c0 = cost[row]
        best = int(-1)
        best_c = c0
        for k in range(k_count):
            t = row * k_count + k
            ct = cost_trial[t]
            if ct <= c0 + c1 * tile_dot(gv, wp.tile_load(q_trial[t], shape=LANES) - qv) and ct < best_c:
                best = t
                best_c = ct
        if best < 0:
            cnt = 0
            count[row] = 0
        else:
            qb = wp.tile_load(q_trial[best], shape=LANES)
            gb = wp.tile_load(grad_trial[best], shape=LANES)
            if update_history != 0:
                sv = qb - qv
                yv = gb - gv
                sy = tile_dot(sv, yv)
                if sy > 1.0e-10:
                    hd = (hd + 1) % m
                    cnt = wp.min(cnt + 1, m)
                    wp.tile_store(s_hist[row, hd], sv)
                    wp.tile_store(y_hist[row, hd], yv)
                    rho[row, hd] = 1.0 / sy
                    head[row] = hd
                    count[row] = cnt
            wp.tile_assign(qv, qb, offset=(0,))
            wp.tile_assign(gv, gb, offset=(0,))
            wp.tile_store(q[row], qv)
            wp.tile_store(grad[row], gv)
            cost[row] = best_c
            if jac.shape[0] > 0 and update_history != 0:
                for i in range(wp.static(GN_ROWS)):
                    wp.tile_store(jac[row, i], wp.tile_load(jac_trial[best, i], shape=LANES))
    if direction != 0:
        n = cnt
        dv = wp.tile_zeros(shape=LANES, dtype=wp.float32)
        wp.tile_assign(dv, gv, offset=(0,))
        for k in range(n):
            i = (hd - k + m) % m
            a = rho[row, i] * tile_dot(wp.tile_load(s_hist[row, i], shape=LANES), dv)
            alpha[row, i] = a
            wp.tile_assign(dv, dv - a * wp.tile_load(y_hist[row, i], shape=LANES), offset=(0,))
        if jac.shape[0] > 0:
            v = lane_vec()
            g = lane_vec()
            for j in range(wp.static(LANES)):  # (broadcasts: every thread gets the whole row)
                v[j] = wp.tile_extract(dv, j)
                g[j] = wp.tile_extract(gv, j)
            block_barrier()  # the accepted point's jac and pair, stored by other threads, are visible
            sigma = gn_sigma(jac[row], load_lanes(s_hist[row, hd]), load_lanes(y_hist[row, hd]), g, n, q.shape[1],
                             arm_split)
            h = gn_apply(jac[row], sigma, v, q.shape[1], arm_split)
            if lane == 0:
                store_lanes(h, d[row])
            block_barrier()
            wp.tile_assign(dv, wp.tile_load(d[row], shape=LANES), offset=(0,))
        else:
            gamma = float(1.0)
            if n > 0:
                yh = wp.tile_load(y_hist[row, hd], shape=LANES)
                gamma = tile_dot(wp.tile_load(s_hist[row, hd], shape=LANES), yh) / wp.max(tile_dot(yh, yh), 1.0e-20)
            else:
                gamma = 0.1 / wp.max(wp.sqrt(tile_dot(gv, gv)), 1.0e-12)
            wp.tile_assign(dv, gamma * dv, offset=(0,))
        for kk in range(n):
            i = (hd - (n - 1 - kk) + m) % m
            b = rho[row, i] * tile_dot(wp.tile_load(y_hist[row, i], shape=LANES), dv)
            wp.tile_assign(dv, dv + (alpha[row, i] - b) * wp.tile_load(s_hist[row, i], shape=LANES), offset=(0,))
        wp.tile_assign(dv, -dv, offset=(0,))
        if tile_dot(dv, gv) >= 0.0:
            wp.tile_assign(dv, -(0.1 / wp.max(wp.sqrt(tile_dot(gv, gv)), 1.0e-12)) * gv, offset=(0,))
        dmax = wp.tile_extract(wp.tile_max(wp.tile_map(wp.abs, dv)), 0)
        if dmax > max_step:
            wp.tile_assign(dv, (max_step / dmax) * dv, offset=(0,))
        wp.tile_store(d[row], dv)
        lo = wp.tile_load(lower, shape=LANES)
        hi = wp.tile_load(upper, shape=LANES)
        k_count = scales.shape[0]
        for k in range(k_count):
            wp.tile_store(q_trial[row * k_count + k], wp.tile_map(wp.min, wp.tile_map(wp.max, qv + scales[k] * dv, lo),
                                                                  hi))


@wp.kernel
def guard_kernel(
    q_prev: wp.array2d(dtype=wp.float32),  # (R, dof)
    cost_prev: wp.array(dtype=wp.float32),  # (R,)
    grad_prev: wp.array2d(dtype=wp.float32),  # (R, dof)
    value_prev: wp.array(dtype=wp.float32),  # (R,)
    value_grad_prev: wp.array2d(dtype=wp.float32),  # (R, dof)
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    value: wp.array(dtype=wp.float32),  # (R,)
    value_grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    count: wp.array(dtype=wp.int32),  # (R,)
):
    """Undo a step accepted on a model of the cost whose exact cost rose; drop that row's history."""
    row = wp.tid()
    if cost[row] <= cost_prev[row]:
        return
    for j in range(q.shape[1]):
        q[row, j] = q_prev[row, j]
        grad[row, j] = grad_prev[row, j]
        value_grad[row, j] = value_grad_prev[row, j]
    cost[row] = cost_prev[row]
    value[row] = value_prev[row]
    count[row] = 0


@wp.kernel
def history_kernel(
    q_prev: wp.array2d(dtype=wp.float32),  # (R, dof) point before the iteration
    grad_prev: wp.array2d(dtype=wp.float32),  # (R, dof) its exact gradient
    q: wp.array2d(dtype=wp.float32),  # (R, dof) point after the iteration
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) its exact gradient
    # outputs
    s_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    y_hist: wp.array3d(dtype=wp.float32),  # (R, m, dof)
    rho: wp.array2d(dtype=wp.float32),  # (R, m)
    count: wp.array(dtype=wp.int32),  # (R,)
    head: wp.array(dtype=wp.int32),  # (R,)
):
    """Push the pair (s, y) of exact gradients when the line search saw a model of the cost."""
    row = wp.tid()
    push_pair(q, grad, row, q_prev, grad_prev, row, row, s_hist, y_hist, rho, count, head)
