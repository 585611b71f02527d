"""``kernels/step_lanes.py``: the fused solve's L-BFGS step and time addition with a row's joints over lanes.

On the CPU (one lane) the step for a fixed joint count is the padded 16-variable step of ``kernels.lbfgs.step_row``,
bit for bit, over iterations of acceptance, history and direction from random states, with the Gauss-Newton start
(one block and two) and without; its unrolled Cholesky solve is the generic one's and solves the system; the time
addition is its formula in float64. The 16-lane
functions on CUDA against the one-lane ones on the same device: ``tests/test_cuda.py`` (it uses :func:`run_steps`
and :func:`run_add_time`).
"""

import numpy as np
import pytest
import warp as wp

from warp_etaik.kernels import gauss_newton as kgn
from warp_etaik.kernels import lbfgs as klbfgs
from warp_etaik.kernels.step_lanes import CUDA_LANES, step_funcs

D = 13
K, M = 4, 6
OUTPUTS = ("q", "cost", "grad", "jac", "s_hist", "y_hist", "rho", "count", "head", "alpha", "d", "q_trial")

_KERNELS: dict = {}
_ONE = step_funcs(D, 1)


def _lane_kernel(lanes: int, dof: int = D):
    """A launch of ``dim = rows * lanes`` threads: thread ``u`` is lane ``u % lanes`` of row ``u // lanes``."""
    key = ("lanes", lanes, dof)
    if key in _KERNELS:
        return _KERNELS[key]
    step = step_funcs(dof, lanes).step
    LN = lanes

    @wp.kernel(module="unique")
    def k(cost_trial: wp.array(dtype=wp.float32), grad_trial: wp.array2d(dtype=wp.float32),
          scales: wp.array(dtype=wp.float32), lower: wp.array(dtype=wp.float32), upper: wp.array(dtype=wp.float32),
          accept: int, update_history: int, direction: int, jac_trial: wp.array3d(dtype=wp.float32), use_jac: int,
          arm_split: int, q: wp.array2d(dtype=wp.float32), cost: wp.array(dtype=wp.float32),
          grad: wp.array2d(dtype=wp.float32), jac: wp.array3d(dtype=wp.float32), s_hist: wp.array3d(dtype=wp.float32),
          y_hist: wp.array3d(dtype=wp.float32), rho: wp.array2d(dtype=wp.float32), count: wp.array(dtype=wp.int32),
          head: wp.array(dtype=wp.int32), alpha: wp.array2d(dtype=wp.float32), d: wp.array2d(dtype=wp.float32),
          q_trial: wp.array2d(dtype=wp.float32)):
        u = wp.tid()
        row = u // wp.static(LN)
        lane = u - row * wp.static(LN)
        k_count = scales.shape[0]
        step(lane, row, row * k_count, cost_trial, grad_trial, scales, lower, upper, 1e-4, 0.5, accept,
             update_history, direction, jac_trial, use_jac, arm_split, q, cost, grad, jac, s_hist, y_hist, rho, count,
             head, alpha, d, q_trial)

    _KERNELS[key] = k
    return k


@wp.kernel(module="unique")
def _generic_kernel(cost_trial: wp.array(dtype=wp.float32), grad_trial: wp.array2d(dtype=wp.float32),
                    scales: wp.array(dtype=wp.float32), lower: wp.array(dtype=wp.float32),
                    upper: wp.array(dtype=wp.float32), accept: int, update_history: int, direction: int,
                    jac_trial: wp.array3d(dtype=wp.float32), use_jac: int, arm_split: int,
                    q: wp.array2d(dtype=wp.float32), cost: wp.array(dtype=wp.float32),
                    grad: wp.array2d(dtype=wp.float32), jac: wp.array3d(dtype=wp.float32),
                    s_hist: wp.array3d(dtype=wp.float32), y_hist: wp.array3d(dtype=wp.float32),
                    rho: wp.array2d(dtype=wp.float32), count: wp.array(dtype=wp.int32), head: wp.array(dtype=wp.int32),
                    alpha: wp.array2d(dtype=wp.float32), d: wp.array2d(dtype=wp.float32),
                    q_trial: wp.array2d(dtype=wp.float32)):
    row = wp.tid()
    klbfgs.step_row(0, row, row * scales.shape[0], cost_trial, grad_trial, scales, lower, upper, 1e-4, 0.5, accept,
                    update_history, direction, jac_trial, use_jac, arm_split, q, cost, grad, jac, s_hist, y_hist, rho,
                    count, head, alpha, d, q_trial)


def run_steps(lanes: int | None, device: str, *, use_jac: int, arm_split: int, rows: int = 3, iterations: int = 6,
              seed: int = 5) -> dict:
    """``iterations`` steps (accept, push the pair, next direction; the first without acceptance) of ``rows`` rows
    from random states with random trials, by the ``lanes``-lane step (None: ``kernels.lbfgs.step_row``); the
    final state as numpy arrays."""
    rng = np.random.default_rng(seed + 7 * use_jac + arm_split)
    R = rows
    state = dict(q=rng.uniform(-1, 1, (R, D)), cost=np.full(R, 5.0), grad=rng.normal(size=(R, D)),
                 jac=rng.normal(size=(R, 6, D)), s_hist=np.zeros((R, M, D)), y_hist=np.zeros((R, M, D)),
                 rho=np.zeros((R, M)), count=np.zeros(R, np.int32), head=np.zeros(R, np.int32),
                 alpha=np.zeros((R, M)), d=np.zeros((R, D)), q_trial=np.zeros((R * K, D)))

    def arr(a):
        a = np.ascontiguousarray(a)
        return wp.array(a.astype(np.int32 if a.dtype == np.int32 else np.float32),
                        dtype=wp.int32 if a.dtype == np.int32 else wp.float32, device=device)

    arrs = {k: arr(v) for k, v in state.items()}
    lower, upper = arr(-np.pi * np.ones(D)), arr(np.pi * np.ones(D))
    scales = arr(np.array([0.1, 0.3, 0.7, 1.0]))
    kernel = _generic_kernel if lanes is None else _lane_kernel(lanes)
    threads = R if lanes is None else R * lanes
    r2 = np.random.default_rng(99)
    for it in range(iterations):
        accept = int(it > 0)
        # some rows' trials rise (no trial accepted: the history is dropped), the others' fall
        rise = r2.uniform(0, 1, R) < 0.2
        cost_trial = (5.0 - it - r2.uniform(0, 1, (R, K)) + 10.0 * rise[:, None]).reshape(-1)
        inputs = [arr(cost_trial), arr(r2.normal(size=(R * K, D))), scales, lower, upper, accept, 1, 1,
                  arr(r2.normal(size=(R * K, 6, D))), use_jac, arm_split]
        wp.launch(kernel, dim=threads, inputs=inputs, outputs=[arrs[k] for k in OUTPUTS], block_dim=32,
                  device=device)
    return {k: a.numpy() for k, a in arrs.items()}


@pytest.mark.parametrize("use_jac,arm_split", [(1, 0), (1, 6), (0, 0)])
def test_one_lane_step_is_the_generic_step_bit_for_bit(use_jac, arm_split):
    """The CPU's one-lane step for the system's 13 joints against ``kernels.lbfgs.step_row`` (the same step for up
    to 16 variables, its lanes past the arrays' columns zero): the same points, costs, histories, directions and
    trial points, bit for bit, after iterations in which pairs were pushed and, in some rows, dropped. (The
    arithmetic against numpy: tests/test_lbfgs.py.)"""
    lane = run_steps(1, "cpu", use_jac=use_jac, arm_split=arm_split)
    generic = run_steps(None, "cpu", use_jac=use_jac, arm_split=arm_split)
    assert generic["count"].max() > 1  # pairs were pushed: the two-loop recursion ran
    for name in OUTPUTS:
        np.testing.assert_array_equal(lane[name], generic[name], err_msg=name)


@wp.kernel(module="unique")
def _chol(A: wp.array(dtype=wp.spatial_matrix), b: wp.array(dtype=kgn.gn_vec), x: wp.array(dtype=kgn.gn_vec),
          x_ref: wp.array(dtype=kgn.gn_vec)):
    i = wp.tid()
    x[i] = _ONE.chol_solve6(A[i], b[i])
    x_ref[i] = kgn.chol_solve(A[i], b[i], 6)


def test_unrolled_cholesky_solves_the_system():
    rng = np.random.default_rng(3)
    n = 16
    Mx = rng.normal(size=(n, 6, 6))
    A = (Mx @ Mx.transpose(0, 2, 1) + 6 * np.eye(6)).astype(np.float32)
    b = rng.normal(size=(n, 6)).astype(np.float32)
    x, xr = wp.zeros(n, dtype=kgn.gn_vec, device="cpu"), wp.zeros(n, dtype=kgn.gn_vec, device="cpu")
    wp.launch(_chol, dim=n, inputs=[wp.array(A, dtype=wp.spatial_matrix, device="cpu"),
                                    wp.array(b, dtype=kgn.gn_vec, device="cpu")], outputs=[x, xr], device="cpu")
    np.testing.assert_array_equal(x.numpy(), xr.numpy())
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(A.astype(np.float64), b[..., None])[..., 0], rtol=1e-4,
                               atol=1e-5)


def _add_time_kernel(lanes: int):
    key = ("add_time", lanes)
    if key in _KERNELS:
        return _KERNELS[key]
    add_time = step_funcs(D, lanes).add_time
    LN = lanes

    @wp.kernel(module="unique")
    def k(q: wp.array2d(dtype=wp.float32), q_start: wp.array2d(dtype=wp.float32), vlim: wp.array(dtype=wp.float32),
          wt: float, w_dist: float, with_grad: int, tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32),
          cost: wp.array(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
        u = wp.tid()
        r = u // wp.static(LN)
        add_time(u - r * wp.static(LN), q, r, q_start, r, vlim, wt, w_dist, with_grad, tv, tg, cost, grad)

    _KERNELS[key] = k
    return k


def add_time_case(seed: int = 11, rows: int = 8):
    """Random rows, starts, limits, time values and gradients, and the cost and gradient they are added to."""
    rng = np.random.default_rng(seed)
    return dict(q=rng.uniform(-2, 2, (rows, D)), q0=rng.uniform(-2, 2, (rows, D)), vlim=rng.uniform(1, 3, D),
                tv=rng.uniform(0, 2, rows), tg=rng.normal(size=(rows, D)), c0=rng.normal(size=rows),
                g0=rng.normal(size=(rows, D)))


def run_add_time(lanes: int, device: str, case: dict, wt: float, w_dist: float, with_grad: int):
    """The ``lanes``-lane time addition of ``case`` (:func:`add_time_case`): the cost and gradient as numpy."""
    def arr(a):
        return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.float32, device=device)

    rows = case["q"].shape[0]
    cost, grad = arr(case["c0"]), arr(case["g0"])
    wp.launch(_add_time_kernel(lanes), dim=rows * lanes, inputs=[arr(case["q"]), arr(case["q0"]), arr(case["vlim"]),
                                                                 wt, w_dist, with_grad, arr(case["tv"]),
                                                                 arr(case["tg"])],
              outputs=[cost, grad], block_dim=32, device=device)
    return cost.numpy(), grad.numpy()


@pytest.mark.parametrize("with_grad,w_dist", [(1, 0.3), (1, 0.0), (0, 0.3)])
def test_add_time_matches_the_formula(with_grad, w_dist):
    """``cost += wt tv + w_dist |(q - q0) / vlim|^2`` and, with the gradient, ``grad += wt tg + 2 w_dist (q - q0) /
    vlim^2``, against float64 numpy (one lane, the CPU)."""
    case, wt = add_time_case(), 2.5
    cost, grad = run_add_time(1, "cpu", case, wt, w_dist, with_grad)
    f = {k: np.asarray(v, np.float32).astype(np.float64) for k, v in case.items()}
    v = (f["q"] - f["q0"]) / f["vlim"]
    np.testing.assert_allclose(cost, f["c0"] + wt * f["tv"] + w_dist * (v * v).sum(axis=1), rtol=1e-5, atol=1e-5)
    want = f["g0"] + wt * f["tg"] + 2 * w_dist * v / f["vlim"] if with_grad else f["g0"]
    np.testing.assert_allclose(grad, want, rtol=1e-5, atol=1e-5)


def test_lanes_are_one_or_a_half_warp_holding_every_joint():
    assert step_funcs(13, CUDA_LANES).lanes == 16 and step_funcs(13, 1).lanes == 1
    with pytest.raises(ValueError, match="lanes must be 1 or 16"):
        step_funcs(13, 8)
    with pytest.raises(ValueError, match="lanes must be 1 or 16"):
        step_funcs(17, CUDA_LANES)


def test_the_fused_solve_takes_a_half_warp_on_cuda_and_one_lane_on_the_cpu():
    from warp_etaik._src.ik.fused import BLOCK_MLP, BLOCK_PLAIN, step_lanes

    assert step_lanes(13, cuda=True) == CUDA_LANES and step_lanes(14, cuda=True) == CUDA_LANES
    assert step_lanes(13, cuda=False) == 1 and step_lanes(20, cuda=True) == 1
    assert BLOCK_PLAIN % CUDA_LANES == 0 and BLOCK_MLP % CUDA_LANES == 0  # a seed's lanes within one block


def test_a_block_of_threads_that_splits_a_half_warp_is_refused(monkeypatch):
    """A seed's lanes are an aligned half warp: a CUDA block of a thread count that is not whole warps is refused
    when the solve is scheduled, not run with lanes split across warps."""
    from warp_etaik._src.ik import fused

    class Card:
        is_cuda, sm_count = True, 132

    monkeypatch.setattr(fused.wp, "get_device", lambda device=None: Card())
    monkeypatch.setattr(fused, "BLOCK_PLAIN", 48)
    with pytest.raises(ValueError, match="multiple of 32"):
        fused.schedule(20, trials=4, particles=16, linear=False, mlp=False, device="cuda:0")
    monkeypatch.setattr(fused, "BLOCK_PLAIN", 64)
    assert fused.schedule(20, trials=4, particles=16, linear=False, mlp=False, device="cuda:0").block_dim == 64
