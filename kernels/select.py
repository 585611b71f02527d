"""Seed selection: success and metric of every seed, the best seed of each problem, its gathered results."""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

SELECT_POSE = wp.constant(0)
SELECT_COST = wp.constant(1)
SELECT_TIME = wp.constant(2)


@wp.func
def seed_metric(pos_err: float, rot_err: float, min_dist: float, cost: float, time_value: float, pos_tol: float,
                rot_tol: float, select: int):
    """(success, metric) of one seed: success within both tolerances and collision-free; the metric of a successful
    seed by ``select`` (the pose error in tolerances, the cost or the time term), of a failed one an offset of 1e6
    (the paper's offset) plus its pose error and penetration, so a problem without a successful seed returns its
    closest attempt."""
    ok = int(0)
    if pos_err <= pos_tol and rot_err <= rot_tol and min_dist >= 0.0:
        ok = 1
    m = pos_err / pos_tol + rot_err / rot_tol
    if select == SELECT_COST:
        m = cost
    elif select == SELECT_TIME:
        m = time_value
    if ok == 0:
        m = 1.0e6 + pos_err / pos_tol + rot_err / rot_tol + 1000.0 * wp.max(-min_dist, 0.0)
    return ok, m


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
    their best row (the first of equal metrics); see :func:`seed_metric`."""
    p, c = wp.tid()
    s0 = c * chunk
    s1 = wp.min(s0 + chunk, rows_per_problem)
    bi = int(-1)
    bm = float(1.0e30)
    for s in range(s0, s1):
        r = p * rows_per_problem + s
        ok, m = seed_metric(pos_err[r], rot_err[r], min_dist[r], cost[r], time_value[r], pos_tol, rot_tol, select)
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


class Gathered:
    """Columns of :func:`gather_best_kernel`'s output after the ``dof`` joint values (host-side names)."""

    SUCCESS = 0
    POSITION_ERROR = 1
    ROTATION_ERROR = 2
    MIN_DISTANCE = 3
    COST = 4
    TERMS = 5  # four: position, orientation, limits, collision (weighted)
    TIME = 9
    ROW = 10
    METRIC = 11  # the selection's metric of the best row
    START_MIN_DISTANCE = 12  # the problem's start configuration's exact minimum distance [m]
    ITERATIONS = 13  # iterations[iteration] (the solve's L-BFGS iterations where the device counted them)
    COLUMNS = 14  # columns after the joints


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
    metric: wp.array(dtype=wp.float32),  # (R,)
    start_min_dist: wp.array(dtype=wp.float32),  # (P,)
    iterations: wp.array(dtype=wp.int32),  # (I,) a counter of the device's
    iteration: int,  # which of its entries (< I)
    # outputs
    out: wp.array2d(dtype=wp.float32),  # (P, dof + Gathered.COLUMNS)
):
    """Everything the host reads of a solve, in one array (one copy back): each problem's best seed (its joints
    and the columns of :class:`Gathered`), its start's minimum distance and the iteration counter."""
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
    elif j == n + 10:
        out[p, j] = float(r)
    elif j == n + 11:
        out[p, j] = metric[r]
    elif j == n + 12:
        out[p, j] = start_min_dist[p]
    else:
        out[p, j] = float(iterations[iteration])
