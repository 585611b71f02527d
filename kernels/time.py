"""Warp kernels for point-to-point execution time on the straight joint line.

Installed as ``warp_etaik.kernels.time``; import it inside the package as
``from warp_etaik.kernels import time as ktime``.

All kernels run one thread per row. A row is a move from ``q0`` (or its
problem's start configuration) to ``q1`` along the straight joint-space line,
rest to rest. With the per-joint displacement ``d_k = |q1_k - q0_k|`` [rad] and
the path parameter ``s`` in [0, 1] (``q(s) = q0 + s (q1 - q0)``), the joint
limits become limits on the path parameter::

    sdot   <= v_s = min_k v_k / d_k          tau_v = 1 / v_s = max_k d_k / v_k   [s]
    sddot  <= a_s = min_k a_k / d_k          tau_a = 1 / a_s = max_k d_k / a_k   [s^2]
    sdddot <= j_s = min_k j_k / d_k          tau_j = 1 / j_s = max_k d_k / j_k   [s^3]

Kernels:

* :data:`closed_form_time` -- exact time-optimal trapezoid (velocity and
  acceleration limits), ``T = u + tau_a / u`` with ``u = max(tau_v, sqrt(tau_a))``.
  This equals ``1/v_s + v_s/a_s`` when ``v_s^2 < a_s`` and ``2/sqrt(a_s)``
  otherwise, i.e. what TOPPRA converges to on the same line.
* :data:`jerk_time` -- exact time-optimal 7-segment double-S profile (velocity,
  acceleration and jerk limits) for every regime; see :func:`double_s_time`.
* :data:`smooth_time` -- a smooth (C-infinity) upper approximation of the
  closed-form time with its exact gradient w.r.t. the goal; see the kernel's
  docstring and :func:`smooth_time_error_bound`.
* :data:`distance_term` -- the paper's velocity-normalised joint distance
  ``sum_k (q_k - q0_k)^2 / v_k^2`` with the same signature as ``smooth_time``.

``smooth_time`` and ``distance_term`` are generic: overloads exist for float32
(used by the solver) and float64 (used by the tests to check the gradient
against finite differences). Scalars passed to them must match the array dtype
(use :func:`launch_cost_term`, which converts them).

Row to problem mapping for the cost terms: ``q`` holds ``R = P * S`` rows
(``S`` seeds per problem, consecutive), ``q_start`` holds ``P`` rows and row
``r`` belongs to problem ``r // S``. ``S = 1`` with ``P = R`` pairs rows one to
one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import warp as wp

from . import policy
from .policy import TERM_LANES

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = [
    "DEFAULT_EPS",
    "DEFAULT_TEMPERATURE",
    "closed_form_time",
    "distance_term",
    "double_s_time",
    "jerk_time",
    "launch_cost_term",
    "smooth_time",
    "smooth_time_error_bound",
    "trapezoid_time",
]

DEFAULT_TEMPERATURE = 0.005
"""Default log-sum-exp temperature of :data:`smooth_time` [s]."""

DEFAULT_EPS = 1.0e-4
"""Default displacement smoothing of :data:`smooth_time`, ``d = sqrt(delta^2 + eps^2)`` [rad]."""


# ---------------------------------------------------------------------------
# device functions
# ---------------------------------------------------------------------------


@wp.func
def trapezoid_time(tau_v: float, tau_a: float) -> float:
    """Time-optimal rest-to-rest trapezoid time [s] of a unit path from ``tau_v`` [s] and ``tau_a`` [s^2]."""
    if tau_a <= 0.0:
        return 0.0
    u = wp.max(tau_v, wp.sqrt(tau_a))
    return u + tau_a / u


@wp.func
def double_s_time(tau_v: float, tau_a: float, tau_j: float) -> float:
    """Time-optimal rest-to-rest double-S time [s] of a unit path.

    ``u = 1 / v_peak`` is the reciprocal of the peak path velocity actually
    reached. Without a velocity limit the peak is ``1 / tau_p`` where ``tau_p``
    solves ``tau_p = Ta(tau_p)`` (no cruise phase):

    * acceleration limit reached (``2 tau_j^2 <= tau_a^3``):
      ``tau_p^2 - (tau_j / tau_a) tau_p - tau_a = 0``;
    * otherwise ``tau_p^3 = 4 tau_j``.

    Then ``u = max(tau_v, tau_p)``, the acceleration phase lasts
    ``Ta = tau_a / u + tau_j / tau_a`` if the acceleration limit is reached
    (``u tau_j <= tau_a^2``) and ``Ta = 2 sqrt(tau_j / u)`` otherwise, the
    cruise lasts ``u - Ta >= 0`` and ``T = u + Ta``. With both limits reached
    this is ``tau_v + tau_a / tau_v + tau_j / tau_a`` (trapezoid + a_s / j_s).
    """
    if tau_a <= 0.0:
        return 0.0
    tau_p = wp.float32(0.0)
    if 2.0 * tau_j * tau_j <= tau_a * tau_a * tau_a:
        r = tau_j / tau_a
        tau_p = 0.5 * (r + wp.sqrt(r * r + 4.0 * tau_a))
    else:
        tau_p = wp.pow(4.0 * tau_j, 1.0 / 3.0)
    u = wp.max(tau_v, tau_p)
    ta = wp.float32(0.0)
    if u * tau_j <= tau_a * tau_a:
        ta = tau_a / u + tau_j / tau_a
    else:
        ta = 2.0 * wp.sqrt(tau_j / u)
    return u + ta


# ---------------------------------------------------------------------------
# exact times (float32)
# ---------------------------------------------------------------------------


@wp.kernel
def closed_form_time(
    q0: wp.array2d(dtype=wp.float32),  # (B, dof) start [rad]
    q1: wp.array2d(dtype=wp.float32),  # (B, dof) goal [rad]
    vmax: wp.array(dtype=wp.float32),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=wp.float32),  # (dof,) acceleration limits [rad/s^2]
    # outputs
    t: wp.array(dtype=wp.float32),  # (B,) execution time [s]
):
    """Exact synchronised trapezoid time of the straight move ``q0 -> q1``; zero move gives 0."""
    i = wp.tid()
    tau_v = wp.float32(0.0)
    tau_a = wp.float32(0.0)
    for k in range(q0.shape[1]):
        d = wp.abs(q1[i, k] - q0[i, k])
        tau_v = wp.max(tau_v, d / vmax[k])
        tau_a = wp.max(tau_a, d / amax[k])
    t[i] = trapezoid_time(tau_v, tau_a)


@wp.kernel
def jerk_time(
    q0: wp.array2d(dtype=wp.float32),  # (B, dof) start [rad]
    q1: wp.array2d(dtype=wp.float32),  # (B, dof) goal [rad]
    vmax: wp.array(dtype=wp.float32),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=wp.float32),  # (dof,) acceleration limits [rad/s^2]
    jmax: wp.array(dtype=wp.float32),  # (dof,) jerk limits [rad/s^3]
    # outputs
    t: wp.array(dtype=wp.float32),  # (B,) execution time [s]
):
    """Exact time-optimal double-S time of the straight move ``q0 -> q1`` (rest to rest, zero acceleration at ends)."""
    i = wp.tid()
    tau_v = wp.float32(0.0)
    tau_a = wp.float32(0.0)
    tau_j = wp.float32(0.0)
    for k in range(q0.shape[1]):
        d = wp.abs(q1[i, k] - q0[i, k])
        tau_v = wp.max(tau_v, d / vmax[k])
        tau_a = wp.max(tau_a, d / amax[k])
        tau_j = wp.max(tau_j, d / jmax[k])
    t[i] = double_s_time(tau_v, tau_a, tau_j)


# ---------------------------------------------------------------------------
# smooth cost terms (generic: float32 and float64 overloads)
# ---------------------------------------------------------------------------


@wp.func
def smooth_time_row(
    q: wp.array2d(dtype=Any),  # (R, dof) goal rows being optimised [rad]
    r: int,  # the row
    q_start: wp.array2d(dtype=Any),  # (P, dof) start of each problem [rad]
    p: int,  # the row's problem
    vmax: wp.array(dtype=Any),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=Any),  # (dof,) acceleration limits [rad/s^2]
    weight: Any,  # cost weight (multiplies the time in seconds)
    temperature: Any,  # log-sum-exp temperature [s], > 0
    eps: Any,  # displacement smoothing [rad], > 0
    accumulate: int,  # 0: overwrite outputs, 1: add to them
    # outputs
    value: wp.array(dtype=Any),  # (R,) weight * smoothed time
    grad: wp.array2d(dtype=Any),  # (R, dof) d value / d q
):
    """:data:`smooth_time` of row ``r`` against its problem ``p``'s start."""
    n = q.shape[1]
    zero = q.dtype(0.0)
    one = q.dtype(1.0)
    half = q.dtype(0.5)
    inv_t = one / temperature
    eps2 = eps * eps

    # pass 1: maxima for a stable log-sum-exp (max_k y_k = sqrt(max_k d_k / a_k): one sqrt per row)
    mx = zero
    mya = zero
    for k in range(n):
        dl = q[r, k] - q_start[p, k]
        dd = wp.sqrt(dl * dl + eps2)
        mx = wp.max(mx, dd / vmax[k])
        mya = wp.max(mya, dd / amax[k])
    ms = wp.sqrt(mya)
    mu = wp.max(mx, ms)
    c = wp.exp((ms - mu) * inv_t)  # rescales exp((y - ms) / T) to exp((y - mu) / T)

    # pass 2: sums of exponentials
    su = zero
    ss = zero
    for k in range(n):
        dl = q[r, k] - q_start[p, k]
        dd = wp.sqrt(dl * dl + eps2)
        ey = wp.exp((wp.sqrt(dd / amax[k]) - ms) * inv_t)
        su = su + wp.exp((dd / vmax[k] - mu) * inv_t) + ey * c
        ss = ss + ey

    big_u = mu + temperature * wp.log(su)
    big_s = ms + temperature * wp.log(ss)
    ratio = big_s / big_u
    t_s = big_u + big_s * ratio
    # dT/dd_k = dT/dU (px_k / v_k + py_k dy_k/dd_k) + dT/dS ps_k dy_k/dd_k with softmax weights
    # px_k = ex_k / su, py_k = ey_k c / su, ps_k = ey_k / ss and dy_k/dd_k = 1 / (2 a_k y_k)
    coef_x = weight * (one - ratio * ratio) / su
    coef_y = weight * ((one - ratio * ratio) * c / su + q.dtype(2.0) * ratio / ss)

    # pass 3: gradient
    for k in range(n):
        dl = q[r, k] - q_start[p, k]
        dd = wp.sqrt(dl * dl + eps2)
        y = wp.sqrt(dd / amax[k])
        ex = wp.exp((dd / vmax[k] - mu) * inv_t)
        ey = wp.exp((y - ms) * inv_t)
        g = (coef_x * ex / vmax[k] + coef_y * ey * half / (amax[k] * y)) * dl / dd
        if accumulate != 0:
            grad[r, k] = grad[r, k] + g
        else:
            grad[r, k] = g

    if accumulate != 0:
        value[r] = value[r] + weight * t_s
    else:
        value[r] = weight * t_s


@wp.kernel
def smooth_time(
    q: wp.array2d(dtype=Any),  # (R, dof) goal rows being optimised [rad]
    q_start: wp.array2d(dtype=Any),  # (P, dof) start of each problem [rad], R = P * seeds
    seeds: int,  # rows per problem S (row r belongs to problem r // S)
    vmax: wp.array(dtype=Any),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=Any),  # (dof,) acceleration limits [rad/s^2]
    weight: Any,  # cost weight (multiplies the time in seconds)
    temperature: Any,  # log-sum-exp temperature [s], > 0
    eps: Any,  # displacement smoothing [rad], > 0
    accumulate: int,  # 0: overwrite outputs, 1: add to them
    # outputs
    value: wp.array(dtype=Any),  # (R,) weight * smoothed time
    grad: wp.array2d(dtype=Any),  # (R, dof) d value / d q
):
    """Smoothed closed-form time and its exact gradient w.r.t. ``q``.

    With ``delta_k = q_k - q_start_k``, ``d_k = sqrt(delta_k^2 + eps^2)``,
    ``x_k = d_k / v_k`` [s], ``y_k = sqrt(d_k / a_k)`` [s] and
    ``smax(z) = temperature * log(sum exp(z / temperature))``::

        U = smax(x_1..x_n, y_1..y_n)     (smooth u = max(tau_v, sqrt(tau_a)))
        S = smax(y_1..y_n)               (smooth sqrt(tau_a))
        T_s = U + S^2 / U                value = weight * T_s

    ``U >= S`` always (superset), so ``T_s`` is the exact formula
    ``u + tau_a / u`` evaluated at smoothed arguments; it is an upper bound
    of the exact time and exceeds it by at most
    :func:`smooth_time_error_bound`. The kernel is C-infinity in ``q`` and the
    gradient is exact (float64 overload: matches finite differences to 1e-10).
    In float32, moves below about 1e-5 rad lose relative precision because
    ``q`` itself is rounded to about 1e-7 rad.
    """
    r = wp.tid()
    smooth_time_row(q, r, q_start, r // seeds, vmax, amax, weight, temperature, eps, accumulate, value, grad)


@wp.func
def distance_row(
    q: wp.array2d(dtype=Any),  # (R, dof) goal rows being optimised [rad]
    r: int,  # the row
    q_start: wp.array2d(dtype=Any),  # (P, dof) start of each problem [rad]
    p: int,  # the row's problem
    vmax: wp.array(dtype=Any),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=Any),  # (dof,) unused (same signature as smooth_time)
    weight: Any,  # cost weight (multiplies the distance in s^2)
    temperature: Any,  # unused
    eps: Any,  # unused
    accumulate: int,  # 0: overwrite outputs, 1: add to them
    # outputs
    value: wp.array(dtype=Any),  # (R,) weight * sum_k (q_k - q0_k)^2 / v_k^2
    grad: wp.array2d(dtype=Any),  # (R, dof) d value / d q
):
    """:data:`distance_term` of row ``r`` against its problem ``p``'s start."""
    two = q.dtype(2.0)
    acc = q.dtype(0.0)
    for k in range(q.shape[1]):
        w = q.dtype(1.0) / (vmax[k] * vmax[k])
        dl = q[r, k] - q_start[p, k]
        acc = acc + w * dl * dl
        g = weight * two * w * dl
        if accumulate != 0:
            grad[r, k] = grad[r, k] + g
        else:
            grad[r, k] = g
    if accumulate != 0:
        value[r] = value[r] + weight * acc
    else:
        value[r] = weight * acc


@wp.kernel
def distance_term(
    q: wp.array2d(dtype=Any),  # (R, dof) goal rows being optimised [rad]
    q_start: wp.array2d(dtype=Any),  # (P, dof) start of each problem [rad], R = P * seeds
    seeds: int,  # rows per problem S (row r belongs to problem r // S)
    vmax: wp.array(dtype=Any),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=Any),  # (dof,) unused (same signature as smooth_time)
    weight: Any,  # cost weight (multiplies the distance in s^2)
    temperature: Any,  # unused
    eps: Any,  # unused
    accumulate: int,  # 0: overwrite outputs, 1: add to them
    # outputs
    value: wp.array(dtype=Any),  # (R,) weight * sum_k (q_k - q0_k)^2 / v_k^2
    grad: wp.array2d(dtype=Any),  # (R, dof) d value / d q
):
    """Velocity-normalised joint distance of the paper, ``chi_mt = sum_k w_k (q_k - q0_k)^2`` with ``w_k = 1/v_k^2``."""
    r = wp.tid()
    distance_row(q, r, q_start, r // seeds, vmax, amax, weight, temperature, eps, accumulate, value, grad)




@wp.func
def _lane_valid(lane: float, n: float):
    """1 for the row's joints, 0 for the padding lanes past them."""
    if lane < n:
        return 1.0
    return 0.0


@wp.func
def _lane_sum(a: wp.tile(dtype=wp.float32, shape=(TERM_LANES,))):
    return wp.tile_extract(wp.tile_sum(a), 0)


@wp.func
def _lane_max(a: wp.tile(dtype=wp.float32, shape=(TERM_LANES,))):
    return wp.tile_extract(wp.tile_max(a), 0)


@wp.kernel(module="unique", module_options={"enable_backward": False})
def smooth_time_block_kernel(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows being optimised [rad], dof <= TERM_LANES
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof) start of each problem [rad], R = P * seeds
    seeds: int,  # rows per problem S
    vmax: wp.array(dtype=wp.float32),  # (dof,) velocity limits [rad/s]
    amax: wp.array(dtype=wp.float32),  # (dof,) acceleration limits [rad/s^2]
    weight: float,
    temperature: float,  # [s], > 0
    eps: float,  # [rad], > 0
    accumulate: int,  # 0: overwrite outputs, 1: add to them
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) weight * smoothed time
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) d value / d q
):
    """:data:`smooth_time` (float32) with one block of threads a row (``wp.launch_tiled(dim=[R],
    block_dim=policy.TERM_BLOCK)``): the row's joints are the lanes of tiles (zero-padded past ``dof``, those lanes
    masked out of every maximum and sum), the three passes over the joints become lane-parallel maps and five
    tile reductions. Same formulas; the sums run in another order, so values agree to float32 rounding."""
    r, lane = wp.tid()
    p = r // seeds
    inv_t = 1.0 / temperature
    mask = wp.tile_map(_lane_valid, wp.tile_arange(TERM_LANES, dtype=wp.float32),
                       float(q.shape[1]))
    dl = wp.tile_load(q[r], shape=TERM_LANES) - wp.tile_load(q_start[p], shape=TERM_LANES)
    dd = wp.tile_map(wp.sqrt, wp.tile_map(wp.add, wp.tile_map(wp.mul, dl, dl), eps * eps))
    vs = wp.tile_map(wp.max, wp.tile_load(vmax, shape=TERM_LANES), 1.0e-30)  # padding lanes: no division by 0
    av = wp.tile_map(wp.max, wp.tile_load(amax, shape=TERM_LANES), 1.0e-30)
    x = wp.tile_map(wp.mul, wp.tile_map(wp.div, dd, vs), mask)  # d_k / v_k, 0 on padding (all x, y >= 0)
    ya = wp.tile_map(wp.mul, wp.tile_map(wp.div, dd, av), mask)  # d_k / a_k
    ms = wp.sqrt(_lane_max(ya))
    mu = wp.max(_lane_max(x), ms)
    c = wp.exp((ms - mu) * inv_t)
    y = wp.tile_map(wp.max, wp.tile_map(wp.sqrt, ya), 1.0e-30)
    ex = wp.tile_map(wp.mul, wp.tile_map(wp.exp, wp.tile_map(wp.mul, wp.tile_map(wp.sub, x, mu), inv_t)), mask)
    ey = wp.tile_map(wp.mul, wp.tile_map(wp.exp, wp.tile_map(wp.mul, wp.tile_map(wp.sub, y, ms), inv_t)), mask)
    ss = _lane_sum(ey)
    su = _lane_sum(ex) + c * ss
    big_u = mu + temperature * wp.log(su)
    big_s = ms + temperature * wp.log(ss)
    ratio = big_s / big_u
    t_s = big_u + big_s * ratio
    coef_x = weight * (1.0 - ratio * ratio) / su
    coef_y = weight * ((1.0 - ratio * ratio) * c / su + 2.0 * ratio / ss)
    # g_k = (coef_x ex_k / v_k + coef_y ey_k / (2 a_k y_k)) dl_k / d_k
    gx = wp.tile_map(wp.div, coef_x * ex, vs)
    gy = wp.tile_map(wp.div, (0.5 * coef_y) * ey, wp.tile_map(wp.mul, av, y))
    g = wp.tile_map(wp.mul, gx + gy, wp.tile_map(wp.div, dl, dd))
    if accumulate != 0:  # (the cooperative load completes before the store)
        wp.tile_store(grad[r], wp.tile_load(grad[r], shape=TERM_LANES) + g)
    else:
        wp.tile_store(grad[r], g)
    if lane == 0:  # one thread's read-modify-write of the row's value
        if accumulate != 0:
            value[r] = value[r] + weight * t_s
        else:
            value[r] = weight * t_s


def _overload_cost_term(kernel, dtype) -> None:
    a1 = wp.array(dtype=dtype)
    a2 = wp.array2d(dtype=dtype)
    wp.overload(
        kernel,
        {
            "q": a2,
            "q_start": a2,
            "seeds": int,
            "vmax": a1,
            "amax": a1,
            "weight": dtype,
            "temperature": dtype,
            "eps": dtype,
            "accumulate": int,
            "value": a1,
            "grad": a2,
        },
    )


for _kernel in (smooth_time, distance_term):
    for _dtype in (wp.float32, wp.float64):
        _overload_cost_term(_kernel, _dtype)


# ---------------------------------------------------------------------------
# host helpers
# ---------------------------------------------------------------------------


def launch_cost_term(
    q: wp.array,
    q_start: wp.array,
    vmax: wp.array,
    amax: wp.array,
    value: wp.array,
    grad: wp.array,
    *,
    term: str = "time",
    seeds_per_problem: int = 1,
    weight: float = 1.0,
    temperature: float = DEFAULT_TEMPERATURE,
    eps: float = DEFAULT_EPS,
    accumulate: bool = False,
    device=None,
) -> None:
    """Launch :data:`smooth_time` (``term="time"``) or :data:`distance_term` (``term="distance"``).

    Args:
        q: (R, dof) goal rows [rad], float32 or float64.
        q_start: (P, dof) problem starts [rad], same dtype, ``R = P * seeds_per_problem``.
        vmax: (dof,) velocity limits [rad/s].
        amax: (dof,) acceleration limits [rad/s^2].
        value: (R,) output cost.
        grad: (R, dof) output gradient.
        term: ``"time"`` or ``"distance"``.
        seeds_per_problem: rows per problem ``S``.
        weight: cost weight.
        temperature: log-sum-exp temperature [s] (time term only).
        eps: displacement smoothing [rad] (time term only).
        accumulate: add to ``value``/``grad`` instead of overwriting them.
        device: Warp device; defaults to ``q.device``.

    Raises:
        ValueError: on inconsistent shapes, dtypes or non-positive parameters.
    """
    kernels = {"time": smooth_time, "distance": distance_term}
    if term not in kernels:
        raise ValueError(f"term must be 'time' or 'distance', got {term!r}")
    if q.ndim != 2 or q_start.ndim != 2:
        raise ValueError(f"q and q_start must be 2-D, got shapes {q.shape} and {q_start.shape}")
    rows, dof = q.shape
    s = int(seeds_per_problem)
    if s < 1:
        raise ValueError(f"seeds_per_problem must be >= 1, got {seeds_per_problem}")
    if q_start.shape != (rows // s, dof) or rows % s != 0:
        raise ValueError(
            f"q_start must have shape (R / seeds_per_problem, dof) = ({rows} / {s}, {dof}), got {q_start.shape}"
        )
    if vmax.shape != (dof,) or amax.shape != (dof,):
        raise ValueError(f"vmax and amax must have shape ({dof},), got {vmax.shape} and {amax.shape}")
    if value.shape != (rows,) or grad.shape != (rows, dof):
        raise ValueError(f"value must be ({rows},) and grad ({rows}, {dof}), got {value.shape} and {grad.shape}")
    dtype = q.dtype
    if dtype not in (wp.float32, wp.float64):
        raise ValueError(f"q must be float32 or float64, got {dtype}")
    for name, arr in (("q_start", q_start), ("vmax", vmax), ("amax", amax), ("value", value), ("grad", grad)):
        if arr.dtype != dtype:
            raise ValueError(f"{name} must have the dtype of q ({dtype}), got {arr.dtype}")
    if not (temperature > 0.0 and math.isfinite(temperature)):
        raise ValueError(f"temperature must be positive and finite, got {temperature}")
    if not (eps > 0.0 and math.isfinite(eps)):
        raise ValueError(f"eps must be positive and finite, got {eps}")
    if not math.isfinite(weight):
        raise ValueError(f"weight must be finite, got {weight}")
    device = device if device is not None else q.device
    inputs = [q, q_start, s, vmax, amax, dtype(weight), dtype(temperature), dtype(eps), int(bool(accumulate))]
    threads = policy.cost_term_threads(rows, dof, device) if term == "time" and dtype == wp.float32 else 1
    if threads > 1 and dof <= TERM_LANES:
        wp.launch_tiled(smooth_time_block_kernel, dim=[rows], block_dim=threads, inputs=inputs, outputs=[value, grad],
                        device=device)
    else:
        wp.launch(kernels[term], dim=rows, inputs=inputs, outputs=[value, grad], device=device)


def smooth_time_error_bound(
    velocity, acceleration, *, temperature: float = DEFAULT_TEMPERATURE, eps: float = DEFAULT_EPS
) -> float:
    """Worst-case overestimate [s] of :data:`smooth_time` (weight 1) over the exact closed-form time.

    For every pair, ``T <= T_s <= T + bound`` with::

        bound = temperature * (ln(2n) + 2 ln(n)) + max(eps / v_min, sqrt(eps / a_min)) + 2 sqrt(eps / a_min)

    Proof sketch: ``smax`` over ``m`` terms lies in ``[max, max + temperature ln m]``
    and ``d_k <= sqrt(delta_k^2 + eps^2) <= d_k + eps`` so each ``x_k`` grows by at
    most ``eps / v_k`` and each ``y_k`` by at most ``sqrt(eps / a_k)``. Hence
    ``u <= U <= u + du`` and ``sqrt(tau_a) <= S <= sqrt(tau_a) + ds``. On the
    region ``U >= S``, ``T(U, S) = U + S^2 / U`` has ``0 <= dT/dU <= 1`` and
    ``0 <= dT/dS <= 2``, so ``0 <= T_s - T <= du + 2 ds``. The ``temperature``
    part is reached only when all terms tie; the ``eps`` part only for moves of
    order ``eps`` (for ``d_k >> eps`` it shrinks like ``eps / (2 sqrt(d_k a_k))``).
    Measured on 5,000 random dual-Panda moves with the defaults (bound 0.054 s):
    median excess 2e-7 s, 99th percentile 2.3 ms, max 6.4 ms, Spearman rank
    correlation with the exact time 0.999999.

    Args:
        velocity: (dof,) velocity limits [rad/s].
        acceleration: (dof,) acceleration limits [rad/s^2].
        temperature: log-sum-exp temperature [s].
        eps: displacement smoothing [rad].

    Returns:
        The bound in seconds.
    """
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    a = np.asarray(acceleration, dtype=np.float64).reshape(-1)
    n = v.size
    sa = math.sqrt(eps / float(a.min()))
    return temperature * (math.log(2 * n) + 2.0 * math.log(n)) + max(eps / float(v.min()), sa) + 2.0 * sa
