"""Batched TOPP-RA on Warp (warp_etaik._src.time.topp, kernels/toppra.py) against the toppra package and closed
forms."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warp_etaik._src.plan.retime import limit_ratios
from warp_etaik._src.time.limits import Limits
from warp_etaik._src.time.timing import execution_time
from warp_etaik._src.time.topp import _solve, spline_path, toppra_splines
from warp_etaik._src.time.toppra_path import toppra_time_along_path
from warp_etaik.kernels.toppra import toppra_kernel

DEVICE = "cpu"


def _random_paths(system, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.integers(3, 20))
        ends = rng.uniform(0.5 * system.lower, 0.5 * system.upper, size=(2, system.dof))
        s = np.linspace(0.0, 1.0, k)[:, None]
        bump = 0.3 * np.sin(np.pi * s * rng.integers(1, 4)) * rng.normal(size=system.dof)
        out.append(ends[0] + s * (ends[1] - ends[0]) + bump)
    return out


@pytest.fixture(scope="module")
def limits(ur5_iiwa):
    return Limits.of(ur5_iiwa)


def test_spline_durations_match_toppra(ur5_iiwa, limits):
    paths = _random_paths(ur5_iiwa, 12, seed=3)
    ref = np.array([toppra_time_along_path(p, limits, interpolation="spline").duration for p in paths])
    ours = toppra_splines(paths, limits, subdivisions=32, retries=0, tolerance=1e9, device=DEVICE)
    rel = np.array([tr.duration for tr in ours]) / ref - 1.0
    # both are discretisations of the same continuous optimum (toppra's grid is adaptive, ours uniform)
    assert np.mean(np.abs(rel)) < 4e-3
    assert np.max(np.abs(rel)) < 2e-2
    # a finer grid moves towards the common optimum, never away from it
    coarse = toppra_splines(paths, limits, subdivisions=8, retries=0, tolerance=1e9, device=DEVICE)
    rel_coarse = np.array([tr.duration for tr in coarse]) / ref - 1.0
    assert np.mean(np.abs(rel)) < np.mean(np.abs(rel_coarse))


def _toppra_same_grid(path, grid, limits) -> tuple[float, np.ndarray]:
    """The toppra package (Seidel LPs) on our spline and grid: (duration, sd^2 at the grid points)."""
    import toppra.algorithm as talgo
    import toppra.constraint as tcon
    import toppra.interpolator as tinterp

    spline = tinterp.SplineInterpolator(path.knots, path.nodes)
    cons = [tcon.JointVelocityConstraint(limits.velocity), tcon.JointAccelerationConstraint(limits.acceleration)]
    inst = talgo.TOPPRA(cons, spline, gridpoints=grid, solver_wrapper="seidel")
    inst.compute_parameterization(0.0, 0.0)
    sd = np.asarray(inst.problem_data.sd_vec)
    return float(np.sum(2.0 * np.diff(grid) / (sd[:-1] + sd[1:]))), sd**2


def _still_joint_path(system, seed: int) -> np.ndarray:
    """A path that stops in the middle (it goes out and back on two joints) while the others stand still."""
    q = system.home.copy()
    far = q.copy()
    far[[1, system.dof - 2]] += [0.6, -0.4]
    mid = 0.5 * (q + far) + 0.05 * np.random.default_rng(seed).normal(size=system.dof) * (np.arange(system.dof) < 3)
    return np.stack([q, mid, far, mid, q])


def test_same_grid_matches_toppra_exactly(ur5_iiwa, limits):
    """On the same spline and grid, the closed-form stage LPs equal toppra's Seidel solver."""
    paths = _random_paths(ur5_iiwa, 4, seed=9) + [_still_joint_path(ur5_iiwa, 1)]
    splines = [spline_path(p, limits) for p in paths]
    grids = [s.grid(129, 8) for s in splines]
    n = len(paths)
    dur, xs = _solve(splines, grids, np.tile(limits.velocity, (n, 1)), np.tile(limits.acceleration, (n, 1)),
                     DEVICE)
    for s, g, d, x in zip(splines, grids, dur, xs, strict=True):
        ref_d, ref_x = _toppra_same_grid(s, g, limits)
        assert np.isfinite(d)
        np.testing.assert_allclose(d, ref_d, rtol=1e-6)
        np.testing.assert_allclose(x, ref_x, rtol=1e-5, atol=1e-9 * ref_x.max())


def test_non_finite_derivative_fails_the_path():
    dof, n = 2, 5
    qs = np.ones((n, dof))
    qs[2, 1] = np.nan
    args = [wp.array(np.linspace(0.0, 1.0, n), dtype=wp.float64), wp.array(qs, dtype=wp.float64),
            wp.zeros((n, dof), dtype=wp.float64), wp.array([0, n], dtype=wp.int32),
            wp.array(np.ones((1, dof)), dtype=wp.float64), wp.array(np.ones((1, dof)), dtype=wp.float64)]
    out = [wp.zeros(n, dtype=wp.float64), wp.zeros(n, dtype=wp.float64), wp.zeros(1, dtype=wp.float64)]
    wp.launch(toppra_kernel, dim=1, inputs=args, outputs=out, device=DEVICE)
    assert np.isinf(out[2].numpy()[0])
    qs[2, 1] = 1.0
    args[1] = wp.array(qs, dtype=wp.float64)
    wp.launch(toppra_kernel, dim=1, inputs=args, outputs=out, device=DEVICE)
    # 1 rad at 1 rad/s and 1 rad/s^2 from rest to rest: the triangular profile, 2 s exactly
    np.testing.assert_allclose(out[2].numpy()[0], 2.0, rtol=1e-6)


def test_samples_respect_limits_and_end_at_the_waypoints(ur5_iiwa, limits):
    paths = _random_paths(ur5_iiwa, 8, seed=5)
    tol = 5e-3
    for p, tr in zip(paths, toppra_splines(paths, limits, tolerance=tol, device=DEVICE), strict=True):
        assert tr is not None
        rv, ra, _ = limit_ratios(tr, limits.velocity, limits.acceleration)
        assert max(rv, ra) <= 1.0 + tol
        np.testing.assert_array_equal(tr.q[0], p[0])
        np.testing.assert_array_equal(tr.q[-1], p[-1])
        assert np.all(np.diff(tr.t) > 0.0)
        # rest to rest, and positions follow the velocities (trapezoidal integration of qd)
        np.testing.assert_allclose(tr.qd[[0, -1]], 0.0, atol=1e-9)
        integ = p[0] + np.concatenate([np.zeros((1, p.shape[1])), np.cumsum(
            0.5 * (tr.qd[1:] + tr.qd[:-1]) * np.diff(tr.t)[:, None], axis=0)])
        np.testing.assert_allclose(integ, tr.q, atol=2e-3)
        # and the accelerations follow the velocities (qdd is piecewise smooth: compare in the median)
        fd = np.diff(tr.qd, axis=0) / np.diff(tr.t)[:, None]
        mid = 0.5 * (tr.qdd[1:] + tr.qdd[:-1])
        scale = limits.acceleration[None, :]
        assert np.median(np.abs(fd - mid) / scale) < 1e-2


def test_straight_line_matches_the_closed_form_and_toppra(ur5_iiwa, limits):
    rng = np.random.default_rng(7)
    q0 = ur5_iiwa.sample_configurations(6, seed=11)
    q1 = q0 + rng.uniform(-1.5, 1.5, size=q0.shape)
    paths = [np.stack([a, b]) for a, b in zip(q0, q1, strict=True)]
    ours = np.array([tr.duration for tr in toppra_splines(paths, limits, device=DEVICE)])
    closed = execution_time(limits, q0, q1, method="closed_form")
    ref = execution_time(limits, q0, q1, method="toppra")
    np.testing.assert_allclose(ours, closed, rtol=2e-3)
    np.testing.assert_allclose(ours, ref, rtol=2e-3)


def test_degenerate_and_bad_paths(ur5_iiwa, limits):
    q = ur5_iiwa.home
    still, moving = toppra_splines([q[None, :], np.stack([q, q, q + 0.1])], limits, device=DEVICE)
    assert still.duration == 0.0 and still.q.shape == (1, ur5_iiwa.dof)
    assert moving.duration > 0.0
    stop = toppra_splines([_still_joint_path(ur5_iiwa, 2)], limits, device=DEVICE)[0]
    assert stop is not None and stop.duration > 0.0
    assert toppra_splines([], limits, device=DEVICE) == []
    # a waypoint within round-off of its neighbour is the same waypoint: the same timing as dropping it
    # exactly, and the path still ends on its last waypoint bit for bit
    near = q + 0.1 + 1e-13
    exact, rounded = toppra_splines([np.stack([q, q + 0.05, q + 0.1]), np.stack([q, q + 0.05, q + 0.1, near])],
                                    limits, device=DEVICE)
    assert rounded.duration == pytest.approx(exact.duration, rel=1e-9)
    np.testing.assert_array_equal(rounded.q[-1], near)
    with pytest.raises(ValueError, match="NaN"):
        toppra_splines([np.stack([q, q * np.nan])], limits, device=DEVICE)
    with pytest.raises(ValueError, match="shape"):
        toppra_splines([np.zeros((3, ur5_iiwa.dof + 1))], limits, device=DEVICE)
    with pytest.raises(ValueError, match="subdivisions"):
        toppra_splines([np.stack([q, q + 0.1])], limits, subdivisions=0, device=DEVICE)
