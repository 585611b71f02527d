"""TOPP-RA (time-optimal path parameterisation by reachability analysis) for many paths at once.

One thread per path. A path is a grid ``s_0 < ... < s_{n-1}`` of its parameter with the path
derivatives ``q'(s_i)``, ``q''(s_i)`` (any parameterisation; :mod:`warp_etaik._src.time.topp` uses cubic
splines). The state is ``x = sd^2`` at every grid point, the control ``u = sdd`` is constant
on each interval (``x_{i+1} = x_i + 2 delta_i u_i``), and the constraints are those of
``toppra`` 0.6 with ``JointVelocityConstraint`` and ``JointAccelerationConstraint`` in its
default *interpolation* discretisation:

* velocity at point ``i``: ``x_i <= min_j (v_j / |q'_j(s_i)|)^2``;
* acceleration of stage ``i`` at both ends: ``|q'_j(s_i) u + q''_j(s_i) x_i| <= a_j`` and
  ``|q'_j(s_{i+1}) u + q''_j(s_{i+1}) (x_i + 2 delta_i u)| <= a_j``.

Every constraint of a stage is linear in ``(u, x)``, so the stage problems of the algorithm are
two-variable linear programs, solved here exactly in closed form instead of with Seidel's
algorithm: a row ``lo(x) <= u <= up(x)`` with ``up = p_up + r x`` and ``lo = p_lo + r x``, and a pair
of an upper row ``k`` and a lower row ``l`` is feasible for ``(r_l - r_k) x <= p_up_k - p_lo_l``; the
set of ``x`` that admit a control is the intersection of those half-lines over all pairs.

1. *Backward pass* (controllable sets): ``K_{n-1} = [0, 0]`` (rest at the end) and ``K_i = [0, hi_i]``
   with ``hi_i`` the largest ``x`` of stage ``i`` whose next state can stay in ``K_{i+1}`` (``x = 0``,
   ``u = 0`` is always feasible, so the lower end is 0).
2. *Forward pass* (greedy): ``x_0 = 0``, and at every stage the largest feasible ``u``; the next
   state is clamped into ``K_{i+1}`` with ``toppra``'s guards (``max(x - 1e-8, 0.9999 x)``), and a stage
   that became infeasible by round-off lowers ``x_i`` by 0.1% (ten times at most), as ``toppra`` does.
3. The duration of the piecewise constant-acceleration parameterisation (``toppra``'s
   ``ParametrizeConstAccel``): ``sum_i 2 delta_i / (sd_i + sd_{i+1})``.

Arithmetic is float64 (the states span many orders of magnitude near the ends).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

TINY = wp.constant(wp.float64(1.0e-8))
EPS_A = wp.constant(wp.float64(1.0e-12))
MAX_TRIES = wp.constant(10)


@wp.func
def accel_row(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    amax: wp.float64,
    g: int,
    j: int,
    shift: wp.float64,
):
    """Joint ``j``'s acceleration row at grid point ``g`` as ``(p_up, r, |a|)``: ``u`` within ``+-p_up + r x``.

    ``shift = 2 delta`` for the interpolation row (the state there is ``x + 2 delta u``), else 0.
    ``|a| <= EPS_A`` marks a row without ``u``: then it bounds ``x`` alone (``|q''| x <= a_max``).
    """
    b = qss[g, j]
    a = qs[g, j] + shift * b
    mag = wp.abs(a)
    if mag <= EPS_A:
        return wp.float64(0.0), wp.float64(0.0), mag
    return amax / mag, -b / a, mag


@wp.func
def stage_row(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    acceleration: wp.array2d(dtype=wp.float64),  # (P, dof)
    path: int,
    i: int,
    k: int,
    delta: wp.float64,
    hi_next: wp.float64,
):
    """Row ``k`` of stage ``i`` as ``(p_up, p_lo, r, has_u)``.

    Rows ``0 .. dof - 1``: acceleration at ``s_i``; ``dof .. 2 dof - 1``: at ``s_{i+1}`` (interpolation);
    ``2 dof``: the next state stays in ``[0, hi_next]``.
    """
    dof = qs.shape[1]
    if k == 2 * dof:
        inv = wp.float64(1.0) / (wp.float64(2.0) * delta)
        return hi_next * inv, wp.float64(0.0), -inv, True
    j = k % dof
    g = i
    shift = wp.float64(0.0)
    if k >= dof:
        g = i + 1
        shift = wp.float64(2.0) * delta
    p, r, mag = accel_row(qs, qss, acceleration[path, j], g, j, shift)
    return p, -p, r, mag > EPS_A


@wp.func
def degenerate_bound(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    amax: wp.float64,
    g: int,
    j: int,
    shift: wp.float64,
):
    """``x`` bound of an acceleration row without ``u`` (``|q''| x <= a_max``); 1e30 for a row with ``u``."""
    p, r, mag = accel_row(qs, qss, amax, g, j, shift)
    b = wp.abs(qss[g, j])
    if mag <= EPS_A and b > EPS_A:
        return amax / b
    return wp.float64(1.0e30)


@wp.func
def pure_bound(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    velocity: wp.array2d(dtype=wp.float64),  # (P, dof)
    acceleration: wp.array2d(dtype=wp.float64),  # (P, dof)
    path: int,
    i: int,
    delta: wp.float64,
):
    """Largest ``x_i`` allowed by the rows without ``u``: velocity at ``s_i`` and degenerate acceleration rows."""
    dof = qs.shape[1]
    big = wp.float64(1.0e30)
    hi = big
    for j in range(dof):
        d = wp.abs(qs[i, j])
        if d > EPS_A:
            v = velocity[path, j] / d
            hi = wp.min(hi, v * v)
        hi = wp.min(hi, degenerate_bound(qs, qss, acceleration[path, j], i, j, wp.float64(0.0)))
        hi = wp.min(hi, degenerate_bound(qs, qss, acceleration[path, j], i + 1, j, wp.float64(2.0) * delta))
    return hi


@wp.func
def stage_max_x(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    velocity: wp.array2d(dtype=wp.float64),  # (P, dof)
    acceleration: wp.array2d(dtype=wp.float64),  # (P, dof)
    path: int,
    i: int,
    delta: wp.float64,
    hi_next: wp.float64,
):
    """Largest ``x`` of stage ``i`` with a feasible ``u`` (the stage's 2-variable LP in closed form)."""
    dof = qs.shape[1]
    rows = 2 * dof + 1
    hi = pure_bound(qs, qss, velocity, acceleration, path, i, delta)
    for k in range(rows):
        pk_up, pk_lo, rk, uk = stage_row(qs, qss, acceleration, path, i, k, delta, hi_next)
        if uk:
            for m in range(rows):
                if m != k:
                    pm_up, pm_lo, rm, um = stage_row(qs, qss, acceleration, path, i, m, delta, hi_next)
                    if um:
                        # lower row m below upper row k: (r_m - r_k) x <= p_up_k - p_lo_m
                        coef = rm - rk
                        if coef > wp.float64(0.0):
                            hi = wp.min(hi, (pk_up - pm_lo) / coef)
    return hi


@wp.func
def stage_max_u(
    qs: wp.array2d(dtype=wp.float64),  # (G, dof)
    qss: wp.array2d(dtype=wp.float64),  # (G, dof)
    acceleration: wp.array2d(dtype=wp.float64),  # (P, dof)
    path: int,
    i: int,
    delta: wp.float64,
    hi_next: wp.float64,
    x: wp.float64,
):
    """``(largest u, largest lower bound of u)`` of stage ``i`` at the state ``x``."""
    dof = qs.shape[1]
    up = wp.float64(1.0e30)
    lo = wp.float64(-1.0e30)
    for k in range(2 * dof + 1):
        p_up, p_lo, r, has_u = stage_row(qs, qss, acceleration, path, i, k, delta, hi_next)
        if has_u:
            up = wp.min(up, p_up + r * x)
            lo = wp.max(lo, p_lo + r * x)
    return up, lo


@wp.kernel
def toppra_kernel(
    ss: wp.array(dtype=wp.float64),  # (G,) grids of all paths; path p owns [start[p], start[p + 1])
    qs: wp.array2d(dtype=wp.float64),  # (G, dof) dq/ds at the grid points
    qss: wp.array2d(dtype=wp.float64),  # (G, dof) d2q/ds2 at the grid points
    start: wp.array(dtype=wp.int32),  # (P + 1,)
    velocity: wp.array2d(dtype=wp.float64),  # (P, dof) [rad/s]
    acceleration: wp.array2d(dtype=wp.float64),  # (P, dof) [rad/s^2]
    # outputs
    hi: wp.array(dtype=wp.float64),  # (G,) upper ends of the controllable sets K_i = [0, hi_i]
    x: wp.array(dtype=wp.float64),  # (G,) sd^2 of the time-optimal parameterisation
    duration: wp.array(dtype=wp.float64),  # (P,) [s]; inf where the path is not controllable
):
    """Rest-to-rest TOPP-RA of path ``p = tid``; launch with ``dim=P``."""
    p = wp.tid()
    g0 = start[p]
    g1 = start[p + 1]
    n = g1 - g0
    if n < 2:
        duration[p] = wp.float64(0.0)
        for g in range(g0, g1):
            x[g] = wp.float64(0.0)
        return
    # a NaN or infinite derivative would drop out of the min / max below: refuse the path instead
    ok = bool(True)
    for g in range(g0, g1):
        for j in range(qs.shape[1]):
            if not (wp.isfinite(qs[g, j]) and wp.isfinite(qss[g, j])):
                ok = False
    # backward pass: controllable sets
    hi[g1 - 1] = wp.float64(0.0)
    for back in range(n - 1):
        i = g1 - 2 - back
        h = stage_max_x(qs, qss, velocity, acceleration, p, i, ss[i + 1] - ss[i], hi[i + 1])
        if not (h >= -TINY):
            ok = False
        hi[i] = wp.max(h, wp.float64(0.0))
    # forward pass: greedy largest control, clamped into the controllable sets
    x[g0] = wp.float64(0.0)
    for i in range(g0, g1 - 1):
        delta = ss[i + 1] - ss[i]
        xi = x[i]
        u = wp.float64(0.0)
        found = bool(False)
        for _attempt in range(MAX_TRIES + 1):
            if not found:
                up, lo = stage_max_u(qs, qss, acceleration, p, i, delta, hi[i + 1], xi)
                if up >= lo - wp.float64(1.0e-9) * (wp.float64(1.0) + wp.abs(lo)):
                    u = up
                    found = True
                else:
                    xi = wp.max(xi - TINY, wp.float64(0.999) * xi)
        if not found:
            ok = False
        x[i] = xi
        nxt = xi + wp.float64(2.0) * delta * u
        nxt = wp.max(nxt - TINY, wp.float64(0.9999) * nxt)
        x[i + 1] = wp.min(hi[i + 1], wp.max(wp.float64(0.0), nxt))
    total = wp.float64(0.0)
    for i in range(g0, g1 - 1):
        den = wp.sqrt(x[i]) + wp.sqrt(x[i + 1])
        delta = ss[i + 1] - ss[i]
        if den > wp.float64(0.0):
            total += wp.float64(2.0) * delta / den
        elif delta > wp.float64(0.0):
            ok = False
    if ok:
        duration[p] = total
    else:
        duration[p] = wp.float64(wp.inf)
