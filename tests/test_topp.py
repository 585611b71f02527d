"""Batched TOPP-RA on Warp (warp_etaik.topp, kernels/toppra.py) against the toppra package and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from warp_etaik.timing import Limits, execution_time, toppra_time_along_path
from warp_etaik.topp import toppra_splines
from warp_etaik.trajopt import limit_ratios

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
    assert toppra_splines([], limits, device=DEVICE) == []
    with pytest.raises(ValueError, match="NaN"):
        toppra_splines([np.stack([q, q * np.nan])], limits, device=DEVICE)
    with pytest.raises(ValueError, match="shape"):
        toppra_splines([np.zeros((3, ur5_iiwa.dof + 1))], limits, device=DEVICE)
    with pytest.raises(ValueError, match="subdivisions"):
        toppra_splines([np.stack([q, q + 0.1])], limits, subdivisions=0, device=DEVICE)
