"""The time MLP's value and input gradient in one fused Warp tile kernel (``TimeTermMLP(backend="tile")``).

:meth:`warp_etaik.TimeModel.network_with_input_grad` runs the dense layers of the time model and
their hand-written backward pass as ~28 small torch kernels (cuBLAS ``addmm`` + elementwise); at a few dozen
rows that call is almost all launch latency. Here one ``wp.launch_tiled`` does all of it: each block of
``block_dim`` threads owns ``rows`` consecutive rows of the batch and runs, for them,

- the forward pass ``z_0 = x W_0^T + b_0``, ``h = act(z_0)``; ``z_l = h W_l^T + b_l``, ``h = h + act(z_l)``
  (l = 1 .. depth-1); ``y = h . w_out + b_out``;
- the backward pass ``g = w_out``; ``g = g + (g * act'(z_l)) W_l`` (l = depth-1 .. 1);
  ``dy/dx = (g * act'(z_0)) W_0``.

Layout (one block, ``M = rows``, ``W = width``, ``TK = chunk``; all tiles float32):

- shared memory holds three big tiles: ``h`` (M, W) (the hidden state, later the gradient ``g``, finally the
  ``dy/dx`` accumulator as an (M, NP) view), ``z`` (M, W) (the layer accumulator, later ``u = g * act'(z)``) and
  ``wbuf`` (TK, W) (one K-chunk of a weight matrix); plus two (1, W) rows. That is
  ``4 (2 M W + TK W + 2 W)`` bytes, e.g. 97 KiB for M = TK = 32, W = 256 (H100: at most 227 KiB a block).
  A whole 256 x 256 float32 weight matrix (256 KiB) cannot stay in shared memory, so every layer streams its
  weights in (TK, W) row chunks from global memory (L2: every block reads all weights, forward and backward,
  2.3 MB for the default network); optionally (``prefetch``) the next chunk is loaded into registers while the
  current one is multiplied.
- the pre-activations are not kept: the forward pass stores ``act'(z_l)`` (what the backward pass needs) in a
  global scratch buffer ``save`` ((depth * R_pad, W), ``R_pad`` = rows rounded up to a multiple of M); there is
  no room for depth (M, W) tiles next to the others at useful M (5 x 32 KiB at M = 32).
- the products are ``wp.tile_matmul`` (cuBLASDx on CUDA when Warp has MathDx; a scalar GEMM on the CPU).
  ``precision="tf32"`` asks cuBLASDx for TF32 inputs with float32 accumulation (tensor cores, like
  ``torch.backends.cuda.matmul.allow_tf32``); ``"fp32"`` keeps float32 products. The CPU always computes in
  float32.
- rows past the batch read x as zeros (bounds-checked ``tile_load``) and their stores are skipped
  (bounds-checked ``tile_store``), so any batch size works; the input features are zero-padded to a multiple of
  TK (x columns, rows of ``W_0^T``) and ``W_0``'s columns to a multiple of 16 (NP) for the gradient product.

Use :class:`TileMLP` (host side): it copies a :class:`~warp_etaik.TimeModel`'s weights into the
layouts below and launches the kernel with no host synchronisation (CUDA-graph capturable).
"""

from __future__ import annotations

import warp as wp

from .time_mlp import ACT_GELU, ACT_MISH, ACT_SILU, ACT_SOFTPLUS, ACT_TANH, activation

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = ["ACTIVATIONS", "TileMLP", "mlp_tile_kernel", "shared_bytes"]


# ---------------------------------------------------------------------------
# activations: one-argument wrappers (for tile_map) of time_mlp.activation, torch.nn's definitions
# ---------------------------------------------------------------------------


@wp.func
def _silu(z: float):
    v, d = activation(z, ACT_SILU)
    return v


@wp.func
def _silu_d(z: float):
    v, d = activation(z, ACT_SILU)
    return d


@wp.func
def _softplus(z: float):
    v, d = activation(z, ACT_SOFTPLUS)
    return v


@wp.func
def _softplus_d(z: float):
    v, d = activation(z, ACT_SOFTPLUS)
    return d


@wp.func
def _tanh(z: float):
    v, d = activation(z, ACT_TANH)
    return v


@wp.func
def _tanh_d(z: float):
    v, d = activation(z, ACT_TANH)
    return d


@wp.func
def _gelu(z: float):
    v, d = activation(z, ACT_GELU)
    return v


@wp.func
def _gelu_d(z: float):
    v, d = activation(z, ACT_GELU)
    return d


@wp.func
def _mish(z: float):
    v, d = activation(z, ACT_MISH)
    return v


@wp.func
def _mish_d(z: float):
    v, d = activation(z, ACT_MISH)
    return d


ACTIVATIONS = {
    "silu": (_silu, _silu_d),
    "softplus": (_softplus, _softplus_d),
    "tanh": (_tanh, _tanh_d),
    "gelu": (_gelu, _gelu_d),
    "mish": (_mish, _mish_d),
}


def _round_up(n: int, m: int) -> int:
    return (n + m - 1) // m * m


def padded_sizes(n_in: int, chunk: int) -> tuple[int, int]:
    """(KIN, NP): input features padded to a multiple of ``chunk`` (forward K) and of 16 (gradient columns)."""
    return _round_up(n_in, chunk), _round_up(n_in, 16)


def shared_bytes(rows: int, width: int, chunk: int) -> int:
    """Shared memory a block of the kernel allocates for its tiles [bytes] (plus Warp's small per-thread table)."""
    return 4 * (2 * rows * width + chunk * width + 2 * width)


# ---------------------------------------------------------------------------
# the kernel factory
# ---------------------------------------------------------------------------

_KERNELS: dict = {}


def mlp_tile_kernel(n_in: int, width: int, activation: str = "silu", *, rows: int = 32, chunk: int = 32,
                    precision: str = "tf32", prefetch: bool = True, block_dim: int = 256, min_blocks: int = 0,
                    grad: bool = True):
    """The fused kernel for one network shape (built once per argument set, then cached).

    Args:
        n_in: Input features (6 dof); at most ``width`` after padding to a multiple of ``chunk``.
        width: Hidden width, a multiple of ``chunk``.
        activation: One of :data:`ACTIVATIONS`.
        rows: Batch rows per block (M of every product).
        chunk: K-chunk of the weight streaming (TK).
        precision: ``"tf32"`` or ``"fp32"`` products (cuBLASDx); the CPU computes in float32 either way.
        prefetch: Load the next weight chunk into registers while the current one is multiplied (meant to hide
            the L2 latency of the weight stream; costs 4 TK W / block_dim registers a thread: the sm_90 build of
            32x32x256 then has a 1680-byte stack frame instead of 352 bytes, both at 255 registers).
        block_dim: Threads per block the kernel will be launched with (cuBLASDx is specialised for it).
        min_blocks: If > 0, ``__launch_bounds__(block_dim, min_blocks)`` (fewer registers, more blocks per SM).
        grad: With ``False``, the forward pass only: no ``act'`` scratch stores, no backward pass, ``dx`` and
            ``save`` untouched (the line-search trials and MPPI particles need values alone).

    The depth is not compiled in: the layer loops run to the counts passed at launch, so one build serves every
    depth (and Warp's CUDA/CPU module cache keeps it across processes).

    Kernel arguments, in order (see :meth:`TileMLP.update`): ``x`` (R, n_in); ``wf`` (KIN + (depth-1) width,
    width): ``W_0^T`` zero-padded to KIN rows, then ``W_l^T`` for l = 1 .. depth-1; ``wb`` (max(depth-1, 1) width,
    width): ``W_l`` for l = depth-1 .. 1 (top layer first; zeros if depth = 1); ``w0`` (width, NP): ``W_0``
    zero-padded to NP columns; ``bias`` (depth, width); ``w_out`` (1, width); ``b_out``; the loop counts ``n_res``
    (depth - 1), ``n_kin`` (KIN / chunk), ``n_k`` (width / chunk), ``n_wf`` / ``n_wb`` (chunks in wf / wb);
    ``r_pad``; ``save`` (depth r_pad, width) scratch; outputs ``y`` (R,) and ``dx`` (R, n_in).
    """
    key = (int(n_in), int(width), str(activation), int(rows), int(chunk), str(precision), bool(prefetch),
           int(block_dim), int(min_blocks), bool(grad))
    kernel = _KERNELS.get(key)
    if kernel is not None:
        return kernel
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if precision not in ("tf32", "fp32"):
        raise ValueError(f"precision must be 'tf32' or 'fp32', got {precision!r}")
    if width % chunk != 0:
        raise ValueError(f"width ({width}) must be a multiple of chunk ({chunk})")
    kin, np_ = padded_sizes(n_in, chunk)
    if kin > width or np_ > width:
        raise ValueError(f"n_in = {n_in} padded to {max(kin, np_)} exceeds width {width}")
    act_f, act_d = ACTIVATIONS[activation]
    M, W, TK, NP = int(rows), int(width), int(chunk), int(np_)
    PREFETCH = bool(prefetch)
    TF32 = precision == "tf32"  # a str closure constant is not allowed; pick the literal with wp.static
    GRAD = bool(grad)

    # activation functions go in through wp.static: a function passed to tile_map as a plain closure variable
    # is not part of Warp's module hash (two activations would then share one cached binary)
    name = f"mlp_tile_{activation}_n{n_in}_w{W}_m{M}_k{TK}_b{block_dim}_{precision}"
    name += ("_pf" if PREFETCH else "") + ("" if GRAD else "_value")
    bounds = None
    if min_blocks > 0:  # CUDA __launch_bounds__(block_dim, min_blocks): caps the registers a thread may use
        bounds = (int(block_dim), int(min_blocks))
        name += f"_lb{min_blocks}"

    @wp.kernel(enable_backward=False, module="unique", module_options={"enable_backward": False}, name=name,
               launch_bounds=bounds)
    def mlp_tile(
        x: wp.array2d(dtype=wp.float32),  # (R, n_in) normalised features
        wf: wp.array2d(dtype=wp.float32),  # (KIN + n_res W, W) forward weights, transposed
        wb: wp.array2d(dtype=wp.float32),  # (max(n_res, 1) W, W) backward weights, top layer first
        w0: wp.array2d(dtype=wp.float32),  # (W, NP) input-layer weights, zero-padded columns
        bias: wp.array2d(dtype=wp.float32),  # (depth, W)
        w_out: wp.array2d(dtype=wp.float32),  # (1, W)
        b_out: float,
        n_res: int,
        n_kin: int,
        n_k: int,
        n_wf: int,
        n_wb: int,
        r_pad: int,
        save: wp.array2d(dtype=wp.float32),  # (depth r_pad, W) act'(z_l) of every layer (scratch)
        # outputs
        y: wp.array(dtype=wp.float32),  # (R,)
        dx: wp.array2d(dtype=wp.float32),  # (R, n_in)
    ):
        blk = wp.tid()
        r0 = blk * M

        wbuf = wp.tile_zeros(shape=(TK, W), dtype=wp.float32, storage="shared")
        z = wp.tile_zeros(shape=(M, W), dtype=wp.float32, storage="shared")
        # h starts as x, zero-padded to W columns (and rows past the batch)
        h = wp.tile_load(x, shape=(M, W), offset=(r0, 0), storage="shared")

        # ---------------- forward: z_l = h W_l^T + b_l, streamed in (TK, W) chunks of wf
        gc = int(0)
        if wp.static(PREFETCH):
            nxt = wp.tile_load(wf, shape=(TK, W), offset=(0, 0), bounds_check=False)
        for layer in range(n_res + 1):
            brow = wp.tile_load(bias, shape=(1, W), offset=(layer, 0), storage="shared", bounds_check=False)
            wp.tile_assign(z, wp.tile_broadcast(brow, shape=(M, W)))
            nk = wp.where(layer == 0, n_kin, n_k)
            for c in range(nk):
                if wp.static(PREFETCH):  # the next chunk's global loads overlap this chunk's product
                    wp.tile_assign(wbuf, nxt)
                    nxt = wp.tile_load(wf, shape=(TK, W), offset=(wp.min(gc + 1, n_wf - 1) * TK, 0), bounds_check=False)
                else:
                    wp.tile_assign(wbuf, wp.tile_load(wf, shape=(TK, W), offset=(gc * TK, 0), bounds_check=False))
                if wp.static(TF32):
                    wp.tile_matmul(wp.tile_view(h, offset=(0, c * TK), shape=(M, TK)), wbuf, z, precision="tf32")
                else:
                    wp.tile_matmul(wp.tile_view(h, offset=(0, c * TK), shape=(M, TK)), wbuf, z)
                gc += 1
            if wp.static(GRAD):
                wp.tile_store(save, wp.tile_map(wp.static(act_d), z), offset=(layer * r_pad + r0, 0),
                              bounds_check=False)
            if layer == 0:
                wp.tile_assign(h, wp.tile_map(wp.static(act_f), z))
            else:
                wp.tile_assign(h, wp.tile_map(wp.add, h, wp.tile_map(wp.static(act_f), z)))

        # ---------------- output: y = h . w_out + b_out
        wrow = wp.tile_load(w_out, shape=(1, W), offset=(0, 0), storage="shared", bounds_check=False)
        wob = wp.tile_broadcast(wrow, shape=(M, W))
        wp.tile_assign(z, wp.tile_map(wp.mul, h, wob))  # z is free now; tile_sum wants a shared input
        yt = wp.tile_sum(z, axis=1)
        wp.tile_store(y, wp.tile_map(wp.add, yt, b_out), offset=(r0,))

        if wp.static(GRAD):  # the value-only build ends here
            # ---------------- backward: g = w_out; g += (g * act'(z_l)) W_l, top layer first (g in h, u in z)
            wp.tile_assign(h, wob)
            gb = int(0)
            if wp.static(PREFETCH):
                nxt = wp.tile_load(wb, shape=(TK, W), offset=(0, 0), bounds_check=False)
            for i in range(n_res):
                d = wp.tile_load(save, shape=(M, W), offset=((n_res - i) * r_pad + r0, 0), bounds_check=False)
                wp.tile_assign(z, wp.tile_map(wp.mul, h, d))
                for c in range(n_k):
                    if wp.static(PREFETCH):
                        wp.tile_assign(wbuf, nxt)
                        nxt = wp.tile_load(wb, shape=(TK, W), offset=(wp.min(gb + 1, n_wb - 1) * TK, 0),
                                           bounds_check=False)
                    else:
                        wp.tile_assign(wbuf, wp.tile_load(wb, shape=(TK, W), offset=(gb * TK, 0), bounds_check=False))
                    if wp.static(TF32):
                        wp.tile_matmul(wp.tile_view(z, offset=(0, c * TK), shape=(M, TK)), wbuf, h, precision="tf32")
                    else:
                        wp.tile_matmul(wp.tile_view(z, offset=(0, c * TK), shape=(M, TK)), wbuf, h)
                    gb += 1

            # ---------------- input layer: dy/dx = (g * act'(z_0)) W_0, accumulated in an (M, NP) view of h
            d0 = wp.tile_load(save, shape=(M, W), offset=(r0, 0), bounds_check=False)
            wp.tile_assign(z, wp.tile_map(wp.mul, h, d0))
            acc = wp.tile_view(h, offset=(0, 0), shape=(M, NP))
            wp.tile_assign(acc, wp.tile_zeros(shape=(M, NP), dtype=wp.float32))
            wv = wp.tile_view(wbuf, offset=(0, 0), shape=(TK, NP))
            for c in range(n_k):
                wp.tile_assign(wv, wp.tile_load(w0, shape=(TK, NP), offset=(c * TK, 0), bounds_check=False))
                if wp.static(TF32):
                    wp.tile_matmul(wp.tile_view(z, offset=(0, c * TK), shape=(M, TK)), wv, acc, precision="tf32")
                else:
                    wp.tile_matmul(wp.tile_view(z, offset=(0, c * TK), shape=(M, TK)), wv, acc)
            wp.tile_store(dx, acc, offset=(r0, 0))

    _KERNELS[key] = mlp_tile
    return mlp_tile


# ---------------------------------------------------------------------------
# host side
# ---------------------------------------------------------------------------


class TileMLP:
    """A :class:`~warp_etaik.TimeModel`'s dense layers as the fused tile kernel on a Warp device.

    ``tm(x, y, dx)`` writes the network output ``y`` (B,) and ``dy/dx`` (B, n_in) of the normalised features
    ``x`` (B, n_in) (all float32 Warp arrays on ``device``), the same quantities as
    ``model.network_with_input_grad(x)``. One kernel launch, no host synchronisation, no allocation once the
    scratch buffer for that batch size exists (:meth:`reserve`), so it can be captured in a CUDA graph.

    Args:
        model: The time model (torch, any device); its weights are copied now (call :meth:`update` after
            changing them).
        device: Warp device (default: Warp's default device).
        rows: Batch rows per block (tile M).
        chunk: Weight-streaming K-chunk (tile K); must divide the width.
        block_dim: Threads per block.
        precision: ``"tf32"``, ``"fp32"`` or ``"auto"`` (``"tf32"`` on CUDA; the CPU computes in float32).
        prefetch, min_blocks: See :func:`mlp_tile_kernel`.
    """

    def __init__(self, model, device=None, *, rows: int = 32, chunk: int = 32, block_dim: int = 256,
                 precision: str = "auto", prefetch: bool = False, min_blocks: int = 0):
        self.device = wp.get_device(device)
        if precision == "auto":
            precision = "tf32" if self.device.is_cuda else "fp32"
        self.model = model
        self.rows, self.chunk, self.block_dim, self.precision = int(rows), int(chunk), int(block_dim), precision
        self.prefetch, self.min_blocks = bool(prefetch), int(min_blocks)
        self.n_in, self.width, self.depth = 6 * model.dof, int(model.width), int(model.depth)
        self.kin, self.np = padded_sizes(self.n_in, self.chunk)
        self.kernel = self._build(grad=True)
        self._kernel_value = None  # the forward-only build, made on first use
        self._save: dict = {}
        self._no_save = wp.empty((1, self.width), dtype=wp.float32, device=self.device)
        self.update()

    def _build(self, grad: bool):
        return mlp_tile_kernel(self.n_in, self.width, self.model.activation, rows=self.rows, chunk=self.chunk,
                               precision=self.precision, prefetch=self.prefetch, block_dim=self.block_dim,
                               min_blocks=self.min_blocks, grad=grad)

    @property
    def shared_bytes(self) -> int:
        return shared_bytes(self.rows, self.width, self.chunk)

    def update(self) -> None:
        """(Re)copy the model's weights into the kernel's float32 layouts."""
        import numpy as np
        import torch

        m, n_in, W, kin, npad = self.model, self.n_in, self.width, self.kin, self.np
        with torch.no_grad():
            f = lambda t: t.detach().to("cpu", torch.float64).numpy()  # noqa: E731
            lin0 = m.inp[0]
            hidden = [layer.linear for layer in m.hidden]
            wf = np.zeros((kin + len(hidden) * W, W))
            wf[:n_in] = f(lin0.weight).T
            for i, lin in enumerate(hidden):
                wf[kin + i * W: kin + (i + 1) * W] = f(lin.weight).T
            wb = np.zeros((max(len(hidden), 1) * W, W))
            for i, lin in enumerate(reversed(hidden)):
                wb[i * W: (i + 1) * W] = f(lin.weight)
            w0 = np.zeros((W, npad))
            w0[:, :n_in] = f(lin0.weight)
            bias = np.stack([f(lin0.bias)] + [f(lin.bias) for lin in hidden])
            w_out = f(m.out.weight).reshape(1, W)
            self.b_out = float(m.out.bias.reshape(()))
        arr = lambda a: wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.float32, device=self.device)  # noqa: E731
        self.wf, self.wb, self.w0, self.bias, self.w_out = arr(wf), arr(wb), arr(w0), arr(bias), arr(w_out)
        self.n_wf, self.n_wb = wf.shape[0] // self.chunk, wb.shape[0] // self.chunk

    def reserve(self, batch: int):
        """The scratch buffer for ``batch`` rows (allocated on first use; do it before a graph capture)."""
        buf = self._save.get(batch)
        if buf is None:
            r_pad = _round_up(max(batch, 1), self.rows)
            buf = (r_pad, wp.empty((self.depth * r_pad, self.width), dtype=wp.float32, device=self.device))
            self._save[batch] = buf
        return buf

    def __call__(self, x, y, dx, *, with_grad: bool = True) -> None:
        """Write ``y`` (B,) and, with ``with_grad``, ``dx`` (B, n_in) for ``x`` (B, n_in) (float32 Warp arrays on
        the device). Without it ``dx`` is left untouched and the forward-only kernel runs (no scratch buffer)."""
        batch = x.shape[0]
        if x.shape[1] != self.n_in or y.shape[0] != batch or tuple(dx.shape) != (batch, self.n_in):
            raise ValueError(f"need x ({batch}, {self.n_in}), y ({batch},), dx ({batch}, {self.n_in}); got "
                             f"{tuple(x.shape)}, {tuple(y.shape)}, {tuple(dx.shape)}")
        if batch == 0:
            return
        if with_grad:
            kernel, (r_pad, save) = self.kernel, self.reserve(batch)
        else:
            if self._kernel_value is None:
                self._kernel_value = self._build(grad=False)
            kernel, r_pad, save = self._kernel_value, _round_up(batch, self.rows), self._no_save
        wp.launch_tiled(kernel, dim=(r_pad // self.rows,),
                        inputs=[x, self.wf, self.wb, self.w0, self.bias, self.w_out, self.b_out, self.depth - 1,
                                self.kin // self.chunk, self.width // self.chunk, self.n_wf, self.n_wb, r_pad, save],
                        outputs=[y, dx], block_dim=self.block_dim, device=self.device)

    def evaluate(self, x):
        """Convenience: allocate and return ``(y, dx)`` for ``x`` (B, n_in) (not for graph capture)."""
        y = wp.empty(x.shape[0], dtype=wp.float32, device=self.device)
        dx = wp.empty((x.shape[0], self.n_in), dtype=wp.float32, device=self.device)
        self(x, y, dx)
        return y, dx
