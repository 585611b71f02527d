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

import contextlib
import os

import numpy as np
import torch
from torch import nn

from ...kernels import time_mlp as ktime_mlp
from ...kernels.mlp_tile import TileMLP
from ...kernels.time import launch_cost_term
from ...kernels.time_mlp import mlp_features_kernel, mlp_output_kernel
from ..core import threads as _threads
from .time_terms import TimeTerm

__all__ = [
    "CHECKPOINT_FORMAT",
    "TimeModel",
    "TimeTermMLP",
    "encode",
    "smooth_closed_form_time",
    "system_signature",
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
# system signature
# ---------------------------------------------------------------------------


def system_signature(system) -> dict:
    """What a time model depends on: ``system.fingerprint()`` plus the joint limits.

    Returns:
        A JSON-able dict: ``name``, ``dof``, ``hash`` (whole system incl. collision model),
        ``reference`` / ``tool`` (robot fingerprints: kinematics, position/velocity/acceleration
        limits, base and TCP), ``velocity``, ``acceleration``, ``jerk`` ((dof,) lists).
    """
    fp = dict(system.fingerprint())
    jerk = getattr(system, "jerk_limits", None)
    fp["velocity"] = np.asarray(system.velocity_limits, dtype=float).tolist()
    fp["acceleration"] = np.asarray(system.acceleration_limits, dtype=float).tolist()
    fp["jerk"] = None if jerk is None else np.asarray(jerk, dtype=float).tolist()
    return fp


def _robot_name(fp: dict | None) -> str:
    return "?" if not fp else f"{fp.get('name')} ({fp.get('dof')} DoF, hash {fp.get('hash')})"


def _same_vector(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-9, atol=0.0))


def signature_differences(saved: dict, current: dict, *, collision_aware: bool = True) -> list[str]:
    """Human-readable differences between two :func:`system_signature` dicts (empty if they fit).

    Args:
        saved: Signature stored with a model.
        current: Signature of the system it is used with.
        collision_aware: Also compare the collision model (the whole-system hash); set for
            labels that depend on obstacles and attachments (collision-free planners).
    """
    out = []
    if saved.get("dof") != current.get("dof"):
        out.append(f"DoF ({saved.get('dof')} vs {current.get('dof')})")
    for arm in ("reference", "tool"):
        a, b = saved.get(arm) or {}, current.get(arm) or {}
        if a.get("hash") != b.get("hash"):
            out.append(f"{arm} robot ({_robot_name(a)} vs {_robot_name(b)})")
    for lim in ("velocity", "acceleration", "jerk"):
        if lim in saved and not _same_vector(saved.get(lim), current.get(lim)):
            out.append(f"{lim} limits")
    if collision_aware and saved.get("hash") != current.get("hash") and not out:
        out.append(f"collision model (system hash {saved.get('hash')} vs {current.get('hash')})")
    return out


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
    """``torch.save(obj)`` to ``path`` atomically (:func:`warp_etaik.files.atomic_write`)."""
    from ..core.files import atomic_write

    atomic_write(path, lambda f: torch.save(obj, f))


def cpu_threads_for(rows: int) -> int | None:
    """torch CPU threads for an MLP pass of ``rows`` rows: :func:`warp_etaik.threads.torch_threads_for` (one
    thread for small batches) while torch runs on its default count, else ``None`` (keep the count: a caller
    chose it, such as ``--threads``, ``torch.set_num_threads`` or an enclosing
    :func:`~warp_etaik.threads.torch_threads`)."""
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


# ---------------------------------------------------------------------------
# Warp bridge
# ---------------------------------------------------------------------------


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
