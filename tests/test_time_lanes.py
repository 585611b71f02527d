"""kernels/time_lanes.py: the smoothed closed-form time with a row's joints over a block's threads equals the
one-thread-a-row version (``kernels.time.smooth_time``, itself checked against finite differences and the exact
closed form in tests/test_time.py), bit for bit on the CPU with one or several threads a block; on CUDA
(tests/test_cuda.py) with many threads."""

import numpy as np
import pytest
import warp as wp

from warp_etaik.kernels import time as ktime
from warp_etaik.kernels.time_lanes import smooth_time_lanes


@wp.kernel(module="unique", module_options={"enable_backward": False})
def lanes_kernel(q: wp.array2d(dtype=wp.float32), q_start: wp.array2d(dtype=wp.float32),
                 prob: wp.array(dtype=wp.int32), vmax: wp.array(dtype=wp.float32), amax: wp.array(dtype=wp.float32),
                 weight: float, temperature: float, eps: float, accumulate: int, rows_a_block: int,
                 tw: wp.array3d(dtype=wp.float32), tr: wp.array2d(dtype=wp.float32),
                 value: wp.array(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
    """Block b takes rows ``b * rows_a_block ..`` (the last block fewer)."""
    blk, t = wp.tid()
    base = blk * rows_a_block
    n = wp.min(rows_a_block, q.shape[0] - base)
    smooth_time_lanes(q, base, n, q_start, prob, vmax, amax, weight, temperature, eps, accumulate, tw, tr, t,
                      wp.block_dim(), value, grad)


def case(rows: int, dof: int, seeds: int, seed: int = 3):
    """Rows near and far from their starts (one joint exactly at its start, where eps smooths the kink)."""
    rng = np.random.default_rng(seed)
    P = -(-rows // seeds)
    q_start = rng.uniform(-2.0, 2.0, (P, dof)).astype(np.float32)
    q = (np.repeat(q_start, seeds, axis=0)[:rows] + rng.normal(0.0, 0.8, (rows, dof))).astype(np.float32)
    q[0, 1] = q_start[0, 1]
    vmax = rng.uniform(1.0, 3.0, dof).astype(np.float32)
    amax = rng.uniform(2.0, 12.0, dof).astype(np.float32)
    return q, q_start, vmax, amax


def run_both(q, q_start, vmax, amax, seeds, weight, accumulate, device, block_dim, rows_a_block):
    rows, dof = q.shape
    a = {k: wp.array(v, dtype=wp.float32, device=device) for k, v in
         dict(q=q, q_start=q_start, vmax=vmax, amax=amax).items()}
    prob = wp.array((np.arange(rows) // seeds).astype(np.int32), dtype=wp.int32, device=device)
    rng = np.random.default_rng(9)
    v0, g0 = rng.normal(size=rows).astype(np.float32), rng.normal(size=(rows, dof)).astype(np.float32)
    ref_v, ref_g = wp.array(v0, device=device), wp.array(g0, device=device)
    wp.launch(ktime.smooth_time, dim=rows, inputs=[a["q"], a["q_start"], seeds, a["vmax"], a["amax"], weight, 0.05,
                                                   0.01, accumulate], outputs=[ref_v, ref_g], device=device)
    val, grd = wp.array(v0, device=device), wp.array(g0, device=device)
    tw = wp.zeros((rows, 2, dof), dtype=wp.float32, device=device)
    tr = wp.zeros((rows, 5), dtype=wp.float32, device=device)
    wp.launch_tiled(lanes_kernel, dim=[-(-rows // rows_a_block)], block_dim=block_dim,
                    inputs=[a["q"], a["q_start"], prob, a["vmax"], a["amax"], weight, 0.05, 0.01, accumulate,
                            rows_a_block, tw, tr], outputs=[val, grd], device=device)
    return (ref_v.numpy(), ref_g.numpy()), (val.numpy(), grd.numpy())


@pytest.mark.parametrize("weight, accumulate", [(1.0, 0), (0.7, 1)])
@pytest.mark.parametrize("rows_a_block, threads", [(1, 1), (5, 1), (16, 1), (4, 8), (16, 32), (3, 64)])
def test_lanes_equal_one_thread_a_row_on_the_cpu(weight, accumulate, rows_a_block, threads, monkeypatch):
    """With one thread a block, and with several (``wp.config.enable_cpu_blocks``: the CPU runs a block's threads
    as fibers, so a missing barrier between the steps would let a thread read another's unwritten scratch)."""
    if threads > 1:
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    q, q_start, vmax, amax = case(rows=16, dof=13, seeds=4)
    (rv, rg), (v, g) = run_both(q, q_start, vmax, amax, 4, weight, accumulate, "cpu", threads, rows_a_block)
    np.testing.assert_array_equal(v, rv)
    np.testing.assert_array_equal(g, rg)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(g))


def test_lanes_gradient_matches_finite_differences(monkeypatch):
    """The gradient (8 threads a block) against central differences of the float64 one-thread row (an independent
    evaluation of the same smoothed formula)."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    q, q_start, vmax, amax = case(rows=4, dof=13, seeds=1, seed=7)
    _, (v, g) = run_both(q, q_start, vmax, amax, 1, 1.0, 0, "cpu", 8, 2)
    q64, q0_64 = q.astype(np.float64), q_start.astype(np.float64)

    def value(qq):
        v64 = wp.zeros(len(qq), dtype=wp.float64, device="cpu")
        g64 = wp.zeros(qq.shape, dtype=wp.float64, device="cpu")
        f64 = [wp.array(a, dtype=wp.float64, device="cpu") for a in (qq, q0_64, vmax.astype(np.float64),
                                                                      amax.astype(np.float64))]
        wp.launch(ktime.smooth_time, dim=len(qq), inputs=[f64[0], f64[1], 1, f64[2], f64[3], wp.float64(1.0),
                                                         wp.float64(0.05), wp.float64(0.01), 0],
                  outputs=[v64, g64], device="cpu")
        return v64.numpy()

    h = 1e-6
    fd = np.zeros_like(q64)
    for j in range(q.shape[1]):
        e = np.zeros(q.shape[1])
        e[j] = h
        fd[:, j] = (value(q64 + e) - value(q64 - e)) / (2 * h)
    np.testing.assert_allclose(v, value(q64), rtol=1e-5)
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-4)
