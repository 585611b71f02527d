"""The learned time model as a time term of the IK objective (:class:`TimeTermMLP`): the network's value and gradient
for every row of a solve, through torch on Warp's stream (zero-copy) or Warp's own dense kernels.
"""

from __future__ import annotations

import contextlib

import torch

from ...kernels import time_mlp as ktime_mlp
from ...kernels.mlp_tile import TileMLP
from ...kernels.time import launch_cost_term
from ...kernels.time_mlp import mlp_features_kernel, mlp_output_kernel
from ..core import threads as _threads
from .time_model import TimeModel, cpu_threads_for
from .time_terms import TimeTerm

__all__ = ["TimeTermMLP"]


_ACT_CODES = {"silu": 0, "softplus": 1, "tanh": 2, "gelu": 3, "mish": 4}


class TimeTermMLP(TimeTerm):
    """A :class:`TimeModel` as the solver's time term (``objective="mlp"``), in seconds.

    A Warp kernel writes the network's normalised input features for every row (row ``r``
    belongs to problem ``r // rows_per_problem``). The dense layers then run in one of two ways,
    on the solver's device and stream, with no copies and no host synchronisation:

    - ``"torch"``: torch runs the model's own layers on a zero-copy view of the features
      (``wp.to_torch``) and, if asked, their input gradient by a hand-written backward pass
      (:meth:`TimeModel.network_with_input_grad`); a Warp
      kernel reads torch's outputs (``wp.from_torch``), applies the output scaling and the chain
      rule back to ``q``. On CUDA the torch work runs on Warp's current stream; on the CPU each call
      takes its torch thread count from :func:`cpu_threads_for` (small batches: one thread; the
      count is restored after the call).
    - ``"warp"``: Warp kernels (``kernels/time_mlp.py``), one per layer forward and one per layer
      backward, on float32 copies of the weights taken by :meth:`prepare`. A call is then a dozen
      Warp launches instead of about 35 torch kernels, and a solve with this backend is a pure
      Warp CUDA graph (early exit works in it), but its float32 SIMT products are slower than
      torch's cuBLAS ones at every batch size measured (0.26 against 0.10 ms a
      call at 20 rows on an H100, 22 against 4.4 ms at 200,000 rows).
    - ``"tile"``: one fused Warp tile kernel (``kernels/mlp_tile.py``, :class:`~warp_etaik.kernels.mlp_tile.TileMLP`)
      for the whole forward and backward pass of a block of rows, its products on tensor cores
      (``wp.tile_matmul``; TF32 on CUDA, float32 on the CPU), the weights streamed from L2 in chunks. A solve
      with it is a pure Warp CUDA graph too.

    A residual model's closed-form base is added by the closed-form kernel with every backend.

    Args:
        model: The time model (it is moved to the solver's device in :meth:`prepare`).
        backend: ``"torch"`` (default), ``"warp"`` or ``"tile"``.
        precision: Matrix products of the torch backend: ``"fp32"``, ``"tf32"`` (CUDA tensor cores,
            10-bit mantissa inputs, float32 accumulation), ``"bf16"`` (``torch.autocast``, 8-bit
            mantissa) or ``"auto"`` (default): ``"tf32"`` on CUDA, ``"fp32"`` on the CPU. The Warp
            backend always computes in float32; the tile backend takes ``"fp32"`` or ``"tf32"`` (``"auto"``:
            ``"tf32"`` on CUDA), and float32 on the CPU.

    Note:
        ``"warp"`` uses the weights as they were when :meth:`prepare` ran (the solver calls it once, at
        construction); call it again after changing the model.
    """

    name = "mlp"
    unit = "s"
    expensive = True

    def __init__(self, model: TimeModel, *, backend: str = "torch", precision: str = "auto"):
        if not isinstance(model, TimeModel):
            raise TypeError(f"TimeTermMLP needs a TimeModel, got {type(model).__name__}")
        if backend not in ("torch", "warp", "tile"):
            raise ValueError(f"backend must be 'torch', 'warp' or 'tile', got {backend!r}")
        if precision not in ("auto", "fp32", "tf32", "bf16"):
            raise ValueError(f"precision must be 'auto', 'fp32', 'tf32' or 'bf16', got {precision!r}")
        if backend == "tile" and precision == "bf16":
            raise ValueError("the tile backend computes in 'fp32' or 'tf32', not 'bf16'")
        self.model = model
        self.backend = backend
        self.precision = precision
        self._device = None
        self._scratch: dict = {}

    def precision_for(self, rows: int) -> str:
        """The matrix-product precision (``"fp32"``, ``"tf32"``, ``"bf16"``) of a call with ``rows`` rows."""
        cuda = self._device is not None and self._device.is_cuda
        if self.backend == "warp" or (self.backend == "tile" and not cuda):
            return "fp32"
        if self.precision != "auto":
            return self.precision
        return "tf32" if cuda else "fp32"

    @property
    def uses_torch(self) -> bool:
        """Whether a call launches torch work (the solver then captures its graph with torch)."""
        return self.backend == "torch"

    def prepare(self, system, device) -> None:
        """Check that the model fits ``system``, move it to the Warp ``device``, copy the weights for Warp.

        Raises:
            ValueError: if the model was trained for another system.
        """
        import warp as wp

        m = self.model
        m.check_system(system)
        self._device = wp.get_device(device)
        m.to(wp.device_to_torch(self._device)).eval()
        f32 = dict(dtype=wp.float32, device=self._device)
        arr = lambda t: wp.array(t.detach().float().cpu().numpy(), **f32)  # noqa: E731
        with torch.no_grad():
            lo, span = m._in_scale()
            self._lo = arr(lo)
            self._inv_span = arr(1.0 / span)
            self._t_lo = float(m.t_lo)
            self._t_span = float(torch.clamp(m.t_hi - m.t_lo, min=1e-9))
            self._vmax = arr(m.vmax)
            self._amax = arr(m.amax)
            if self.backend == "warp":  # float32 copies of the weights for the Warp layers
                linears = [m.inp[0]] + [layer.linear for layer in m.hidden]
                self._w = [arr(lin.weight) for lin in linears]  # (out, in): read by the backward pass
                self._wt = [arr(lin.weight.t().contiguous()) for lin in linears]  # (in, out): forward pass
                self._b = [arr(lin.bias) for lin in linears]
                self._w_out = arr(m.out.weight.reshape(-1))
                self._b_out = float(m.out.bias.reshape(()))
        if self.backend == "tile":
            self._tile = TileMLP(m, self._device, precision="fp32" if self.precision == "fp32" else "auto")
        self._act = _ACT_CODES[m.activation]
        self._scratch.clear()

    def _buffers(self, rows: int):
        import warp as wp

        buf = self._scratch.get(rows)
        if buf is None:
            dof, width, depth = self.model.dof, self.model.width, self.model.depth
            z = lambda *shape: wp.zeros(shape, dtype=wp.float32, device=self._device)  # noqa: E731
            buf = dict(x=z(rows, 6 * dof), sink=z(rows, dof))
            if self.backend == "tile":  # the network's output and input gradient (the kernel's scratch for the
                buf.update(y=z(rows), gx=z(rows, 6 * dof))  # gradient comes with the first such call)
            if self.backend == "warp":  # pre-activations of every layer, two ping-pong pairs for h and (g, u)
                buf.update(z=[z(rows, width) for _ in range(depth)], h=[z(rows, width), z(rows, width)],
                           g=[z(rows, width), z(rows, width)], u=[z(rows, width), z(rows, width)])
            self._scratch[rows] = buf
        return buf

    def __call__(self, q, q_start, rows_per_problem, with_grad, value, grad) -> None:
        """Write the predicted time (R,) [s] and, if ``with_grad``, ``d time / d q`` (R, dof) [s/rad]."""
        import warp as wp


        if self._device is None:
            raise RuntimeError("TimeTermMLP.prepare(system, device) must be called first")
        rows, dof = q.shape
        s = int(rows_per_problem)
        buf = self._buffers(rows)
        wp.launch(mlp_features_kernel, dim=(rows, dof), inputs=[q, q_start, s, self._lo, self._inv_span],
                  outputs=[buf["x"]], device=self._device)
        if self.backend == "warp":
            self._dense_warp(q, buf, bool(with_grad), value, grad)
        elif self.backend == "tile":
            self._tile(buf["x"], buf["y"], buf["gx"], with_grad=bool(with_grad))
            wp.launch(mlp_output_kernel, dim=(rows, dof),
                      inputs=[q, buf["y"], buf["gx"], self._inv_span, self._t_lo, self._t_span, int(with_grad)],
                      outputs=[value, grad], device=self._device)
        else:
            self._dense_torch(q, buf, bool(with_grad), value, grad)
        if self.model.base == "closed_form":
            launch_cost_term(q, q_start, self._vmax, self._amax, value, grad if with_grad else buf["sink"],
                             term="time", seeds_per_problem=s, accumulate=True, device=self._device)

    def _dense_torch(self, q, buf, with_grad: bool, value, grad) -> None:
        import warp as wp


        rows, dof = q.shape
        x = buf["x"]
        dtype = self.model.in_lo.dtype
        threads = None if self._device.is_cuda else cpu_threads_for(rows)
        with (_torch_on_warp_stream(self._device), _matmul_precision(self.precision_for(rows), self._device),
              _threads.torch_threads(threads)):
            xt = wp.to_torch(x).detach()
            if with_grad:
                y, gx = self.model.network_with_input_grad(xt.to(dtype))
                gx = wp.from_torch(gx.float().contiguous())
            else:
                with torch.no_grad():
                    y = self.model.network(xt.to(dtype))
                gx = x  # not read
            y = wp.from_torch(y.detach().float().contiguous())
        wp.launch(mlp_output_kernel, dim=(rows, dof),
                  inputs=[q, y, gx, self._inv_span, self._t_lo, self._t_span, int(with_grad)],
                  outputs=[value, grad], device=self._device)

    def _dense_warp(self, q, buf, with_grad: bool, value, grad) -> None:
        import warp as wp


        rows, dof = q.shape
        width, depth, act, dev = self.model.width, self.model.depth, self._act, self._device
        blocks = (rows + 3) // 4  # ktime_mlp.ROWS rows per thread
        z, h = buf["z"], buf["h"]
        inp = buf["x"]
        for layer in range(depth):
            out = h[layer % 2]
            wp.launch(ktime_mlp.dense_forward_kernel, dim=(blocks, width),
                      inputs=[inp, self._wt[layer], self._b[layer], act, int(layer > 0)], outputs=[z[layer], out],
                      device=dev)
            inp = out
        g, u = buf["g"], buf["u"]
        wp.launch(ktime_mlp.dense_head_kernel, dim=(rows, width),
                  inputs=[inp, self._w_out, self._b_out, z[depth - 1], self._t_lo, self._t_span, act, int(with_grad)],
                  outputs=[value, u[0]], device=dev)
        if not with_grad:
            return
        cur = 0
        for layer in range(depth - 1, 0, -1):  # residual layers, top down
            nxt = 1 - cur
            wp.launch(ktime_mlp.dense_backward_kernel, dim=(blocks, width),
                      inputs=[u[cur], g[cur], self._w[layer], self._w_out, z[layer - 1], act, int(layer == depth - 1)],
                      outputs=[g[nxt], u[nxt]], device=dev)
            cur = nxt
        wp.launch(ktime_mlp.dense_input_grad_kernel, dim=(rows, dof),
                  inputs=[q, u[cur], self._w[0], self._inv_span, self._t_span], outputs=[grad], device=dev)


@contextlib.contextmanager
def _matmul_precision(precision: str, device):
    """torch's matrix products inside: ``"fp32"`` as they are, ``"tf32"`` allowed (restored after), ``"bf16"``
    autocast. On CUDA this also holds inside a graph capture, where cuBLAS picks its kernels."""
    if precision == "fp32":
        yield
        return
    if precision == "bf16":
        with torch.autocast(device_type="cuda" if device.is_cuda else "cpu", dtype=torch.bfloat16):
            yield
        return
    old = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = True
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32 = old


@contextlib.contextmanager
def _torch_on_warp_stream(device):
    """Run torch work on the Warp device's current stream (CUDA), or do nothing (CPU)."""
    import warp as wp

    if not device.is_cuda:
        yield
        return
    with torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device))):
        yield
