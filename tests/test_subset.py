"""The refinement on each problem's best distinct rows (``Solver(refine_seeds=...)``, ``kernels/subset.py``)."""

import numpy as np
import pytest
import warp as wp

from warp_etaik import Solver
from warp_etaik._src.ik.config import REFINE_DISTINCT
from warp_etaik.kernels import solve as ksolve
from warp_etaik.kernels import subset as ksub


def _greedy(cost, q, k, threshold):
    """Reference pick of one problem: by cost (NaN last, stable), each more than ``threshold`` (max norm) from the
    ones before it, then the best of the rest."""
    c = np.where(np.isnan(cost), np.inf, cost)
    order = np.argsort(c, kind="stable")
    chosen = []
    for i in order:
        if all(np.max(np.abs(q[i] - q[j])) > threshold for j in chosen):
            chosen.append(int(i))
        if len(chosen) == k:
            return chosen
    return chosen + [int(i) for i in order if i not in chosen][:k - len(chosen)]


@pytest.mark.parametrize("threshold", [0.0, 0.05, 0.2, 10.0])
def test_top_distinct_matches_a_greedy_reference(threshold):
    rng = np.random.default_rng(3)
    P, S, k, dof = 3, 40, 7, 6
    q = rng.uniform(-0.3, 0.3, (P * S, dof)).astype(np.float32)
    q[5] = q[2] + 0.01  # near duplicates
    q[50] = q[41]
    cost = rng.uniform(0.0, 2.0, P * S).astype(np.float32)
    cost[[3, 44, 90]] = np.nan
    cost[7] = cost[8]  # a tie goes to the lower row
    flag = wp.zeros(P * S, dtype=wp.int32, device="cpu")
    picked = wp.zeros(P * k, dtype=wp.int32, device="cpu")
    wp.launch_tiled(ksub.top_distinct_kernel, dim=[P], block_dim=1,
                    inputs=[wp.array(cost, device="cpu"), wp.array(q, device="cpu"), S, k, threshold],
                    outputs=[flag, picked], device="cpu")
    got = picked.numpy().reshape(P, k)
    for p in range(P):
        exp = [p * S + i for i in _greedy(cost[p * S:(p + 1) * S], q[p * S:(p + 1) * S], k, threshold)]
        assert got[p].tolist() == exp
    f = flag.numpy()
    assert (f[got.ravel()] == ksub.PICKED).all() and (f == ksub.PICKED).sum() == P * k


def test_gather_and_scatter_rows_are_inverse():
    rng = np.random.default_rng(4)
    R, M, dof = 12, 5, 3
    picked = np.array([7, 0, 11, 3, 5], dtype=np.int32)
    src = rng.normal(size=(R, dof)).astype(np.float32)
    dst = wp.zeros((M, dof), dtype=wp.float32, device="cpu")
    wp.launch(ksub.gather_rows_kernel, dim=(M, dof), inputs=[wp.array(picked, device="cpu"), wp.array(src,
              device="cpu")], outputs=[dst], device="cpu")
    np.testing.assert_array_equal(dst.numpy(), src[picked])
    ins = [rng.normal(size=M).astype(np.float32) for _ in range(5)]
    terms = rng.normal(size=(M, 4)).astype(np.float32)
    outs = [wp.zeros(R, dtype=wp.float32, device="cpu") for _ in range(5)]
    q_out = wp.array(src, device="cpu")
    t_out = wp.zeros((R, 4), dtype=wp.float32, device="cpu")
    new_q = dst.numpy() + 1.0
    wp.launch(ksub.scatter_rows_kernel, dim=M,
              inputs=[wp.array(picked, device="cpu"), wp.array(new_q, device="cpu"),
                      *(wp.array(a, device="cpu") for a in ins), wp.array(terms, device="cpu")],
              outputs=[q_out, *outs, t_out], device="cpu")
    exp = src.copy()
    exp[picked] = new_q
    np.testing.assert_array_equal(q_out.numpy(), exp)
    for a, o in zip(ins, outs, strict=True):
        e = np.zeros(R, dtype=np.float32)
        e[picked] = a
        np.testing.assert_array_equal(o.numpy(), e)
    np.testing.assert_array_equal(t_out.numpy()[picked], terms)


def _rows(solver, P):
    """(all rows' q, picked rows or None) of the solver's last solve of P problems."""
    if solver._fused is not None:
        b = solver._fused._buffers[P]
        return b.state.q.numpy(), (None if b.refine is None else b.picked.numpy())
    b = solver._buffers[P]
    return b.q.numpy(), (None if b.refine is None else b.picked.numpy())


@pytest.mark.parametrize("fused", [True, False])
def test_refine_seeds_refines_the_best_distinct_rows_only(ur5_iiwa, fused):
    """With refine_seeds < num_seeds the refinement moves exactly the picked rows, which are distinct; the other
    rows keep the first stage's solutions (those of a solve without the refinement), and the answer is at least as
    good a motion for the time term as that solve's."""
    P, S, k = 2, 24, 5
    q_start = ur5_iiwa.sample_configurations(P, seed=81)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(P, seed=82))
    kw = dict(device="cpu", objective="closed_form", num_seeds=S, lbfgs_iters=12, fused=fused)
    first = Solver(ur5_iiwa, refine_iters=0, **kw)
    sub = Solver(ur5_iiwa, refine_iters=8, refine_seeds=k, **kw)
    assert sub.refine_subset and not first.refine_subset
    a, b = first.solve(target, q_start), sub.solve(target, q_start)
    qa, none = _rows(first, P)
    qb, picked = _rows(sub, P)
    assert none is None and picked.shape == (P * k,)
    assert b.info["refine_seeds"] == k and a.info["refine_seeds"] == 0
    rest = np.setdiff1d(np.arange(P * S), picked)
    np.testing.assert_array_equal(qb[rest], qa[rest])
    moved = np.abs(qb[picked] - qa[picked]).max(axis=1)
    assert (moved > 0).mean() >= 0.8
    for p in range(P):
        rows = picked[p * k:(p + 1) * k]
        assert ((rows >= p * S) & (rows < (p + 1) * S)).all() and len(set(rows.tolist())) == k
        d = np.abs(qa[rows][:, None] - qa[rows][None]).max(axis=2) + np.eye(k) * 1e9
        assert d.min() > REFINE_DISTINCT  # (these first-stage solutions are that far apart)
    assert b.success.all() and a.success.all()
    assert (b.terms["time"] <= a.terms["time"] + 1e-3).all()


@pytest.mark.parametrize("fused", [True, False])
def test_refine_warmup_refines_every_row_before_the_pick(ur5_iiwa, fused):
    """With refine_warmup = w every row runs the refinement's first w iterations and its polish: the rows that are not
    picked end exactly where a solve that refines every row for w iterations ends, and the picked rows (distinct
    there) move on from it."""
    P, S, k, w = 2, 24, 5, 3
    q_start = ur5_iiwa.sample_configurations(P, seed=83)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(P, seed=84))
    kw = dict(device="cpu", objective="closed_form", num_seeds=S, lbfgs_iters=12, fused=fused)
    every = Solver(ur5_iiwa, refine_iters=w, **kw)
    warm = Solver(ur5_iiwa, refine_iters=8, refine_seeds=k, refine_warmup=w, **kw)
    a, b = every.solve(target, q_start), warm.solve(target, q_start)
    qa, _ = _rows(every, P)
    qb, picked = _rows(warm, P)
    assert b.info["refine_warmup"] == w and a.info["refine_warmup"] == 0
    rest = np.setdiff1d(np.arange(P * S), picked)
    np.testing.assert_array_equal(qb[rest], qa[rest])
    assert (np.abs(qb[picked] - qa[picked]).max(axis=1) > 0).mean() >= 0.8
    for p in range(P):
        rows = picked[p * k:(p + 1) * k]
        d = np.abs(qa[rows][:, None] - qa[rows][None]).max(axis=2) + np.eye(k) * 1e9
        assert d.min() > REFINE_DISTINCT
    assert b.success.all() and (b.terms["time"] <= a.terms["time"] + 1e-3).all()


def test_refine_warmup_leaves_the_picked_rows_the_other_iterations(ur5_iiwa, monkeypatch):
    """The iterations each part of the refinement runs: W on every row, refine_iters - W on the picked rows (the
    staged path's L-BFGS calls, the fused launches' parameters)."""
    from warp_etaik._src.ik.staged import StagedSolve

    P, S, k, w, total = 1, 24, 4, 3, 8
    q_start = ur5_iiwa.sample_configurations(P, seed=85)
    target = ur5_iiwa.relative_pose(ur5_iiwa.sample_configurations(P, seed=86))
    kw = dict(device="cpu", objective="closed_form", num_seeds=S, lbfgs_iters=6, refine_iters=total, refine_seeds=k,
              refine_warmup=w)
    calls = []
    orig = StagedSolve._lbfgs

    def lbfgs(self, bufs, params, iters=None):
        calls.append((bufs.rows_per_problem, iters))
        return orig(self, bufs, params, iters=iters)

    monkeypatch.setattr(StagedSolve, "_lbfgs", lbfgs)
    Solver(ur5_iiwa, fused=False, **kw).solve(target, q_start)
    assert calls == [(S, None), (S, w), (k, total - w)]  # the first stage, the warm-up, the picked rows
    fused = Solver(ur5_iiwa, fused=True, **kw)
    fused.solve(target, q_start)
    b = fused._fused._buffers[P]
    assert (b.params.refine_iters, b.refine.params.refine_iters) == (w, total - w)
    assert (b.params.stages, b.refine.params.stages) == (ksolve.STAGES_ALL, ksolve.STAGE_FINAL)


@pytest.mark.parametrize("warmup", [0, 2])
def test_refine_seeds_fused_and_staged_agree_and_ignore_the_batch(dual_franka, warmup):
    P, S = 3, 40
    q_start = dual_franka.sample_configurations(P, seed=91)
    target = dual_franka.relative_pose(dual_franka.sample_configurations(P, seed=92))
    kw = dict(device="cpu", objective="closed_form", num_seeds=S, lbfgs_iters=10, refine_iters=6, refine_seeds=6,
              refine_warmup=warmup)
    staged, fused = Solver(dual_franka, fused=False, **kw), Solver(dual_franka, fused=True, **kw)
    rs, rf = staged.solve(target, q_start), fused.solve(target, q_start)
    assert rs.success.all() and rf.success.all()
    np.testing.assert_allclose(rf.terms["time"], rs.terms["time"], rtol=2e-3)
    one = fused.solve(target[1:2], q_start[1:2])  # the same problem alone
    np.testing.assert_array_equal(one.q[0], rf.q[1])
    one = staged.solve(target[1:2], q_start[1:2])
    np.testing.assert_array_equal(one.q[0], rs.q[1])


def test_refine_seeds_defaults_and_bad_values(ur5_iiwa):
    s = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64)  # default: every seed
    assert s.refine_seeds == 64 and not s.refine_subset
    s = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64, refine_seeds=16)
    assert s.refine_seeds == 16 and s.refine_subset
    s = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64, refine_seeds=500)
    assert s.refine_seeds == 64 and not s.refine_subset  # every seed: one solve, nothing gathered
    s = Solver(ur5_iiwa, device="cpu", objective="distance", num_seeds=64, refine_seeds=8)  # no refinement at all
    assert not s.refine_subset
    for bad in (0, -3, 2.5, "8"):
        with pytest.raises((ValueError, TypeError), match="refine_seeds"):
            Solver(ur5_iiwa, device="cpu", objective="closed_form", refine_seeds=bad)
    s = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64, refine_warmup=10)  # every seed refined
    assert s.refine_warmup == 0
    s = Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64, refine_seeds=8, refine_warmup=10)
    assert s.refine_warmup == 10 and s.refine_iters == 35
    for bad in (-1, 1.5, "2"):
        with pytest.raises((ValueError, TypeError), match="refine_warmup"):
            Solver(ur5_iiwa, device="cpu", objective="closed_form", refine_seeds=8, refine_warmup=bad)
    for bad in (35, 80):  # the picked rows would get no iterations of their own
        with pytest.raises(ValueError, match=r"refine_warmup \(\d+\) must be less than refine_iters \(35\)"):
            Solver(ur5_iiwa, device="cpu", objective="closed_form", num_seeds=64, refine_seeds=8, refine_warmup=bad)
