"""The ETA-IK optimiser on the CPU device, small seed counts."""

import numpy as np
import pytest

from warp_etaik import Solver
from warp_etaik._src.ik.solver import (
    AUTO_LINEAR_MIN_SEEDS,
    LINE_SEARCH_SCALES,
    LINE_SEARCH_SCALES_MANY_SEEDS,
    MANY_SEEDS,
    REFINE_ITERS,
)
from warp_etaik._src.time.timing import execution_time


def _problems(system, n, seed):
    q_target = system.sample_configurations(n, seed=seed)
    q_start = system.sample_configurations(n, seed=seed + 1000)
    return q_target, q_start, system.relative_pose(q_target)


@pytest.fixture(scope="module")
def solvers():
    return {}


def _solver(solvers, system, **kw):
    key = (system.name, tuple(sorted(kw.items())))
    if key not in solvers:
        solvers[key] = Solver(system, device="cpu", **kw)
    return solvers[key]


def test_reachable_targets_are_solved(system, solvers):
    q_target, q_start, target = _problems(system, 50, seed=21)
    solver = _solver(solvers, system, objective="distance", num_seeds=24)
    res = solver.solve(target, q_start)
    assert res.success.mean() >= 0.98
    # Independent check: recompute FK on the returned q.
    rel = system.relative_pose(res.q)
    ok = res.success
    assert np.abs(rel[ok, :3] - target[ok, :3]).max() <= 1e-3 + 1e-5
    dq = np.minimum(np.linalg.norm(rel[ok, 3:] - target[ok, 3:], axis=1),
                    np.linalg.norm(rel[ok, 3:] + target[ok, 3:], axis=1))
    assert dq.max() < 1e-2  # quaternion distance ~ half the angle
    assert np.all(system.within_limits(res.q[ok]))
    assert np.all(system.min_distance(res.q[ok]) >= 0.0)
    assert res.q.shape == q_start.shape and set(res.terms) >= {"position", "orientation", "limits", "collision",
                                                                 "time"}


def test_unreachable_target_fails_without_exception(dual_franka, solvers):
    solver = _solver(solvers, dual_franka, objective="distance", num_seeds=24)
    q_start = dual_franka.sample_configurations(1, seed=3)
    far = np.array([[5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])  # 5 m apart: beyond both arms' reach
    res = solver.solve(far, q_start)
    assert not res.success[0]
    assert res.position_error[0] > 1.0 and np.all(np.isfinite(res.q))


def test_distance_objective_moves_less_than_pose_only(dual_franka, solvers):
    q_target, q_start, target = _problems(dual_franka, 30, seed=41)
    w = 1.0 / dual_franka.velocity_limits ** 2
    d_dist = _solver(solvers, dual_franka, objective="distance", num_seeds=24).solve(target, q_start)
    d_pose = _solver(solvers, dual_franka, objective="none", num_seeds=24).solve(target, q_start, select="pose")
    ok = d_dist.success & d_pose.success
    dist = (((d_dist.q - q_start) ** 2) * w).sum(1)[ok].mean()
    pose = (((d_pose.q - q_start) ** 2) * w).sum(1)[ok].mean()
    assert dist < 0.7 * pose


def test_same_seed_same_answer(dual_franka):
    _, q_start, target = _problems(dual_franka, 4, seed=51)
    a = Solver(dual_franka, num_seeds=16, lbfgs_iters=20, seed=7, device="cpu").solve(target, q_start)
    b = Solver(dual_franka, num_seeds=16, lbfgs_iters=20, seed=7, device="cpu").solve(target, q_start)
    np.testing.assert_array_equal(a.q, b.q)
    c = Solver(dual_franka, num_seeds=16, lbfgs_iters=20, seed=8, device="cpu")
    assert not np.array_equal(c.seeds(), Solver(dual_franka, num_seeds=16, seed=7).seeds())


@pytest.mark.parametrize("fused", [False, True])
@pytest.mark.parametrize("include_start", [True, False])
def test_local_seeds_start_near_each_start_on_both_paths(ur5_iiwa, fused, include_start):
    """The seeds' first points (no MPPI, L-BFGS or polish) from the device kernels: the start, then
    ``round(0.5 (S - include_start))`` points within ``local_radius`` of each joint's range of their own start
    (clamped to the limits, none equal to a Halton sample), then the Halton table's rows; the same for a
    problem alone and in a batch."""
    S, P = 12, 3
    _, q_start, target = _problems(ur5_iiwa, P, seed=52)
    q_start[1, 0] = ur5_iiwa.upper[0] - 1e-3  # a start at a limit (colliding, allowed): its local seeds clamped
    solver = Solver(ur5_iiwa, objective="closed_form", num_seeds=S, mppi_iters=0, lbfgs_iters=0, polish_iters=0,
                    include_start=include_start, fused=fused, device="cpu")
    first = int(include_start)
    n_local = int(np.floor(0.5 * (S - first) + 0.5))
    assert solver.local_end == first + n_local
    solver.solve(target, q_start, allow_start_in_collision=True)
    bufs = solver._fused.buffers(P).state if fused else solver._buffers[P]
    q = bufs.q.numpy().reshape(P, S, -1)
    np.testing.assert_allclose(q.reshape(P * S, -1), solver.initial_points(q_start), atol=1e-6)
    halton = solver.seeds()
    box = 0.15 * (ur5_iiwa.upper - ur5_iiwa.lower) + 1e-5
    for p in range(P):
        if include_start:
            np.testing.assert_allclose(q[p, 0], q_start[p], atol=1e-6)
        loc = q[p, first:first + n_local]
        assert np.all(np.abs(loc - q_start[p]) <= box) and ur5_iiwa.within_limits(loc, tol=1e-6).all()
        assert np.abs(loc - q_start[p]).max() > 0.02 and len(np.unique(loc.round(6), axis=0)) == n_local
        np.testing.assert_allclose(q[p, first + n_local:], halton[first + n_local:], atol=1e-6)
    assert np.all(q[1, first:first + n_local, 0] <= ur5_iiwa.upper[0] + 1e-6)
    alone = Solver(ur5_iiwa, solver.config, device="cpu")
    alone.solve(target[1:2], q_start[1:2], allow_start_in_collision=True)
    one = (alone._fused.buffers(1).state if fused else alone._buffers[1]).q.numpy()
    np.testing.assert_array_equal(one, q[1])
    assert Solver(ur5_iiwa, objective="none", num_seeds=S, device="cpu").local_end == 1  # pose-only: none
    with pytest.raises(ValueError, match="local_seeds"):
        Solver(ur5_iiwa, num_seeds=S, local_seeds=1.5, device="cpu")
    with pytest.raises(ValueError, match="local_radius"):
        Solver(ur5_iiwa, num_seeds=S, local_radius=0.0, device="cpu")


def test_top_k_solutions_are_distinct_and_sorted(dual_franka, solvers):
    _, q_start, target = _problems(dual_franka, 3, seed=61)
    res = _solver(solvers, dual_franka, objective="distance", num_seeds=24).solve(target, q_start, top_k=4)
    assert res.solutions.shape == (3, 4, dual_franka.dof)
    np.testing.assert_allclose(res.solutions[:, 0], res.q)
    assert res.solutions_success.sum(axis=1).min() >= 2  # so that the order and distance checks below bite
    for p in range(3):
        m = res.solutions_metric[p]
        assert np.all(np.diff(m[res.solutions_success[p]]) >= 0)
        good = res.solutions[p][res.solutions_success[p]]
        for i in range(len(good)):
            for j in range(i + 1, len(good)):
                assert np.abs(good[i] - good[j]).max() > 0.1


@pytest.mark.parametrize("objective", ["distance", "closed_form"])  # plain L-BFGS; Gauss-Newton, one block an arm
def test_absolute_mode(ur5_iiwa, solvers, objective):
    q_target, q_start, _ = _problems(ur5_iiwa, 10, seed=71)
    a, b = ur5_iiwa.fk(q_target)
    target = np.stack([a, b], axis=1)
    # The UR5 is exactly constrained in absolute mode (finitely many solutions), so fewer seeds succeed.
    solver = _solver(solvers, ur5_iiwa, objective=objective, num_seeds=48)
    assert solver.pose_gauss_newton == (objective == "closed_form")
    res = solver.solve(target, q_start, absolute=True)
    assert res.success.mean() >= 0.8
    ra, rb = ur5_iiwa.fk(res.q)
    ok = res.success
    assert np.abs(ra[ok, :3] - a[ok, :3]).max() < 1e-3 and np.abs(rb[ok, :3] - b[ok, :3]).max() < 1e-3


def test_bad_input(dual_franka, solvers):
    solver = _solver(solvers, dual_franka, objective="distance", num_seeds=24)
    _, q_start, target = _problems(dual_franka, 2, seed=81)
    with pytest.raises(ValueError, match="NaN"):
        solver.solve(np.full((2, 7), np.nan), q_start)
    with pytest.raises(ValueError, match="norm"):
        solver.solve(target * np.array([1, 1, 1, 2, 2, 2, 2]), q_start)
    bad = q_start.copy()
    bad[1, 3] = 1.0  # Panda joint 4 upper limit is -0.0698
    with pytest.raises(ValueError, match="outside the joint limits"):
        solver.solve(target, bad)
    with pytest.raises(ValueError, match=r"\(B, 14\)"):
        solver.solve(target, q_start[:, :10])
    with pytest.raises(ValueError, match="select"):
        solver.solve(target, q_start, select="fastest")
    lean = np.array([0.0, 1.6, 0.0, -0.1, 0.0, 1.6, 0.785])
    colliding = np.tile(np.concatenate([lean, lean]), (2, 1))
    with pytest.raises(ValueError, match="in collision"):
        solver.solve(target, colliding)
    with pytest.warns(UserWarning, match="in collision"):
        res = solver.solve(target, colliding, allow_start_in_collision=True)
    assert res.q.shape == (2, 14)


def test_bad_options_are_rejected(dual_franka, solvers):
    from warp_etaik import CostJointLimits, CostPose, CostSphereCollision, Weights
    from warp_etaik._src.time.time_terms import TimeTermClosedForm

    for kw, match in ((dict(line_search_scales=()), "line_search_scales"),
                      (dict(line_search_scales=(-1.0, 1.0)), "line_search_scales"),
                      (dict(line_search_scales=(np.nan,)), "line_search_scales"),
                      (dict(max_step=0.0), "max_step"), (dict(max_step=np.nan), "max_step"),
                      (dict(mppi_sigma=-0.1), "mppi_sigma"), (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"),
                      (dict(polish_iters=-1), "polish_iters"), (dict(early_exit_every="a"), "early_exit_every"),
                      (dict(early_exit_every=None), "early_exit_every"),
                      (dict(distance_regularization="a"), "distance_regularization"),
                      (dict(distance_regularization=None), "distance_regularization")):
        with pytest.raises(ValueError, match=match):
            Solver(dual_franka, device="cpu", num_seeds=4, **kw)
    for kw in (dict(include_start="no"), dict(use_graph=1), dict(pose_gauss_newton="yes")):
        with pytest.raises(TypeError, match=f"{next(iter(kw))} must be True or False"):
            Solver(dual_franka, device="cpu", num_seeds=4, **kw)
    with pytest.raises(TypeError, match=r"unknown option\(s\) \['foo'\]"):
        TimeTermClosedForm(foo=1)
    with pytest.raises(ValueError, match="temperature must be a finite number > 0"):
        TimeTermClosedForm(temperature=0.0)
    with pytest.raises(TypeError, match="weights must be a warp_etaik.Weights"):
        Solver(dual_franka, device="cpu", num_seeds=4, weights="heavy")
    for make, match in ((lambda: Weights(time=np.nan), r"Weights.time"),
                        (lambda: Weights(time=-500.0), r"Weights.time"),
                        (lambda: CostPose(delta_position=0.0), r"CostPose.delta_position must be >= 1e-12"),
                        (lambda: Weights(time=1e40), r"Weights.time must be a finite number in \[0, 1e\+12\]"),
                        (lambda: CostPose(weight_position=1e40), r"CostPose.weight_position"),
                        (lambda: CostPose(weight_position=-1.0), r"CostPose.weight_position"),
                        (lambda: CostJointLimits(activation=0.6), r"activation must be < 0.5"),
                        (lambda: CostSphereCollision(margin=np.nan), r"CostSphereCollision.margin"),
                        (lambda: CostSphereCollision(beta=0.0), r"CostSphereCollision.beta"),
                        (lambda: Weights(pose=2000.0), r"Weights.pose must be a CostPose")):
        with pytest.raises((ValueError, TypeError), match=match):
            make()
    assert Weights(time=np.float32(250.0)).time == 250.0  # numpy scalars are numbers too
    solver = _solver(solvers, dual_franka, objective="distance", num_seeds=24)
    q_target, q_start, _ = _problems(dual_franka, 2, seed=81)
    pair = np.concatenate(dual_franka.fk(q_target[:1]), axis=0)  # (2, 7): one absolute (reference, tool) pair
    with pytest.raises(ValueError, match=r"\(P, 2, 7\)"):
        solver.solve(pair, q_start, absolute=True)
    with pytest.raises(ValueError, match="distinct_threshold"):
        solver.solve(dual_franka.relative_pose(q_target), q_start, distinct_threshold=np.nan)
    for top_k in ("a", None, 1.7, 0):
        with pytest.raises(ValueError, match="top_k must be an integer >= 1"):
            solver.solve(dual_franka.relative_pose(q_target), q_start, top_k=top_k)
    with pytest.raises(TypeError, match="allow_start_in_collision must be True or False"):
        solver.solve(dual_franka.relative_pose(q_target), q_start, allow_start_in_collision="no")


def test_graph_replay_matches_eager(ur5_iiwa):
    """A captured solve (Warp graph, here on the CPU device) replayed on new inputs equals eager launches."""
    q_target, q_start, target = _problems(ur5_iiwa, 6, seed=41)
    eager = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=8, lbfgs_iters=30)
    graph = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=8, lbfgs_iters=30, use_graph=True)
    for i in range(3):  # first call captures, the next ones replay with other targets and starts
        sl = slice(2 * i, 2 * i + 2)
        a, b = eager.solve(target[sl], q_start[sl]), graph.solve(target[sl], q_start[sl])
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.success, b.success)
    assert b.info["graph"] == "warp" and a.info["graph"] == "eager"


def test_block_step_kernel_solves_bit_identically(ur5_iiwa, monkeypatch, tiled_launches):
    """(Staged path.) The L-BFGS step with one block of threads a row (``step_threads`` > 1, as on a GPU) gives the
    same solve as the one-thread kernel on the CPU device, where both do the same float32 operations in the same
    order."""
    from warp_etaik.kernels import lbfgs as klbfgs

    q_target, q_start, target = _problems(ur5_iiwa, 3, seed=43)
    kw = dict(device="cpu", fused=False, objective="closed_form", num_seeds=8, lbfgs_iters=25)
    a = Solver(ur5_iiwa, **kw).solve(target, q_start)
    from warp_etaik.kernels import policy

    monkeypatch.setattr(policy, "step_threads", lambda rows, dof, device: policy.STEP_BLOCK)
    b = Solver(ur5_iiwa, **kw).solve(target, q_start)
    assert tiled_launches.count(klbfgs.lbfgs_step_block_kernel) >= 25  # every iteration took the block kernel
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.cost, b.cost)
    assert a.success.all()


def test_one_block_cost_evaluation_solves_bit_identically(ur5_iiwa, monkeypatch, tiled_launches):
    """Every cost evaluation of a solve (MPPI, L-BFGS, trials, polish) as one ``evaluate_block_kernel`` launch a
    batch (``cost_block_threads`` > 0, as it would be on a GPU; one lane a block on the CPU device) gives the same
    solve as the four kernels."""
    from warp_etaik.kernels import policy as kpolicy
    from warp_etaik.kernels.cost_block import evaluate_block_kernel

    q_target, q_start, target = _problems(ur5_iiwa, 3, seed=44)
    kw = dict(device="cpu", fused=False, objective="closed_form", num_seeds=8, lbfgs_iters=20)
    a = Solver(ur5_iiwa, **kw).solve(target, q_start)
    monkeypatch.setattr(kpolicy, "cost_block_threads", lambda rows, device: 64)
    b = Solver(ur5_iiwa, **kw).solve(target, q_start)
    assert tiled_launches.count(evaluate_block_kernel) >= 20 + 4  # every evaluation took the block kernel
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.cost, b.cost)
    assert a.success.all()


def test_threads_per_row_policies_pick_the_block_kernels_on_cuda_only_where_measured_faster(monkeypatch):
    """The threads-a-row policies: the CPU device always takes the one-thread kernels (and the four-kernel
    evaluation); CUDA takes the block kernels only within the row ranges the H100 measured faster, never for
    more joints than a block's lanes, and fewer collision threads a row as the rows grow."""
    import types

    from warp_etaik.kernels import policy

    for rows in (1, 20, 320, 2000, 20000, 200000):
        assert policy.cost_block_threads(rows, "cpu") == 0
        assert policy.cost_term_threads(rows, 13, "cpu") == 1
        assert policy.step_threads(rows, 13, "cpu") == 1
        assert policy.collision_threads(rows, "cpu") == 1
    cuda = types.SimpleNamespace(is_cuda=True)
    monkeypatch.setattr(policy.wp, "get_device", lambda device=None: cuda)  # (the policy module's warp)
    lo, hi = policy.STEP_BLOCK_ROWS
    most = policy.COST_BLOCK_MAX_ROWS
    assert [policy.cost_block_threads(r, "cuda:0") for r in (1, 320, most, most + 1, 8000)] == [64, 64, 64, 0, 0]
    assert [policy.cost_term_threads(r, 13, "cuda:0") for r in (1, 4000, policy.TERM_BLOCK_MAX_ROWS,
                                                               policy.TERM_BLOCK_MAX_ROWS + 1)] == [32, 32, 32, 1]
    assert policy.cost_term_threads(20, policy.TERM_LANES + 1, "cuda:0") == 1
    assert [policy.step_threads(r, 13, "cuda:0") for r in (20, lo - 1, lo, 2000, hi, hi + 1)] == [1, 1, 32, 32, 32, 1]
    assert policy.step_threads(2000, policy.LANES + 1, "cuda:0") == 1
    assert [policy.collision_threads(r, "cuda:0") for r in (20, 1024, 1025, 4096, 4097, 16384, 16385, 200000)] \
        == [64, 64, 16, 16, 4, 4, 1, 1]


@pytest.mark.parametrize("line_search", ["exact", "values"])
def test_pose_gauss_newton_initial_matrix_converges_faster(ur5_iiwa, line_search):
    """With the pose terms' Gauss-Newton matrix as L-BFGS's initial Hessian (the default) 30 iterations find
    markedly shorter closed-form times than plain L-BFGS, every problem still solved. "exact" takes the factor of
    the accepted trial, "values" (an expensive term) the one of the re-evaluated point."""
    from warp_etaik._src.time.time_terms import TimeTermClosedForm

    class Expensive(TimeTermClosedForm):
        expensive = True

    q_target, q_start, target = _problems(ur5_iiwa, 8, seed=47)
    kw = dict(device="cpu", objective=Expensive(), num_seeds=12, lbfgs_iters=30, time_line_search=line_search)
    gn, plain = Solver(ur5_iiwa, **kw), Solver(ur5_iiwa, pose_gauss_newton=False, **kw)
    assert gn.pose_gauss_newton and not plain.pose_gauss_newton
    a, b = gn.solve(target, q_start), plain.solve(target, q_start)
    assert a.success.all() and b.success.all()
    assert a.info["time_line_search"] == b.info["time_line_search"] == line_search
    assert a.terms["time"].mean() < 0.95 * b.terms["time"].mean()
    assert gn._buffers[8].main.jac.shape == (8 * 12, 6, ur5_iiwa.dof) and plain._buffers[8].main.jac.shape[0] == 0


def test_model_line_searches_match_exact(ur5_iiwa):
    """An expensive time term seen by the line search through its values only ("values", the default)
    or through its first-order model ("linear") solves as well as exact evaluation at every trial."""
    from warp_etaik._src.time.time_terms import TimeTermClosedForm

    class Expensive(TimeTermClosedForm):
        expensive = True

    q_target, q_start, target = _problems(ur5_iiwa, 12, seed=43)
    exact = Solver(ur5_iiwa, device="cpu", objective=Expensive(), num_seeds=12, time_line_search="exact")
    values = Solver(ur5_iiwa, device="cpu", objective=Expensive(), num_seeds=12)
    linear = Solver(ur5_iiwa, device="cpu", objective=Expensive(), num_seeds=12, time_line_search="linear")
    assert values.time_line_search == "values" and exact.time_line_search == "exact"
    a, b, c = exact.solve(target, q_start), values.solve(target, q_start), linear.solve(target, q_start)
    # "auto" is "values" on the CPU below AUTO_LINEAR_MIN_SEEDS seeds a problem, "linear" from there (for
    # expensive terms only), whatever the batch (it takes a problem's seeds); the solve reports the mode it ran
    assert values.line_search_for(12) == values.line_search_for(AUTO_LINEAR_MIN_SEEDS - 1) == "values"
    many = Solver(ur5_iiwa, device="cpu", objective=Expensive(), num_seeds=AUTO_LINEAR_MIN_SEEDS)
    assert many.line_search_for(AUTO_LINEAR_MIN_SEEDS) == many.line_search_for(10 ** 6) == "linear"
    cheap = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=AUTO_LINEAR_MIN_SEEDS)
    assert cheap.line_search_for(AUTO_LINEAR_MIN_SEEDS) == "exact"
    assert (a.info["time_line_search"], b.info["time_line_search"], c.info["time_line_search"]) == \
        ("exact", "values", "linear")
    t_exact = a.terms["time"][a.success].mean()
    assert b.success.mean() >= 0.9 and c.success.mean() >= 0.9
    assert b.terms["time"][b.success].mean() <= 1.01 * t_exact
    assert c.terms["time"][c.success].mean() <= 1.05 * t_exact
    # only the exact mode reads the trials' gradients: the others keep no per-row gradient scratch for them
    rows = 12 * 12 * len(exact.line_search_scales)
    assert exact._buffers[12].trial.F.shape[0] == rows
    assert values._buffers[12].trial.F.shape[0] == linear._buffers[12].trial.F.shape[0] == 1
    with pytest.raises(ValueError, match="time_line_search"):
        Solver(ur5_iiwa, device="cpu", time_line_search="quadratic")


def test_line_search_scales_follow_the_seed_count(ur5_iiwa):
    """``line_search_scales=None`` tries cuRobo's four scales, but two (half the trial rows) for time objectives with
    the Gauss-Newton initial matrix from MANY_SEEDS seeds a problem, and still reaches the pose there; plain L-BFGS
    and the distance surrogate keep four; given scales are kept."""
    kw = dict(fused=False, device="cpu", objective="closed_form")
    few = Solver(ur5_iiwa, num_seeds=MANY_SEEDS - 1, **kw)
    many = Solver(ur5_iiwa, num_seeds=MANY_SEEDS, mppi_iters=1, lbfgs_iters=8, **kw)
    plain = Solver(ur5_iiwa, num_seeds=MANY_SEEDS, pose_gauss_newton=False, **kw)
    distance = Solver(ur5_iiwa, fused=False, device="cpu", objective="distance", num_seeds=MANY_SEEDS)
    given = Solver(ur5_iiwa, num_seeds=MANY_SEEDS, line_search_scales=(0.5, 1), **kw)
    assert few.line_search_scales == plain.line_search_scales == distance.line_search_scales == LINE_SEARCH_SCALES
    assert LINE_SEARCH_SCALES == (0.05, 0.2, 0.5, 1.0)
    assert many.line_search_scales == LINE_SEARCH_SCALES_MANY_SEEDS == (0.25, 1.0)
    assert given.line_search_scales == (0.5, 1.0)
    q_target, q_start, target = _problems(ur5_iiwa, 1, seed=53)
    res = many.solve(target, q_start)
    assert many._buffers[1].trial.X.shape[0] == MANY_SEEDS * 2
    assert res.success.all() and res.position_error.max() < 1e-3


def test_distance_regularization_is_the_weighted_distance(ur5_iiwa):
    """The tie-breaker adds exactly weights.time * eps * sum((q - q0) / v)^2 to the cost; the
    reported time term is unchanged; it is refused when negative and off for objective='distance'."""
    q_target, q_start, target = _problems(ur5_iiwa, 2, seed=47)
    on = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=6, lbfgs_iters=5, mppi_iters=0,
                refine_iters=0)
    off = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=6, lbfgs_iters=5, mppi_iters=0,
                 distance_regularization=0.0)
    a, b = on.solve(target, q_start, select="pose"), off.solve(target, q_start, select="pose")
    d = (((a.q - q_start) / ur5_iiwa.velocity_limits) ** 2).sum(axis=1)
    assert on.distance_regularization == 1.0
    w = on.weights.time  # cost = kinematic terms + w * time + w * eps * distance
    np.testing.assert_allclose(a.cost - (a.terms["position"] + a.terms["orientation"] + a.terms["limits"]
                                          + a.terms["collision"] + w * a.terms["time"]), w * d, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(b.cost - (b.terms["position"] + b.terms["orientation"] + b.terms["limits"]
                                          + b.terms["collision"] + w * b.terms["time"]), 0.0, atol=1e-3)
    assert Solver(ur5_iiwa, device="cpu", objective="distance").distance_regularization == 0.0
    with pytest.raises(ValueError, match="distance_regularization"):
        Solver(ur5_iiwa, device="cpu", objective="closed_form", distance_regularization=-1.0)


@pytest.mark.parametrize("fused", [True, False])
def test_refinement_releases_the_tie_breaker(ur5_iiwa, fused):
    """The refinement runs by default for time objectives with the tie-breaker, weights it by refine_regularization
    in the final cost, and ends at motions that TOPP-RA times faster than without it."""
    q_target, q_start, target = _problems(ur5_iiwa, 6, seed=71)
    kw = dict(device="cpu", objective="closed_form", num_seeds=8, fused=fused)
    plain = Solver(ur5_iiwa, refine_iters=0, **kw)
    refined = Solver(ur5_iiwa, **kw)
    half = Solver(ur5_iiwa, refine_iters=5, refine_regularization=0.5, **kw)
    assert refined.refine_iters == REFINE_ITERS and plain.refine_iters == 0
    a, b, c = (s.solve(target, q_start) for s in (plain, refined, half))
    assert a.success.all() and b.success.all() and c.success.all()
    assert b.info["refine_iterations"] == REFINE_ITERS and a.info["refine_iterations"] == 0
    ta, tb = (execution_time(ur5_iiwa, q_start, r.q) for r in (a, b))  # TOPP-RA
    assert np.mean(tb / ta) < 0.98 and np.max(tb / ta) < 1.01
    w = refined.weights.time  # the final cost: no tie-breaker after a refinement with regularization 0, half of it
    for r, f in ((b, 0.0), (c, 0.5)):
        d = (((r.q - q_start) / ur5_iiwa.velocity_limits) ** 2).sum(axis=1)
        rest = r.cost - (r.terms["position"] + r.terms["orientation"] + r.terms["limits"] + r.terms["collision"]
                         + w * r.terms["time"])
        np.testing.assert_allclose(rest, f * w * d, rtol=1e-3, atol=1e-3)
    # no refinement where there is nothing to release
    for opts in (dict(objective="distance"), dict(objective="none"),
                 dict(objective="closed_form", distance_regularization=0.0),
                 dict(objective="closed_form", refine_regularization=1.0),
                 dict(objective="closed_form", lbfgs_iters=0)):
        assert Solver(ur5_iiwa, device="cpu", **opts).refine_iters == 0
    for bad in (dict(refine_iters=-1), dict(refine_iters=2.5), dict(refine_regularization=1.5),
                dict(refine_regularization=-0.1)):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=name):
            Solver(ur5_iiwa, device="cpu", objective="closed_form", **bad)


def _solver_cost_directional(system, objective, **kw):
    """The whole cost one L-BFGS iteration evaluates (pose, limits, collision, weights.time * time term and
    the distance tie-breaker) at 4 rows near a solution and far from the start: its gradient along 3 random
    unit directions per row, and the central difference of its value along them (float32 kernels, h = 1e-3)."""
    from warp_etaik._src.ik.buffers import _Buffers
    from warp_etaik._src.ik.costs import params_from_weights

    rng = np.random.default_rng(0)
    q_t = system.sample_configurations(1, seed=63)
    base = q_t + rng.normal(0, 0.03, (4, system.dof))
    q_start = system.sample_configurations(1, seed=62)
    dirs = rng.normal(size=(3, 4, system.dof))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    h = 1e-3
    q = np.concatenate([base, *(base + h * d for d in dirs), *(base - h * d for d in dirs)]).astype(np.float32)
    solver = Solver(system, device="cpu", objective=objective, num_seeds=len(q), mppi_iters=0, **kw)
    bufs = _Buffers(solver, 1)
    bufs.q.assign(q)
    bufs.target.assign(system.check_target(system.relative_pose(q_t), 1))
    bufs.q_start.assign(q_start.astype(np.float32))
    solver._evaluate(bufs.q, bufs.main, bufs, len(q), True,
                     params_from_weights(solver.weights, margin=system.collision_margin))
    c, g = bufs.main.cost.numpy().astype(np.float64), bufs.main.grad.numpy().astype(np.float64)
    fd = (c[4:16].reshape(3, 4) - c[16:].reshape(3, 4)) / (2 * h)
    return np.einsum("dbj,bj->db", dirs, g[:4]), fd


@pytest.mark.parametrize("objective", ["closed_form", "distance", "mlp"])
def test_solver_cost_gradient_matches_finite_differences(ur5_iiwa, objective):
    kw = dict(time_model="ur5_iiwa-toppra") if objective == "mlp" else {}
    grad, fd = _solver_cost_directional(ur5_iiwa, objective, **kw)
    atol = 1e-3 * np.abs(grad).max()
    np.testing.assert_allclose(grad, fd, rtol=1e-3, atol=atol)
    if objective != "distance":  # the tie-breaker's own gradient is far above the tolerance
        grad0, _ = _solver_cost_directional(ur5_iiwa, objective, distance_regularization=0.0, **kw)
        assert np.abs(grad - grad0).max() > 10 * atol


def test_early_exit_stops_on_the_device_and_counts_its_iterations(ur5_iiwa):
    q_t = ur5_iiwa.sample_configurations(2, seed=31)
    q_s = ur5_iiwa.sample_configurations(2, seed=32)
    target = ur5_iiwa.relative_pose(q_t)
    kw = dict(objective="distance", num_seeds=8, lbfgs_iters=35, early_exit_every=10, device="cpu")
    full = Solver(ur5_iiwa, **kw).solve(target, q_s)
    assert full.info["lbfgs_iterations"] == 35
    # a tolerance no window can beat: one window after the 5 leading iterations, eager and in a graph
    for graph in (False, True):
        s = Solver(ur5_iiwa, fused=False, early_exit=1e6, use_graph=graph, **kw)
        first = s.solve(target, q_s)
        assert first.info["lbfgs_iterations"] == 15
        if graph:  # the replayed graph takes the same device-side decision
            again = s.solve(target, q_s)
            assert again.info["graph"] == "warp" and again.info["lbfgs_iterations"] == 15
            np.testing.assert_array_equal(again.q, first.q)
    # a tolerance every window beats runs all windows and equals the fixed count exactly
    never = Solver(ur5_iiwa, fused=False, early_exit=0.0, **kw).solve(target, q_s)
    assert never.info["lbfgs_iterations"] == 35
    np.testing.assert_allclose(never.q, full.q, atol=1e-6)
    for bad in (float("nan"), -1.0, "1e-3"):
        with pytest.raises(ValueError, match="early_exit"):
            Solver(ur5_iiwa, early_exit=bad)
    with pytest.raises(ValueError, match="early_exit_every"):
        Solver(ur5_iiwa, early_exit=1e-3, early_exit_every=0)


_POLISH_LANES: dict = {}


def _polish_lanes_kernel(lanes: int):
    """A launch of ``rows * lanes`` threads: thread ``u`` is lane ``u % lanes`` of row ``u // lanes`` of
    ``kernels.polish.polish_funcs(lanes)``'s polish (``polish_kernel``'s arguments)."""
    import warp as wp

    from warp_etaik.kernels.fk import Chain
    from warp_etaik.kernels.polish import polish_funcs

    if lanes in _POLISH_LANES:
        return _POLISH_LANES[lanes]
    polish_row = polish_funcs(lanes).polish_row
    LN = lanes

    @wp.kernel(module="unique")
    def k(chain: Chain, target: wp.array2d(dtype=wp.transform), lower: wp.array(dtype=wp.float32),
          upper: wp.array(dtype=wp.float32), metric: wp.array(dtype=wp.float32), rows_per_problem: int, mode: int,
          iterations: int, damping_start: float, damping: float, damping_factor: float, max_step: float,
          X: wp.array2d(dtype=wp.transform), q_prev: wp.array2d(dtype=wp.float32), q: wp.array2d(dtype=wp.float32)):
        u = wp.tid()
        row = u // wp.static(LN)
        polish_row(u - row * wp.static(LN), chain, target, lower, upper, metric, row, row // rows_per_problem, mode,
                   iterations, damping_start, damping, damping_factor, max_step, X, q_prev, q)

    _POLISH_LANES[lanes] = k
    return k


def _polish(s, q, target, iters, damping_start, damping, factor=10.0, max_step=1.0, absolute=False, *,
            lanes: int | None = None, device: str = "cpu"):
    """``polish_kernel`` (or, with ``lanes``, the polish over that many lanes a row) on (B, dof) rows, one problem
    each -> (B, dof) float64."""
    import warp as wp

    from warp_etaik.kernels import polish as kpolish

    chain, _, lower, upper = s.device_tables(device)
    metric = wp.array((s.velocity_limits ** 2).astype(np.float32), dtype=wp.float32, device=device)
    qw = wp.array(q.astype(np.float32), dtype=wp.float32, device=device)
    tw = s.check_target(target, len(q), absolute=absolute)  # (P, 2, 7) either way
    tw = wp.array(tw.astype(np.float32), dtype=wp.transform, device=device)
    X = wp.zeros((len(q), chain.num_bodies), dtype=wp.transform, device=device)
    kernel, dim = (kpolish.polish_kernel, len(q)) if lanes is None else (_polish_lanes_kernel(lanes), len(q) * lanes)
    wp.launch(kernel, dim=dim, inputs=[chain, tw, lower, upper, metric, 1, int(absolute), iters, damping_start,
              damping, factor, max_step], outputs=[X, wp.zeros_like(qw), qw], device=device)
    return qw.numpy().astype(np.float64)


def test_polish_lanes_are_one_or_a_half_warp():
    """The polish is built for one lane (the CPU's fused kernel and the staged ``polish_kernel``: the same function,
    which the tests below check against finite differences and the limits) or a half warp (CUDA's fused kernel,
    ``tests/test_cuda.py``); any other lane count is refused."""
    from warp_etaik.kernels import polish as kpolish
    from warp_etaik.kernels.lanes import CUDA_LANES

    assert kpolish.polish_funcs(1).polish_row is kpolish.polish_row
    assert kpolish.polish_funcs(CUDA_LANES).lanes == CUDA_LANES
    for bad in (0, 2, 8, 32):
        with pytest.raises(ValueError, match="lanes"):
            kpolish.polish_funcs(bad)


@pytest.mark.parametrize("absolute", [False, True])
def test_polish_converges_for_a_seed_resting_on_a_joint_limit(ur5_iiwa, absolute):
    """The pose polish locks joints that its step would push through a limit and solves again: from a seed
    on a limit whose target needs that joint to go further, one step lands within microns, limits kept
    (clamping the full step instead leaves the pose worse than before)."""
    s = ur5_iiwa
    q = s.sample_configurations(6, seed=21)
    q[:, 0] = s.upper[0]
    dq = np.random.default_rng(5).normal(0.0, 2e-3, q.shape)
    dq[:, 0] = 2e-3  # the exact solution lies beyond the limit (the reference iiwa has 7 joints: one to spare)
    if not absolute:  # 13 joints for 6 constraints: a tool-arm joint on its limit too
        q[:, s.dof - 1] = s.lower[s.dof - 1]
        dq[:, s.dof - 1] = -2e-3
    if absolute:  # both TCPs in world; each arm is polished on its own
        target = np.stack(s.fk(q + dq), axis=1)
    else:
        target = s.relative_pose(q + dq)
    before = np.linalg.norm(s.residual(q, target, absolute=absolute)[0][:, :3], axis=1)
    for iters, tol in ((1, 5e-4 if absolute else 5e-5), (3, 1e-5)):
        out = _polish(s, q, target, iters, 1e-6, 1e-6, max_step=0.2, absolute=absolute)
        r = s.residual(out, target, absolute=absolute)[0]  # (B, 6) or, absolute, (B, 12): both arms
        pos = np.linalg.norm(r.reshape(len(q), -1, 6)[:, :, :3], axis=2).max(axis=1)
        rot = np.linalg.norm(r.reshape(len(q), -1, 6)[:, :, 3:], axis=2).max(axis=1)
        assert np.all(out >= s.lower - 1e-6) and np.all(out <= s.upper + 1e-6)
        assert pos.max() < tol, (iters, pos, before)
        assert rot.max() < 20 * tol


def test_polish_step_is_the_damped_minimum_norm_step_of_a_finite_difference_jacobian(ur5_iiwa):
    """One polish iteration from a point 1-2 cm / a few degrees off the target against float64 numpy:
    dq = -W J^T (J W J^T + lambda I)^-1 r with J the central-difference Jacobian of the independent
    residual ``[p_rel - p_t, log(R_t^T R_rel)]`` (tests/reference.py), W = diag(v_max^2)."""
    from reference import central_difference, residual

    from warp_etaik._src.model.transforms import pose_to_matrix

    s = ur5_iiwa
    q = s.sample_configurations(5, seed=31)
    q = np.clip(q, s.lower + 0.3, s.upper - 0.3)  # no joint near a limit: no locking
    target = s.relative_pose(q + np.random.default_rng(2).normal(0.0, 0.02, q.shape))
    tt = pose_to_matrix(target)
    lam = 0.05
    r = residual(s, q, tt)
    J = np.stack([central_difference(lambda x, k=k: residual(s, x, tt)[:, k], q) for k in range(6)], axis=1)
    W = s.velocity_limits ** 2
    A = np.einsum("bkj,j,blj->bkl", J, W, J) + lam * np.eye(6)
    dq = -W * np.einsum("bkj,bk->bj", J, np.linalg.solve(A, r[:, :, None])[:, :, 0])
    assert np.abs(dq).max() < 1.0  # no scaling by max_step either
    got = _polish(s, q, target, 1, lam, lam) - q
    np.testing.assert_allclose(got, dq, atol=2e-4 * np.abs(dq).max())
    after = np.linalg.norm(residual(s, q + got, tt), axis=1)
    assert np.all(after < 0.2 * np.linalg.norm(r, axis=1))  # and it was kept: the residual fell


def test_polish_never_raises_the_residual_and_converges_from_far_seeds(ur5_iiwa):
    """Levenberg-Marquardt: from seeds spread over the joint ranges, each iteration keeps the squared
    pose residual or lowers it (undone steps raise the damping), limits hold, and most seeds reach
    1 mm / 0.01 rad within 16 iterations (92% here); with an almost undamped step whose damping never
    rises (1e-9, factor 1: an undone step is tried again unchanged) fewer do (69%)."""
    from reference import residual

    from warp_etaik._src.model.transforms import pose_to_matrix

    s = ur5_iiwa
    q = s.sample_configurations(64, seed=41)
    target = s.relative_pose(s.sample_configurations(64, seed=42))
    tt = pose_to_matrix(target)
    cost = [np.sum(residual(s, q, tt) ** 2, axis=1)]
    for it in range(1, 17):
        out = _polish(s, q, target, it, 0.1, 1e-3)
        assert np.all(out >= s.lower - 1e-6) and np.all(out <= s.upper + 1e-6)
        cost.append(np.sum(residual(s, out, tt) ** 2, axis=1))
    cost = np.array(cost)
    assert np.all(np.diff(cost, axis=0) <= 1e-6 * cost[:-1] + 1e-10)
    r = residual(s, out, tt)
    ok = (np.linalg.norm(r[:, :3], axis=1) <= 1e-3) & (np.linalg.norm(r[:, 3:], axis=1) <= 1e-2)
    gn = residual(s, _polish(s, q, target, 16, 1e-9, 1e-9, factor=1.0), tt)
    ok_gn = (np.linalg.norm(gn[:, :3], axis=1) <= 1e-3) & (np.linalg.norm(gn[:, 3:], axis=1) <= 1e-2)
    assert ok.mean() >= 0.7 and ok.sum() > ok_gn.sum(), (ok.mean(), ok_gn.mean())


@pytest.mark.parametrize("seeds", [1, 10, 37])
def test_selection_picks_the_first_best_seed_of_each_problem(seeds):
    """The chunked selection (threads over sqrt(S) seeds, then over the chunks) against numpy's argmin,
    with ties (the first wins) and failed seeds (pose error, penetration) ranked after every success."""
    import warp as wp

    from warp_etaik.kernels import select as ksel

    P, R = 3, 3 * seeds
    rng = np.random.default_rng(seeds)
    pos = rng.uniform(0, 2e-3, R).astype(np.float32)
    rot = rng.uniform(0, 5e-3, R).astype(np.float32)
    dist = rng.uniform(-0.01, 0.1, R).astype(np.float32)
    tv = np.round(rng.uniform(1, 3, R), 1).astype(np.float32)  # many ties
    chunk = max(1, int(np.ceil(np.sqrt(seeds))))
    C = (seeds + chunk - 1) // chunk
    a = lambda x, dt=wp.float32: wp.array(x, dtype=dt, device="cpu")  # noqa: E731
    success, metric = a(np.zeros(R), wp.int32), a(np.zeros(R))
    chunk_best, best = a(np.zeros((P, C)), wp.int32), a(np.zeros(P), wp.int32)
    wp.launch(ksel.select_kernel, dim=(P, C), inputs=[a(pos), a(rot), a(dist), a(tv), a(tv), seeds, chunk, 1e-3, 1e-2,
                                                      2], outputs=[success, metric, chunk_best], device="cpu")
    wp.launch(ksel.select_finish_kernel, dim=P, inputs=[metric, chunk_best], outputs=[best], device="cpu")
    ok = (pos <= 1e-3) & (rot <= 1e-2) & (dist >= 0)
    m = np.where(ok, tv, 1e6 + pos / 1e-3 + rot / 1e-2 + 1000 * np.maximum(-dist, 0))
    np.testing.assert_array_equal(success.numpy(), ok.astype(np.int32))
    expect = np.argmin(m.reshape(P, seeds), axis=1) + np.arange(P) * seeds  # numpy's argmin: the first of ties
    np.testing.assert_allclose(metric.numpy(), m, rtol=1e-6)
    np.testing.assert_array_equal(best.numpy(), expect)


def test_mppi_update_matches_numpy():
    """One MPPI update (exponential weights with the scale-free temperature, weighted mean and spread, the
    best particle so far) against numpy."""
    import warp as wp

    from warp_etaik.kernels import mppi as kmppi

    R, N, dof, temp = 3, 5, 4, 0.2
    rng = np.random.default_rng(0)
    parts = rng.normal(size=(R * N, dof)).astype(np.float32)
    cost = rng.uniform(1, 5, R * N).astype(np.float32)
    sigma0 = rng.uniform(0.1, 0.5, (R, dof)).astype(np.float32)
    best0 = np.array([[10.0], [1.5], [0.5]], dtype=np.float32).repeat(dof, 1)  # row 2 keeps its best
    a = lambda x: wp.array(x, dtype=wp.float32, device="cpu")  # noqa: E731
    mean, sigma, best_q, best_cost = a(np.zeros((R, dof))), a(sigma0), a(np.full((R, dof), 7.0)), a(best0)
    wp.launch(kmppi.mppi_update_kernel, dim=(R, dof), inputs=[a(parts), a(cost), N, temp, 1e-3, 1.0],
              outputs=[mean, sigma, best_q, best_cost], device="cpu")
    P, c = parts.reshape(R, N, dof).astype(np.float64), cost.reshape(R, N).astype(np.float64)
    w = np.exp(-(c - c.min(1, keepdims=True)) / (temp * (c.mean(1, keepdims=True) - c.min(1, keepdims=True))))
    mu = (w[:, :, None] * P).sum(1) / w.sum(1, keepdims=True)
    sd = np.sqrt((w[:, :, None] * (P - mu[:, None]) ** 2).sum(1) / w.sum(1, keepdims=True))
    np.testing.assert_allclose(mean.numpy(), mu, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sigma.numpy(), np.clip(0.5 * sigma0 + 0.5 * sd, 1e-3, 1.0), rtol=1e-5)
    for r in range(R):
        if c[r].min() < best0[r, 0]:
            np.testing.assert_array_equal(best_q.numpy()[r], parts[r * N + np.argmin(c[r])])
            np.testing.assert_allclose(best_cost.numpy()[r], c[r].min(), rtol=1e-6)
        else:
            assert np.all(best_q.numpy()[r] == 7.0) and np.all(best_cost.numpy()[r] == best0[r])


def test_weights_reach_the_cost_kernels(ur5_iiwa):
    """Every field of a non-default ``Weights`` lands in its slot of the kernels' parameters (a swapped pair would
    pass every default-weight test), and a pose-only solve reports the float64 reference cost at its solution."""
    import reference as ref

    from warp_etaik import CostJointLimits, CostPose, CostSphereCollision, Weights
    from warp_etaik._src.ik.costs import params_from_weights
    from warp_etaik._src.model.transforms import pose_to_matrix

    w = Weights(pose=CostPose(weight_position=3.0, weight_orientation=2.0, delta_position=0.05, delta_orientation=0.1),
                limits=CostJointLimits(weight=50.0, activation=0.01),
                collision=CostSphereCollision(weight=5.0, margin=0.04, beta=0.02), time=7.0)
    p = params_from_weights(w)
    got = [p.w_position, p.w_orientation, p.delta_position, p.delta_orientation, p.w_limits, p.limit_activation,
           p.w_collision, p.margin, p.beta]
    np.testing.assert_allclose(got, [3.0, 2.0, 0.05, 0.1, 50.0, 0.01, 5.0, 0.04, 0.02], rtol=1e-6)
    assert params_from_weights(Weights(), margin=0.03).margin == pytest.approx(0.03)  # the system's margin if None

    _, q_start, target = _problems(ur5_iiwa, 3, seed=91)
    res = Solver(ur5_iiwa, device="cpu", objective="pose", weights=w, num_seeds=8, mppi_iters=1, lbfgs_iters=5,
                 polish_iters=0).solve(target, q_start, select="cost")
    r = ref.residual(ur5_iiwa, res.q, pose_to_matrix(target))
    cost = (ref.pseudo_huber((r[:, :3] ** 2).sum(1), 3.0, 0.05) + ref.pseudo_huber((r[:, 3:] ** 2).sum(1), 2.0, 0.1)
            + ref.limits_cost(ur5_iiwa, res.q, 50.0, 0.01) + 5.0 * ref.collision_cost(ur5_iiwa, res.q, 0.04, 0.02))
    np.testing.assert_allclose(res.cost, cost, rtol=1e-3, atol=1e-5)


def test_linearized_time_term_is_the_first_order_model():
    """``add_linearized_kernel`` (the "linear" line search) adds weight * (value + grad . (q_trial - q)) to each
    trial, trial t = row * K + k as the step kernels lay them out, against numpy."""
    import warp as wp

    from warp_etaik.kernels import cost as kcost

    R, K, dof, weight = 3, 4, 5, 0.7
    rng = np.random.default_rng(2)
    q, g = rng.normal(size=(R, dof)).astype(np.float32), rng.normal(size=(R, dof)).astype(np.float32)
    v, qt = rng.normal(size=R).astype(np.float32), rng.normal(size=(R * K, dof)).astype(np.float32)
    c0 = rng.normal(size=R * K).astype(np.float32)
    a = lambda x: wp.array(x, dtype=wp.float32, device="cpu")  # noqa: E731
    cost = a(c0)
    wp.launch(kcost.add_linearized_kernel, dim=R * K, inputs=[a(qt), a(q), a(v), a(g), weight], outputs=[cost],
              device="cpu")
    row = np.repeat(np.arange(R), K)
    expect = c0 + weight * (v[row] + np.einsum("td,td->t", g[row], qt - q[row]))
    np.testing.assert_allclose(cost.numpy(), expect, rtol=1e-5, atol=1e-5)


def test_success_is_certified_in_float64(ur5_iiwa):
    """Tolerances below float32 resolution: every claimed success holds in float64 FK (the independent numpy
    reference, itself checked against pinocchio), and the reported errors are those float64 errors."""
    from reference import relative_transform

    from warp_etaik._src.model.transforms import pose_to_matrix, rotation_log

    q_target, q_start, target = _problems(ur5_iiwa, 10, seed=91)
    solver = Solver(ur5_iiwa, objective="distance", num_seeds=16, device="cpu", position_tolerance=1e-7,
                    rotation_tolerance=1e-6)
    res = solver.solve(target, q_start, top_k=2)
    rel = relative_transform(ur5_iiwa, res.q)
    goal = pose_to_matrix(target)
    pe = np.linalg.norm(rel[:, :3, 3] - goal[:, :3, 3], axis=1)
    re = np.linalg.norm(rotation_log(np.swapaxes(goal[:, :3, :3], 1, 2) @ rel[:, :3, :3]), axis=1)
    np.testing.assert_allclose(res.position_error, pe, atol=1e-12)
    np.testing.assert_allclose(res.rotation_error, re, atol=1e-12)
    assert np.all(pe[res.success] <= 1e-7) and np.all(re[res.success] <= 1e-6)
    for k in range(2):
        ok = res.solutions_success[:, k]
        rel_k = relative_transform(ur5_iiwa, res.solutions[:, k])
        assert np.all(np.linalg.norm(rel_k[ok, :3, 3] - goal[ok, :3, 3], axis=1) <= 1e-7)


def test_top_k_one_fills_the_solutions(dual_franka, solvers):
    _, q_start, target = _problems(dual_franka, 3, seed=93)
    res = _solver(solvers, dual_franka, objective="distance", num_seeds=24).solve(target, q_start)
    assert res.solutions.shape == (3, 1, dual_franka.dof)
    np.testing.assert_array_equal(res.solutions[:, 0], res.q)
    np.testing.assert_array_equal(res.solutions_success[:, 0], res.success)
    assert np.all(np.isfinite(res.solutions_metric))


def test_sizes_are_checked_before_allocating(ur5_iiwa, monkeypatch):
    with pytest.raises(ValueError, match=r"num_seeds must be an integer >= 1, got 1000000000.0 \(a float\)"):
        Solver(ur5_iiwa, num_seeds=1e9, device="cpu")
    with pytest.raises(ValueError, match=r"at most 16777215 rows"):
        Solver(ur5_iiwa, num_seeds=10**9, device="cpu")
    solver = Solver(ur5_iiwa, num_seeds=64, objective="distance", device="cpu")
    _, q_start, target = _problems(ur5_iiwa, 1, seed=95)
    with pytest.raises(ValueError, match=r"at most 16777215 rows"):
        solver.solve(np.repeat(target, 300_000, axis=0), np.repeat(q_start, 300_000, axis=0))
    import os

    monkeypatch.setattr(os, "sysconf", lambda name: 1024 if name == "SC_AVPHYS_PAGES" else 4096)  # 4 MiB free
    with pytest.raises(ValueError, match=r"GiB of buffers on cpu, which has 0.0 GiB free"):
        Solver(ur5_iiwa, num_seeds=100_000, device="cpu")


@pytest.mark.parametrize("fused", [False, True])
def test_a_solve_reads_the_device_once(ur5_iiwa, solvers, fused, monkeypatch):
    """Both paths check the starts among the solve's launches and read everything back in one gathered array: a
    second solve of the same shape converts no device array to numpy (the host mirrors are made once), its start
    check is the numpy reference's smallest pair distance of each start, and its metric and iteration count are the
    selection's."""
    import warp as wp
    from reference import pair_distances

    from warp_etaik._src.ik.solver import ksel

    solver = _solver(solvers, ur5_iiwa, objective="closed_form", num_seeds=4, lbfgs_iters=3, refine_iters=2,
                     mppi_iters=1, fused=fused)
    _, q_start, target = _problems(ur5_iiwa, 3, seed=5)
    solver.solve(target, q_start, allow_start_in_collision=True)
    calls = []
    real = wp.array.numpy
    monkeypatch.setattr(wp.array, "numpy", lambda self: calls.append(self.shape) or real(self))
    res = solver.solve(target, q_start, allow_start_in_collision=True)
    assert calls == []
    monkeypatch.setattr(wp.array, "numpy", real)
    bufs = solver._end((solver._fused._buffers if fused else solver._buffers)[3])
    g = bufs.gathered.numpy().astype(np.float64)
    G, dof = ksel.Gathered, ur5_iiwa.dof
    np.testing.assert_allclose(g[:, dof + G.START_MIN_DISTANCE], pair_distances(ur5_iiwa, q_start).min(axis=1),
                               atol=2e-5)
    best = np.rint(g[:, dof + G.ROW]).astype(int)
    np.testing.assert_array_equal(res.solutions_metric[:, 0], bufs.metric.numpy()[best])
    assert res.info["lbfgs_iterations"] == 3


@pytest.mark.parametrize("fused", [False, True])
def test_solves_through_host_mirrors_are_the_same(ur5_iiwa, solvers, fused):
    """The transfers CUDA makes (host mirrors, copies in and out) give the same solve as the CPU device's in-place
    buffers, bit for bit, on both paths."""
    from warp_etaik._src.ik.buffers import HostIO

    solver = _solver(solvers, ur5_iiwa, objective="closed_form", num_seeds=4, lbfgs_iters=3, refine_iters=2,
                     mppi_iters=1, fused=fused)
    _, q_start, target = _problems(ur5_iiwa, 2, seed=9)
    a = solver.solve(target, q_start, allow_start_in_collision=True)
    bufs = (solver._fused._buffers if fused else solver._buffers)[2]
    bufs.io = HostIO(bufs.target, bufs.q_start, solver._end(bufs).gathered, mirrored=True)
    b = solver.solve(target, q_start, allow_start_in_collision=True)
    for k in ("q", "cost", "position_error", "min_distance", "seed_index", "solutions_metric"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert a.info["lbfgs_iterations"] == b.info["lbfgs_iterations"]
