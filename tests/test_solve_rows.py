"""``kernels/solve_rows.py``: the fused solve's fixed-joint-count row functions give the generic functions' results
(``kernels.time``'s distance row, ``kernels.cost``'s time addition, ``kernels.lbfgs``'s L-BFGS step and Cholesky
solve) on random inputs, on the CPU device. (The fused solve's closed form: tests/test_time_lanes.py.)"""

import numpy as np
import pytest
import warp as wp

from warp_etaik.kernels import gauss_newton as kgn
from warp_etaik.kernels import lbfgs as klbfgs
from warp_etaik.kernels import time as ktime
from warp_etaik.kernels.solve_rows import row_funcs

D = 13
F = row_funcs(D)


@wp.kernel
def _distance_rows(q: wp.array2d(dtype=wp.float32), q_start: wp.array2d(dtype=wp.float32),
                   vmax: wp.array(dtype=wp.float32), amax: wp.array(dtype=wp.float32),
                   tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32),
                   tv_ref: wp.array(dtype=wp.float32), tg_ref: wp.array2d(dtype=wp.float32)):
    r = wp.tid()
    F.distance_row(q, r, q_start, r, vmax, tv, tg)
    ktime.distance_row(q, r, q_start, r, vmax, amax, 1.0, 0.02, 1e-3, 0, tv_ref, tg_ref)


def _arr(a, dtype=wp.float32):
    return wp.array(np.ascontiguousarray(a), dtype=dtype, device="cpu")


def test_distance_row_equals_the_generic_row():
    rng = np.random.default_rng(0)
    R = 32
    q = _arr(rng.uniform(-2, 2, (R, D)).astype(np.float32))
    q0 = _arr(rng.uniform(-2, 2, (R, D)).astype(np.float32))
    vmax = _arr(rng.uniform(1, 3, D).astype(np.float32))
    amax = _arr(rng.uniform(5, 15, D).astype(np.float32))
    out = [wp.zeros(R, device="cpu"), wp.zeros((R, D), device="cpu"), wp.zeros(R, device="cpu"),
           wp.zeros((R, D), device="cpu")]
    wp.launch(_distance_rows, dim=R, inputs=[q, q0, vmax, amax], outputs=out, device="cpu")
    np.testing.assert_allclose(out[0].numpy(), out[2].numpy(), rtol=1e-6)
    np.testing.assert_allclose(out[1].numpy(), out[3].numpy(), rtol=1e-5, atol=1e-7)
    assert np.all(out[0].numpy() > 0)


@wp.kernel
def _add_rows(q: wp.array2d(dtype=wp.float32), q_start: wp.array2d(dtype=wp.float32),
              vlim: wp.array(dtype=wp.float32), wt: float, w_dist: float, with_grad: int,
              tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32),
              cost: wp.array(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
    r = wp.tid()
    F.add_time_row(q, r, q_start, r, vlim, wt, w_dist, with_grad, tv, tg, cost, grad)


@pytest.mark.parametrize("with_grad,w_dist", [(1, 0.3), (1, 0.0), (0, 0.3)])
def test_add_time_row_matches_the_formula(with_grad, w_dist):
    rng = np.random.default_rng(11)
    R, wt = 8, 2.5
    q, q0 = rng.uniform(-2, 2, (R, D)).astype(np.float32), rng.uniform(-2, 2, (R, D)).astype(np.float32)
    vlim = rng.uniform(1, 3, D).astype(np.float32)
    tv, tg = rng.uniform(0, 2, R).astype(np.float32), rng.normal(size=(R, D)).astype(np.float32)
    c0, g0 = rng.normal(size=R).astype(np.float32), rng.normal(size=(R, D)).astype(np.float32)
    cost, grad = _arr(c0.copy()), _arr(g0.copy())
    wp.launch(_add_rows, dim=R, inputs=[_arr(q), _arr(q0), _arr(vlim), wt, w_dist, with_grad, _arr(tv), _arr(tg)],
              outputs=[cost, grad], device="cpu")
    v = (q.astype(np.float64) - q0) / vlim
    np.testing.assert_allclose(cost.numpy(), c0 + wt * tv + w_dist * (v * v).sum(axis=1), rtol=1e-5, atol=1e-5)
    want = g0 + wt * tg + 2 * w_dist * v / vlim if with_grad else g0
    np.testing.assert_allclose(grad.numpy(), want, rtol=1e-5, atol=1e-5)


@wp.kernel
def _chol(A: wp.array(dtype=wp.spatial_matrix), b: wp.array(dtype=kgn.gn_vec), x: wp.array(dtype=kgn.gn_vec),
          x_ref: wp.array(dtype=kgn.gn_vec)):
    i = wp.tid()
    x[i] = F.chol_solve6(A[i], b[i])
    x_ref[i] = kgn.chol_solve(A[i], b[i], 6)


def test_unrolled_cholesky_solves_the_system():
    rng = np.random.default_rng(3)
    n = 16
    M = rng.normal(size=(n, 6, 6))
    A = (M @ M.transpose(0, 2, 1) + 6 * np.eye(6)).astype(np.float32)
    b = rng.normal(size=(n, 6)).astype(np.float32)
    x, xr = wp.zeros(n, dtype=kgn.gn_vec, device="cpu"), wp.zeros(n, dtype=kgn.gn_vec, device="cpu")
    wp.launch(_chol, dim=n, inputs=[_arr(A, wp.spatial_matrix), _arr(b, kgn.gn_vec)], outputs=[x, xr],
              device="cpu")
    np.testing.assert_array_equal(x.numpy(), xr.numpy())
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(A.astype(np.float64), b[..., None])[..., 0], rtol=1e-4,
                               atol=1e-5)


def _step_kernel(step):
    @wp.kernel(module="unique")
    def k(row: int, trial0: int, cost_trial: wp.array(dtype=wp.float32), grad_trial: wp.array2d(dtype=wp.float32),
          scales: wp.array(dtype=wp.float32), lower: wp.array(dtype=wp.float32), upper: wp.array(dtype=wp.float32),
          accept: int, update_history: int, direction: int, jac_trial: wp.array3d(dtype=wp.float32), use_jac: int,
          arm_split: int, q: wp.array2d(dtype=wp.float32), cost: wp.array(dtype=wp.float32),
          grad: wp.array2d(dtype=wp.float32), jac: wp.array3d(dtype=wp.float32), s_hist: wp.array3d(dtype=wp.float32),
          y_hist: wp.array3d(dtype=wp.float32), rho: wp.array2d(dtype=wp.float32), count: wp.array(dtype=wp.int32),
          head: wp.array(dtype=wp.int32), alpha: wp.array2d(dtype=wp.float32), d: wp.array2d(dtype=wp.float32),
          q_trial: wp.array2d(dtype=wp.float32)):
        step(row, trial0, cost_trial, grad_trial, scales, lower, upper, 1e-4, 0.5, accept, update_history, direction,
             jac_trial, use_jac, arm_split, q, cost, grad, jac, s_hist, y_hist, rho, count, head, alpha, d, q_trial)
    return k


_STEP_FIXED, _STEP_GENERIC = _step_kernel(F.step_row), _step_kernel(klbfgs.step_row)


@pytest.mark.parametrize("use_jac,arm_split", [(1, 0), (1, 6), (0, 0)])
def test_step_row_equals_the_generic_step(use_jac, arm_split):
    """A few iterations of accept + history + direction on one row from a random state: the same points, history,
    directions and trial points as ``kernels.lbfgs.step_row``, bit for bit."""
    rng = np.random.default_rng(5 + use_jac + arm_split)
    K, m = 4, 6
    lower, upper = -np.pi * np.ones(D, np.float32), np.pi * np.ones(D, np.float32)
    scales = np.array([0.1, 0.3, 0.7, 1.0], np.float32)
    state = dict(q=rng.uniform(-1, 1, (1, D)), cost=np.array([5.0]), grad=rng.normal(size=(1, D)),
                 jac=rng.normal(size=(1, 6, D)), s_hist=np.zeros((1, m, D)), y_hist=np.zeros((1, m, D)),
                 rho=np.zeros((1, m)), count=np.zeros(1, np.int32), head=np.zeros(1, np.int32),
                 alpha=np.zeros((1, m)), d=np.zeros((1, D)), q_trial=np.zeros((K, D)))
    runs = []
    for kernel in (_STEP_FIXED, _STEP_GENERIC):
        arrs = {k: _arr(v.astype(np.int32 if v.dtype == np.int32 else np.float32),
                        wp.int32 if v.dtype == np.int32 else wp.float32) for k, v in state.items()}
        r2 = np.random.default_rng(99)
        for it in range(5):
            accept = int(it > 0)
            cost_trial = _arr((5.0 - it - r2.uniform(0, 1, K)).astype(np.float32))
            grad_trial = _arr(r2.normal(size=(K, D)).astype(np.float32))
            jac_trial = _arr(r2.normal(size=(K, 6, D)).astype(np.float32))
            wp.launch(kernel, dim=1, inputs=[0, 0, cost_trial, grad_trial, _arr(scales), _arr(lower), _arr(upper),
                                             accept, 1, 1, jac_trial, use_jac, arm_split],
                      outputs=[arrs[k] for k in ("q", "cost", "grad", "jac", "s_hist", "y_hist", "rho", "count",
                                                 "head", "alpha", "d", "q_trial")], device="cpu")
        runs.append({k: a.numpy() for k, a in arrs.items()})
    fixed, generic = runs
    assert generic["count"][0] > 1  # pairs were pushed: the two-loop recursion ran
    for name in fixed:
        np.testing.assert_array_equal(fixed[name], generic[name], err_msg=name)
