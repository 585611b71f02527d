"""Tests of warp_etaik._src.plan (the collision-free planner) (collision-free planning) and kernels/trajopt.py (CPU)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import reference as ref
import warp as wp

from warp_etaik._src.ik.sequence import straight_line_clear
from warp_etaik._src.plan import optimise
from warp_etaik._src.plan.options import TrajOptOptions
from warp_etaik._src.plan.trajopt import collision_aware_time, plan_collision_free
from warp_etaik._src.time.timing import execution_time
from warp_etaik._src.time.toppra_path import toppra_time_along_path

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


def test_warp_timed_detour_matches_the_toppra_package(ur5_iiwa, plans):
    res = plans[0][0]
    assert res.success and res.method == "spline"
    ref = toppra_time_along_path(res.path, ur5_iiwa, interpolation="spline")
    # same spline, same constraints; the two grids differ (and ours may have re-timed an overshoot)
    assert abs(res.duration / ref.duration - 1.0) < 0.03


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
    with pytest.raises(ValueError, match="timing"):
        TrajOptOptions(timing="cuda")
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
    init = optimise.initial_paths(s, q0[:1], q1[:1], seeds, W, seed=3)
    bufs = optimise._TrajOptBuffers(s, 1, seeds, W, opts, dev)
    opt = optimise._TrajOpt(s, opts, 0.02, dev)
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
        # float32 costs of a few hundred: central differences agree to about 0.1% (a gradient scaled by 1.01 fails)
        np.testing.assert_allclose(np.sum(g * v, axis=1), fd, rtol=5e-3, atol=1e-3 * np.abs(fd).max())


def test_points_and_smoothness_of_the_straight_line(ur5_iiwa, pairs):
    """Collision points lie on the segments; the smoothness of equally spaced straight waypoints is |dq|^2_M."""
    s, (q0, q1) = ur5_iiwa, pairs
    W, S = 5, 3
    dev = wp.get_device(DEVICE)
    x = optimise.initial_paths(s, q0[:1], q1[:1], 1, W).reshape(1, -1)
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


def test_path_cost_assembly_matches_finite_differences(ur5_iiwa, pairs):
    """Smoothness and the chain rule from collision points to waypoints, exactly: with linear point costs
    ``a_p . point_p(x)`` (so each point's joint gradient is the constant ``a_p``), the kernel's waypoint gradient
    must equal central differences of a float64 numpy path cost at a curved, non-straight path."""
    s, (q0, q1) = ur5_iiwa, pairs
    W, S, R, w_smooth = 3, 2, 2, 7.0
    dof, P = s.dof, (W + 1) * S
    rng = np.random.default_rng(5)
    x = optimise.initial_paths(s, q0[:1], q1[:1], R, W, seed=1).reshape(R, -1) + rng.normal(0, 0.2, (R, W * dof))
    a = rng.normal(size=(R, P, dof))
    metric = 1.0 / s.velocity_limits**2

    def parts(xf):  # (R, W * dof) -> smoothness (R,), linear point cost (R,)
        nodes = np.concatenate([np.broadcast_to(q0[:1], (len(xf), 1, dof)), xf.reshape(len(xf), W, dof),
                                np.broadcast_to(q1[:1], (len(xf), 1, dof))], axis=1)
        dq = np.diff(nodes, axis=1)  # (R, W + 1, dof): segment k from node k to node k + 1
        frac = np.arange(1, S + 1) / S
        pts = (nodes[:, :-1, None] + frac[None, None, :, None] * dq[:, :, None]).reshape(len(xf), P, dof)
        return w_smooth * (W + 1) * np.sum(metric * dq**2, axis=(1, 2)), np.sum(a * pts, axis=(1, 2))

    dev = wp.get_device(DEVICE)
    f32 = lambda v: wp.array(np.asarray(v, dtype=np.float32), dtype=wp.float32, device=dev)  # noqa: E731
    outs = [wp.zeros(R, dtype=wp.float32, device=dev), wp.zeros((R, W * dof), dtype=wp.float32, device=dev),
            wp.zeros((R, 2), dtype=wp.float32, device=dev), wp.zeros(R, dtype=wp.float32, device=dev)]
    z = wp.zeros(R * P, dtype=wp.float32, device=dev)
    wp.launch(ktraj.path_cost_kernel, dim=R,
              inputs=[f32(x), f32(q0[:1]), f32(q1[:1]), z, f32(a.reshape(R * P, dof)), z, f32(metric), R, S,
                      w_smooth, 1], outputs=outs, device=dev)
    np.testing.assert_allclose(outs[2].numpy()[:, 1], parts(x)[0], rtol=1e-5)
    fd = ref.central_difference(lambda xf: sum(parts(xf)), x, h=1e-6)
    fd_smooth = ref.central_difference(lambda xf: parts(xf)[0], x, h=1e-6)
    assert np.abs(fd_smooth).max() > 0.1 * np.abs(fd).max()  # neither part hides the other
    np.testing.assert_allclose(outs[1].numpy(), fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


def test_trajopt_labeler_is_registered(ur5_iiwa, pairs):
    from warp_etaik.apps.dataset import LABELERS, label_pairs

    lab = LABELERS["trajopt"]
    assert lab.collision_aware and lab.options["num_seeds"] == 8
    q0, q1 = pairs
    out = label_pairs("trajopt", ur5_iiwa, q0[[1, 4]], q1[[1, 4]])
    # execution_time's duration without a trajectory sums TOPP-RA's grid formula: equal to the last ulp or so
    assert out.t[0] == pytest.approx(execution_time(ur5_iiwa, q0[1], q1[1], method="toppra")[0], rel=1e-12)
    assert out.t[1] == 0.0
    assert out.extra["plan_success"].tolist() == [True, True]
    assert out.extra["straight_free"].tolist() == [True, True]


# ---------------------------------------------------------------------------
# evaluation support (Table exp_2), straight-line statistics of data sets, split metrics
# ---------------------------------------------------------------------------


def test_execution_times_straight_and_collision_free(ur5_iiwa, pairs, plans):
    import warp_etaik as we
    from warp_etaik._src.plan.trajopt import execution_times_straight_and_collision_free

    s, (q0, q1), (res, _) = ur5_iiwa, pairs, plans
    assert "execution_times_straight_and_collision_free" in we.__all__
    assert we.execution_times_straight_and_collision_free is execution_times_straight_and_collision_free
    et = execution_times_straight_and_collision_free(s, q0[:3], q1[:3], **FAST)  # table, free, goal in collision
    # column 1: straight-line TOPP-RA whether or not the line collides (inline TOPP-RA as the reference)
    np.testing.assert_allclose(et.straight, execution_time(s, q0[:3], q1[:3], method="toppra"), rtol=1e-12)
    # straight-line collision flags against the dense check of warp_etaik._src.ik.sequence
    clear = straight_line_clear(s, q0[:2], q1[:2], step=0.01)
    assert et.straight_collides.tolist() == [not clear[0], not clear[1], True] == [True, False, True]
    # column 2: the planner's detour where the line collides (same answer as planning the pair alone) ...
    assert et.collision_free[0] == res[0].duration and et.collision_free[0] > et.straight[0]
    assert et.plans[0].success and _dense_distance(s, et.plans[0].trajectory.q) >= 0.0
    # ... the straight-line time where it is free ...
    assert et.collision_free[1] == et.straight[1]
    assert et.collision_free[1] == pytest.approx(res[1].duration, rel=1e-12)
    # ... and NaN with a failure flag and the planner's reason where planning fails
    assert et.failed.tolist() == [False, False, True] and np.isnan(et.collision_free[2])
    assert et.reasons[2].startswith("goal in collision") and et.reasons[:2] == ["", ""]
    sm = et.summary()
    assert (sm["rows"], sm["failed"], sm["straight_colliding"]) == (3, 1, 2)
    assert sm["mean_straight_s"] == pytest.approx((et.straight[0] + et.straight[1]) / 2)
    assert sm["mean_collision_free_s"] == pytest.approx((res[0].duration + et.straight[1]) / 2)
    assert sm["mean_detour"] == pytest.approx((res[0].duration / et.straight[0] + 1.0) / 2)
    assert et.summary([1])["mean_detour"] == 1.0 and et.summary([2])["mean_straight_s"] is None


class _FakeModel:
    """A 'model' predicting closed-form time plus a fixed per-row distortion (deterministic)."""

    def __init__(self, system):
        self.system = system

    def predict(self, q0, q1):
        t = execution_time(self.system, q0, q1, method="closed_form")
        return t * (1.0 + 0.3 * np.sin(7.0 * np.asarray(q1, dtype=np.float64)[:, 0]))


def _spearman(a, b):
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def _brute_rank(tg, pg, use, keep_pair):
    agree = []
    for s in range(tg.shape[0]):
        for i in range(tg.shape[1]):
            for j in range(i + 1, tg.shape[1]):
                if not (use[s, i] and use[s, j] and keep_pair(s, i, j)) or abs(tg[s, i] - tg[s, j]) <= 1e-6:
                    continue
                dp, dt = pg[s, i] - pg[s, j], tg[s, i] - tg[s, j]
                agree.append(0.5 if dp == 0 else float((dp > 0) == (dt > 0)))
    return float(np.mean(agree)), len(agree)


def test_metrics_split_into_free_and_colliding_pairs(ur5_iiwa):
    from warp_etaik.apps.time_metrics import evaluate_predictors, format_metrics

    s = ur5_iiwa
    rng = np.random.default_rng(5)
    N, S, G = 300, 12, 6
    q0, q1 = rng.uniform(s.lower, s.upper, (N, s.dof)), rng.uniform(s.lower, s.upper, (N, s.dof))
    free = rng.random(N) < 0.6
    cf = execution_time(s, q0, q1, method="closed_form")
    t = cf * np.where(free, 1.0, 1.0 + rng.uniform(0.0, 0.5, N))  # detours only where the line collides
    starts, goals = rng.uniform(s.lower, s.upper, (S, s.dof)), rng.uniform(s.lower, s.upper, (S, G, s.dof))
    a, b = np.repeat(starts, G, axis=0), goals.reshape(S * G, -1)
    rfree = rng.random((S, G)) < 0.5
    rok = rng.random((S, G)) < 0.85
    tg = execution_time(s, a, b, method="closed_form").reshape(S, G) * np.where(rfree, 1.0, 1.3)
    meta = {"limits": {"velocity": s.velocity_limits.tolist(), "acceleration": s.acceleration_limits.tolist(),
                       "jerk": None}}
    model = _FakeModel(s)
    m = evaluate_predictors(model, meta, q0, q1, t, straight_free=free,
                            rank_set=(starts, goals, tg, {"straight_free": rfree, "plan_success": rok}))
    p = model.predict(q0, q1)
    pg = model.predict(a, b).reshape(S, G)
    cg = execution_time(s, a, b, method="closed_form").reshape(S, G)
    # whole set: failed rank goals are left out
    acc, n = _brute_rank(tg, pg, rok, lambda *_: True)
    assert m["model"]["rank_acc"] == pytest.approx(acc) and m["ranking"]["pairs"] == n
    for split, rows, pair in (("straight_free", free, lambda s_, i, j: rfree[s_, i] and rfree[s_, j]),
                              ("straight_colliding", ~free, lambda s_, i, j: not (rfree[s_, i] and rfree[s_, j]))):
        sm = m["split"][split]
        assert sm["val_pairs"] == rows.sum()
        assert sm["model"]["mae_s"] == pytest.approx(np.mean(np.abs(p[rows] - t[rows])))
        assert sm["model"]["mape_pct"] == pytest.approx(100 * np.mean(np.abs(p[rows] - t[rows]) / t[rows]))
        assert sm["model"]["spearman"] == pytest.approx(_spearman(p[rows], t[rows]), abs=1e-12)
        assert sm["closed_form"]["mae_s"] == pytest.approx(np.mean(np.abs(cf[rows] - t[rows])), rel=1e-5)
        acc, n = _brute_rank(tg, pg, rok, pair)
        assert sm["model"]["rank_acc"] == pytest.approx(acc) and sm["ranking"]["pairs"] == n > 0
        assert sm["closed_form"]["rank_acc"] == pytest.approx(_brute_rank(tg, cg, rok, pair)[0])
        assert sm["ranking"]["kind"] == "same_start"
    text = format_metrics(m)
    assert "straight line free: " in text and "straight line collides: " in text
    # old data: a rank set without columns ranks random held-out rows in the splits; no flags, no split
    m_old = evaluate_predictors(model, meta, q0, q1, t, straight_free=free, rank_set=(starts, goals, tg))
    assert m_old["ranking"]["kind"] == "same_start" and m_old["split"]["straight_free"]["ranking"]["kind"] == \
        "random_rows"
    assert m_old["split"]["straight_colliding"]["model"]["mae_s"] == m["split"]["straight_colliding"]["model"]["mae_s"]
    assert "split" not in evaluate_predictors(model, meta, q0, q1, t, rank_set=(starts, goals, tg))


@pytest.fixture(scope="module")
def trajopt_data(ur5_iiwa, tmp_path_factory):
    from warp_etaik._src.plan.trajopt import register_trajopt_labeler
    from warp_etaik.apps.dataset import build_dataset

    register_trajopt_labeler("trajopt_test", num_seeds=4, iterations=50, device=DEVICE)
    out = str(tmp_path_factory.mktemp("trajopt_data"))
    meta = build_dataset(ur5_iiwa, out, pairs=12, labels="trajopt_test", seed=3, shard_size=6, workers=1,
                         rank_starts=2, rank_goals=3, progress=False, local_fraction=0.0, check_pairs=4)
    return out, meta


def test_trajopt_dataset_reports_straight_line_collisions(ur5_iiwa, trajopt_data, capsys):
    import json
    import os

    from warp_etaik.apps.dataset import build_dataset
    from warp_etaik.apps.dataset_cli import _print_summary
    from warp_etaik.apps.dataset_files import load_dataset, load_rank_set

    s, (folder, meta) = ur5_iiwa, trajopt_data
    q0, q1, t, _, cols = load_dataset(folder, columns=True, drop_failed=False)
    free, ok = cols["straight_free"].astype(bool), cols["plan_success"].astype(bool)
    np.testing.assert_array_equal(free, straight_line_clear(s, q0, q1, step=0.01))  # the flag is the dense check
    np.testing.assert_allclose(cols["straight_time"], execution_time(s, q0, q1, method="closed_form"), rtol=1e-5)
    sl = meta["straight_line"]
    assert sl["pairs"] == 12 and sl["colliding"] == (~free).sum() >= 1 and sl["failed"] == (~ok).sum()
    assert sl["colliding_fraction"] == pytest.approx((~free).mean())
    planned = ~free & ok
    assert sl["planned_colliding"] == planned.sum() >= 1
    assert sl["mean_detour_colliding"] == pytest.approx(np.mean(t[planned] / cols["straight_time"][planned]))
    assert sl["mean_detour_colliding"] > 1.0
    assert sl["mean_detour_all"] == pytest.approx(np.mean(t[ok] / cols["straight_time"][ok]))
    _print_summary(meta, 1.0)
    text = capsys.readouterr().out
    assert f"straight line collides for {100 * (~free).mean():.1f}% of pairs" in text
    assert f"{sl['mean_detour_colliding']:.4f} over the {planned.sum()} planned colliding pairs" in text
    # the rank set keeps the planner's per-pair columns; its old 3-tuple reading is unchanged
    starts, goals, tg, extra = load_rank_set(folder, columns=True)
    assert extra["straight_free"].shape == tg.shape == (2, 3)
    np.testing.assert_array_equal(extra["straight_free"].ravel(),
                                  straight_line_clear(s, np.repeat(starts, 3, axis=0), goals.reshape(6, -1), step=0.01))
    assert len(load_rank_set(folder)) == 3
    # a folder written before the statistics existed: resuming recomputes them from the shards
    with open(os.path.join(folder, "meta.json")) as f:
        old = json.load(f)
    old.pop("straight_line")
    for info in old["shards"].values():
        info.pop("straight_line")
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump(old, f)
    again = build_dataset(s, folder, pairs=12, labels="trajopt_test", seed=3, shard_size=6, workers=1,
                          rank_starts=2, rank_goals=3, progress=False, local_fraction=0.0, check_pairs=4)
    assert again["straight_line"] == sl


def test_train_reports_split_metrics(trajopt_data, capsys):
    import argparse

    from warp_etaik._src.time.time_model import TimeModel
    from warp_etaik.apps.dataset_files import load_dataset
    from warp_etaik.apps.train_cli import add_train_arguments, run_train

    folder, _ = trajopt_data
    out = folder + "-model.pt"
    args = add_train_arguments(argparse.ArgumentParser()).parse_args(
        ["--data", folder, "--out", out, "--epochs", "2", "--width", "8", "--depth", "1", "--val-fraction", "0.5",
         "--device", "cpu", "--quiet"])
    assert run_train(args) == 0
    text = capsys.readouterr().out
    assert "straight line free: " in text and "straight line collides: " in text
    m = TimeModel.load(out).metrics
    _, _, t, _, cols = load_dataset(folder, columns=True)
    assert m["split"]["straight_free"]["val_pairs"] + m["split"]["straight_colliding"]["val_pairs"] == m["val_pairs"]
    assert m["ranking"]["kind"] == "same_start" and m["split"]["straight_colliding"]["ranking"]["kind"] == "same_start"
    assert m["val_pairs"] == round(0.5 * len(t))
