"""Tests of warp_etaik._src.time.timing and warp_etaik.kernels.time (CPU)."""

from __future__ import annotations

import importlib
import math
import types
import warnings

import numpy as np
import pytest
import warp as wp

from warp_etaik._src.time.limits import Limits
from warp_etaik._src.time.pool import toppra_times
from warp_etaik._src.time.profiles import _double_s_segments
from warp_etaik._src.time.timing import execution_time
from warp_etaik._src.time.toppra_path import toppra_time_along_path
from warp_etaik._src.time.trajectory import TimedTrajectory

# imported by name: ruff's isort sees the package-dir mapped ``warp_etaik.kernels`` as third party
ktime = importlib.import_module("warp_etaik.kernels.time")
kpolicy = importlib.import_module("warp_etaik.kernels.policy")

# Franka Panda (FACTS section 2)
PANDA_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
PANDA_VEL = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACC = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
PANDA_JERK = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
PANDA = Limits(PANDA_VEL, PANDA_ACC, np.full(7, 500.0))  # the paper's data set jerk
DUAL = Limits(np.tile(PANDA_VEL, 2), np.tile(PANDA_ACC, 2), np.tile(PANDA_JERK, 2))
DEVICE = "cpu"


def _random_pairs(n: int, seed: int, lower=PANDA_LOWER, upper=PANDA_UPPER):
    rng = np.random.default_rng(seed)
    return rng.uniform(lower, upper, (n, lower.size)), rng.uniform(lower, upper, (n, lower.size))


def _exact_closed_form(q0, q1, vel, acc):
    """FACTS' formula in float64: T = 1/v_s + v_s/a_s if v_s^2 < a_s else 2/sqrt(a_s); 0 for zero moves."""
    d = np.abs(np.atleast_2d(q1) - np.atleast_2d(q0))
    out = np.zeros(d.shape[0])
    for i, di in enumerate(d):
        if not np.any(di > 0):
            continue
        with np.errstate(divide="ignore"):
            vs = np.min(vel / di)
            as_ = np.min(acc / di)
        out[i] = 1.0 / vs + vs / as_ if vs * vs < as_ else 2.0 / math.sqrt(as_)
    return out


def _cost_term(q, q_start, vel, acc, *, term="time", seeds=1, dtype=wp.float64, **kw):
    a = lambda x: wp.array(np.ascontiguousarray(x), dtype=dtype, device=DEVICE)  # noqa: E731
    rows, dof = q.shape
    value = wp.zeros(rows, dtype=dtype, device=DEVICE)
    grad = wp.zeros((rows, dof), dtype=dtype, device=DEVICE)
    ktime.launch_cost_term(a(q), a(q_start), a(vel), a(acc), value, grad, term=term, seeds_per_problem=seeds, **kw)
    return value.numpy().copy(), grad.numpy().copy()


def _fd_gradient(fun, q, h=1e-6):
    """Fourth-order central finite differences of a row-wise function ``fun(q) -> (R,)``, per column."""
    fd = np.zeros_like(q)
    for k in range(q.shape[1]):
        vals = []
        for step in (-2, -1, 1, 2):
            x = q.copy()
            x[:, k] += step * h
            vals.append(fun(x))
        fd[:, k] = (vals[0] - 8 * vals[1] + 8 * vals[2] - vals[3]) / (12 * h)
    return fd


# ---------------------------------------------------------------------------
# closed form vs TOPP-RA
# ---------------------------------------------------------------------------


def test_closed_form_matches_toppra_on_random_panda_pairs():
    q0, q1 = _random_pairs(200, seed=1)
    t_toppra = execution_time(PANDA, q0, q1, method="toppra")
    t_closed = execution_time(PANDA, q0, q1, method="closed_form", device=DEVICE)
    exact = _exact_closed_form(q0, q1, PANDA_VEL, PANDA_ACC)
    assert t_toppra.shape == (200,) and t_toppra.dtype == np.float64
    # the kernel (float32) computes FACTS' formula
    np.testing.assert_allclose(t_closed, exact, rtol=2e-6)
    rel = (t_toppra - exact) / exact
    assert np.mean(np.abs(rel)) < 1e-3, np.mean(np.abs(rel))
    assert np.max(np.abs(rel)) < 2e-3, np.max(np.abs(rel))
    # TOPP-RA's trajectory is feasible, so it can never beat the time-optimal closed form
    assert np.all(rel > -1e-6), rel.min()


def test_closed_form_dual_arm_and_broadcast():
    q0, q1 = _random_pairs(50, seed=2, lower=np.tile(PANDA_LOWER, 2), upper=np.tile(PANDA_UPPER, 2))
    t = execution_time(DUAL, q0[0], q1, method="closed_form", device=DEVICE)
    np.testing.assert_allclose(t, _exact_closed_form(q0[0], q1, DUAL.velocity, DUAL.acceleration), rtol=2e-6)
    t1 = execution_time(DUAL, q0[3], q1[3], method="closed_form", device=DEVICE)
    assert t1.shape == (1,)


def test_closed_form_kernel_direct_launch():
    q0, q1 = _random_pairs(64, seed=3)
    f = lambda x: wp.array(x, dtype=wp.float32, device=DEVICE)  # noqa: E731
    out = wp.zeros(64, dtype=wp.float32, device=DEVICE)
    wp.launch(ktime.closed_form_time, dim=64, inputs=[f(q0), f(q1), f(PANDA_VEL), f(PANDA_ACC)], outputs=[out])
    np.testing.assert_allclose(out.numpy(), _exact_closed_form(q0, q1, PANDA_VEL, PANDA_ACC), rtol=1e-5)


# ---------------------------------------------------------------------------
# jerk-limited double-S
# ---------------------------------------------------------------------------

# unit move (d = 1 rad on joint 0) so that V, A, J are the path limits; the other joints barely move
JERK_REGIMES = {
    "vel_and_acc_reached": (1.0, 4.0, 100.0),
    "vel_reached_acc_not": (0.5, 10.0, 20.0),
    "acc_reached_vel_not": (10.0, 2.0, 100.0),
    "neither_reached": (10.0, 10.0, 5.0),
}
# 2 % either side of the regime boundaries: peak acceleration limit reached without a velocity limit
# (J^2 = 2 A^3), acceleration limit reached at the velocity limit (V J = A^2), velocity limit reached
JERK_BOUNDARIES = {
    "peak_acc_boundary_below": (10.0, 2.0, 4.0 * 0.98),
    "peak_acc_boundary_above": (10.0, 2.0, 4.0 * 1.02),
    "vel_acc_boundary_below": (1.0, 4.0, 16.0 * 0.98),
    "vel_acc_boundary_above": (1.0, 4.0, 16.0 * 1.02),
    "vel_boundary_below": (1.0 / 0.64 * 0.98, 4.0, 16.0),
    "vel_boundary_above": (1.0 / 0.64 * 1.02, 4.0, 16.0),
}


def _unit_move(vel, acc, jerk):
    lim = Limits([vel, 3.0, 3.0], [acc, 3.0, 3.0], [jerk, 3.0, 3.0])
    q0 = np.array([0.2, -0.1, 0.3])
    q1 = q0 + np.array([1.0, 1e-3, -1e-3])
    return lim, q0, q1


def _jerk_feasible_lp(total, vel, acc, jerk, n=150):
    """Is a rest-to-rest unit move in ``total`` seconds feasible with piecewise-constant jerk on n steps (HiGHS)?"""
    from scipy.optimize import linprog

    h = total / n
    ca = np.zeros(n)
    cv = np.zeros(n)
    cs = np.zeros(n)
    rows_v, rows_a = [], []
    for k in range(n):
        e = np.zeros(n)
        e[k] = 1.0
        cs = cs + cv * h + ca * h * h / 2 + e * h**3 / 6
        cv = cv + ca * h + e * h * h / 2
        ca = ca + e * h
        rows_v.append(cv.copy())
        rows_a.append(ca.copy())
    rv, ra = np.array(rows_v), np.array(rows_a)
    a_ub = np.vstack([rv, -rv, ra, -ra])
    b_ub = np.concatenate([np.full(2 * n, vel), np.full(2 * n, acc)])
    a_eq = np.vstack([cs, cv, ca])
    res = linprog(np.zeros(n), A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=[1.0, 0.0, 0.0], bounds=[(-jerk, jerk)] * n)
    return res.status == 0


@pytest.mark.parametrize("regime", list(JERK_REGIMES) + list(JERK_BOUNDARIES))
def test_jerk_time_in_each_regime(regime):
    vel, acc, jerk = {**JERK_REGIMES, **JERK_BOUNDARIES}[regime]
    lim, q0, q1 = _unit_move(vel, acc, jerk)
    t_kernel = float(execution_time(lim, q0, q1, method="jerk", device=DEVICE)[0])

    # the profile has the structure of its regime
    segs = _double_s_segments(1.0 / vel, 1.0 / acc, 1.0 / jerk)
    durs = [s[0] for s in segs]
    cruise, plateau = durs[3] > 1e-9, durs[1] > 1e-9
    expected = {
        "vel_and_acc_reached": (True, True),
        "vel_reached_acc_not": (True, False),
        "acc_reached_vel_not": (False, True),
        "neither_reached": (False, False),
    }
    if regime in expected:
        assert (cruise, plateau) == expected[regime]
    assert math.isclose(sum(durs), t_kernel, rel_tol=1e-6)
    if regime == "vel_and_acc_reached":  # FACTS: T = T_trapezoid + a_s / j_s
        assert math.isclose(t_kernel, 1.0 / vel + vel / acc + acc / jerk, rel_tol=1e-6)
    if regime == "neither_reached":  # T = 4 (1 / (2 J))^(1/3)
        assert math.isclose(t_kernel, 4.0 * (0.5 / jerk) ** (1.0 / 3.0), rel_tol=1e-6)

    # numerically integrate the bang-bang jerk schedule (steps aligned with the switching times):
    # it reaches s = 1 at rest and stays within every limit
    h_list, j_list = [], []
    for dur, _a0, jk in segs:
        m = max(1, int(math.ceil(dur / 1e-5)))
        h_list.append(np.full(m, dur / m))
        j_list.append(np.full(m, jk))
    h, j_steps = np.concatenate(h_list), np.concatenate(j_list)
    a = np.concatenate([[0.0], np.cumsum(j_steps * h)])
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * h)])
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * h)])
    assert abs(s[-1] - 1.0) < 1e-6, s[-1]
    assert abs(v[-1]) < 1e-9 * vel and abs(a[-1]) < 1e-9 * acc
    assert v.max() <= vel * (1 + 1e-9) and np.abs(a).max() <= acc * (1 + 1e-9)
    assert np.all(v >= -1e-12)  # never moves backwards

    # time optimality against an independent discretised LP (piecewise-constant jerk on 150 steps):
    # infeasible 0.2 % faster, feasible within 0.2 % slower (observed: 0.01-0.03 %)
    assert not _jerk_feasible_lp(0.998 * t_kernel, vel, acc, jerk)
    lo, hi = 0.998 * t_kernel, 1.01 * t_kernel
    assert _jerk_feasible_lp(hi, vel, acc, jerk)
    for _ in range(8):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _jerk_feasible_lp(mid, vel, acc, jerk) else (mid, hi)
    assert hi <= 1.002 * t_kernel, (hi, t_kernel)


def test_jerk_time_limits_and_consistency():
    q0, q1 = _random_pairs(100, seed=4)
    t_trap = execution_time(PANDA, q0, q1, method="closed_form", device=DEVICE)
    t_jerk = execution_time(PANDA, q0, q1, method="jerk", device=DEVICE)
    assert np.all(t_jerk >= t_trap)
    # jerk -> infinity gives the trapezoid back
    stiff = Limits(PANDA_VEL, PANDA_ACC, np.full(7, 1e12))
    np.testing.assert_allclose(execution_time(stiff, q0, q1, method="jerk", device=DEVICE), t_trap, rtol=1e-5)
    # a 500 rad/s^3 jerk limit adds about 1-2 % on full-range moves (FACTS)
    assert 0.005 < np.mean(t_jerk / t_trap - 1) < 0.04
    # sampled jerk-limited trajectories respect velocity, acceleration and jerk limits
    _, trajs = execution_time(PANDA, q0[:5], q1[:5], method="jerk", return_trajectory=True, dt=1e-3)
    for tr, a, b in zip(trajs, q0[:5], q1[:5], strict=True):
        assert np.all(np.abs(tr.qd) <= PANDA_VEL * (1 + 1e-6))
        assert np.all(np.abs(tr.qdd) <= PANDA_ACC * (1 + 1e-6))
        jerk_fd = np.diff(tr.qdd, axis=0) / np.diff(tr.t)[:, None]
        assert np.all(np.abs(jerk_fd) <= PANDA.jerk * (1 + 1e-6))
        np.testing.assert_allclose(tr.q[0], a, atol=1e-12)
        np.testing.assert_allclose(tr.q[-1], b, atol=1e-12)
        assert np.abs(tr.qd[-1]).max() < 1e-9 and np.abs(tr.qdd[-1]).max() < 1e-6


# ---------------------------------------------------------------------------
# zero and tiny moves
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["toppra", "closed_form", "jerk"])
def test_zero_and_tiny_moves(method):
    q0 = np.array([0.3, -0.5, 0.1, -2.0, 0.2, 1.5, 0.7])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # TOPP-RA must not fail on tiny moves
        zero = execution_time(PANDA, q0, q0, method=method, device=DEVICE)
        assert zero.tolist() == [0.0]
        sizes = np.array([1e-12, 1e-9, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3])
        direction = np.array([1.0, -0.5, 0.3, 0.2, -1.0, 0.7, 0.1])
        q1 = q0[None, :] + sizes[:, None] * direction[None, :]
        t = execution_time(PANDA, q0, q1, method=method, device=DEVICE)
    exact = _exact_closed_form(np.broadcast_to(q0, q1.shape), q1, PANDA_VEL, PANDA_ACC)
    assert np.all(t > 0)
    if method == "jerk":
        assert np.all(t >= exact * (1 - 1e-6))
    else:
        np.testing.assert_allclose(t, exact, rtol=1e-5)
    times, trajs = execution_time(PANDA, q0, np.vstack([q0, q1[3]]), method=method, return_trajectory=True)
    assert times[0] == 0.0 and trajs[0].t.tolist() == [0.0] and trajs[0].duration == 0.0
    np.testing.assert_array_equal(trajs[0].q[0], q0)
    assert math.isclose(trajs[1].duration, times[1], rel_tol=1e-5)


# ---------------------------------------------------------------------------
# smooth time term
# ---------------------------------------------------------------------------


def test_smooth_time_gradient_matches_finite_differences_float64():
    rng = np.random.default_rng(5)
    p, s = 3, 4
    starts = rng.uniform(PANDA_LOWER, PANDA_UPPER, (p, 7))
    q = np.repeat(starts, s, axis=0) + rng.uniform(-1.0, 1.0, (p * s, 7))
    q[0] = starts[0] + 1e-5 * rng.standard_normal(7)  # nearly zero move
    q[1] = starts[0] + 0.3 * PANDA_VEL / PANDA_VEL.max()  # tied velocity ratios
    for temperature in (ktime.DEFAULT_TEMPERATURE, 0.05):
        value, grad = _cost_term(q, starts, PANDA_VEL, PANDA_ACC, seeds=s, temperature=temperature)
        fun = lambda x, t=temperature: _cost_term(x, starts, PANDA_VEL, PANDA_ACC, seeds=s, temperature=t)[0]  # noqa: E731
        # rows that move much more than eps: step 1e-4 gives ~1e-12 truncation + round-off
        np.testing.assert_allclose(grad[1:], _fd_gradient(fun, q, h=1e-4)[1:], rtol=0, atol=1e-10)
        # the nearly-zero move varies on the scale eps = 1e-4 rad: needs a step far below it
        np.testing.assert_allclose(grad[0], _fd_gradient(fun, q, h=1e-7)[0], rtol=0, atol=1e-8)
    # row r uses problem r // S: same as explicitly repeated starts with S = 1
    v1, g1 = _cost_term(q, np.repeat(starts, s, axis=0), PANDA_VEL, PANDA_ACC, seeds=1)
    v4, g4 = _cost_term(q, starts, PANDA_VEL, PANDA_ACC, seeds=s)
    np.testing.assert_array_equal(v1, v4)
    np.testing.assert_array_equal(g1, g4)
    # the float32 overload agrees with float64
    v32, g32 = _cost_term(q, starts, PANDA_VEL, PANDA_ACC, seeds=s, dtype=wp.float32)
    # (row 0 moves 1e-5 rad: float32 rounding of q itself changes its gradient by about 1 %)
    np.testing.assert_allclose(v32, v4, rtol=1e-5)
    np.testing.assert_allclose(g32[1:], g4[1:], rtol=1e-3, atol=1e-5 * np.abs(g4).max())
    np.testing.assert_allclose(g32[0], g4[0], rtol=0.05)
    # weight scales, accumulate adds
    vw, gw = _cost_term(q, starts, PANDA_VEL, PANDA_ACC, seeds=s, weight=3.0)
    np.testing.assert_allclose(vw, 3 * v4, rtol=1e-12)
    np.testing.assert_allclose(gw, 3 * g4, rtol=1e-12)
    a = lambda x: wp.array(x, dtype=wp.float64, device=DEVICE)  # noqa: E731
    value, grad = a(np.ones(p * s)), a(np.ones((p * s, 7)))
    ktime.launch_cost_term(
        a(q), a(starts), a(PANDA_VEL), a(PANDA_ACC), value, grad, seeds_per_problem=s, accumulate=True
    )
    np.testing.assert_allclose(value.numpy(), v4 + 1, rtol=1e-12)
    np.testing.assert_allclose(grad.numpy(), g4 + 1, rtol=1e-12)


def test_smooth_time_within_documented_bound():
    rng = np.random.default_rng(6)
    lim = DUAL
    q0, q1 = _random_pairs(400, seed=7, lower=np.tile(PANDA_LOWER, 2), upper=np.tile(PANDA_UPPER, 2))
    q1[:50] = q0[:50] + rng.uniform(-1e-3, 1e-3, (50, 14))  # tiny moves
    q1[50:60] = q0[50:60]  # zero moves
    q1[60:100] = q0[60:100] + rng.uniform(0.1, 1.0, (40, 1)) * lim.velocity  # all velocity ratios tie
    exact = _exact_closed_form(q0, q1, lim.velocity, lim.acceleration)
    for temperature, eps in ((ktime.DEFAULT_TEMPERATURE, ktime.DEFAULT_EPS), (0.02, 1e-3), (1e-3, 1e-6)):
        smooth, _ = _cost_term(q1, q0, lim.velocity, lim.acceleration, temperature=temperature, eps=eps)
        bound = ktime.smooth_time_error_bound(lim.velocity, lim.acceleration, temperature=temperature, eps=eps)
        err = smooth - exact
        assert np.all(err >= -1e-12), err.min()
        assert np.all(err <= bound), (err.max(), bound)
        # typical (untied, non-tiny) pairs are far inside the worst-case bound
        assert np.median(err[100:]) < 0.25 * bound


def test_smooth_time_minimiser_agrees_with_exact():
    rng = np.random.default_rng(8)
    theta = np.linspace(-1.0, 1.0, 4001)
    bound = ktime.smooth_time_error_bound(PANDA_VEL, PANDA_ACC)
    for _ in range(8):
        q0 = rng.uniform(PANDA_LOWER, PANDA_UPPER)
        centre = q0 + rng.uniform(-1.5, 1.5, 7)
        direction = rng.standard_normal(7)
        direction /= np.linalg.norm(direction)
        goals = centre[None, :] + theta[:, None] * direction[None, :]
        exact = _exact_closed_form(np.broadcast_to(q0, goals.shape), goals, PANDA_VEL, PANDA_ACC)
        smooth, grad = _cost_term(goals, q0[None, :], PANDA_VEL, PANDA_ACC, seeds=goals.shape[0])
        i_exact, i_smooth = int(np.argmin(exact)), int(np.argmin(smooth))
        # rigorous: the smooth minimiser is within the bound of the exact optimum (T <= T_s <= T + bound) ...
        gap = exact[i_smooth] - exact[i_exact]
        assert gap <= bound
        # ... in practice within a few milliseconds (observed <= 1.5 ms) and next to it; where the exact
        # minimum is a kink with one shallow side the smooth one slides a few centiradians down that side
        assert gap <= 0.1 * bound, (gap, bound)
        assert abs(theta[i_smooth] - theta[i_exact]) < 0.1, (theta[i_smooth], theta[i_exact])
        # the directional derivative changes sign at the smooth minimiser (interior minima only)
        slope = grad @ direction
        if 0 < i_smooth < theta.size - 1:
            assert slope[i_smooth - 1] <= 0 <= slope[i_smooth + 1]


# ---------------------------------------------------------------------------
# distance term
# ---------------------------------------------------------------------------


def test_distance_term_value_and_gradient():
    rng = np.random.default_rng(9)
    starts = rng.uniform(PANDA_LOWER, PANDA_UPPER, (2, 7))
    q = np.repeat(starts, 5, axis=0) + rng.uniform(-1, 1, (10, 7))
    value, grad = _cost_term(q, starts, PANDA_VEL, PANDA_ACC, term="distance", seeds=5, weight=2.0)
    delta = q - np.repeat(starts, 5, axis=0)
    np.testing.assert_allclose(value, 2.0 * np.sum(delta**2 / PANDA_VEL**2, axis=1), rtol=1e-12)
    fd = _fd_gradient(lambda x: _cost_term(x, starts, PANDA_VEL, PANDA_ACC, term="distance", seeds=5, weight=2.0)[0], q)
    np.testing.assert_allclose(grad, fd, rtol=1e-9, atol=1e-10)


# ---------------------------------------------------------------------------
# trajectories
# ---------------------------------------------------------------------------


def _assert_within_limits(tr: TimedTrajectory, lim: Limits, q0, q1, dt):
    assert np.all(np.abs(tr.qd) <= lim.velocity * (1 + 1e-6)), np.max(np.abs(tr.qd) / lim.velocity)
    assert np.all(np.abs(tr.qdd) <= lim.acceleration * (1 + 1e-6)), np.max(np.abs(tr.qdd) / lim.acceleration)
    np.testing.assert_allclose(tr.q[0], q0, atol=1e-9)
    np.testing.assert_allclose(tr.q[-1], q1, atol=1e-9)
    np.testing.assert_allclose(tr.qd[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.qd[-1], 0.0, atol=1e-6)
    assert tr.t[0] == 0.0 and np.all(np.diff(tr.t) > 0) and np.all(np.diff(tr.t) <= dt * (1 + 1e-9))


def test_toppra_trajectories_respect_limits():
    q0, q1 = _random_pairs(20, seed=10)
    times, trajs = execution_time(PANDA, q0, q1, method="toppra", return_trajectory=True, dt=0.005)
    np.testing.assert_allclose(times, execution_time(PANDA, q0, q1), rtol=1e-12)
    for tr, a, b, t in zip(trajs, q0, q1, times, strict=True):
        _assert_within_limits(tr, PANDA, a, b, 0.005)
        assert tr.duration == t
        # positions stay on the straight line
        s = (tr.q - a) @ (b - a) / np.dot(b - a, b - a)
        np.testing.assert_allclose(tr.q, a + s[:, None] * (b - a), atol=1e-9)
    _, trajs = execution_time(PANDA, q0[:5], q1[:5], method="closed_form", return_trajectory=True, dt=0.005)
    for tr, a, b in zip(trajs, q0[:5], q1[:5], strict=True):
        _assert_within_limits(tr, PANDA, a, b, 0.005)


def test_toppra_time_along_path():
    q0, q1 = _random_pairs(3, seed=11)
    path = np.vstack([q0[0], q1[0], q1[0], q0[1]])  # duplicated waypoint is dropped
    tr = toppra_time_along_path(path, PANDA, dt=0.01)
    seg = execution_time(PANDA, np.vstack([q0[0], q1[0]]), np.vstack([q1[0], q0[1]]))
    assert math.isclose(tr.duration, seg.sum(), rel_tol=1e-9)
    assert np.all(np.abs(tr.qd) <= PANDA_VEL * (1 + 1e-6))
    assert np.all(np.abs(tr.qdd) <= PANDA_ACC * (1 + 1e-6))
    spline = toppra_time_along_path(path, PANDA, interpolation="spline")
    np.testing.assert_allclose(spline.q[[0, -1]], path[[0, -1]], atol=1e-9)
    assert spline.duration < tr.duration  # no stop at the corner
    assert np.all(np.abs(spline.qd) <= PANDA_VEL * 1.01)
    static = toppra_time_along_path(np.vstack([q0[0], q0[0]]), PANDA)
    assert static.duration == 0.0 and static.q.shape == (1, 7)


# ---------------------------------------------------------------------------
# batch labeller
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("context", ["fork", "spawn"])
def test_toppra_times_pool_matches_inline(context):
    q0, q1 = _random_pairs(24, seed=12)
    q1[0] = q0[0]
    inline = toppra_times(q0, q1, PANDA, workers=1)
    pooled = toppra_times(q0, q1, PANDA, workers=2, chunk=5, context=context)
    np.testing.assert_array_equal(inline, pooled)
    assert inline[0] == 0.0
    np.testing.assert_allclose(inline, execution_time(PANDA, q0, q1), rtol=1e-12)


# ---------------------------------------------------------------------------
# duck typing and bad input
# ---------------------------------------------------------------------------


def test_system_duck_typing():
    system = types.SimpleNamespace(
        dof=7, velocity_limits=PANDA_VEL, acceleration_limits=PANDA_ACC, jerk_limits=np.full(7, 500.0)
    )
    q0, q1 = _random_pairs(5, seed=13)
    for method in ("closed_form", "jerk"):
        np.testing.assert_array_equal(
            execution_time(system, q0, q1, method=method), execution_time(PANDA, q0, q1, method=method)
        )
    assert Limits.of(system).dof == 7
    assert Limits.of(system) == PANDA and Limits.of(PANDA) is PANDA
    assert Limits(PANDA_VEL, PANDA_ACC) != PANDA and len({PANDA, Limits.of(system)}) == 1


def test_bad_input_raises():
    q0, q1 = _random_pairs(4, seed=14)
    with pytest.raises(ValueError, match="positive"):
        Limits(PANDA_VEL, -PANDA_ACC)
    with pytest.raises(ValueError, match="positive"):
        Limits(np.zeros(7), PANDA_ACC)
    with pytest.raises(ValueError, match="entries"):
        Limits(PANDA_VEL, PANDA_ACC[:6])
    with pytest.raises(ValueError, match="finite"):
        Limits(np.full(7, np.nan), PANDA_ACC)
    with pytest.raises(ValueError, match="shape"):
        execution_time(PANDA, q0[:, :6], q1[:, :6])
    with pytest.raises(ValueError, match="batch sizes"):
        execution_time(PANDA, q0[:3], q1[:2])
    bad = q1.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        execution_time(PANDA, q0, bad, method="closed_form")
    bad[1, 2] = 1e39  # beyond float32: a ValueError, not an overflow warning from the kernels' cast
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for method in ("closed_form", "jerk", "toppra"):
            with pytest.raises(ValueError, match=r"q1: row 1, joint 2 is 1e\+39, beyond 1e\+06"):
                execution_time(PANDA, q0, bad, method=method)
        with pytest.raises(ValueError, match="q0: row 1, joint 2"):
            toppra_times(bad, q1, PANDA)
    with pytest.raises(ValueError, match="method"):
        execution_time(PANDA, q0, q1, method="bogus")
    with pytest.raises(ValueError, match="jerk"):
        execution_time(Limits(PANDA_VEL, PANDA_ACC), q0, q1, method="jerk")
    with pytest.raises(ValueError, match="dt"):
        execution_time(PANDA, q0, q1, dt=0.0)
    with pytest.raises(ValueError, match="dof"):
        execution_time(types.SimpleNamespace(dof=6, velocity_limits=PANDA_VEL, acceleration_limits=PANDA_ACC), q0, q1)
    with pytest.raises(ValueError, match="velocity_limits"):
        execution_time(object(), q0, q1)
    with pytest.raises(ValueError, match="workers"):
        toppra_times(q0, q1, PANDA, workers=0)
    with pytest.raises(ValueError, match="interpolation"):
        toppra_time_along_path(q0, PANDA, interpolation="bezier")
    with pytest.raises(ValueError, match="shape"):
        toppra_time_along_path(q0[:, :5], PANDA)
    with pytest.raises(ValueError, match="temperature"):
        _cost_term(q1, q0, PANDA_VEL, PANDA_ACC, temperature=0.0)
    with pytest.raises(ValueError, match="q_start"):
        _cost_term(q1, q0[:3], PANDA_VEL, PANDA_ACC, seeds=2)
    with pytest.raises(ValueError, match="dtype"):
        a32 = wp.zeros((4, 7), dtype=wp.float32, device=DEVICE)
        a64 = wp.zeros((4, 7), dtype=wp.float64, device=DEVICE)
        v64 = wp.zeros(7, dtype=wp.float64, device=DEVICE)
        ktime.launch_cost_term(a32, a64, v64, v64, wp.zeros(4, dtype=wp.float64), a64)


@pytest.mark.parametrize("method", ["toppra", "closed_form", "jerk"])
def test_goal_outside_the_joint_limits_is_refused(ur5_iiwa, method):
    """A system with position limits refuses a start or goal outside them, naming the joint; limits alone
    (no positions) and configurations on a limit (within float32 rounding) are timed."""
    q0 = 0.5 * (ur5_iiwa.lower + ur5_iiwa.upper)
    q1 = q0.copy()
    k = 3
    q1[k] = ur5_iiwa.upper[k] + 0.1
    name = ur5_iiwa.joint_names[k]
    with pytest.raises(ValueError, match=rf"q1 row 1 is outside the joint limits: joint '{name}' = "):
        execution_time(ur5_iiwa, q0, np.stack([q0, q1]), method=method)
    with pytest.raises(ValueError, match=rf"q0 row 0 .*joint '{name}'"):
        execution_time(ur5_iiwa, q1, q0, method=method)
    assert execution_time(Limits.of(ur5_iiwa), q0, q1, method=method)[0] > 0  # no position limits to check
    edge = ur5_iiwa.upper.astype(np.float32).astype(np.float64)  # float32 solver output on every upper limit
    assert execution_time(ur5_iiwa, q0, edge, method=method)[0] > 0


@pytest.mark.parametrize("dof", [7, 13, 16])
@pytest.mark.parametrize("accumulate", [False, True])
def test_smooth_time_block_kernel_matches_the_float64_kernel(dof, accumulate, monkeypatch, tiled_launches):
    """The float32 smooth time with one block of threads a row (joints as tile lanes, padding masked) against the
    float64 one-thread kernel: value and gradient, overwriting and accumulating, several rows per problem."""
    rng = np.random.default_rng(dof)
    vel, acc = rng.uniform(1.0, 3.0, dof), rng.uniform(3.0, 12.0, dof)
    seeds, problems = 3, 4
    q_start = rng.uniform(-2, 2, (problems, dof))
    q = np.repeat(q_start, seeds, 0) + rng.normal(scale=0.8, size=(problems * seeds, dof))
    q[0, :] = q_start[0]  # a zero move: every joint inside the smoothing
    v64, g64 = _cost_term(q, q_start, vel, acc, seeds=seeds, weight=2.5)
    monkeypatch.setattr(kpolicy, "cost_term_threads", lambda rows, n, device: kpolicy.TERM_BLOCK)
    a = lambda x: wp.array(np.ascontiguousarray(x), dtype=wp.float32, device=DEVICE)  # noqa: E731
    value, grad = a(np.full(q.shape[0], 0.25)), a(np.full(q.shape, 0.5))
    ktime.launch_cost_term(a(q), a(q_start), a(vel), a(acc), value, grad, term="time", seeds_per_problem=seeds,
                           weight=2.5, accumulate=accumulate)
    assert tiled_launches == [ktime.smooth_time_block_kernel]
    base = (0.25, 0.5) if accumulate else (0.0, 0.0)
    np.testing.assert_allclose(value.numpy() - base[0], v64, rtol=2e-6, atol=1e-6)
    np.testing.assert_allclose(grad.numpy() - base[1], g64, rtol=1e-4, atol=1e-5 * np.abs(g64).max())
