"""The L-BFGS step kernel against a plain numpy L-BFGS (acceptance, curvature pair, two-loop direction)."""

import numpy as np
import pytest
import warp as wp

from warp_etaik.kernels import gauss_newton as kgn
from warp_etaik.kernels import lbfgs as klbfgs
from warp_etaik.kernels import policy as kpolicy


def _two_loop(g, s, y, rho, count, head):
    m = rho.shape[0]
    d = g.copy()
    alpha = np.zeros(m)
    for k in range(count):
        i = (head - k) % m
        alpha[i] = rho[i] * (s[i] @ d)
        d = d - alpha[i] * y[i]
    if count > 0:
        gamma = (s[head] @ y[head]) / max(y[head] @ y[head], 1e-20)
    else:
        gamma = 0.1 / max(np.linalg.norm(g), 1e-12)
    d = d * gamma
    for k in reversed(range(count)):
        i = (head - k) % m
        b = rho[i] * (y[i] @ d)
        d = d + s[i] * (alpha[i] - b)
    return -d


def _reference_step(st, scales, lower, upper, c1, max_step, accept, update_history, direction):
    """One row at a time, the textbook way, in float64."""
    st = {k: v.astype(np.float64) if v.dtype.kind == "f" else v.copy() for k, v in st.items()}
    R, m = st["rho"].shape
    K = len(scales)
    for r in range(R):
        if accept:
            c0, best, best_c = st["cost"][r], -1, st["cost"][r]
            for k in range(K):
                t = r * K + k
                dec = st["grad"][r] @ (st["q_trial"][t] - st["q"][r])
                ct = st["cost_trial"][t]
                if ct <= c0 + c1 * dec and ct < best_c:
                    best, best_c = t, ct
            if best < 0:
                st["count"][r] = 0
            else:
                if update_history:
                    s = st["q_trial"][best] - st["q"][r]
                    y = st["grad_trial"][best] - st["grad"][r]
                    if s @ y > 1e-10:
                        h = (st["head"][r] + 1) % m
                        st["s_hist"][r, h], st["y_hist"][r, h], st["rho"][r, h] = s, y, 1.0 / (s @ y)
                        st["head"][r] = h
                        st["count"][r] = min(st["count"][r] + 1, m)
                st["q"][r], st["grad"][r], st["cost"][r] = st["q_trial"][best], st["grad_trial"][best], best_c
        if direction:
            g = st["grad"][r]
            d = _two_loop(g, st["s_hist"][r], st["y_hist"][r], st["rho"][r], st["count"][r], st["head"][r])
            if d @ g >= 0:
                d = -0.1 / max(np.linalg.norm(g), 1e-12) * g
            dmax = np.abs(d).max()
            if dmax > max_step:
                d = d * (max_step / dmax)
            st["d"][r] = d
            for k in range(K):
                st["q_trial"][r * K + k] = np.clip(st["q"][r] + scales[k] * d, lower, upper)
    return st


def _state(rng, R, n, m, K):
    q = rng.uniform(-1, 1, (R, n))
    grad = rng.normal(size=(R, n))
    s_hist = rng.normal(scale=0.1, size=(R, m, n))
    A = rng.normal(size=(n, n))
    H = A @ A.T / n + np.eye(n)  # SPD curvature: y = H s, so s . y > 0
    y_hist = s_hist @ H
    y_hist[2] = -y_hist[2]  # row 2: a (corrupt) negative-curvature history, so the two-loop direction is uphill
    rho = 1.0 / np.einsum("rmn,rmn->rm", s_hist, y_hist)
    count = rng.integers(0, m + 1, R).astype(np.int32)
    count[0], count[1], count[2] = 0, m, m  # no history, a full ring, the uphill row
    head = rng.integers(0, m, R).astype(np.int32)
    d = -0.05 * grad
    scales = np.array([0.05, 0.2, 0.5, 1.0])
    q_trial = np.repeat(q, K, 0) + np.repeat(d, K, 0) * np.tile(scales, R)[:, None]
    c0 = rng.uniform(1, 2, R)
    dec = np.einsum("tn,tn->t", np.repeat(grad, K, 0), q_trial - np.repeat(q, K, 0))
    # trial costs around the Armijo line, so some rows accept the best trial, some another and some none
    cost_trial = np.repeat(c0, K) + 1e-4 * dec + rng.normal(scale=0.02, size=R * K)
    cost_trial[:K] = c0[0] + 1.0  # row 0: nothing acceptable
    grad_trial = np.repeat(grad, K, 0) + (q_trial - np.repeat(q, K, 0)) @ H
    return dict(q=q, cost=c0, grad=grad, s_hist=s_hist, y_hist=y_hist, rho=rho, count=count, head=head,
                alpha=np.zeros((R, m)), d=np.zeros((R, n)), q_trial=q_trial, cost_trial=cost_trial,
                grad_trial=grad_trial), scales


def _launch_step(kernel, R, inputs, outputs, dev="cpu", *, jac_trial=None, jac=None, arm_split=0):
    """One thread a row, or for the block kernel one block of STEP_BLOCK threads a row (as the solver launches it).
    ``inputs`` and ``outputs`` without the Gauss-Newton arguments: ``jac_trial``, ``jac`` (default: none, plain
    L-BFGS) and ``arm_split`` are put in their places."""
    n = outputs[0].shape[1]
    none = wp.zeros((0, kgn.GN_ROWS, n), dtype=wp.float32, device=dev)
    inputs = [*inputs, none if jac_trial is None else jac_trial, arm_split]
    outputs = [*outputs[:3], none if jac is None else jac, *outputs[3:]]
    if kernel is klbfgs.lbfgs_step_block_kernel:
        wp.launch_tiled(kernel, dim=[R], block_dim=kpolicy.STEP_BLOCK, inputs=inputs, outputs=outputs, device=dev)
    else:
        wp.launch(kernel, dim=R, inputs=inputs, outputs=outputs, device=dev)


@pytest.mark.parametrize("kernel,n", [("thread", 13), ("thread", 16), ("thread", 40), ("block", 13), ("block", 16)])
@pytest.mark.parametrize("accept,update_history,direction", [(1, 1, 1), (0, 1, 1), (1, 0, 0), (1, 1, 0)])
def test_lbfgs_step_matches_numpy(kernel, n, accept, update_history, direction):
    """thread: registers (<= LANES variables) and the generic path (40); block: one block of threads a row."""
    rng = np.random.default_rng(n)
    R, m, K = 24, 6, 4
    st, scales = _state(rng, R, n, m, K)
    lower, upper = np.full(n, -0.9), np.full(n, 0.95)
    c1, max_step = 1e-4, 0.08
    want = _reference_step(st, scales, lower, upper, c1, max_step, accept, update_history, direction)

    dev = "cpu"
    arr = {k: wp.array(v.astype(np.float32) if v.dtype.kind == "f" else v, device=dev) for k, v in st.items()}
    f = lambda v: wp.array(np.asarray(v, dtype=np.float32), device=dev)  # noqa: E731
    _launch_step(klbfgs.lbfgs_step_block_kernel if kernel == "block" else klbfgs.lbfgs_step_kernel, R,
                 [arr["cost_trial"], arr["grad_trial"], f(scales), f(lower), f(upper), c1, max_step,
                  accept, update_history, direction],
                 [arr[k] for k in ("q", "cost", "grad", "s_hist", "y_hist", "rho", "count", "head", "alpha",
                                   "d", "q_trial")], dev)
    got = {k: v.numpy() for k, v in arr.items()}
    np.testing.assert_array_equal(got["count"], want["count"])
    np.testing.assert_array_equal(got["head"], want["head"])
    for k in ("q", "cost", "grad", "s_hist", "y_hist", "d", "q_trial"):
        np.testing.assert_allclose(got[k], want[k], rtol=2e-4, atol=2e-5, err_msg=k)
    np.testing.assert_allclose(got["rho"], want["rho"], rtol=2e-4, err_msg="rho")
    if accept:  # the fixture exercises all three outcomes: keep, accept, reject and drop the history
        moved = np.any(want["q"] != st["q"], axis=1)
        assert moved.any() and (~moved).any() and (want["count"] == 0).any()
    if direction:
        g, d = want["grad"], want["d"]
        cos = -np.einsum("rn,rn->r", g, d) / (np.linalg.norm(g, axis=1) * np.linalg.norm(d, axis=1))
        raw = _two_loop(g[2], want["s_hist"][2], want["y_hist"][2], want["rho"][2], want["count"][2],
                        want["head"][2])
        if not accept:  # (an acceptance first may reset or extend row 2's history)
            assert raw @ g[2] > 0 and np.isclose(cos[2], 1.0)  # row 2 took the steepest-descent fallback
        assert (cos < 0.99).any() and np.all(cos > 0.0)  # others L-BFGS steps; every direction goes downhill
        assert np.all(np.abs(want["d"]).max(1) <= max_step + 1e-12)
        assert (np.abs(want["d"]).max(1) < max_step - 1e-6).any() and np.isclose(np.abs(want["d"]).max(1),
                                                                                  max_step).any()


@wp.kernel
def _generic_step_kernel(
    cost_trial: wp.array(dtype=wp.float32), grad_trial: wp.array2d(dtype=wp.float32),
    scales: wp.array(dtype=wp.float32), lower: wp.array(dtype=wp.float32), upper: wp.array(dtype=wp.float32),
    c1: float, max_step: float, accept: int, update_history: int, direction: int,
    jac_trial: wp.array3d(dtype=wp.float32), arm_split: int,
    q: wp.array2d(dtype=wp.float32), cost: wp.array(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32),
    jac: wp.array3d(dtype=wp.float32),
    s_hist: wp.array3d(dtype=wp.float32), y_hist: wp.array3d(dtype=wp.float32), rho: wp.array2d(dtype=wp.float32),
    count: wp.array(dtype=wp.int32), head: wp.array(dtype=wp.int32), alpha: wp.array2d(dtype=wp.float32),
    d: wp.array2d(dtype=wp.float32), q_trial: wp.array2d(dtype=wp.float32),
):
    """The generic (variable by variable) path, also for <= LANES variables."""
    row = wp.tid()
    if accept != 0:
        klbfgs.accept_row(row, q_trial, cost_trial, grad_trial, c1, update_history, q, cost, grad, s_hist, y_hist,
                          rho, count, head)
    if direction != 0:
        klbfgs.direction_row(row, grad, s_hist, y_hist, rho, count, head, max_step, q, scales, lower, upper, alpha, d,
                             q_trial)


@pytest.mark.parametrize("n", [7, 13])
def test_register_and_block_steps_are_bit_identical_to_the_generic_step(n):
    """On the CPU device the three kernels do the same float32 operations in the same order."""
    rng = np.random.default_rng(100 + n)
    R, m, K = 24, 6, 4
    st, scales = _state(rng, R, n, m, K)
    f = lambda v: wp.array(np.asarray(v, dtype=np.float32), device="cpu")  # noqa: E731
    got = []
    for kernel in (_generic_step_kernel, klbfgs.lbfgs_step_kernel, klbfgs.lbfgs_step_block_kernel):
        arr = {k: wp.array(v.astype(np.float32) if v.dtype.kind == "f" else v, device="cpu") for k, v in st.items()}
        _launch_step(kernel, R, [arr["cost_trial"], arr["grad_trial"], f(scales), f(np.full(n, -0.9)),
                                 f(np.full(n, 0.95)), 1e-4, 0.08, 1, 1, 1],
                     [arr[k] for k in ("q", "cost", "grad", "s_hist", "y_hist", "rho", "count", "head", "alpha",
                                       "d", "q_trial")])
        got.append({k: v.numpy() for k, v in arr.items()})
    for other in got[1:]:
        for k in got[0]:
            np.testing.assert_array_equal(other[k], got[0][k], err_msg=k)


def _gn_reference_step(st, jac_trial, jac, scales, lower, upper, c1, max_step, split):
    """The Gauss-Newton-initialised step in float64: acceptance as plain L-BFGS (the accepted trial's factor
    becomes the point's), then the two-loop recursion with ``H0 = (sigma I + G)^-1`` solved densely, ``G = J^T J``
    without the cross-arm blocks when ``split`` > 0."""
    plain = _reference_step(st, scales, lower, upper, c1, max_step, 1, 1, 0)  # acceptance only
    R, m = st["rho"].shape
    n = st["q"].shape[1]
    K = len(scales)
    jac = jac.astype(np.float64).copy()
    for r in range(R):
        moved = np.any(plain["q"][r] != st["q"][r])
        if moved:
            best = [t for t in range(r * K, r * K + K) if np.array_equal(st["q_trial"][t], plain["q"][r])][0]
            jac[r] = jac_trial[best]
        J = jac[r]
        G = J.T @ J
        if split > 0:
            G[:split, split:] = 0.0
            G[split:, :split] = 0.0
        g, cnt, hd = plain["grad"][r], plain["count"][r], plain["head"][r]
        s, y = plain["s_hist"][r], plain["y_hist"][r]
        if cnt == 0:
            sigma = max(np.linalg.norm(g) / 0.1, 1e-12)
        else:
            sy = s[hd] @ y[hd]
            sigma = max(sy - s[hd] @ G @ s[hd], kgn.SIGMA_FLOOR * sy) / (s[hd] @ s[hd])
        d = g.copy()
        alpha = np.zeros(m)
        for k in range(cnt):
            i = (hd - k) % m
            alpha[i] = plain["rho"][r, i] * (s[i] @ d)
            d = d - alpha[i] * y[i]
        d = np.linalg.solve(sigma * np.eye(n) + G, d)
        for k in reversed(range(cnt)):
            i = (hd - k) % m
            d = d + s[i] * (alpha[i] - plain["rho"][r, i] * (y[i] @ d))
        d = -d
        if d @ g >= 0:
            d = -0.1 / max(np.linalg.norm(g), 1e-12) * g
        d = d * min(1.0, max_step / np.abs(d).max())
        plain["d"][r] = d
        for k in range(K):
            plain["q_trial"][r * K + k] = np.clip(plain["q"][r] + scales[k] * d, lower, upper)
    plain["jac"] = jac
    return plain


@pytest.mark.parametrize("kernel", ["thread", "block"])
@pytest.mark.parametrize("split", [0, 6])  # one Gauss-Newton block (relative mode), one an arm (absolute)
def test_gauss_newton_initial_matrix_matches_numpy(kernel, split, monkeypatch):
    """The direction with the pose terms' Gauss-Newton matrix as initial Hessian (``jac`` given): the same
    acceptance, the accepted trial's factor copied to the point, ``sigma`` from the newest pair, the dense
    ``(sigma I + G)^-1`` in the two-loop recursion. The block kernel runs as real CPU blocks (fibers), so a
    missing barrier before the threads read each other's stores would show."""
    if kernel == "block":
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    rng = np.random.default_rng(5 + split)
    R, m, K, n = 24, 6, 4, 13
    st, scales = _state(rng, R, n, m, K)
    st["count"][3] = 0  # a row without history after a rejected line search also takes the sigma = |g| / 0.1 path
    st["cost_trial"][3 * K:4 * K] = st["cost"][3] + 1.0
    jac_trial = rng.normal(scale=3.0, size=(R * K, 6, n))  # stiff next to H (eigenvalues 1..~5)
    jac = rng.normal(scale=3.0, size=(R, 6, n))
    lower, upper = np.full(n, -0.9), np.full(n, 0.95)
    c1, max_step = 1e-4, 0.5
    want = _gn_reference_step(st, jac_trial, jac, scales, lower, upper, c1, max_step, split)

    arr = {k: wp.array(v.astype(np.float32) if v.dtype.kind == "f" else v, device="cpu") for k, v in st.items()}
    f = lambda v: wp.array(np.asarray(v, dtype=np.float32), device="cpu")  # noqa: E731
    jac_w = f(jac)
    _launch_step(klbfgs.lbfgs_step_block_kernel if kernel == "block" else klbfgs.lbfgs_step_kernel, R,
                 [arr["cost_trial"], arr["grad_trial"], f(scales), f(lower), f(upper), c1, max_step, 1, 1, 1],
                 [arr[k] for k in ("q", "cost", "grad", "s_hist", "y_hist", "rho", "count", "head", "alpha", "d",
                                   "q_trial")], jac_trial=f(jac_trial), jac=jac_w, arm_split=split)
    np.testing.assert_allclose(jac_w.numpy(), want["jac"], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(arr["count"].numpy(), want["count"])
    np.testing.assert_allclose(arr["d"].numpy(), want["d"], rtol=2e-3, atol=2e-4 * max_step)
    np.testing.assert_allclose(arr["q_trial"].numpy(), want["q_trial"], rtol=2e-3, atol=2e-4)
    # the fixture reaches every branch: rows with and without history, accepted and kept points, capped steps
    assert (want["count"] == 0).any() and (want["count"] > 0).any()
    assert np.isclose(np.abs(want["d"]).max(1), max_step).any() and (np.abs(want["d"]).max(1) < max_step).any()
    plain = _reference_step(st, scales, lower, upper, c1, max_step, 1, 1, 1)
    assert np.abs(plain["d"] - want["d"]).max() > 0.1 * max_step  # the initial matrix changes the direction
