"""The pruning of each problem's seeds after a few L-BFGS iterations (``Solver(prune_seeds=..., prune_iters=...,
prune_spread=...)``, ``kernels/subset.lowest_rows_kernel``, ``warp-etaik evaluate --prune-seeds/--prune-iters/
--prune-spread``)."""

import numpy as np
import pytest
import warp as wp

import warp_etaik
from warp_etaik import InputError, Solver, SolverConfig
from warp_etaik._src.ik.buffers import _Buffers
from warp_etaik.kernels import seeds as kseeds
from warp_etaik.kernels import subset as ksub

KW = dict(device="cpu", objective="closed_form")


def _lowest(cost, seeds, k, forced=None):
    """Reference pick: each problem's ``k`` rows of lowest cost (stable: of equal costs the lower row; NaN after
    everything, +inf included), the ``forced`` seeds (a (seeds,) mask) before all of them, as absolute rows in row
    order."""
    forced = np.zeros(seeds, dtype=bool) if forced is None else np.asarray(forced, dtype=bool)
    out = []
    for p in range(len(cost) // seeds):
        c = cost[p * seeds:(p + 1) * seeds]
        order = np.lexsort((np.arange(seeds), np.where(np.isnan(c), 0.0, c), np.isnan(c), ~forced))
        out += sorted(p * seeds + int(i) for i in order[:k])
    return np.array(out, dtype=np.int64)


def _mask(forced, seeds):
    m = np.zeros(seeds, dtype=np.int32) if forced is None else np.asarray(forced, dtype=np.int32)
    return wp.array(m, dtype=wp.int32, device="cpu")


def _pick(cost, seeds, k, forced=None):
    cost = np.asarray(cost, dtype=np.float32)
    picked = wp.zeros(len(cost) // seeds * k, dtype=wp.int32, device="cpu")
    wp.launch_tiled(ksub.lowest_rows_kernel, dim=[len(cost) // seeds], block_dim=1,
                    inputs=[wp.array(cost, device="cpu"), _mask(forced, seeds), seeds, k], outputs=[picked],
                    device="cpu")
    return picked.numpy()


@pytest.mark.parametrize("k", [1, 2, 7, 36, 37])
def test_lowest_rows_match_a_stable_sort(k):
    """Ties (to the lower row), NaN (last, after +inf), negative costs and -inf, a problem of equal costs and one of
    NaN only, against a stable numpy sort; k = 1 and k = seeds included."""
    rng = np.random.default_rng(7)
    P, S = 6, 37
    cost = rng.uniform(0.0, 10.0, P * S).astype(np.float32)
    cost[:S:3] = cost[1]  # problem 0: many ties with row 1
    cost[[S + 2, S + 9, S + 30]] = np.nan
    cost[S + 5] = np.inf
    cost[S + 6] = cost[S + 7] = cost[S + 8] = 0.25
    cost[2 * S:3 * S] = rng.uniform(-5.0, 5.0, S)  # negative costs order below the positive ones
    cost[2 * S + 4], cost[2 * S + 11] = -np.inf, np.float32(-1e-30)
    cost[3 * S:4 * S] = 3.0  # every row ties: the first k
    cost[4 * S:5 * S] = np.nan  # every row NaN: the first k
    cost[5 * S:6 * S] = np.round(rng.uniform(0.0, 3.0, S))  # few distinct values: ties across the boundary
    got = _pick(cost, S, k)
    np.testing.assert_array_equal(got, _lowest(cost, S, k))
    assert got[3 * k:4 * k].tolist() == list(range(3 * S, 3 * S + k))
    assert got[4 * k:5 * k].tolist() == list(range(4 * S, 4 * S + k))


@pytest.mark.parametrize("threads", [2, 3, 32, 256])
def test_lowest_rows_with_several_threads_a_block(threads, monkeypatch):
    """The kernel's multi-thread path (contiguous chunks a thread, the block's prefix sums), which CUDA runs: the
    CPU device runs blocks of several threads with ``wp.config.enable_cpu_blocks``."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    rng = np.random.default_rng(threads)
    P, S = 3, 1000
    cost = np.round(rng.normal(0.0, 1.0, P * S), 1).astype(np.float32)  # many ties across the chunks
    cost[rng.random(P * S) < 0.05] = np.nan
    cost[7], cost[S + 3] = -0.0, np.inf
    forced = rng.random(S) < 0.02
    forced[[0, S - 1]] = True
    for k in (1, 77, 999, S):
        for mask in (None, forced if k >= forced.sum() else None):
            picked = wp.zeros(P * k, dtype=wp.int32, device="cpu")
            wp.launch_tiled(ksub.lowest_rows_kernel, dim=[P], block_dim=threads,
                            inputs=[wp.array(cost, device="cpu"), _mask(mask, S), S, k], outputs=[picked],
                            device="cpu")
            np.testing.assert_array_equal(picked.numpy(), _lowest(cost, S, k, mask), err_msg=f"k={k}")


def test_lowest_rows_random_sizes():
    """Many random shapes and value sets (with many ties: costs on a coarse grid) against the reference."""
    rng = np.random.default_rng(8)
    for _ in range(40):
        P, S = int(rng.integers(1, 5)), int(rng.integers(1, 50))
        k = int(rng.integers(1, S + 1))
        cost = np.round(rng.normal(0.0, 2.0, P * S), int(rng.integers(0, 3))).astype(np.float32) + np.float32(0.0)
        cost[rng.random(P * S) < 0.1] = np.nan  # (+ 0.0: no -0.0, see test_lowest_rows_negative_zero_ties_zero)
        np.testing.assert_array_equal(_pick(cost, S, k), _lowest(cost, S, k), err_msg=f"P={P} S={S} k={k}")


def test_forced_rows_are_kept_whatever_their_cost():
    """The masked seeds are kept in every problem even with the highest, infinite or NaN costs (and -inf beside
    them is no lower); the other rows are the lowest of the rest, in row order."""
    rng = np.random.default_rng(10)
    P, S = 4, 30
    cost = rng.uniform(0.0, 1.0, P * S).astype(np.float32)
    forced = np.zeros(S, dtype=bool)
    forced[[0, 3, 17, 29]] = True
    cost[3], cost[S + 17], cost[2 * S + 29] = np.nan, np.inf, 1e30
    cost[3 * S + 5] = -np.inf  # a row below the forced ones' costs is still kept (k covers it)
    for k in (4, 5, 11, S):
        got = _pick(cost, S, k, forced)
        np.testing.assert_array_equal(got, _lowest(cost, S, k, forced))
        for p in range(P):
            rows = got[p * k:(p + 1) * k] - p * S
            assert set(np.nonzero(forced)[0]) <= set(rows.tolist())
            assert (np.diff(rows) > 0).all()
    assert (_pick(cost, S, 4, forced).reshape(P, 4) - np.arange(P)[:, None] * S == [0, 3, 17, 29]).all()
    rand = rng.random(S) < 0.3  # random masks and sizes against the reference
    for k in range(int(rand.sum()), S + 1, 3):
        np.testing.assert_array_equal(_pick(cost, S, k, rand), _lowest(cost, S, k, rand), err_msg=f"k={k}")


def test_lowest_rows_negative_zero_ties_zero():
    cost = np.array([0.0, -0.0, 1.0], dtype=np.float32)
    np.testing.assert_array_equal(_pick(cost, 3, 1), _lowest(cost, 3, 1))  # [0]: the lower of two equal costs


def test_keep_lowest_and_gather_copies_the_kept_rows():
    rng = np.random.default_rng(9)
    P, S, k, dof = 3, 20, 4, 5
    cost = rng.uniform(0.0, 1.0, P * S).astype(np.float32)
    cost[S + 3] = np.nan
    q = rng.normal(size=(P * S, dof)).astype(np.float32)
    picked = wp.zeros(P * k, dtype=wp.int32, device="cpu")
    q_out = wp.zeros((P * k, dof), dtype=wp.float32, device="cpu")
    forced = np.zeros(S, dtype=bool)
    forced[[2, 11]] = True
    ksub.keep_lowest_and_gather(wp.array(cost, device="cpu"), wp.array(q, device="cpu"), _mask(forced, S), S, k,
                                picked, q_out, "cpu")
    exp = _lowest(cost, S, k, forced)
    np.testing.assert_array_equal(picked.numpy(), exp)
    np.testing.assert_array_equal(q_out.numpy(), q[exp])


def _problems(system, P, seed):
    q_start = system.sample_configurations(P, seed=seed)
    return system.relative_pose(system.sample_configurations(P, seed=seed + 1)), q_start


def _record_picks(monkeypatch):
    """The inputs and outputs of every ``keep_lowest_and_gather`` of the solves during the test."""
    calls, orig = [], ksub.keep_lowest_and_gather

    def keep(cost, q, forced, seeds, k, picked, q_out, device):
        c, qq = cost.numpy().copy(), q.numpy().copy()
        orig(cost, q, forced, seeds, k, picked, q_out, device)
        calls.append(dict(cost=c, q=qq, forced=forced.numpy().astype(bool), seeds=seeds, k=k,
                          picked=picked.numpy().copy(), q_out=q_out.numpy().copy()))

    monkeypatch.setattr(ksub, "keep_lowest_and_gather", keep)
    return calls


def _parent(solver, P):
    """(q, cost, kept rows or None) of the whole solve's rows (before the pruning) of the solver's last solve."""
    if solver._fused is not None:
        b = solver._fused._buffers[P]
        q, cost = b.state.q, b.state.cost
    else:
        b = solver._buffers[P]
        q, cost = b.q, b.main.cost
    return q.numpy(), cost.numpy(), (b.kept_rows.numpy() if b.pruned is not None else None)


@pytest.mark.parametrize("fused", [True, False])
def test_pruning_keeps_each_problems_lowest_rows_after_k_iterations(ur5_iiwa, monkeypatch, fused):
    """The rows handed on are where a solve of only k L-BFGS iterations (no polish, no refinement) leaves every
    seed, and they are each problem's N lowest-cost rows there, in row order."""
    P, S, N, k, L = 3, 24, 6, 3, 8
    target, q_start = _problems(ur5_iiwa, P, seed=101)
    calls = _record_picks(monkeypatch)
    pruned = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=L, refine_iters=4, prune_seeds=N, prune_iters=k, fused=fused,
                    **KW)
    res = pruned.solve(target, q_start)
    assert len(calls) == 1
    first = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=k, polish_iters=0, refine_iters=0, fused=fused, **KW)
    first.solve(target, q_start)
    q_k, cost_k, _ = _parent(first, P)  # (its final evaluation is the L-BFGS cost: no tie-breaker change, no cull)
    c = calls[0]
    assert (c["seeds"], c["k"]) == (S, N)
    forced = pruned.prune_forced()
    np.testing.assert_array_equal(c["forced"], forced)
    assert forced.sum() == N // 2  # (the default spread, 0.5)
    np.testing.assert_array_equal(c["q"], q_k)
    np.testing.assert_allclose(c["cost"], cost_k, rtol=1e-6)
    exp = _lowest(c["cost"], S, N, forced)
    np.testing.assert_array_equal(c["picked"], exp)
    np.testing.assert_array_equal(_lowest(cost_k, S, N, forced), exp)  # (no near tie decides the pick)
    np.testing.assert_array_equal(c["q_out"], q_k[exp])
    q_parent, cost_parent, kept = _parent(pruned, P)
    np.testing.assert_array_equal(kept, exp)
    np.testing.assert_array_equal(q_parent, q_k)  # the solve's end ran on other buffers
    np.testing.assert_array_equal(cost_parent, c["cost"])
    # the pick is not trivial: it is not the first N rows, nor the N best of the seeds before the iterations
    assert any(exp[p * N:(p + 1) * N].tolist() != list(range(p * S, p * S + N)) for p in range(P))
    assert res.info["prune_seeds"] == N and res.info["prune_iters"] == k


@wp.kernel
def _copy_rows_kernel(
    seeds: wp.array2d(dtype=wp.float32),
    q_start: wp.array2d(dtype=wp.float32),
    lower: wp.array(dtype=wp.float32),
    upper: wp.array(dtype=wp.float32),
    include_start: int,
    local_end: int,
    q: wp.array2d(dtype=wp.float32),
):
    """``kernels.seeds.seed_rows_kernel``'s signature; ``seeds`` (P S, dof) holds every row's first point."""
    r, j = wp.tid()
    q[r, j] = seeds[r, j]


def _solve_from_rows(system, rows, target, q_start, monkeypatch, **kw):
    """A plain staged solve of N = rows / P seeds a problem, without MPPI, whose seeds are ``rows`` (P N, dof)."""
    P = q_start.shape[0]
    solver = Solver(system, num_seeds=rows.shape[0] // P, mppi_iters=0, fused=False, **kw)
    bufs = solver._buffers[P] = _Buffers(solver, P)
    bufs.seeds = wp.array(rows, dtype=wp.float32, device="cpu")
    with monkeypatch.context() as m:
        m.setattr(kseeds, "seed_rows_kernel", _copy_rows_kernel)
        return solver.solve(target, q_start)


@pytest.mark.parametrize("fused", [True, False])
def test_kept_rows_finish_as_a_solve_of_n_seeds(ur5_iiwa, monkeypatch, fused):
    """The rest of the solve on the kept rows is a solve of N seeds from them, with L - k iterations of a fresh
    history, the polish, the refinement and the selection: a staged N-seed solve started from the kept rows gives
    the same answer, its winning seed is the kept row's, and seed_index names that row's seed in the whole solve."""
    P, S, N, k, L = 3, 24, 6, 3, 8
    target, q_start = _problems(ur5_iiwa, P, seed=111)
    calls = _record_picks(monkeypatch)
    pruned = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=L, refine_iters=4, prune_seeds=N, prune_iters=k, fused=fused,
                    **KW)
    a = pruned.solve(target, q_start)
    kept_q, kept = calls[0]["q_out"], calls[0]["picked"]
    b = _solve_from_rows(ur5_iiwa, kept_q, target, q_start, monkeypatch, lbfgs_iters=L - k, refine_iters=4, **KW)
    if fused:
        np.testing.assert_allclose(a.q, b.q, atol=1e-5)
        for name in b.terms:
            np.testing.assert_allclose(a.terms[name], b.terms[name], rtol=1e-4, atol=1e-6)
    else:
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.success, b.success)
    assert ((b.seed_index >= 0) & (b.seed_index < N)).all()
    whole = kept[np.arange(P) * N + b.seed_index] - np.arange(P) * S
    np.testing.assert_array_equal(a.seed_index, whole)
    assert ((a.seed_index >= 0) & (a.seed_index < S)).all()
    assert (a.seed_index != b.seed_index).any()  # (the whole solve's seed is not the kept row's index)
    assert a.info["lbfgs_iterations"] == L and b.info["lbfgs_iterations"] == L - k
    assert a.success.all()
    # the answers are real: the pose reached, within the limits (independent of the solver's own errors)
    rel = ur5_iiwa.relative_pose(a.q)
    assert np.linalg.norm(rel[:, :3] - target[:, :3], axis=1).max() < 1e-3
    assert ur5_iiwa.within_limits(a.q, tol=1e-5).all()


def test_the_iterations_of_each_part(ur5_iiwa, monkeypatch):
    """k fixed iterations on every seed, then L - k on the kept rows (the staged path's L-BFGS calls; the fused
    launches' parameters and stages)."""
    from warp_etaik._src.ik.staged import StagedSolve
    from warp_etaik.kernels import solve as ksolve

    P, S, N, k, L = 1, 24, 4, 2, 7
    target, q_start = _problems(ur5_iiwa, P, seed=121)
    kw = dict(num_seeds=S, lbfgs_iters=L, refine_iters=0, prune_seeds=N, prune_iters=k, **KW)
    calls, orig = [], StagedSolve._lbfgs

    def lbfgs(self, bufs, params, iters=None):
        calls.append((bufs.rows_per_problem, iters, bufs.first_iters))
        return orig(self, bufs, params, iters=iters)

    monkeypatch.setattr(StagedSolve, "_lbfgs", lbfgs)
    r = Solver(ur5_iiwa, fused=False, **kw).solve(target, q_start)
    assert calls == [(S, k, k), (N, None, L - k)]
    assert r.info["lbfgs_iterations"] == L
    fused = Solver(ur5_iiwa, fused=True, **kw)
    r = fused.solve(target, q_start)
    b = fused._fused._buffers[P]
    assert (b.params.lbfgs_iters, b.pruned.params.lbfgs_iters) == (k, L - k)
    assert (b.params.stages, b.pruned.params.stages) == (
        ksolve.STAGE_SEED | ksolve.STAGE_LBFGS, ksolve.STAGE_LBFGS | ksolve.STAGE_POLISH | ksolve.STAGE_FINAL)
    assert (b.params.mppi_iters, b.pruned.params.mppi_iters) == (fused.mppi_iters, 0)
    assert r.info["lbfgs_iterations"] == L


@pytest.mark.parametrize("refine_seeds", [None, 3])
def test_pruned_fused_and_staged_agree_and_ignore_the_batch(dual_franka, refine_seeds):
    P, S = 3, 32
    target, q_start = _problems(dual_franka, P, seed=131)
    kw = dict(num_seeds=S, lbfgs_iters=10, refine_iters=6, refine_seeds=refine_seeds, prune_seeds=8, prune_iters=3,
              **KW)
    staged, fused = Solver(dual_franka, fused=False, **kw), Solver(dual_franka, fused=True, **kw)
    assert staged.refine_subset == fused.refine_subset == (refine_seeds is not None)
    rs, rf = staged.solve(target, q_start), fused.solve(target, q_start)
    assert rs.success.all() and rf.success.all()
    np.testing.assert_allclose(rf.terms["time"], rs.terms["time"], rtol=2e-3)
    np.testing.assert_array_equal(rf.seed_index, rs.seed_index)
    for solver, batch in ((fused, rf), (staged, rs)):
        one = solver.solve(target[1:2], q_start[1:2])  # the same problem alone
        np.testing.assert_array_equal(one.q[0], batch.q[1])
        assert one.seed_index[0] == batch.seed_index[1]
        two = solver.solve(target[::-1], q_start[::-1])  # the batch reordered
        np.testing.assert_array_equal(two.q[::-1], batch.q)
        np.testing.assert_array_equal(two.seed_index[::-1], batch.seed_index)


@pytest.mark.parametrize("fused, spread", [(True, 0.0), (False, 0.0), (True, 0.5)])
def test_a_start_that_solves_is_kept_and_chosen(ur5_iiwa, fused, spread):
    """With include_start, a problem whose start already reaches the target (no motion) keeps seed 0 and
    returns it, at any position in the batch (seed_index 0, not its row in the kept or the whole rows); by its
    cost alone (spread 0) or forced (the spread's first seed)."""
    P, S, N = 3, 24, 5
    target, q_start = _problems(ur5_iiwa, P, seed=141)
    target[1] = ur5_iiwa.relative_pose(q_start[1:2])[0]
    target[2] = ur5_iiwa.relative_pose(q_start[2:3])[0]
    s = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=8, refine_iters=4, prune_seeds=N, prune_iters=3,
               prune_spread=spread, include_start=True, fused=fused, **KW)
    assert s.prune_forced()[0] == (spread > 0)
    r = s.solve(target, q_start)
    _, _, kept = _parent(s, P)
    assert kept[N] == S and kept[2 * N] == 2 * S  # the starts' rows are kept (their cost is the lowest)
    assert r.seed_index[1:].tolist() == [0, 0] and r.success[1:].all()
    np.testing.assert_allclose(r.q[1:], q_start[1:], atol=1e-4)
    assert r.terms["time"][1:].max() < r.terms["time"][0]  # (the smoothed term is not 0 at no motion)


def test_info_defaults_and_no_pruning_when_keeping_every_seed(ur5_iiwa):
    P, S = 2, 16
    target, q_start = _problems(ur5_iiwa, P, seed=151)
    kw = dict(num_seeds=S, lbfgs_iters=6, refine_iters=3, **KW)
    plain = Solver(ur5_iiwa, **kw)
    assert not plain.prune and plain.prune_seeds == S and plain.prune_iters == 0
    a = plain.solve(target, q_start)
    assert (a.info["prune_seeds"], a.info["prune_iters"], a.info["lbfgs_iterations"]) == (S, 0, 6)
    assert a.info["prune_spread"] == 0.0 and plain.prune_spread == 0.0
    for n in (S, S + 1, 1000):  # every seed kept: no pruning, the same solve bit for bit
        s = Solver(ur5_iiwa, prune_seeds=n, prune_iters=3, **kw)
        assert not s.prune and s.prune_seeds == S and s.prune_iters == 0
        b = s.solve(target, q_start)
        assert _parent(s, P)[2] is None
        np.testing.assert_array_equal(b.q, a.q)
        np.testing.assert_array_equal(b.seed_index, a.seed_index)
        np.testing.assert_array_equal(b.cost, a.cost)
        assert (b.info["prune_seeds"], b.info["prune_iters"], b.info["lbfgs_iterations"]) == (S, 0, 6)
    s = Solver(ur5_iiwa, prune_seeds=S, prune_iters=50, **kw)  # prune_iters is not checked without pruning
    assert s.prune_iters == 0
    s = Solver(ur5_iiwa, prune_seeds=4, **kw)  # the default prune_iters
    assert s.prune and s.prune_iters == warp_etaik.PRUNE_ITERS == SolverConfig().prune_iters == 5
    assert SolverConfig().prune_seeds is None
    r = s.solve(target, q_start)
    assert (r.info["prune_seeds"], r.info["prune_iters"], r.info["lbfgs_iterations"]) == (4, 5, 6)
    assert r.info["refine_seeds"] == 4 and not s.refine_subset  # the refinement's rows: the kept ones


def test_refine_seeds_is_clipped_to_the_kept_seeds(ur5_iiwa):
    kw = dict(num_seeds=64, lbfgs_iters=10, prune_seeds=8, **KW)
    s = Solver(ur5_iiwa, **kw)
    assert s.refine_seeds == 8 and not s.refine_subset and s.refine_warmup == 0
    s = Solver(ur5_iiwa, refine_seeds=20, refine_warmup=3, **kw)
    assert s.refine_seeds == 8 and not s.refine_subset and s.refine_warmup == 0
    s = Solver(ur5_iiwa, refine_seeds=3, refine_warmup=2, **kw)
    assert s.refine_seeds == 3 and s.refine_subset and s.refine_warmup == 2


def _first_seeds(solver_n, solver_s):
    """The rows of ``solver_s``'s seed table that a spread of ``solver_n.num_seeds`` forces: its start, its first
    local seeds (the same offsets as ``solver_n``'s, checked) and its first Halton seeds, as many of each as
    ``solver_n`` (a solve of that many seeds, the same settings) has."""
    n, S = solver_n.num_seeds, solver_s.num_seeds
    a, b = solver_n.seed_table(), solver_s.seed_table()
    first = int(solver_s.include_start)
    n_local = solver_n.local_end - first
    rows = list(range(first)) + list(range(first, first + n_local)) + list(
        range(solver_s.local_end, solver_s.local_end + n - first - n_local))
    assert len(rows) == n and max(rows) < S
    np.testing.assert_array_equal(b[first:first + n_local], a[first:first + n_local])  # (the same local offsets)
    return np.array(rows)


def test_prune_forced_is_the_spread_of_a_smaller_solve(ur5_iiwa):
    """The forced seeds are spread N rows (rounded half up, at most N - 1 below a spread of 1): the start, then local
    and Halton seeds as many as a solve of that many seeds has, the first of each kind; the local ones are that
    solve's own local seeds."""
    S, N = 200, 40
    for spread, n in ((0.5, 20), (0.25, 10), (1.0, 40), (0.51, 20), (0.0, 0), (0.99, 39), (0.9999, 39)):
        s = Solver(ur5_iiwa, num_seeds=S, prune_seeds=N, prune_spread=spread, **KW)
        forced = s.prune_forced()
        assert forced.shape == (S,) and forced.dtype == bool and forced.sum() == n, spread
        np.testing.assert_array_equal(s.prune_mask.numpy(), forced.astype(np.int32))
        if n:
            small = Solver(ur5_iiwa, num_seeds=n, **KW)
            np.testing.assert_array_equal(np.nonzero(forced)[0], _first_seeds(small, s))
            assert forced[0] and small.local_end - 1 == int(forced[1:s.local_end].sum())
    plain = Solver(ur5_iiwa, num_seeds=S, **KW)  # no pruning: no forced seed
    assert not plain.prune_forced().any()
    pose = Solver(ur5_iiwa, num_seeds=S, prune_seeds=N, **{**KW, "objective": "none"})  # no local seeds
    f = pose.prune_forced()
    assert pose.local_end == 1 and f.sum() == 20 and f[:20].all()
    few = Solver(ur5_iiwa, num_seeds=24, prune_seeds=20, prune_spread=1.0, local_seeds=0.1, **KW)
    f = few.prune_forced()  # the start, both local seeds (a 20-seed solve has 2), 17 of the 21 Halton ones
    assert few.local_end == 3 and f.sum() == 20
    assert f[:20].all() and not f[20:].any()
    for kept, n in ((1, 0), (2, 1), (3, 2), (5, 3), (6, 3)):  # small N: halves up, one row at least by its cost
        f = Solver(ur5_iiwa, num_seeds=S, prune_seeds=kept, **KW).prune_forced()
        assert f.sum() == n and (n == 0 or f[0]), kept
    nostart = Solver(ur5_iiwa, num_seeds=S, prune_seeds=N, include_start=False, **KW)
    f = nostart.prune_forced()
    assert f.sum() == 20 and f[:10].all() and not f[10:nostart.local_end].any()


def test_the_spread_is_kept_and_changes_the_answers(ur5_iiwa, monkeypatch):
    """With the default spread the forced seeds are among the kept rows of every problem whatever their cost; with
    0 the pick is the lowest costs alone (another pick), both solves reach the pose, and info says the spread."""
    P, S, N = 2, 40, 8
    target, q_start = _problems(ur5_iiwa, P, seed=171)
    calls = _record_picks(monkeypatch)
    kw = dict(num_seeds=S, lbfgs_iters=8, refine_iters=0, prune_seeds=N, prune_iters=3, **KW)
    a = Solver(ur5_iiwa, **kw).solve(target, q_start)
    b = Solver(ur5_iiwa, prune_spread=0.0, **kw).solve(target, q_start)
    (ca, cb) = calls
    assert ca["forced"].sum() == N // 2 and not cb["forced"].any()
    for p in range(P):
        kept = set((ca["picked"][p * N:(p + 1) * N] - p * S).tolist())
        assert set(np.nonzero(ca["forced"])[0].tolist()) <= kept
    np.testing.assert_array_equal(cb["picked"], _lowest(cb["cost"], S, N))
    assert (ca["picked"] != cb["picked"]).any()
    assert (a.info["prune_spread"], b.info["prune_spread"]) == (0.5, 0.0)
    for r in (a, b):
        assert r.success.all()
        rel = ur5_iiwa.relative_pose(r.q)
        assert np.linalg.norm(rel[:, :3] - target[:, :3], axis=1).max() < 1e-3
    assert warp_etaik.PRUNE_SPREAD == SolverConfig().prune_spread == 0.5


def test_bad_prune_values(ur5_iiwa):
    for bad in (0, -2, 2.5, "8"):
        with pytest.raises((InputError, TypeError), match="prune_seeds"):
            Solver(ur5_iiwa, num_seeds=16, prune_seeds=bad, **KW)
        with pytest.raises((InputError, TypeError), match="prune_seeds"):
            SolverConfig(prune_seeds=bad)
    for bad in (-1, 1.5, "2"):
        with pytest.raises((InputError, TypeError), match="prune_iters"):
            SolverConfig(prune_iters=bad)
    for bad in (-0.1, 1.5, float("nan"), float("inf"), "0.5"):
        with pytest.raises((InputError, TypeError), match="prune_spread"):
            SolverConfig(prune_spread=bad)
        with pytest.raises((InputError, TypeError), match="prune_spread"):
            Solver(ur5_iiwa, num_seeds=16, prune_seeds=4, prune_spread=bad, **KW)
    for iters in (8, 9, 40):  # the kept seeds would get no iterations of their own
        with pytest.raises(InputError, match=rf"prune_iters \({iters}\) must be less than lbfgs_iters \(8\)"):
            Solver(ur5_iiwa, num_seeds=16, lbfgs_iters=8, prune_seeds=4, prune_iters=iters, **KW)
    with pytest.raises(InputError, match=r"prune_iters \(35\) must be less than lbfgs_iters \(35\)"):
        Solver(ur5_iiwa, num_seeds=16, prune_seeds=4, prune_iters=35, **KW)  # the default of time objectives
    s = Solver(ur5_iiwa, num_seeds=16, lbfgs_iters=8, prune_seeds=4, prune_iters=0, **KW)  # prune at the seeds
    assert s.prune and s.prune_iters == 0


@pytest.mark.parametrize("fused", [True, False])
def test_prune_iters_zero_picks_from_the_seeds_after_mppi(ur5_iiwa, monkeypatch, fused):
    """prune_iters = 0: the pick reads the cost of the points MPPI leaves (a solve of no L-BFGS iteration there)."""
    P, S, N = 2, 16, 4
    target, q_start = _problems(ur5_iiwa, P, seed=161)
    calls = _record_picks(monkeypatch)
    r = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=5, refine_iters=0, prune_seeds=N, prune_iters=0, fused=fused,
               **KW).solve(target, q_start)
    first = Solver(ur5_iiwa, num_seeds=S, lbfgs_iters=0, polish_iters=0, refine_iters=0, fused=fused, **KW)
    first.solve(target, q_start)
    q0, c0, _ = _parent(first, P)
    np.testing.assert_array_equal(calls[0]["q"], q0)
    np.testing.assert_allclose(calls[0]["cost"], c0, rtol=1e-6)
    np.testing.assert_array_equal(calls[0]["picked"], _lowest(c0, S, N, calls[0]["forced"]))
    assert (r.info["prune_iters"], r.info["lbfgs_iterations"]) == (0, 5)


# ---------------------------------------------------------------------- warp-etaik evaluate
@pytest.mark.parametrize("argv, message", [
    (["--experiment", "general", "--prune-seeds", "0"], "--prune-seeds must be >= 1 and --prune-iters >= 0"),
    (["--experiment", "general", "--prune-seeds", "8", "--prune-iters", "-1"],
     "--prune-seeds must be >= 1 and --prune-iters >= 0"),
    (["--experiment", "general", "--prune-seeds", "8", "--prune-iters", "40"],
     "--prune-iters (40) must be less than the L-BFGS iterations (35, --iters)"),
    (["--experiment", "general", "--prune-seeds", "8", "--prune-iters", "35"],
     "--prune-iters (35) must be less than the L-BFGS iterations (35, --iters)"),
    (["--experiment", "general", "--prune-seeds", "8", "--iters", "10", "--prune-iters", "10"],
     "--prune-iters (10) must be less than the L-BFGS iterations (10, --iters)"),
    (["--experiment", "ablation", "--prune-seeds", "8", "--prune-iters", "120"],
     "--prune-iters (120) must be less than the L-BFGS iterations (120, --iters)"),  # ablation's default 120
])
def test_evaluate_bad_prune_arguments(argv, message, tmp_path, capsys):
    from warp_etaik.apps.cli import main

    assert main(["evaluate", *argv, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.json").exists()


def test_evaluate_prune_settings():
    from warp_etaik.apps.evaluate import _SETTING_DEFAULTS
    from warp_etaik.apps.experiments import EvalConfig, _command_line, resolve_config

    assert EvalConfig().prune_iters == warp_etaik.PRUNE_ITERS and EvalConfig().prune_seeds is None
    assert _SETTING_DEFAULTS["prune_iters"] == warp_etaik.PRUNE_ITERS and _SETTING_DEFAULTS["prune_seeds"] is None
    assert EvalConfig().prune_spread == warp_etaik.PRUNE_SPREAD and _SETTING_DEFAULTS["prune_spread"] == 0.0
    cfg = resolve_config(EvalConfig(device="cpu", prune_seeds=8, prune_iters=34))  # the fewest default 35: allowed
    assert (cfg.prune_seeds, cfg.prune_iters, cfg.prune_spread) == (8, 34, 0.5)
    assert "--prune-seeds 8 --prune-iters 34 --prune-spread 0.5" in _command_line(cfg)
    cfg = resolve_config(EvalConfig(device="cpu", prune_seeds=8, prune_spread=0.0))
    assert "--prune-seeds 8 --prune-iters 5 --prune-spread 0" in _command_line(cfg)
    plain = resolve_config(EvalConfig(device="cpu", prune_spread=0.3))  # without pruning: the earlier reports' value
    assert "--prune" not in _command_line(plain) and plain.prune_spread == 0.0
    for bad in (-0.5, 1.01, float("nan")):
        with pytest.raises(ValueError, match="--prune-spread must be a fraction in"):
            resolve_config(EvalConfig(device="cpu", prune_seeds=8, prune_spread=bad))


def test_evaluate_refuses_a_negative_prune_iters_alone():
    from warp_etaik.apps.experiments import EvalConfig, resolve_config

    with pytest.raises(ValueError, match="--prune-iters"):
        resolve_config(EvalConfig(device="cpu", prune_iters=-1))


def test_evaluate_resumes_a_report_without_the_prune_settings(tmp_path):
    """A report written before --prune-seeds/--prune-iters/--prune-spread existed ran without pruning: a run at the
    defaults resumes it (its rows are kept), a run with pruning is refused, naming the setting; a report of pruned
    rows from before --prune-spread (the lowest costs alone) is resumed with --prune-spread 0 only."""
    import json
    from dataclasses import asdict

    from warp_etaik.apps.evaluate import _resumed_rows
    from warp_etaik.apps.experiments import EvalConfig, resolve_config, row_specs

    def report(**kw):
        cfg = resolve_config(EvalConfig(device="cpu", instances=5, seeds=(4,), out=str(tmp_path), **kw))
        return cfg, dict(settings=dict(asdict(cfg), enable=[], system="dual_franka"), system="fp", models={},
                         instances={"n": 5})

    cfg, new = report()
    specs = row_specs(cfg, False)
    old = json.loads(json.dumps(new))
    for key in ("prune_seeds", "prune_iters", "prune_spread"):
        del old["settings"][key]
    old["rows"] = [dict(key=specs[0].key, spec=json.loads(json.dumps(asdict(specs[0]))))]
    path = tmp_path / "results.json"
    path.write_text(json.dumps(old))
    assert list(_resumed_rows(str(path), new, specs)) == [specs[0].key]
    _, pruning = report(prune_seeds=2, prune_spread=0.0)
    with pytest.raises(ValueError, match=r"other settings \(prune_seeds\)"):
        _resumed_rows(str(path), pruning, specs)
    _, pruning = report(prune_seeds=2)
    with pytest.raises(ValueError, match=r"other settings \(prune_seeds, prune_spread\)"):
        _resumed_rows(str(path), pruning, specs)
    _, other = report(prune_seeds=2, prune_iters=3)
    with pytest.raises(ValueError, match=r"other settings \(prune_iters, prune_seeds, prune_spread\)"):
        _resumed_rows(str(path), other, specs)
    _, pruned = report(prune_seeds=2, prune_spread=0.0)
    was = json.loads(json.dumps(pruned))
    del was["settings"]["prune_spread"]  # a pruned report of before the spread
    was["rows"] = old["rows"]
    path.write_text(json.dumps(was))
    assert list(_resumed_rows(str(path), pruned, specs)) == [specs[0].key]
    _, spread = report(prune_seeds=2)
    with pytest.raises(ValueError, match=r"other settings \(prune_spread\)"):
        _resumed_rows(str(path), spread, specs)
