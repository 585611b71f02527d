"""``kernels/solve_rows.py``: the fused solve's fixed-joint-count row functions give the generic functions' results
(``kernels.time``'s distance row, ``kernels.cost``'s time addition) on random inputs, on the CPU device. (The fused
solve's closed form: tests/test_time_lanes.py; its L-BFGS step: tests/test_step_lanes.py.)"""

import numpy as np
import pytest
import warp as wp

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
