"""CUDA-only paths, skipped without a GPU (CI has none; ``python -m pytest tests/test_cuda.py`` runs them on one).

The time term on a second stream beside the kinematic cost kernels: a missing join would let the time
term's outputs be read before they are written, so every check starts from poisoned outputs.
"""

import numpy as np
import pytest
import warp as wp

pytestmark = pytest.mark.skipif(not wp.is_cuda_available(), reason="needs a CUDA device")


@pytest.fixture(scope="module")
def model(ur5_iiwa):
    from warp_etaik._src.time.time_model import TimeModel
    from warp_etaik.apps.scan import default_model_path

    return TimeModel.load(default_model_path("ur5_iiwa", labels=("toppra",)), system=ur5_iiwa, device="cuda:0")


def _solver(system, model, backend, overlap, **kw):
    from warp_etaik import Solver, TimeTermMLP

    return Solver(system, objective=TimeTermMLP(model, backend=backend), device="cuda:0", overlap_time_term=overlap,
                  **kw)


@pytest.mark.parametrize("rows, threads, block", [(64, None, 0), (3000, None, 0), (64, 8, 0),  # 64, 32, 8 a row
                                                  (64, None, 64), (3000, None, 32), (64, None, 8)])
def test_cost_evaluation_matches_the_cpu(system, rows, threads, block):
    """The cost kernels with many threads a row (atomic force sums, per-item pose/sphere threads; from 16 threads
    the split runs of pairs, below them the whole runs), or the one-launch block kernel (block barriers between
    the stages), against the CPU device's one thread a row, itself checked against float64 and finite
    differences elsewhere. Colliding rows beyond the limits, with branches in the body tree (``dual_franka``'s
    fingers)."""
    from warp_etaik._src.model.cost_params import make_cost_params
    from warp_etaik.kernels import cost as kcost
    from warp_etaik.kernels import evaluate as keval

    rng = np.random.default_rng(7)
    q = rng.uniform(system.lower - 0.1, system.upper + 0.1, (rows, system.dof))
    target = system.relative_pose(system.sample_configurations(rows, seed=8, collision_free=False))
    p = dict(w_collision=5.0, margin=0.05, w_limits=2.0, limit_activation=0.1)
    cpu = system.evaluate(q, target, params=p, device="cpu")
    dev = wp.get_device("cuda:0")
    chain, sph, lower, upper = system.device_tables(dev)
    out = kcost.EvalBuffers(rows, system, dev, True)
    keval.launch_evaluate(chain, sph, make_cost_params(**p, mode=0), wp.array(q.astype(np.float32), device=dev),
                          wp.array(system.check_target(target, rows), dtype=wp.transform, device=dev), lower, upper,
                          1, True, out, cull=1.0e9, device=dev, threads=threads, block_threads=block)
    gpu = dict(cost=out.cost, terms=out.terms, position_error=out.pos_err, rotation_error=out.rot_err,
               min_distance=out.min_dist, grad=out.grad)
    gpu = {k: v.numpy().astype(np.float64) for k, v in gpu.items()}
    assert np.mean(cpu["terms"][:, 3] > 0) > 0.5  # most rows collide
    for k in ("cost", "terms", "position_error", "rotation_error", "min_distance"):
        np.testing.assert_allclose(gpu[k], cpu[k], rtol=1e-4, atol=1e-5, err_msg=k)
    scale = np.abs(cpu["grad"]).max(axis=1, keepdims=True)
    np.testing.assert_allclose(gpu["grad"] / scale, cpu["grad"] / scale, atol=1e-4)


@pytest.mark.parametrize("backend", ["torch", "warp"])
def test_overlapped_evaluation_matches_sequential(ur5_iiwa, model, backend):
    from warp_etaik._src.ik.buffers import _Buffers
    from warp_etaik._src.ik.costs import params_from_weights

    rows = 512
    q = ur5_iiwa.sample_configurations(rows, seed=3, collision_free=False).astype(np.float32)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(1, seed=4))
    out = {}
    for overlap in (False, True):
        s = _solver(ur5_iiwa, model, backend, overlap, num_seeds=rows, mppi_iters=0)
        assert s.overlap_time_term is overlap
        bufs = _Buffers(s, 1)
        bufs.q.assign(q)
        bufs.target.assign(ur5_iiwa.check_target(target, 1))
        bufs.q_start.assign(q[:1])
        params = params_from_weights(s.weights, margin=ur5_iiwa.collision_margin)
        ev = bufs.main
        got = []
        for _ in range(3):
            ev.time_value.fill_(1.0e3)  # poison: read before the time term wrote it -> a cost off by ~1e3
            ev.time_grad.fill_(1.0e3)
            s._evaluate(bufs.q, ev, bufs, rows, True, params)
            got.append((ev.cost.numpy().copy(), ev.grad.numpy().copy()))
        out[overlap] = got
    for (c0, g0), (c1, g1) in zip(out[False], out[True], strict=True):
        np.testing.assert_allclose(c1, c0, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(g1, g0, rtol=1e-3, atol=1e-2)


@pytest.mark.parametrize("backend", ["torch", "warp"])
@pytest.mark.parametrize("line_search", ["exact", "values"])
def test_overlapped_solve_matches_sequential(ur5_iiwa, model, backend, line_search):
    """Whole solves, captured in a CUDA graph (torch's or Warp's) and replayed on new inputs."""
    q = ur5_iiwa.sample_configurations(6, seed=11)
    target, q_start = ur5_iiwa.relative_pose(q[3:]), q[:3]
    out = {}
    for overlap in (False, True):
        s = _solver(ur5_iiwa, model, backend, overlap, num_seeds=64, lbfgs_iters=30, time_line_search=line_search)
        s.solve(target[::-1], q_start[::-1])  # warm-up and capture
        res = s.solve(target, q_start)
        assert res.info["graph"] == ("torch" if backend == "torch" else "warp")
        assert res.info["overlap_time_term"] is overlap and res.info["time_line_search"] == line_search
        out[overlap] = res
    a, b = out[False], out[True]
    assert a.success.all() and b.success.all()
    # float atomics in the collision kernel make two CUDA runs differ in the last bits, which 30 iterations can
    # amplify into another seed winning: the selected costs and times agree closely, not bit for bit
    np.testing.assert_allclose(b.cost, a.cost, rtol=0.05)
    np.testing.assert_allclose(b.terms["time"], a.terms["time"], rtol=0.05)
    np.testing.assert_allclose(b.terms["time"], model.predict(q_start, b.q), rtol=2e-2)


def test_default_overlap_is_for_small_evaluations_only(ur5_iiwa, model):
    """overlap_time_term=None: the second stream for evaluations of at most OVERLAP_MAX_ROWS rows."""
    from warp_etaik import Solver
    from warp_etaik._src.ik.solver import OVERLAP_MAX_ROWS

    q = ur5_iiwa.sample_configurations(2, seed=5)
    target = ur5_iiwa.relative_pose(q[1:])
    for seeds in (20, 2 * OVERLAP_MAX_ROWS):  # 80 trial rows; then every evaluation is larger than the limit
        s = Solver(ur5_iiwa, objective="mlp", time_model=model, num_seeds=seeds, lbfgs_iters=5, device="cuda:0")
        res = s.solve(target, q[:1])
        assert res.info["overlap_time_term"] is (seeds == 20)
        assert s.solve(target, q[:1]).info["overlap_time_term"] is (seeds == 20)  # the replayed graph's


def test_torch_graph_warm_up_runs_the_replays_iterations(ur5_iiwa, model):
    """With a torch MLP the graph cannot stop early, so the eager warm-up (the first call) runs the full count as
    well: the first and the replayed call report the same iterations for the same inputs."""
    q = ur5_iiwa.sample_configurations(2, seed=7)
    target = ur5_iiwa.relative_pose(q[1:])
    s = _solver(ur5_iiwa, model, "torch", None, num_seeds=20, lbfgs_iters=30, early_exit=1e6, early_exit_every=5)
    first, again = s.solve(target, q[:1]), s.solve(target, q[:1])
    assert again.info["graph"] == "torch"
    assert first.info["lbfgs_iterations"] == again.info["lbfgs_iterations"] == 30
    np.testing.assert_allclose(again.terms["time"], first.terms["time"], rtol=0.05)


@pytest.mark.parametrize("precision, tol", [("fp32", 1e-5), ("tf32", 3e-3)])
def test_tile_mlp_matches_torch_float64(precision, tol):
    """The fused tile MLP on CUDA (cuBLASDx products; tf32 keeps 10 mantissa bits) against float64 torch,
    with output rows past the batch holding a sentinel the kernel must not overwrite."""
    import torch

    from warp_etaik._src.time.time_model import TimeModel
    from warp_etaik.kernels import mlp_tile

    torch.manual_seed(3)
    m = TimeModel(13, width=256, depth=4, activation="silu")
    with torch.no_grad():
        for p in m.parameters():
            p.mul_(1.5)
    tm = mlp_tile.TileMLP(m, "cuda:0", precision=precision)
    m64 = TimeModel(13, width=256, depth=4, activation="silu").double()
    m64.load_state_dict({k: v.double() for k, v in m.state_dict().items()})
    for batch in (1, 37, 2000):
        x = np.random.default_rng(batch).uniform(-1.0, 1.0, (batch, 78)).astype(np.float32)
        y_ref, g_ref = (t.numpy() for t in m64.network_with_input_grad(torch.as_tensor(x, dtype=torch.float64)))
        y_big = wp.full(batch + 32, 7.0, dtype=wp.float32, device="cuda:0")
        g_big = wp.full((batch + 32, 78), 7.0, dtype=wp.float32, device="cuda:0")
        tm(wp.array(x, dtype=wp.float32, device="cuda:0"), y_big[:batch], g_big[:batch])
        yn, gn = y_big.numpy(), g_big.numpy()
        assert np.all(yn[batch:] == 7.0) and np.all(gn[batch:] == 7.0)
        assert np.abs(yn[:batch] - y_ref).max() <= tol * max(1.0, np.abs(y_ref).max())
        assert np.abs(gn[:batch] - g_ref).max() <= tol * max(np.abs(g_ref).max(), 1e-3)
        # the forward-only build (value-only calls): the same values, gradient output and sentinel untouched
        y_val = wp.full(batch + 32, 7.0, dtype=wp.float32, device="cuda:0")
        g_val = wp.full((batch, 78), 5.0, dtype=wp.float32, device="cuda:0")
        tm(wp.array(x, dtype=wp.float32, device="cuda:0"), y_val[:batch], g_val, with_grad=False)
        yv = y_val.numpy()
        assert np.all(yv[batch:] == 7.0) and np.all(g_val.numpy() == 5.0)
        assert np.abs(yv[:batch] - y_ref).max() <= tol * max(1.0, np.abs(y_ref).max())


@pytest.mark.parametrize("n", [7, 13, 16])
def test_block_step_matches_the_thread_step(n):
    """The L-BFGS step with a block of 32 threads a row (tile reductions) against the one-thread kernel on CUDA:
    the same acceptances and history slots, the same vectors up to the order of the float32 sums."""
    from test_lbfgs import _launch_step, _state

    from warp_etaik.kernels import lbfgs as klbfgs

    st, scales = _state(np.random.default_rng(300 + n), 24, n, 6, 4)
    f = lambda v: wp.array(np.asarray(v, dtype=np.float32), device="cuda:0")  # noqa: E731
    got = []
    for kernel in (klbfgs.lbfgs_step_kernel, klbfgs.lbfgs_step_block_kernel):
        arr = {k: wp.array(v.astype(np.float32) if v.dtype.kind == "f" else v, device="cuda:0") for k, v in st.items()}
        _launch_step(kernel, 24, [arr["cost_trial"], arr["grad_trial"], f(scales), f(np.full(n, -0.9)),
                                  f(np.full(n, 0.95)), 1e-4, 0.08, 1, 1, 1],
                     [arr[k] for k in ("q", "cost", "grad", "s_hist", "y_hist", "rho", "count", "head", "alpha", "d",
                                       "q_trial")], "cuda:0")
        got.append({k: v.numpy() for k, v in arr.items()})
    for k in ("count", "head"):
        np.testing.assert_array_equal(got[1][k], got[0][k], err_msg=k)
    for k in ("q", "cost", "grad", "s_hist", "y_hist", "rho", "alpha", "d", "q_trial"):
        np.testing.assert_allclose(got[1][k], got[0][k], rtol=1e-4, atol=1e-6, err_msg=k)


@pytest.mark.parametrize("use_jac,arm_split", [(1, 0), (1, 6), (0, 0)])
def test_half_warp_step_matches_the_one_lane_step(use_jac, arm_split):
    """The fused solve's L-BFGS step with a seed's joints over a half warp (``kernels/step_lanes.py``, shuffle sums)
    against the one-lane step on the same device: five rows (the last half warp's partner idle), iterations that push
    and drop pairs; the same acceptances and history slots, the vectors up to the order of the float32 sums."""
    from test_step_lanes import OUTPUTS, run_steps

    from warp_etaik.kernels.step_lanes import CUDA_LANES

    one = run_steps(1, "cuda:0", use_jac=use_jac, arm_split=arm_split, rows=5)
    lanes = run_steps(CUDA_LANES, "cuda:0", use_jac=use_jac, arm_split=arm_split, rows=5)
    assert one["count"].max() > 1
    for k in ("count", "head"):
        np.testing.assert_array_equal(lanes[k], one[k], err_msg=k)
    for k in OUTPUTS:
        if k not in ("count", "head"):
            np.testing.assert_allclose(lanes[k], one[k], rtol=1e-4, atol=1e-6, err_msg=k)


@pytest.mark.parametrize("absolute", [False, True])
def test_half_warp_polish_matches_the_one_lane_polish(ur5_iiwa, absolute):
    """The pose polish with a seed's joints over a half warp (``kernels.polish.polish_funcs``: the normal matrix
    summed by shuffles, the joint motions over the lanes, half-warp barriers between a lane's writes and the others'
    reads) against the one-thread polish on the same device, five rows each (the last half warp's partner idle):
    four iterations from seeds 1-2 cm and a few degrees from their targets, and one from seeds far from theirs, two
    on a joint limit (locked joints), give the same steps up to float32 rounding. (Four iterations from far away
    amplify the sums' rounding to 2e-4 rad in relative mode and, through kept and undone steps, 6e-3 rad in the
    absolute mode's 7-joint reference arm, on an H100.)"""
    from test_solver import _polish

    from warp_etaik.kernels.lanes import CUDA_LANES

    s = ur5_iiwa

    def targets(qt):
        return np.stack(s.fk(qt), axis=1) if absolute else s.relative_pose(qt)

    near = np.clip(s.sample_configurations(5, seed=31), s.lower + 0.3, s.upper - 0.3)
    far = s.sample_configurations(5, seed=51)
    far[:2, 0] = s.upper[0]
    cases = ((near, targets(near + np.random.default_rng(2).normal(0.0, 0.02, near.shape)), 4, 1e-5),
             (far, targets(s.sample_configurations(5, seed=52)), 1, 1e-4))
    for q, target, iterations, atol in cases:
        one = _polish(s, q, target, iterations, 0.1, 1e-3, absolute=absolute, device="cuda:0")
        lanes = _polish(s, q, target, iterations, 0.1, 1e-3, absolute=absolute, lanes=CUDA_LANES, device="cuda:0")
        assert np.abs(one - q).max() > 0.005
        np.testing.assert_allclose(lanes, one, rtol=0, atol=atol)


@pytest.mark.parametrize("with_grad,w_dist", [(1, 0.3), (0, 0.3), (1, 0.0)])
def test_half_warp_time_addition_matches_the_one_lane_one(with_grad, w_dist):
    """The fused solve's time addition with a row's joints over a half warp against the one-lane version on the same
    device (the row's sum in another order: float32 rounding); lane 0 alone adds it (an added twice would be off by
    the whole sum)."""
    from test_step_lanes import add_time_case, run_add_time

    from warp_etaik.kernels.step_lanes import CUDA_LANES

    case = add_time_case(rows=5)
    ref = run_add_time(1, "cuda:0", case, 2.5, w_dist, with_grad)
    got = run_add_time(CUDA_LANES, "cuda:0", case, 2.5, w_dist, with_grad)
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("dof", [13, 14])
@pytest.mark.parametrize("accumulate", [False, True])
def test_smooth_time_block_kernel_matches_float64(dof, accumulate, monkeypatch):
    """The smooth time with a block of 32 threads a row on CUDA (warp-wide tile reductions; accumulating, one
    thread adds the row's value) against the float64 one-thread kernel on the CPU."""
    from warp_etaik.kernels import policy as kpolicy
    from warp_etaik.kernels import time as ktime

    rng = np.random.default_rng(dof)
    vel, acc = rng.uniform(1.0, 3.0, dof), rng.uniform(3.0, 12.0, dof)
    q_start = rng.uniform(-2, 2, (5, dof))
    q = np.repeat(q_start, 4, 0) + rng.normal(scale=0.8, size=(20, dof))
    out = {}
    for dev, dtype in (("cpu", wp.float64), ("cuda:0", wp.float32)):
        a = lambda x, dev=dev, dtype=dtype: wp.array(np.ascontiguousarray(x), dtype=dtype, device=dev)  # noqa: E731
        value, grad = a(np.full(20, 0.25)), a(np.full((20, dof), 0.5))
        with monkeypatch.context() as m:
            if dev != "cpu":
                m.setattr(kpolicy, "cost_term_threads", lambda rows, n, device: kpolicy.TERM_BLOCK)
            ktime.launch_cost_term(a(q), a(q_start), a(vel), a(acc), value, grad, seeds_per_problem=4, weight=2.0,
                                   accumulate=accumulate)
        out[dev] = value.numpy(), grad.numpy()
    np.testing.assert_allclose(out["cuda:0"][0], out["cpu"][0], rtol=2e-6, atol=1e-6)
    np.testing.assert_allclose(out["cuda:0"][1], out["cpu"][1], rtol=1e-4, atol=1e-5 * np.abs(out["cpu"][1]).max())


def test_top_distinct_on_cuda_matches_the_greedy_reference():
    """The pick's tile argmin over a block's threads (CUDA) gives the CPU's single-thread greedy pick, ties and NaN
    included."""
    from test_subset import _greedy

    from warp_etaik.kernels import subset as ksub

    rng = np.random.default_rng(5)
    P, S, k, dof, threshold = 3, 2000, 32, 13, 0.05
    q = rng.uniform(-0.2, 0.2, (P * S, dof)).astype(np.float32)
    q[100:140] = q[99] + 0.001  # a cluster of near duplicates
    cost = rng.uniform(0.0, 2.0, P * S).astype(np.float32)
    cost[rng.choice(P * S, 50, replace=False)] = np.nan
    cost[10:20] = cost[9]  # ties go to the lower row
    flag = wp.zeros(P * S, dtype=wp.int32, device="cuda:0")
    picked = wp.zeros(P * k, dtype=wp.int32, device="cuda:0")
    out = wp.zeros((P * k, dof), dtype=wp.float32, device="cuda:0")
    ksub.pick_and_gather(wp.array(cost, device="cuda:0"), wp.array(q, device="cuda:0"), S, k, threshold, flag, picked,
                         out, "cuda:0")
    got = picked.numpy().reshape(P, k)
    for p in range(P):
        exp = [p * S + i for i in _greedy(cost[p * S:(p + 1) * S], q[p * S:(p + 1) * S], k, threshold)]
        assert got[p].tolist() == exp
    np.testing.assert_array_equal(out.numpy(), q[got.ravel()])


def test_lowest_rows_on_cuda_match_the_reference():
    """The pruning's pick on CUDA (a block of ``policy.subset_threads`` a problem, the block's prefix sums), with and
    without forced seeds, ties, NaN and infinities, against the stable-sort reference of the CPU tests."""
    from test_prune import _lowest

    from warp_etaik.kernels import subset as ksub

    rng = np.random.default_rng(6)
    P, S, dof = 3, 20000, 13
    cost = np.round(rng.normal(0.0, 1.0, P * S), 2).astype(np.float32)  # many ties
    cost[rng.random(P * S) < 0.01] = np.nan
    cost[5], cost[S + 7] = np.inf, -np.inf
    q = rng.normal(size=(P * S, dof)).astype(np.float32)
    forced = rng.random(S) < 0.05
    forced[[0, S - 1]] = True
    for k in (1, 2000, int(forced.sum()) + 1):
        for mask in (None, forced if k >= forced.sum() else None):
            m = np.zeros(S, dtype=np.int32) if mask is None else mask.astype(np.int32)
            picked = wp.zeros(P * k, dtype=wp.int32, device="cuda:0")
            out = wp.zeros((P * k, dof), dtype=wp.float32, device="cuda:0")
            ksub.keep_lowest_and_gather(wp.array(cost, device="cuda:0"), wp.array(q, device="cuda:0"),
                                        wp.array(m, device="cuda:0"), S, k, picked, out, "cuda:0")
            exp = _lowest(cost, S, k, mask)
            np.testing.assert_array_equal(picked.numpy(), exp, err_msg=f"k={k}")
            np.testing.assert_array_equal(out.numpy(), q[exp])


@pytest.mark.parametrize("warmup", [0, 4])
def test_refine_seeds_on_cuda_fused_and_staged_agree(ur5_iiwa, warmup):
    """The refinement of each problem's best rows (with and without the warm-up) on CUDA: the staged and the fused
    path pick, refine and scatter alike (the same time terms within 0.5%), and every problem is solved."""
    from warp_etaik import Solver

    P, S = 4, 512
    q_start = ur5_iiwa.sample_configurations(P, seed=95)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(P, seed=96))
    kw = dict(device="cuda:0", objective="closed_form", num_seeds=S, refine_seeds=16, refine_warmup=warmup)
    rs = Solver(ur5_iiwa, fused=False, **kw).solve(target, q_start)
    rf = Solver(ur5_iiwa, fused=True, **kw).solve(target, q_start)
    assert rs.success.all() and rf.success.all()
    assert abs(float(np.mean(rf.terms["time"])) / float(np.mean(rs.terms["time"])) - 1.0) < 5e-3


@pytest.mark.parametrize("rows_a_block, block_dim", [(4, 128), (16, 128), (64, 256), (1, 32)])
def test_time_lanes_on_cuda_match_one_thread_a_row(rows_a_block, block_dim):
    """The closed-form time with a row's joints over the block's threads (``kernels/time_lanes.py``, as the fused
    solve runs it) against the one-thread-a-row kernel on the same device (the same operations; the compiler may
    fuse a multiply-add differently in the two kernels, hence a float32 tolerance)."""
    import os
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from test_time_lanes import case, run_both

    for weight, accumulate in ((1.0, 0), (0.7, 1)):
        q, q_start, vmax, amax = case(rows=200, dof=13, seeds=20)
        (rv, rg), (v, g) = run_both(q, q_start, vmax, amax, 20, weight, accumulate, "cuda:0", block_dim,
                                    rows_a_block)
        np.testing.assert_allclose(v, rv, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(g, rg, rtol=1e-5, atol=1e-6)
