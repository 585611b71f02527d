"""Tests of warp_etaik.trajopt (collision-free planning) and kernels/trajopt.py (CPU)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import warp as wp

from warp_etaik import trajopt
from warp_etaik.sequence import straight_line_clear
from warp_etaik.timing import execution_time
from warp_etaik.trajopt import TrajOptOptions, collision_aware_time, plan_collision_free

ktraj = importlib.import_module("warp_etaik.kernels.trajopt")

DEVICE = "cpu"
FAST = dict(num_seeds=4, iterations=50, workers=1, device=DEVICE)  # small but real settings for one CPU core
# UR5 (tool robot) sweeps 4.6 rad of shoulder pan from one side to the other low over its table; the straight
# line dips tool0 about 10 cm into the table for a quarter of the way. The iiwa stays at the system's home.
UR5_START = [2.065, -0.811, 2.114, 1.506, 0.458, -0.956]
UR5_GOAL = [-2.486, -1.048, 1.587, -0.123, 1.763, -1.763]


def _with_ur5(system, ur5) -> np.ndarray:
    q = system.home.copy()
    q[system.reference.dof:] = ur5
    return q


@pytest.fixture(scope="module")
def pairs(ur5_iiwa):
    """(q0, q1), each (5, dof): table pair, free pair, goal in collision, infeasible pair, zero move."""
    s = ur5_iiwa
    table = (_with_ur5(s, UR5_START), _with_ur5(s, UR5_GOAL))
    free = s.sample_configurations(2, seed=1)
    down = s.home.copy()
    down[s.reference.dof + 1] = 1.57  # UR5 upper arm straight down into its table
    # shoulder lift from -1.0 to 3.0 must pass pi/2 (pointing down into the table): no path exists
    far = _with_ur5(s, [-2.0, 3.0, 0.5, -1.0, 1.5, 0.0])
    q0 = np.stack([table[0], free[0], s.home, s.home, s.home])
    q1 = np.stack([table[1], free[1], down, far, s.home])
    return q0, q1


@pytest.fixture(scope="module")
def plans(ur5_iiwa, pairs):
    stats = {}
    res = plan_collision_free(ur5_iiwa, *pairs, stats=stats, **FAST)
    return res, stats


def _dense_distance(system, q: np.ndarray, step: float = 0.005) -> float:
    """Smallest distance over the samples of a trajectory and points between them every ``step`` rad."""
    pts = [q[:1]]
    for a, b in zip(q[:-1], q[1:], strict=True):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        pts.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
    return float(system.min_distance(np.concatenate(pts), device=DEVICE).min())


def _assert_limits(system, tr, tol=5e-3):
    assert np.all(np.abs(tr.qd) <= system.velocity_limits * (1 + tol))
    assert np.all(np.abs(tr.qdd) <= system.acceleration_limits * (1 + tol))
    assert np.all(tr.q >= system.lower - 1e-6) and np.all(tr.q <= system.upper + 1e-6)


def test_table_pair_plans_a_collision_free_detour(ur5_iiwa, pairs, plans):
    s, (q0, q1), (res, stats) = ur5_iiwa, pairs, plans
    assert not straight_line_clear(s, q0[:1], q1[:1], step=0.01)[0]
    r = res[0]
    assert r.success and not r.straight_line_free and r.reason == ""
    assert r.method in ("spline", "linear")
    tr = r.trajectory
    np.testing.assert_allclose(tr.q[0], q0[0], atol=1e-9)
    np.testing.assert_allclose(tr.q[-1], q1[0], atol=1e-9)
    np.testing.assert_allclose(r.path[[0, -1]], np.stack([q0[0], q1[0]]), atol=1e-9)
    assert np.all(np.diff(tr.t) > 0) and np.all(np.diff(tr.t) <= 0.01 + 1e-9)
    assert _dense_distance(s, tr.q) >= 0.0
    straight = execution_time(s, q0[0], q1[0], method="toppra")[0]
    assert straight < r.duration < 2.0 * straight
    assert r.duration == pytest.approx(tr.duration)
    _assert_limits(s, tr)
    assert tr.qd[0] == pytest.approx(np.zeros(s.dof), abs=1e-6) and np.allclose(tr.qd[-1], 0.0, atol=1e-6)
    assert stats["colliding"] == 2 and stats["straight_free"] == 2 and stats["invalid"] == 1


def test_free_pair_equals_straight_line_toppra(ur5_iiwa, pairs, plans):
    (q0, q1), (res, _) = pairs, plans
    t, trajs = execution_time(ur5_iiwa, q0[1], q1[1], method="toppra", return_trajectory=True)
    r = res[1]
    assert r.success and r.straight_line_free and r.method == "straight"
    assert r.duration == t[0]
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(r.trajectory, name), getattr(trajs[0], name))
    _assert_limits(ur5_iiwa, r.trajectory, tol=1e-9)
    assert res[4].success and res[4].duration == 0.0  # zero move


def test_goal_in_collision_and_infeasible_pairs_fail_clearly(ur5_iiwa, pairs, plans):
    res, _ = plans
    bad = res[2]
    assert not bad.success and bad.trajectory is None and bad.path is None and bad.duration == np.inf
    assert bad.reason.startswith("goal in collision (min distance -")
    far = res[3]
    assert not far.success and far.duration == np.inf and far.trajectory is None
    assert far.reason.startswith("no collision-free path among 4 optimised seeds")


def test_batch_independence_and_collision_aware_time(ur5_iiwa, pairs, plans):
    (q0, q1), (res, _) = pairs, plans
    alone = plan_collision_free(ur5_iiwa, q0[0], q1[0], **FAST)[0]
    np.testing.assert_array_equal(alone.path, res[0].path)
    assert alone.duration == res[0].duration
    t = collision_aware_time(ur5_iiwa, q0[1:3], q1[1:3], **FAST)
    assert t[0] == res[1].duration and t[1] == np.inf


def test_invalid_rows_fail_and_bad_arguments_raise(ur5_iiwa):
    s = ur5_iiwa
    nan, out = s.home.copy(), s.home.copy()
    nan[2] = np.nan
    out[0] = s.upper[0] + 0.1
    res = plan_collision_free(s, np.stack([nan, out]), s.home, **FAST)
    assert [r.success for r in res] == [False, False]
    assert res[0].reason == "start contains NaN or inf"
    assert res[1].reason.startswith("start outside the joint limits at ['reference/")
    with pytest.raises(ValueError, match="shape"):
        plan_collision_free(s, np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="batch sizes"):
        plan_collision_free(s, np.tile(s.home, (2, 1)), np.tile(s.home, (3, 1)))
    with pytest.raises(ValueError, match="num_waypoints"):
        plan_collision_free(s, s.home, s.home, num_waypoints=0)
    with pytest.raises(ValueError, match="safety_margin"):
        plan_collision_free(s, s.home, s.home, safety_margin=-0.1)
    with pytest.raises(ValueError, match="substeps"):
        TrajOptOptions(substeps=0)
    assert plan_collision_free(s, np.zeros((0, s.dof)), np.zeros((0, s.dof))) == []


def test_jerk_mode_respects_jerk_limits(ur5_iiwa, pairs):
    s, (q0, q1) = ur5_iiwa, pairs
    res = plan_collision_free(s, q0[:2], q1[:2], jerk=True, **FAST)
    assert all(r.success for r in res)
    t, trajs = execution_time(s, q0[1], q1[1], method="jerk", return_trajectory=True, device=DEVICE)
    assert res[1].duration == pytest.approx(t[0], rel=1e-6)
    for r in res:
        tr = r.trajectory
        _assert_limits(s, tr)
        jerk = np.abs(np.diff(tr.qdd, axis=0)) / np.diff(tr.t)[:, None]
        assert np.all(jerk <= s.jerk_limits * 1.005)
    assert res[0].method == "linear" and _dense_distance(s, res[0].trajectory.q) >= 0.0


def test_path_cost_gradient_matches_finite_differences(ur5_iiwa, pairs):
    """The assembled gradient (collision points -> waypoints, plus smoothness) against central differences."""
    s, (q0, q1) = ur5_iiwa, pairs
    opts = TrajOptOptions(substeps=2, w_smooth=50.0)
    dev = wp.get_device(DEVICE)
    W, seeds = 4, 2
    init = trajopt.initial_paths(s, q0[:1], q1[:1], seeds, W, seed=3)
    bufs = trajopt._TrajOptBuffers(s, 1, seeds, W, opts, dev)
    opt = trajopt._TrajOpt(s, opts, 0.02, dev)
    bufs.q0.assign(q0[:1].astype(np.float32))
    bufs.q1.assign(q1[:1].astype(np.float32))

    def cost(x):
        bufs.x.assign(x.astype(np.float32))
        opt._evaluate(bufs, bufs.x, bufs.cost, bufs.grad, bufs.terms, bufs.min_dist, seeds, True)
        return bufs.cost.numpy().astype(np.float64), bufs.grad.numpy().astype(np.float64), bufs.terms.numpy()

    x = init.reshape(seeds, -1)
    c, g, terms = cost(x)
    assert np.all(terms[:, 0] > 0)  # the straight seed and its neighbour penetrate the table
    rng = np.random.default_rng(0)
    for _ in range(3):
        v = rng.normal(size=x.shape)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        h = 1e-3
        fd = (cost(x + h * v)[0] - cost(x - h * v)[0]) / (2 * h)
        np.testing.assert_allclose(np.sum(g * v, axis=1), fd, rtol=0.03, atol=0.5)


def test_points_and_smoothness_of_the_straight_line(ur5_iiwa, pairs):
    """Collision points lie on the segments; the smoothness of equally spaced straight waypoints is |dq|^2_M."""
    s, (q0, q1) = ur5_iiwa, pairs
    W, S = 5, 3
    dev = wp.get_device(DEVICE)
    x = trajopt.initial_paths(s, q0[:1], q1[:1], 1, W).reshape(1, -1)
    xa = wp.array(x.astype(np.float32), dtype=wp.float32, device=dev)
    a = wp.array(q0[:1].astype(np.float32), dtype=wp.float32, device=dev)
    b = wp.array(q1[:1].astype(np.float32), dtype=wp.float32, device=dev)
    P = (W + 1) * S
    pts = wp.zeros((P, s.dof), dtype=wp.float32, device=dev)
    wp.launch(ktraj.path_points_kernel, dim=(P, s.dof), inputs=[xa, a, b, 1, S], outputs=[pts], device=dev)
    frac = np.arange(1, P + 1) / P
    np.testing.assert_allclose(pts.numpy(), q0[0] + frac[:, None] * (q1[0] - q0[0]), atol=1e-5)
    z = wp.zeros(P, dtype=wp.float32, device=dev)
    metric = wp.array((1.0 / s.velocity_limits**2).astype(np.float32), dtype=wp.float32, device=dev)
    outs = [wp.zeros(1, dtype=wp.float32, device=dev), wp.zeros((1, W * s.dof), dtype=wp.float32, device=dev),
            wp.zeros((1, 2), dtype=wp.float32, device=dev), wp.zeros(1, dtype=wp.float32, device=dev)]
    wp.launch(ktraj.path_cost_kernel, dim=1,
              inputs=[xa, a, b, z, wp.zeros((P, s.dof), dtype=wp.float32, device=dev), z, metric, 1, S, 2.0, 1],
              outputs=outs, device=dev)
    expect = 2.0 * np.sum((q1[0] - q0[0]) ** 2 / s.velocity_limits**2)
    assert outs[0].numpy()[0] == pytest.approx(expect, rel=1e-5)
    np.testing.assert_allclose(outs[1].numpy(), 0.0, atol=1e-3 * expect)  # the straight line is stationary


def test_trajopt_labeler_is_registered(ur5_iiwa, pairs):
    from warp_etaik.dataset import LABELERS, label_pairs

    lab = LABELERS["trajopt"]
    assert lab.collision_aware and lab.options["num_seeds"] == 8
    q0, q1 = pairs
    out = label_pairs("trajopt", ur5_iiwa, q0[[1, 4]], q1[[1, 4]])
    # execution_time's duration without a trajectory sums TOPP-RA's grid formula: equal to the last ulp or so
    assert out.t[0] == pytest.approx(execution_time(ur5_iiwa, q0[1], q1[1], method="toppra")[0], rel=1e-12)
    assert out.t[1] == 0.0
    assert out.extra["plan_success"].tolist() == [True, True]
    assert out.extra["straight_free"].tolist() == [True, True]
