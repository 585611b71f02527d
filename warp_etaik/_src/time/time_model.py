"""Learned execution-time model (the paper's "execution time approximator") and its Warp bridge.

:class:`TimeModel` maps a start-goal pair ``(q0, q1)`` to the execution time [s] of the
motion between them. Input: the positional encoding ``[q0, cos q0, sin q0, q1, cos q1,
sin q1]`` (``6 * dof`` features), each feature scaled to [-1, 1] with the training set's
min/max; output: a time normalised to [-1, 1] with the training set's min/max, mapped
back to seconds. Body: a residual (skip-connected) MLP with a smooth activation, so that
the input gradient the optimiser uses is smooth too.

:class:`TimeTermMLP` plugs a model into :class:`~warp_etaik.Solver` (``objective="mlp"``):
it reads the solver's Warp arrays as torch tensors (zero-copy), runs the model, and
writes the value and ``d value / d q`` back in place, with no host round trip.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import nn

from ..core import threads as _threads
from .signature import signature_differences, system_signature

__all__ = [
    "CHECKPOINT_FORMAT",
    "TimeModel",
    "encode",
    "smooth_closed_form_time",
]

CHECKPOINT_FORMAT = "warp_etaik.time_model"
_CHECKPOINT_VERSION = 1
_ACTIVATIONS = {"silu": nn.SiLU, "softplus": nn.Softplus, "tanh": nn.Tanh, "gelu": nn.GELU, "mish": nn.Mish}
# gradient of the pre-activation from the upstream gradient and the pre-activation, as nn's modules compute it
_ACT_BACKWARD = {
    "silu": torch.ops.aten.silu_backward,
    "softplus": lambda g, z: torch.ops.aten.softplus_backward(g, z, 1.0, 20.0),  # nn.Softplus: beta 1, threshold 20
    "tanh": lambda g, z: torch.ops.aten.tanh_backward(g, torch.tanh(z)),
    "gelu": torch.ops.aten.gelu_backward,
    "mish": torch.ops.aten.mish_backward,
}


# ---------------------------------------------------------------------------
# model
# ---------------------------------------------------------------------------


def smooth_closed_form_time(q0: torch.Tensor, q1: torch.Tensor, vmax: torch.Tensor, amax: torch.Tensor, *,
                            temperature: float = 0.005, eps: float = 1.0e-4) -> torch.Tensor:
    """Smoothed exact straight-line time (B,) [s], the torch twin of ``kernels.time.smooth_time``.

    ``d_k = sqrt((q1_k - q0_k)^2 + eps^2)``, ``x_k = d_k / v_k``, ``y_k = sqrt(d_k / a_k)``;
    ``U = smax(x, y)``, ``S = smax(y)`` with ``smax(z) = temperature * logsumexp(z / temperature)``;
    ``T = U + S^2 / U`` (the synchronised trapezoid ``u + tau_a / u`` at smoothed arguments).

    Args:
        q0, q1: (B, dof) [rad]. vmax, amax: (dof,) [rad/s], [rad/s^2].
    """
    d = torch.sqrt((q1 - q0) ** 2 + eps * eps)
    x = d / vmax
    y = torch.sqrt(d / amax)
    big_u = temperature * torch.logsumexp(torch.cat([x, y], dim=-1) / temperature, dim=-1)
    big_s = temperature * torch.logsumexp(y / temperature, dim=-1)
    return big_u + big_s * big_s / big_u


def encode(q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
    """Positional encoding ``[q0, cos q0, sin q0, q1, cos q1, sin q1]``: (B, dof) x2 -> (B, 6 dof)."""
    return torch.cat([q0, torch.cos(q0), torch.sin(q0), q1, torch.cos(q1), torch.sin(q1)], dim=-1)


class _ResidualLayer(nn.Module):
    def __init__(self, width: int, activation: str):
        super().__init__()
        self.linear = nn.Linear(width, width)
        self.act = _ACTIVATIONS[activation]()

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.act(self.linear(h))


class TimeModel(nn.Module):
    """Skip-connected MLP ``(q0, q1) -> execution time [s]`` with built-in normalisation.

    Args:
        dof: Joints of the system.
        width: Hidden width (the paper: 256).
        depth: Hidden layers (the paper: 5): one input layer ``6 dof -> width``, then
            ``depth - 1`` residual layers ``h + act(W h + b)``; a linear output layer follows.
        activation: ``"silu"`` (default), ``"softplus"``, ``"tanh"``, ``"gelu"`` or ``"mish"``;
            smooth, so the input gradient is smooth.
        signature: :func:`system_signature` of the system the model is for (checked on load and
            when plugged into a solver).
        base: ``"none"`` (the network predicts the time, as in the paper) or
            ``"closed_form"``: the network predicts the residual over the smoothed exact
            straight-line time (:func:`smooth_closed_form_time`, computed from the velocity and
            acceleration limits in ``signature``), so straight-line behaviour is exact by
            construction and the network only learns what the formula misses (detours around
            obstacles, TOPPRA's discretisation).

    Attributes:
        metrics: Validation metrics (set by the trainer, stored in the checkpoint).
        training_info: Training metadata (data set, label method, hyper-parameters, ...).
    """

    def __init__(self, dof: int, *, width: int = 256, depth: int = 5, activation: str = "silu",
                 signature: dict | None = None, base: str = "none"):
        super().__init__()
        if int(dof) != dof or dof < 1:
            raise ValueError(f"dof must be a positive integer, got {dof}")
        if int(width) != width or width < 1 or int(depth) != depth or depth < 1:
            raise ValueError(f"width and depth must be positive integers, got {width} and {depth}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        if base not in ("none", "closed_form"):
            raise ValueError(f"base must be 'none' or 'closed_form', got {base!r}")
        if base == "closed_form" and not (signature and signature.get("velocity") and signature.get("acceleration")):
            raise ValueError("base='closed_form' needs a signature with velocity and acceleration limits "
                             "(use TimeModel.for_system)")
        self.dof, self.width, self.depth, self.activation = int(dof), int(width), int(depth), activation
        self.base = base
        self.signature = dict(signature) if signature else None
        self.metrics: dict = {}
        self.training_info: dict = {}
        n_in = 6 * self.dof
        self.inp = nn.Sequential(nn.Linear(n_in, self.width), _ACTIVATIONS[activation]())
        self.hidden = nn.Sequential(*[_ResidualLayer(self.width, activation) for _ in range(self.depth - 1)])
        self.out = nn.Linear(self.width, 1)
        self.register_buffer("in_lo", -torch.ones(n_in))
        self.register_buffer("in_hi", torch.ones(n_in))
        self.register_buffer("t_lo", torch.zeros(()))
        self.register_buffer("t_hi", torch.ones(()))
        lim = signature if base == "closed_form" else None
        self.register_buffer("vmax", torch.tensor(lim["velocity"] if lim else [1.0] * self.dof, dtype=torch.float32))
        self.register_buffer("amax", torch.tensor(lim["acceleration"] if lim else [1.0] * self.dof,
                                                  dtype=torch.float32))

    @classmethod
    def for_system(cls, system, **arch) -> TimeModel:
        """A fresh model for ``system`` (signature filled in); ``arch`` goes to the constructor."""
        return cls(system.dof, signature=system_signature(system), **arch)

    # ------------------------------------------------------------------ normalisation
    def fit_normalization(self, q0, q1, t) -> TimeModel:
        """Set the input and output scaling from training data.

        Args:
            q0, q1: (N, dof) starts and goals [rad] (numpy or torch).
            t: (N,) times [s].

        Returns:
            ``self``.
        """
        a, b = _as_tensor(q0, self.in_lo), _as_tensor(q1, self.in_lo)
        tt = _as_tensor(t, self.in_lo).reshape(-1)
        if a.ndim != 2 or a.shape[1] != self.dof or a.shape != b.shape or tt.shape[0] != a.shape[0]:
            raise ValueError(f"need q0, q1 (N, {self.dof}) and t (N,), got {tuple(a.shape)}, {tuple(b.shape)}, "
                             f"{tuple(tt.shape)}")
        if a.shape[0] < 2:
            raise ValueError("need at least 2 pairs to fit the normalisation")
        with torch.no_grad():
            x = encode(a, b)
            self.in_lo.copy_(x.min(0).values)
            self.in_hi.copy_(x.max(0).values)
            r = tt - self.base_time(a, b)
            self.t_lo.copy_(r.min())
            self.t_hi.copy_(r.max())
        return self

    def base_time(self, q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
        """The model's fixed part (B,) [s]: the smoothed closed form for ``base="closed_form"``, else 0."""
        if self.base == "none":
            return torch.zeros(q0.shape[:-1], dtype=q0.dtype, device=q0.device)
        return smooth_closed_form_time(q0, q1, self.vmax.to(q0.dtype), self.amax.to(q0.dtype))

    def normalized_target(self, q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Training target of :meth:`forward_normalized` for labels ``t (B,)`` [s]."""
        return self.normalize_time(t - self.base_time(q0, q1))

    def _in_scale(self) -> tuple[torch.Tensor, torch.Tensor]:
        span = self.in_hi - self.in_lo
        span = torch.where(span > 1e-6, span, torch.ones_like(span))  # constant features map to about -1
        return self.in_lo, span

    def normalize_time(self, t: torch.Tensor) -> torch.Tensor:
        """Seconds -> the network's [-1, 1] output scale."""
        span = torch.clamp(self.t_hi - self.t_lo, min=1e-9)
        return 2.0 * (t - self.t_lo) / span - 1.0

    def denormalize_time(self, y: torch.Tensor) -> torch.Tensor:
        """The network's [-1, 1] output scale -> seconds."""
        span = torch.clamp(self.t_hi - self.t_lo, min=1e-9)
        return self.t_lo + 0.5 * (y + 1.0) * span

    # ------------------------------------------------------------------ forward
    def forward_normalized(self, q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
        """Normalised time (B,) of the pairs ``q0 (B, dof) -> q1 (B, dof)`` [rad] (training target scale)."""
        lo, span = self._in_scale()
        return self.network(2.0 * (encode(q0, q1) - lo) / span - 1.0)

    def network(self, x: torch.Tensor) -> torch.Tensor:
        """The dense layers alone: normalised features ``x (B, 6 dof)`` -> normalised output (B,)."""
        return self.out(self.hidden(self.inp(x))).squeeze(-1)

    @torch.no_grad()
    def network_with_input_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`network` ``(B,)`` and its gradient w.r.t. ``x`` ``(B, 6 dof)``, by a hand-written backward pass.

        The same value and gradient as ``torch.autograd.grad(network(x).sum(), x)``, in fewer kernels (no weight
        gradients, no autograd graph; not differentiable itself): per residual layer one activation backward and one
        ``addmm`` that also adds the skip path. Runs under ``torch.autocast`` too: the products, and then both
        outputs, take its dtype (autograd would return the gradient in ``x``'s dtype)."""
        act_grad = _ACT_BACKWARD[self.activation]
        lin, act = self.inp
        z = torch.addmm(lin.bias, x, lin.weight.t())
        zs, h = [z], act(z)
        for layer in self.hidden:
            z = torch.addmm(layer.linear.bias, h, layer.linear.weight.t())
            zs.append(z)
            h = h + layer.act(z)
        y = torch.addmm(self.out.bias, h, self.out.weight.t()).squeeze(-1)
        g = self.out.weight.expand(x.shape[0], self.width)
        for layer, z in zip(reversed(self.hidden), reversed(zs[1:]), strict=True):
            g = g.to(z.dtype)
            g = torch.addmm(g, act_grad(g, z), layer.linear.weight)  # skip path + through the layer
        gz = act_grad(g.to(zs[0].dtype), zs[0])
        return y, gz @ lin.weight

    def forward(self, q0: torch.Tensor, q1: torch.Tensor) -> torch.Tensor:
        """Execution time (B,) [s] of ``q0 (B, dof) -> q1 (B, dof)`` [rad]; differentiable in both."""
        t = self.denormalize_time(self.forward_normalized(q0, q1))
        return t if self.base == "none" else t + self.base_time(q0, q1)

    @torch.no_grad()
    def predict(self, q0, q1, *, batch_size: int = 65536) -> np.ndarray:
        """Predicted execution times [s] for numpy (or torch) inputs.

        Args:
            q0: (B, dof) or (dof,) starts [rad]; a single row broadcasts.
            q1: (B, dof) or (dof,) goals [rad]; a single row broadcasts.
            batch_size: Rows per forward pass (on the CPU each pass takes its torch thread count from
                :func:`cpu_threads_for`).

        Returns:
            (B,) float64 seconds.
        """
        a, b = _pairs(q0, q1, self.dof, self.in_lo)
        out = []
        for i in range(0, a.shape[0], batch_size):
            x0, x1 = a[i:i + batch_size], b[i:i + batch_size]
            with _threads.torch_threads(cpu_threads_for(x0.shape[0]) if x0.device.type == "cpu" else None):
                out.append(self(x0, x1))
        if not out:
            return np.zeros(0)
        return torch.cat(out).double().cpu().numpy()

    # ------------------------------------------------------------------ system check
    @property
    def collision_aware(self) -> bool:
        """Whether the training labels depend on the collision model (default True when unknown)."""
        return bool(self.training_info.get("labels", {}).get("collision_aware", True))

    def check_system(self, system) -> None:
        """Raise ``ValueError`` if this model was trained for another system.

        Compared: DoF, both robots (kinematics, base, TCP, limits), velocity/acceleration/jerk
        limits, and, for collision-aware labels, the collision model.
        """
        if self.signature is None:
            if int(system.dof) != self.dof:
                raise ValueError(f"time model has {self.dof} DoF, system {system.name!r} has {system.dof}")
            return
        cur = system_signature(system)
        diff = signature_differences(self.signature, cur, collision_aware=self.collision_aware)
        if diff:
            raise ValueError(f"checkpoint for system {self.signature.get('name')!r} ({self.signature.get('dof')} DoF)"
                             f" does not fit this system {cur['name']!r} ({cur['dof']} DoF): differs in "
                             + ", ".join(diff))

    # ------------------------------------------------------------------ checkpoint
    def checkpoint(self) -> dict:
        """Everything :meth:`load` needs, as a dict of tensors and plain Python values."""
        return {
            "format": CHECKPOINT_FORMAT,
            "version": _CHECKPOINT_VERSION,
            "arch": {"dof": self.dof, "width": self.width, "depth": self.depth, "activation": self.activation,
                     "base": self.base, "encoding": "q0,cos q0,sin q0,q1,cos q1,sin q1",
                     "normalization": "min-max to [-1, 1]"},
            "state_dict": {k: v.detach().cpu().float() for k, v in self.state_dict().items()},
            "signature": self.signature,
            "training": self.training_info,
            "metrics": self.metrics,
        }

    def save(self, path: str) -> None:
        """Write the checkpoint atomically (temporary file in the same folder, then rename)."""
        atomic_torch_save(self.checkpoint(), path)

    @classmethod
    def from_checkpoint(cls, ckpt: dict, *, system=None, device=None) -> TimeModel:
        """Rebuild a model from :meth:`checkpoint` output (see :meth:`load`)."""
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a warp_etaik time-model checkpoint")
        if int(ckpt.get("version", 0)) > _CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {ckpt['version']} is newer than this warp_etaik supports "
                             f"({_CHECKPOINT_VERSION})")
        arch, state = ckpt.get("arch"), ckpt.get("state_dict")
        if not isinstance(arch, dict) or not isinstance(state, dict):
            raise ValueError("damaged checkpoint: no 'arch' or 'state_dict' table")
        try:
            model = cls(arch["dof"], width=arch["width"], depth=arch["depth"], activation=arch["activation"],
                        signature=ckpt.get("signature"), base=arch.get("base", "none"))
        except (KeyError, TypeError) as e:
            raise ValueError(f"damaged checkpoint: architecture {arch!r} ({e})") from None
        state = dict(state)
        for k in ("vmax", "amax"):  # checkpoints from before the residual option
            state.setdefault(k, getattr(model, k).detach().cpu())
        try:
            model.load_state_dict(state)
        except RuntimeError as e:
            raise ValueError(f"damaged checkpoint: its weights do not fit its architecture ({e})") from None
        bad = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if bad:
            raise ValueError(f"damaged checkpoint: non-finite values in {bad}")
        model.training_info = dict(ckpt.get("training") or {})
        model.metrics = dict(ckpt.get("metrics") or {})
        if system is not None:
            model.check_system(system)
        model.eval()
        if device is None:
            return model
        from ..core.devices import torch_device

        return model.to(torch_device(device))

    @classmethod
    def load(cls, path: str, *, system=None, device=None) -> TimeModel:
        """Load a checkpoint written by :meth:`save`.

        Args:
            path: Checkpoint file, or the name of a bundled model (``"ur5_iiwa-toppra"``, ``"ur5_iiwa-trajopt"``,
                ``"dual_franka-toppra"``, ``"dual_franka-ruckig"``: ``assets/models/<name>.pt``).
            system: If given, the checkpoint must have been made for this system
                (see :meth:`check_system`).
            device: torch device to put the model on (default CPU).

        Raises:
            ValueError: not a time-model checkpoint, or made for another system.
            FileNotFoundError: no such file.
        """
        path = os.fspath(path)
        if not os.path.exists(path):
            bundled = bundled_model_path(path) if os.sep not in path else None
            if bundled is None:
                raise FileNotFoundError(f"no time-model checkpoint at {path} (nor a bundled model of that name: "
                                        f"{bundled_model_names()})")
            path = bundled
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - torch raises many kinds for a foreign file
            raise ValueError(f"{path}: cannot read it as a time-model checkpoint ({e})") from None
        try:
            return cls.from_checkpoint(ckpt, system=system, device=device)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    def extra_repr(self) -> str:
        name = self.signature.get("name") if self.signature else None
        return f"dof={self.dof}, width={self.width}, depth={self.depth}, activation={self.activation}, system={name}"


def bundled_model_names() -> list[str]:
    """Names of the pretrained time models shipped in ``assets/models/`` (``"<system>-<labels>"``)."""
    from ..model.robot import assets_dir

    return sorted(f[:-3] for f in os.listdir(os.path.join(assets_dir(), "models")) if f.endswith(".pt"))


def bundled_model_path(name: str) -> str | None:
    """The checkpoint file of the bundled model ``name`` (e.g. ``"ur5_iiwa-toppra"``), ``None`` if not shipped."""
    from ..model.robot import assets_dir

    path = os.path.join(assets_dir(), "models", f"{name}.pt")
    return path if os.path.isfile(path) else None


def atomic_torch_save(obj, path: str) -> None:
    """``torch.save(obj)`` to ``path`` atomically (:func:`warp_etaik.utils.atomic_write`)."""
    from ..core.files import atomic_write

    atomic_write(path, lambda f: torch.save(obj, f))


def cpu_threads_for(rows: int) -> int | None:
    """torch CPU threads for an MLP pass of ``rows`` rows: :func:`warp_etaik.utils.torch_threads_for` (one
    thread for small batches) while torch runs on its default count, else ``None`` (keep the count: a caller
    chose it, such as ``--threads``, ``torch.set_num_threads`` or an enclosing
    :func:`~warp_etaik.utils.torch_threads`)."""
    if torch.get_num_threads() != _threads._torch_default():
        return None
    return _threads.torch_threads_for(rows)


def _as_tensor(x, like: torch.Tensor) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=like.device, dtype=like.dtype)
    # a copy where numpy's strides are not torch's (reversed or other negative-stride views)
    return torch.as_tensor(np.ascontiguousarray(x, dtype=np.float64), dtype=like.dtype, device=like.device)


def _pairs(q0, q1, dof: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    a, b = _as_tensor(q0, like), _as_tensor(q1, like)
    for name, x in (("q0", a), ("q1", b)):
        if x.ndim not in (1, 2) or x.shape[-1] != dof:
            raise ValueError(f"{name} must have shape ({dof},) or (B, {dof}), got {tuple(x.shape)}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name} contains NaN or inf")
    a, b = a.reshape(-1, dof), b.reshape(-1, dof)
    if a.shape[0] != b.shape[0]:
        if a.shape[0] == 1:
            a = a.expand_as(b)
        elif b.shape[0] == 1:
            b = b.expand_as(a)
        else:
            raise ValueError(f"q0 and q1 have different batch sizes: {a.shape[0]} and {b.shape[0]}")
    return a, b
