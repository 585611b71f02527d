"""Batched trajectory optimisation over joint-space waypoints: collision points and path cost.

A *row* is one candidate path of one start-goal pair: ``W`` interior waypoints stored
flat as ``x[row, k * dof + j]`` (waypoint ``k``, joint ``j``). With the fixed ends the
path has ``W + 2`` nodes ``n_0 = q0, n_1 .. n_W = waypoints, n_{W+1} = q1`` and ``W + 1``
straight segments. Each segment ``k`` (from ``n_k`` to ``n_{k+1}``) is sampled at the
fractions ``i / S``, ``i = 1 .. S`` (``S = substeps``), so a row has ``P = (W + 1) S``
collision points: for ``S = 2`` the midpoints and the nodes ``n_1 .. n_{W+1}``.

Two kernels wrap the IK cost evaluation (``evaluate.launch_evaluate``, run on the points
with pose weights zero):

* :func:`path_points_kernel` writes the collision points of every row;
* :func:`path_cost_kernel` sums the points' collision costs into one cost per row, adds
  the smoothness (length) cost ``w (W + 1) sum_k |n_{k+1} - n_k|^2_M`` with
  ``M = diag(metric)`` and assembles the gradient with respect to the waypoints by the
  chain rule (a point at fraction ``s`` of segment ``k`` moves with weight ``1 - s`` with
  ``n_k`` and ``s`` with ``n_{k+1}``).

The factor ``W + 1`` makes the smoothness cost of the straight line equal
``|q1 - q0|^2_M`` whatever ``W``; by Cauchy-Schwarz it is at least the squared path
length in the ``M`` metric, with equality for equally spaced nodes on any path.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.func
def path_node(
    x: wp.array2d(dtype=wp.float32),  # (R, W * dof)
    q0: wp.array2d(dtype=wp.float32),  # (E, dof)
    q1: wp.array2d(dtype=wp.float32),  # (E, dof)
    row: int,
    pair: int,
    k: int,
    j: int,
    num_waypoints: int,
):
    """Joint ``j`` of node ``k`` (0: start, ``W + 1``: goal) of ``row``'s path."""
    dof = q0.shape[1]
    if k == 0:
        return q0[pair, j]
    if k == num_waypoints + 1:
        return q1[pair, j]
    return x[row, (k - 1) * dof + j]


@wp.kernel
def path_points_kernel(
    x: wp.array2d(dtype=wp.float32),  # (R, W * dof)
    q0: wp.array2d(dtype=wp.float32),  # (E, dof)
    q1: wp.array2d(dtype=wp.float32),  # (E, dof)
    rows_per_pair: int,
    substeps: int,
    # outputs
    points: wp.array2d(dtype=wp.float32),  # (>= R * P, dof), point p of row r at r * P + p
):
    """Collision points of every row; launch with ``dim=(R * P, dof)``."""
    t, j = wp.tid()
    dof = q0.shape[1]
    num_waypoints = x.shape[1] / dof
    per_row = (num_waypoints + 1) * substeps
    row = t / per_row
    p = t - row * per_row
    seg = p / substeps
    s = float(p - seg * substeps + 1) / float(substeps)
    pair = row / rows_per_pair
    a = path_node(x, q0, q1, row, pair, seg, j, num_waypoints)
    b = path_node(x, q0, q1, row, pair, seg + 1, j, num_waypoints)
    points[t, j] = (1.0 - s) * a + s * b


@wp.kernel
def path_cost_kernel(
    x: wp.array2d(dtype=wp.float32),  # (R, W * dof)
    q0: wp.array2d(dtype=wp.float32),  # (E, dof)
    q1: wp.array2d(dtype=wp.float32),  # (E, dof)
    point_cost: wp.array(dtype=wp.float32),  # (>= R * P,) weighted collision cost of each point
    point_grad: wp.array2d(dtype=wp.float32),  # (>= R * P, dof) its joint gradient
    point_dist: wp.array(dtype=wp.float32),  # (>= R * P,) its smallest signed distance [m]
    metric: wp.array(dtype=wp.float32),  # (dof,) diag(M) = 1 / v_max^2 [s^2 / rad^2]
    rows_per_pair: int,
    substeps: int,
    w_smooth: float,
    with_grad: int,
    # outputs
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, W * dof)
    terms: wp.array2d(dtype=wp.float32),  # (R, 2) collision, smoothness
    min_dist: wp.array(dtype=wp.float32),  # (R,) smallest distance over the row's points [m]
):
    """Per-row cost ``sum_p point_cost + smoothness`` and its gradient; launch with ``dim=R``."""
    row = wp.tid()
    dof = q0.shape[1]
    num_waypoints = x.shape[1] / dof
    per_row = (num_waypoints + 1) * substeps
    pair = row / rows_per_pair
    base = row * per_row
    ccol = float(0.0)
    dmin = float(1.0e9)
    for p in range(per_row):
        ccol += point_cost[base + p]
        dmin = wp.min(dmin, point_dist[base + p])
    scale = w_smooth * float(num_waypoints + 1)
    csm = float(0.0)
    for k in range(num_waypoints + 1):
        for j in range(dof):
            dq = path_node(x, q0, q1, row, pair, k + 1, j, num_waypoints) - path_node(
                x, q0, q1, row, pair, k, j, num_waypoints)
            csm += metric[j] * dq * dq
    csm *= scale
    cost[row] = ccol + csm
    terms[row, 0] = ccol
    terms[row, 1] = csm
    min_dist[row] = dmin
    if with_grad == 0:
        return
    inv = 1.0 / float(substeps)
    for k in range(1, num_waypoints + 1):
        for j in range(dof):
            a = path_node(x, q0, q1, row, pair, k - 1, j, num_waypoints)
            c = path_node(x, q0, q1, row, pair, k + 1, j, num_waypoints)
            g = 2.0 * scale * metric[j] * (2.0 * x[row, (k - 1) * dof + j] - a - c)
            for i in range(1, substeps + 1):
                s = float(i) * inv
                g += s * point_grad[base + (k - 1) * substeps + i - 1, j]  # segment k - 1 ends at node k
                g += (1.0 - s) * point_grad[base + k * substeps + i - 1, j]  # segment k starts at node k
            grad[row, (k - 1) * dof + j] = g
