"""The time network's value and input gradient for rows staged by one block, inside a larger kernel.

:func:`mlp_rows_func` builds a ``@wp.func`` that every thread of a block calls together (the tile operations are
cooperative). It evaluates the dense layers of :class:`warp_etaik.TimeModel` for rows ``r0 .. r0 + n - 1``
of a feature array, ``rows`` (M) at a time, with the products done by ``wp.tile_matmul`` (cuBLASDx tensor-core GEMMs
on CUDA, a scalar GEMM on the CPU):

- forward: ``z_0 = x W_0^T + b_0``, ``h = act(z_0)``; ``z_l = h W_l^T + b_l``, ``h = h + act(z_l)`` for
  l = 1 .. depth-1; ``y = h . w_out + b_out``;
- backward (``with_grad``): ``g = w_out``; ``g = g + (g * act'(z_l)) W_l`` for l = depth-1 .. 1;
  ``dy/dx = (g * act'(z_0)) W_0``.

Shared memory holds, per block, the matrix operand ``a`` (M, W) in the weight dtype (the features, then each
layer's input ``h``, then ``g * act'``), the hidden state ``h`` (M, W) and the accumulator ``z`` (M, W) in float32,
and a weight buffer of two chunks (2 TK, R) in the weight dtype (every shared row R = max(W, KIN) + PAD elements
long, below). A 256 x 256 layer in half precision (128 KiB)
and the next one do not fit a block beside the other tiles, so the weights stream from global memory (L2) in row
chunks of TK, every product of a call in one stream (the input layer, the hidden layers forward, the hidden layers
backward, the input layer's gradient): while the block multiplies by the chunk in one half of the buffer, the copies
of the next chunk into the other half are in flight (``kernels.async_copy``: one bulk copy a chunk on sm_90,
``cp.async`` on sm_80 to sm_89), so each
product waits only for what its multiplication did not cover. Every shared tile a product reads or writes has
:data:`SMEM_PAD` spare elements at the end of each row (the products take views of the first columns): dense rows of
256 half-precision elements (512 bytes) all start in the same shared-memory bank, and the tensor cores' operand
loads then serialise; on an H100 one 32 x 256 by 256 x 256 half-precision product took 22,500 cycles with dense rows
and 5,300 with rows padded by 8 elements (``tools/bench_tile_matmul.py``). The forward pass stores ``act'(z_l)`` in
a scratch array (``save``, depth x M rows a block, weight dtype) for the backward pass.

Precision: the weights and ``a`` are ``dtype`` (``wp.float16`` or ``wp.float32``); products accumulate in float32.
``tf32=True`` (float32 only) asks cuBLASDx for TF32 inputs. Half inputs carry the same 10-bit mantissa as TF32.

Weight layouts (float arrays on the device; :class:`warp_etaik.TimeModel` weights copied by the solver): every
weight table has rows of R = max(W, KIN) + PAD elements (:func:`row_length`), the shared tiles' rows, so that a
chunk is one contiguous run of bytes in both places (:func:`weight_table` appends the zero columns): ``wf0``
(KIN, R): ``W_0^T`` zero-padded to KIN input rows; ``wfh`` (max(depth-1, 1) W, R): ``W_l^T``, l = 1 ..; ``wbh``
(max(depth-1, 1) W, R): ``W_l``, top layer first; ``w0`` (W, R): ``W_0``, zero past its KIN columns; ``bias``
(depth, W) and ``w_out`` (1, W) float32.
"""

import numpy as np
import warp as wp

from .async_copy import bulk_copy_func, bulk_init, bulk_release, bulk_wait
from .lbfgs import block_barrier
from .mlp_tile import ACTIVATIONS

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


#: Spare elements at the end of every shared-memory row of the products' operands (16 bytes of half precision: the
#: rows of a tensor-core operand load start in different banks).
SMEM_PAD = 8


def row_length(n_in: int, width: int) -> int:
    """R: the elements of every shared row of the network's tiles and of every weight table's rows, the wider of
    the hidden width W and the padded inputs KIN, plus :data:`SMEM_PAD`."""
    return max(int(width), padded_inputs(n_in)) + SMEM_PAD


def rows_copyable(n_in: int, width: int, dtype) -> bool:
    """Whether the rows of :func:`row_length` elements of ``dtype`` are whole 16-byte pieces (the weight stream
    copies them in such pieces)."""
    return row_length(n_in, width) * (2 if dtype is wp.float16 else 4) % 16 == 0


def weight_table(a: np.ndarray, n_in: int, width: int) -> np.ndarray:
    """``a`` (rows, n) with zero columns up to :func:`row_length`: a weight table in the kernel's layout."""
    a = np.asarray(a)
    return np.pad(a, ((0, 0), (0, row_length(n_in, width) - a.shape[1])))


def shared_bytes(rows: int, width: int, chunk: int, dtype, *, n_in: int) -> int:
    """Bytes of shared memory the tiles of :func:`mlp_rows_func` take in one block on CUDA: the two-chunk weight
    buffer (2 TK, R) and the operand ``a`` (M, R) in ``dtype``, ``h`` and ``z`` (M, R) float32 (R =
    :func:`row_length`), the staged features (M, max(W, KIN)) float32, the bias and output rows (W float32 each), the
    copy barriers and a block barrier's flag (16 bytes each). For M = 16, TK = 128, W = 256 and 78 inputs in half
    precision this is 195,872 bytes (what Warp's code generation totals for the function), for M = 32 254,496."""
    M, W, TK = int(rows), int(width), int(chunk)
    e = 2 if dtype is wp.float16 else 4
    R = row_length(n_in, W)
    return 2 * TK * R * e + M * R * e + 2 * M * R * 4 + M * (R - SMEM_PAD) * 4 + 2 * W * 4 + 32


def round_up(n: int, m: int) -> int:
    return (int(n) + int(m) - 1) // int(m) * int(m)


def input_chunk(kin: int, chunk: int) -> int:
    """Rows of ``W_0^T`` a first-layer product loads at a time: all KIN if they fit in a weight chunk, else the
    largest multiple of 16 that divides KIN and is at most ``chunk``."""
    if kin <= chunk:
        return kin
    return max(k for k in range(16, chunk + 1, 16) if kin % k == 0)


_FUNCS: dict = {}


def mlp_rows_func(n_in: int, width: int, activation: str, *, rows: int, chunk: int, dtype, tf32: bool = False):
    """The ``@wp.func`` for one network shape and tiling (built once per argument set).

    Args:
        n_in: input features (6 dof); padded to KIN = ``round_up(n_in, 16)`` (see :func:`padded_inputs`).
        width: hidden width W, a multiple of ``chunk``.
        activation: one of ``kernels.mlp_tile.ACTIVATIONS``.
        rows: M, rows a product takes (the staged rows are processed M at a time).
        chunk: TK, weight rows a chunk of the stream holds (the buffer holds two).
        dtype: ``wp.float16`` or ``wp.float32`` (weights, the ``a`` operand and ``save``).
        tf32: TF32 products (float32 ``dtype`` on CUDA only; the CPU computes in float32).

    The function's arguments, in order: ``x`` (E, KIN) float32 features; ``r0``, ``n`` the rows; ``wf0``, ``wfh``,
    ``wbh``, ``w0`` (dtype), ``bias``, ``w_out`` (float32), ``b_out``; ``n_res`` (depth - 1); ``with_grad``;
    ``save`` (>= sbase + depth M rows, W) dtype scratch; ``sbase``; ``t``, ``nt`` the calling thread's index and the
    block's threads; outputs ``y`` (E,) and ``dx`` (E, KIN). Every thread of the block calls it together. Rows
    ``r0 .. r0 + ceil(n / M) M - 1`` are read and written: the caller's scratch must hold them.
    """
    key = (int(n_in), int(width), str(activation), int(rows), int(chunk), str(dtype), bool(tf32))
    fn = _FUNCS.get(key)
    if fn is not None:
        return fn
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if width % chunk != 0:
        raise ValueError(f"width ({width}) must be a multiple of chunk ({chunk})")
    if tf32 and dtype is not wp.float32:
        raise ValueError("tf32 products need float32 weights")
    if not rows_copyable(n_in, width, dtype):
        raise ValueError(f"rows of {row_length(n_in, width)} elements (width {width}, {n_in} inputs) must be whole "
                         "16-byte pieces (the weight rows are copied in them)")
    M, W, TK = int(rows), int(width), int(chunk)
    KIN = padded_inputs(n_in)
    KC = input_chunk(KIN, TK)
    NK0 = KIN // KC
    NK = W // TK
    WT = dtype
    TF32 = bool(tf32)
    WPAD = row_length(n_in, W)  # a shared row's length, R
    AX = WPAD - SMEM_PAD  # the columns of a the features fill: max(W, KIN)
    TK2 = 2 * TK  # rows of the two-chunk weight buffer
    act_f, act_d = ACTIVATIONS[activation]

    bulk_copy = bulk_copy_func(WT)

    def chunk_product(K: int, N: int):
        """The ``@wp.func`` ``out[:, :N] += a[:, col:col + K] @ buf[brow:brow + K, :N]``: the weight chunk in rows
        ``brow ..`` of the two-chunk buffer ``buf`` (2 TK, R) times the matching columns of ``a``, into the
        first N columns of ``out``; ``a`` and ``out`` are the padded (M, R) tiles themselves.

        Every operand is a view taken here of a tile parameter. On CUDA the product's cuBLASDx code is built from
        the operands' types, whose strides a tile parameter takes from its annotation: a padded view passed in as a
        parameter annotated (M, N) would be multiplied as a dense (M, N) tile (rows past the first read and written
        in the wrong places), while the CPU's GEMM follows the argument's own layout."""

        # a name of its own per shape: functions of one qualified name and signature would replace each other
        @wp.func(name=f"mlp_chunk_product_m{M}_r{WPAD}_k{K}_n{N}_t{TK}_{WT.__name__}" + ("_tf32" if TF32 else ""))
        def product(a: wp.tile(dtype=WT, shape=(M, WPAD), storage="shared"), col: int,
                    buf: wp.tile(dtype=WT, shape=(TK2, WPAD), storage="shared"), brow: int,
                    out: wp.tile(dtype=wp.float32, shape=(M, WPAD), storage="shared")):
            b = wp.tile_view(buf, offset=(brow, 0), shape=(K, N))
            o = wp.tile_view(out, offset=(0, 0), shape=(M, N))
            if wp.static(TF32):
                wp.tile_matmul(wp.tile_view(a, offset=(0, col), shape=(M, K)), b, o, precision="tf32")
            else:
                wp.tile_matmul(wp.tile_view(a, offset=(0, col), shape=(M, K)), b, o)

        return product

    mm_input = chunk_product(KC, W)  # a first-layer chunk (of W_0^T)
    mm_hidden = chunk_product(TK, W)  # a hidden-layer chunk, forward or backward
    mm_grad_input = chunk_product(TK, KIN)  # the input layer's gradient (of W_0 (W, KIN))

    @wp.func
    def issue(
        j: int,  # the chunk's place in a pass's stream
        g: int,  # the chunk's place in the call's stream (its half of buf: g % 2)
        n_res: int,
        wf0: wp.array2d(dtype=WT),
        wfh: wp.array2d(dtype=WT),
        wbh: wp.array2d(dtype=WT),
        w0: wp.array2d(dtype=WT),
        buf: wp.tile(dtype=WT, shape=(TK2, WPAD), storage="shared"),
        bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"),
        t: int,
        nt: int,
    ):
        """Start copying chunk ``j`` of a pass into half ``g % 2`` of ``buf``. A pass's stream: NK0 chunks of
        ``W_0^T``, n_res NK of ``W_l^T`` (forward), then n_res NK of ``W_l`` (backward) and NK of ``W_0``."""
        half = g % 2
        dst = half * TK
        nf = wp.static(NK0) + n_res * wp.static(NK)
        if j < wp.static(NK0):
            bulk_copy(wf0, j * KC, KC, buf, dst, bars, half, t, nt)
        elif j < nf:
            bulk_copy(wfh, (j - NK0) * TK, TK, buf, dst, bars, half, t, nt)
        elif j < nf + n_res * wp.static(NK):
            bulk_copy(wbh, (j - nf) * TK, TK, buf, dst, bars, half, t, nt)
        else:
            bulk_copy(w0, (j - nf - n_res * NK) * TK, TK, buf, dst, bars, half, t, nt)

    @wp.func
    def ready(
        g: int,  # the chunk the next product takes
        total: int,  # chunks in the call
        per_pass: int,  # chunks in a pass
        n_res: int,
        wf0: wp.array2d(dtype=WT),
        wfh: wp.array2d(dtype=WT),
        wbh: wp.array2d(dtype=WT),
        w0: wp.array2d(dtype=WT),
        buf: wp.tile(dtype=WT, shape=(TK2, WPAD), storage="shared"),
        bars: wp.tile(dtype=wp.int64, shape=(2,), storage="shared"),
        t: int,
        nt: int,
    ):
        """Before the product of chunk ``g``: start chunk ``g + 1`` (into the half the product before last read)
        and wait until chunk ``g`` is in ``buf`` for the whole block (its half's ``g // 2``-th use)."""
        newer = int(0)
        if g + 1 < total:
            issue((g + 1) % per_pass, g + 1, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
            newer = 1
        bulk_wait(bars, g % 2, (g // 2) % 2, newer)
        block_barrier()

    @wp.func
    def mlp_rows(
        x: wp.array2d(dtype=wp.float32),  # (E, KIN) normalised features (columns past 6 dof read as zero)
        r0: int,
        n: int,
        wf0: wp.array2d(dtype=WT),  # (KIN, R) W_0^T
        wfh: wp.array2d(dtype=WT),  # (max(n_res, 1) W, R) W_l^T, l = 1 ..
        wbh: wp.array2d(dtype=WT),  # (max(n_res, 1) W, R) W_l, top layer first
        w0: wp.array2d(dtype=WT),  # (W, R) W_0, zero past KIN columns
        bias: wp.array2d(dtype=wp.float32),  # (depth, W)
        w_out: wp.array2d(dtype=wp.float32),  # (1, W)
        b_out: float,
        n_res: int,
        with_grad: int,
        save: wp.array2d(dtype=WT),  # (>= sbase + depth M, W) act'(z_l) of the current M rows (scratch)
        sbase: int,
        t: int,  # this thread's index in the block
        nt: int,  # the block's threads
        # outputs
        y: wp.array(dtype=wp.float32),  # (E,) normalised network output
        dx: wp.array2d(dtype=wp.float32),  # (E, KIN) d y / d x (with_grad)
    ):
        # the weight stream: chunk g + 1 is copied into one half of buf while chunk g in the other is multiplied
        buf = wp.tile_empty(shape=(TK2, WPAD), dtype=WT, storage="shared")
        bars = wp.tile_empty(shape=2, dtype=wp.int64, storage="shared")  # the halves' copy barriers
        bulk_init(bars, t)
        block_barrier()
        per_pass = wp.static(NK0) + n_res * wp.static(NK)
        if with_grad != 0:
            per_pass = per_pass + n_res * wp.static(NK) + wp.static(NK)
        total = (n + wp.static(M) - 1) // wp.static(M) * per_pass
        if total > 0:
            issue(0, 0, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
        g = int(0)
        # the padded tiles and views of their first W columns; every view is taken of a padded tile itself (in Warp
        # 1.20 a view of a view gets dense strides)
        a_pad = wp.tile_zeros(shape=(M, WPAD), dtype=WT, storage="shared")
        z_pad = wp.tile_zeros(shape=(M, WPAD), dtype=wp.float32, storage="shared")
        a = wp.tile_view(a_pad, offset=(0, 0), shape=(M, W))
        h_pad = wp.tile_zeros(shape=(M, WPAD), dtype=wp.float32, storage="shared")
        h = wp.tile_view(h_pad, offset=(0, 0), shape=(M, W))
        z = wp.tile_view(z_pad, offset=(0, 0), shape=(M, W))
        wrow = wp.tile_load(w_out, shape=(1, W), offset=(0, 0), storage="shared")
        for c0 in range(0, n, M):
            r = r0 + c0
            xr = wp.tile_load(x, shape=(M, AX), offset=(r, 0))  # zero past KIN (bounds check)
            wp.tile_assign(wp.tile_view(a_pad, offset=(0, 0), shape=(M, AX)), xr)
            for layer in range(n_res + 1):
                brow = wp.tile_load(bias, shape=(1, W), offset=(layer, 0), storage="shared")
                wp.tile_assign(z, wp.tile_broadcast(brow, shape=(M, W)))
                if layer == 0:
                    for c in range(wp.static(NK0)):
                        ready(g, total, per_pass, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
                        mm_input(a_pad, c * KC, buf, (g % 2) * TK, z_pad)
                        block_barrier()  # buf's half free for chunk g + 2
                        g += 1
                else:
                    for c in range(wp.static(NK)):
                        ready(g, total, per_pass, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
                        mm_hidden(a_pad, c * TK, buf, (g % 2) * TK, z_pad)
                        block_barrier()
                        g += 1
                if with_grad != 0:
                    wp.tile_store(save, wp.tile_astype(wp.tile_map(wp.static(act_d), z), WT),
                                  offset=(sbase + layer * M, 0))
                if layer == 0:
                    wp.tile_assign(h, wp.tile_map(wp.static(act_f), z))
                else:
                    wp.tile_assign(h, wp.tile_map(wp.add, h, wp.tile_map(wp.static(act_f), z)))
                wp.tile_assign(a, h)
            wob = wp.tile_broadcast(wrow, shape=(M, W))
            wp.tile_store(y, wp.tile_map(wp.add, wp.tile_sum(wp.tile_map(wp.mul, h, wob), axis=1), b_out), offset=(r,))
            if with_grad != 0:
                wp.tile_assign(h, wob)  # g = w_out
                for i in range(n_res):
                    d = wp.tile_load(save, shape=(M, W), offset=(sbase + (n_res - i) * M, 0))
                    wp.tile_assign(a, wp.tile_map(wp.mul, h, wp.tile_astype(d, wp.float32)))
                    for c in range(wp.static(NK)):
                        ready(g, total, per_pass, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
                        mm_hidden(a_pad, c * TK, buf, (g % 2) * TK, h_pad)
                        block_barrier()
                        g += 1
                d0 = wp.tile_load(save, shape=(M, W), offset=(sbase, 0))
                wp.tile_assign(a, wp.tile_map(wp.mul, h, wp.tile_astype(d0, wp.float32)))
                acc = wp.tile_view(z_pad, offset=(0, 0), shape=(M, KIN))
                wp.tile_assign(acc, wp.tile_zeros(shape=(M, KIN), dtype=wp.float32))
                for c in range(wp.static(NK)):
                    ready(g, total, per_pass, n_res, wf0, wfh, wbh, w0, buf, bars, t, nt)
                    mm_grad_input(a_pad, c * TK, buf, (g % 2) * TK, z_pad)
                    block_barrier()
                    g += 1
                wp.tile_store(dx, acc, offset=(r, 0))
        block_barrier()  # the block is done with its tiles (the next call's reuse their memory) ...
        bulk_release(bars, t)  # ... and with the copy barriers (every wait on them is behind the barrier)

    _FUNCS[key] = mlp_rows
    return mlp_rows


def padded_inputs(n_in: int) -> int:
    """KIN: the input features padded to a multiple of 16 (the products' K of the first layer)."""
    return round_up(n_in, 16)
