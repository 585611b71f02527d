"""``kernels/mlp_block.py``: the time network of the fused solve, for the rows a block stages.

- Values and input gradients against a float64 numpy evaluation of the same half-precision weights (the CPU's
  scalar GEMM), over two passes of M rows with a partial last one, and a value-only call.
- The CUDA build, generated for sm_90 without a GPU: its cuBLASDx products must take the padded tiles' leading
  dimensions. A product whose operand is a padded view passed through a ``@wp.func`` parameter annotated with the
  view's shape gets the annotation's dense strides in the generated GEMM, multiplying rows past the first in the
  wrong places on CUDA only (the CPU's GEMM follows the argument's own layout), so only the generated code shows it.
"""

import numpy as np
import pytest
import warp as wp
from sm90_code import generate_sm90, needs_sm90_code

from warp_etaik.kernels.lbfgs import block_barrier
from warp_etaik.kernels.mlp_block import SMEM_PAD, mlp_rows_func, padded_inputs, row_length, weight_table

DOF, W, DEPTH, M = 13, 96, 3, 16  # a small network of the bundled models' form (78 features, silu)
N_IN = 6 * DOF
KIN = padded_inputs(N_IN)
ROWS = 21  # two passes of M rows, the second partial

_KERNELS: dict = {}


def network_kernel(chunk: int, dtype, width: int = W):
    key = (chunk, dtype, width)
    if key in _KERNELS:
        return _KERNELS[key]
    WT = dtype
    fn = mlp_rows_func(N_IN, width, "silu", rows=M, chunk=chunk, dtype=WT)

    @wp.kernel(enable_backward=False, module="unique")
    def network(x: wp.array2d(dtype=wp.float32), n: int, wf0: wp.array2d(dtype=WT), wfh: wp.array2d(dtype=WT),
                wbh: wp.array2d(dtype=WT), w0: wp.array2d(dtype=WT), bias: wp.array2d(dtype=wp.float32),
                w_out: wp.array2d(dtype=wp.float32), b_out: float, n_res: int, with_grad: int,
                save: wp.array2d(dtype=WT),
                # outputs
                y: wp.array(dtype=wp.float32), dx: wp.array2d(dtype=wp.float32)):
        _i, t = wp.tid()
        fn(x, 0, n, wf0, wfh, wbh, w0, bias, w_out, b_out, n_res, with_grad, save, 0, t, wp.block_dim(), y, dx)
        block_barrier()

    _KERNELS[key] = network
    return network


def case(seed=3, width=W):
    W = width
    rng = np.random.default_rng(seed)
    half = lambda a: a.astype(np.float16).astype(np.float64)  # noqa: E731
    w0 = half(rng.normal(size=(W, N_IN)) / np.sqrt(N_IN))
    wh = [half(rng.normal(size=(W, W)) / np.sqrt(W)) for _ in range(DEPTH - 1)]
    b = rng.normal(size=(DEPTH, W)) * 0.1
    w_out = rng.normal(size=W) / np.sqrt(W)
    x = np.zeros((2 * M, KIN))
    x[:ROWS, :N_IN] = rng.uniform(-1.0, 1.0, size=(ROWS, N_IN))
    return x, w0, wh, b, w_out, 0.3


def reference(x, w0, wh, b, w_out, b_out):
    """y (R,) and dy/dx (R, N_IN) in float64."""
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731
    zs = [x[:, :N_IN] @ w0.T + b[0]]
    h = zs[0] * sig(zs[0])
    for i, w in enumerate(wh):
        zs.append(h @ w.T + b[i + 1])
        h = h + zs[-1] * sig(zs[-1])
    d = [sig(z) * (1.0 + z * (1.0 - sig(z))) for z in zs]
    g = np.tile(w_out, (len(x), 1))
    for i in range(len(wh), 0, -1):
        g = g + (g * d[i]) @ wh[i - 1]
    return h @ w_out + b_out, (g * d[0]) @ w0


def run(chunk, with_grad, dtype=wp.float16, device="cpu", threads=64, width=W):
    W = width
    x, w0, wh, b, w_out, b_out = case(width=width)
    np_dt = np.float16 if dtype is wp.float16 else np.float32
    wt = lambda a: wp.array(np.ascontiguousarray(a, dtype=np_dt), dtype=dtype, device=device)  # noqa: E731
    f32 = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.float32, device=device)  # noqa
    wf0 = np.zeros((KIN, W))
    wf0[:N_IN] = w0.T
    w0p = np.zeros((W, KIN))
    w0p[:, :N_IN] = w0
    y = wp.full(2 * M, -9.0, dtype=wp.float32, device=device)
    dx = wp.full((2 * M, KIN), -9.0, dtype=wp.float32, device=device)
    tab = lambda a: wt(weight_table(a, N_IN, W))  # noqa: E731
    inputs = [f32(x), ROWS, tab(wf0), tab(np.concatenate([w.T for w in wh])), tab(np.concatenate(wh[::-1])),
              tab(w0p), f32(b),
              f32(w_out.reshape(1, W)), b_out, DEPTH - 1, with_grad,
              wp.zeros((DEPTH * M, W), dtype=dtype, device=device)]
    wp.launch_tiled(network_kernel(chunk, dtype, width), dim=[1], inputs=inputs, outputs=[y, dx], block_dim=threads,
                    device=device)
    return x, y.numpy()[:ROWS], dx.numpy()[:ROWS], reference(x[:ROWS], w0, wh, b, w_out, b_out)


def configurations():
    out = [("cpu", 1), ("cpu", 16)]
    if wp.is_cuda_available():
        out += [("cuda:0", 64), ("cuda:0", 256)]
    return out


@pytest.mark.parametrize("device, threads", configurations())
@pytest.mark.parametrize("chunk, width", [(16, 96), (96, 96), (32, 64)])
def test_values_and_gradients_match_float64(chunk, width, device, threads, monkeypatch):
    """Chunks of 16 weight rows (the first layer in 5 products, a pass of 35 chunks: the second pass starts in the
    other half of the buffer) and of 96 (one product a layer, 6 chunks a pass), and a network narrower than its
    padded inputs (width 64, 80: the tiles' rows are the inputs' length); on the CPU with one thread a block
    and with 16 (``wp.config.enable_cpu_blocks``: each thread copies its share of a chunk and takes its part of the
    tile operations), and on CUDA (the bulk copies and their barriers' phases) where a GPU is present."""
    if device == "cpu" and threads > 1:
        monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    _, y, dx, (ry, rdx) = run(chunk, with_grad=1, device=device, threads=threads, width=width)
    np.testing.assert_allclose(y, ry, rtol=0, atol=2e-3 * np.abs(ry).max())
    np.testing.assert_allclose(dx[:, :N_IN], rdx, rtol=0, atol=2e-3 * np.abs(rdx).max())
    np.testing.assert_array_equal(dx[:, N_IN:], 0.0)  # the padded features' gradients


def test_value_only_call_gives_the_same_values_and_no_gradient():
    _, y1, _, _ = run(96, with_grad=1)
    _, y0, dx0, _ = run(96, with_grad=0)
    np.testing.assert_array_equal(y0, y1)
    np.testing.assert_array_equal(dx0, -9.0)


@needs_sm90_code
def test_cuda_products_take_the_padded_leading_dimensions(monkeypatch, tmp_path):
    """The generated sm_90 code of the network at the fused solve's CUDA tiling (16 rows, 128-row chunks, half
    precision, 256 threads): every cuBLASDx GEMM reads ``a``, the weight chunk and writes the accumulator with
    rows of W + PAD elements, the padded tiles' row length."""
    import warp._src.build as build

    seen = []
    real = build.build_lto_dot

    def record(M_, N_, K_, adt, bdt, cdt, alay, blay, clay, arch, threads, builder, lda=None, ldb=None, ldc=None,
               **kw):
        seen.append(dict(mnk=(M_, N_, K_), layouts=(alay, blay, clay), ld=(lda, ldb, ldc), arch=arch))
        return real(M_, N_, K_, adt, bdt, cdt, alay, blay, clay, arch, threads, builder, lda=lda, ldb=ldb, ldc=ldc,
                    **kw)

    monkeypatch.setattr(build, "build_lto_dot", record)
    width = 256
    fn = mlp_rows_func(N_IN, width, "silu", rows=M, chunk=128, dtype=wp.float16)

    @wp.kernel(enable_backward=False, module="unique")
    def network_cuda(x: wp.array2d(dtype=wp.float32), wf0: wp.array2d(dtype=wp.float16),
                     wfh: wp.array2d(dtype=wp.float16), wbh: wp.array2d(dtype=wp.float16),
                     w0: wp.array2d(dtype=wp.float16), bias: wp.array2d(dtype=wp.float32),
                     w_out: wp.array2d(dtype=wp.float32), save: wp.array2d(dtype=wp.float16),
                     y: wp.array(dtype=wp.float32), dx: wp.array2d(dtype=wp.float32)):
        _i, t = wp.tid()
        fn(x, 0, 5, wf0, wfh, wbh, w0, bias, w_out, 0.0, 3, 1, save, 0, t, wp.block_dim(), y, dx)

    generate_sm90(network_cuda.module, 256, tmp_path, monkeypatch)  # the code is generated; NVRTC is not needed
    pad = row_length(N_IN, width)
    assert pad == width + SMEM_PAD
    # the forward products (row-major operands); Warp 1.19 also builds their adjoints (a column-major operand),
    # which a kernel without a backward pass never calls
    forward = [s for s in seen if s["layouts"] == ("rowmajor", "rowmajor", "rowmajor")]
    shapes = {s["mnk"] for s in forward}
    assert shapes == {(M, width, KIN), (M, width, 128), (M, KIN, 128)}, seen
    for s in seen:
        assert s["ld"] == (pad, pad, pad), s
