"""Training, evaluation and hyper-parameter sweep of the execution-time model.

``warp-etaik train --data DIR --out model.pt`` fits a :class:`~warp_etaik.time.TimeModel`
to a data set written by ``warp-etaik dataset``: MSE on normalised targets, a seeded
validation split, Adam with a cosine (or reduce-on-plateau) learning-rate schedule, early
stopping, and the best model checkpointed atomically after every improvement. The
optimiser state and epoch go to ``model.pt.state`` after every epoch, so an interrupted
run continues with ``--resume``. ``--sweep N`` first runs an optuna TPE study of N short
trainings over width, depth and learning rate, then trains the best configuration.

Metrics on held-out pairs (see ``docs/time_model.md``), for the model and for two
baselines, the closed-form straight-line time and the velocity-normalised joint distance:
MAE [s], MAPE [%], Spearman rank correlation, and pairwise ranking accuracy; for data sets
whose labels record whether the straight line collides (``--labels trajopt``), also separately
for pairs whose straight line is free and pairs whose straight line collides.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..utils import torch_device

if TYPE_CHECKING:
    import torch

    from ..time import TimeModel

__all__ = [
    "TrainConfig",
    "run_sweep",
    "signature_from_meta",
    "train_model",
]


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one training run.

    Attributes:
        epochs: Maximum epochs.
        batch_size: Pairs per optimiser step.
        lr: Peak learning rate (Adam).
        width: Hidden width.
        depth: Hidden layers.
        activation: Smooth activation name (see :class:`~warp_etaik.time.TimeModel`).
        weight_decay: AdamW weight decay.
        val_fraction: Fraction of the pairs held out for validation.
        patience: Stop after this many epochs without a better validation loss.
        schedule: ``"cosine"`` (annealed to 1% of ``lr`` over ``epochs``) or ``"plateau"``
            (halve when the validation loss stalls for ``max(1, patience // 3)`` epochs).
        seed: Seed of the split, the initial weights and the batch order.
        base: ``"none"`` (the network predicts the time) or ``"closed_form"`` (it predicts the
            residual over the smoothed exact straight-line time; see
            :class:`~warp_etaik.time.TimeModel`).
    """

    epochs: int = 100
    batch_size: int = 1024
    lr: float = 2.64e-3
    width: int = 256
    depth: int = 5
    activation: str = "silu"
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    patience: int = 15
    schedule: str = "cosine"
    seed: int = 0
    base: str = "none"

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "width", "depth", "patience"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be positive, got {self.lr}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.base not in ("none", "closed_form"):
            raise ValueError(f"base must be 'none' or 'closed_form', got {self.base!r}")
        if self.schedule not in ("cosine", "plateau"):
            raise ValueError(f"schedule must be 'cosine' or 'plateau', got {self.schedule!r}")


# ---------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------


def signature_from_meta(meta: dict) -> dict:
    """The :func:`~warp_etaik.time.system_signature` of a data set's system, from its ``meta.json``."""
    sig = dict(meta["system"])
    lim = meta["limits"]
    sig.update(velocity=lim["velocity"], acceleration=lim["acceleration"], jerk=lim.get("jerk"))
    return sig


def _limits_from_meta(meta: dict):
    from ..time import Limits

    lim = meta["limits"]
    return Limits(lim["velocity"], lim["acceleration"], lim.get("jerk"))


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random split of ``n`` rows into (train, validation) index arrays."""
    perm = np.random.default_rng([int(seed), 0x5EED]).permutation(n)
    n_val = min(max(1, int(round(n * val_fraction))), n - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _fingerprint(*arrays) -> str:
    """SHA-256 of the arrays' float32 bytes: a resumed training must see the very data it started on."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    return h.hexdigest()


def _data_identity(meta: dict) -> dict:
    return {"system": meta["system"]["hash"], "labels": meta["labels"]["method"], "seed": meta["seed"],
            "pairs": meta.get("pairs_done", meta["pairs"])}


# ---------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------


@dataclass
class _Data:
    q0: torch.Tensor
    q1: torch.Tensor
    y: torch.Tensor  # normalised targets


def _make_scheduler(opt, config: TrainConfig):
    import torch

    if config.schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs, eta_min=0.01 * config.lr)
    return torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=max(1, config.patience // 3))


def _epoch(model: TimeModel, opt, data: _Data, config: TrainConfig, epoch: int) -> float:
    import torch

    model.train()
    gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
    perm = torch.randperm(data.y.shape[0], generator=gen).to(data.y.device)
    total = 0.0
    for i in range(0, perm.shape[0], config.batch_size):
        idx = perm[i:i + config.batch_size]
        loss = torch.nn.functional.mse_loss(model.forward_normalized(data.q0[idx], data.q1[idx]), data.y[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += float(loss.detach()) * idx.shape[0]
    return total / perm.shape[0]


def _val_loss(model: TimeModel, data: _Data, batch: int = 16384) -> float:
    import torch

    model.eval()
    total = 0.0
    with torch.no_grad():
        for i in range(0, data.y.shape[0], batch):
            sl = slice(i, i + batch)
            total += float(torch.sum((model.forward_normalized(data.q0[sl], data.q1[sl]) - data.y[sl]) ** 2))
    return total / data.y.shape[0]


def _tensors(model: TimeModel, q0, q1, t, device) -> _Data:
    import torch

    def f(x):
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)

    a, b = f(q0), f(q1)
    with torch.no_grad():
        y = model.normalized_target(a, b, torch.as_tensor(np.asarray(t, dtype=np.float64), device=device).to(a.dtype))
    return _Data(a, b, y.detach())


@dataclass
class _State:
    epoch: int = 0
    best_val: float = math.inf
    best_epoch: int = -1
    best_state: dict | None = None
    bad_epochs: int = 0
    history: list | None = None
    seconds: float = 0.0  # training time of the epochs before a resume [s]


def train_model(q0, q1, t, *, signature: dict | None, config: TrainConfig, device: str | None = None,
                out: str | None = None, state_path: str | None = None, resume: bool = False,
                training_info: dict | None = None, on_epoch: Callable | None = None,
                log: Callable | None = print) -> TimeModel:
    """Fit a :class:`TimeModel` to labelled pairs.

    Args:
        q0, q1: (N, dof) starts and goals [rad].
        t: (N,) label times [s].
        signature: System signature stored in the model (see :func:`signature_from_meta`).
        config: Hyper-parameters (the split uses ``config.val_fraction`` and ``config.seed``).
        device: torch device (``None``/``"auto"``: CUDA if available, else CPU).
        out: Checkpoint path; the best model so far is written there after every improvement.
        state_path: Side file with optimiser state and epoch for ``resume`` (written every epoch).
        resume: Continue from ``state_path`` if it exists.
        training_info: Extra metadata stored in the model (data set, labels...).
        on_epoch: ``on_epoch(epoch, train_loss, val_loss)`` after each epoch (may raise to stop,
            e.g. ``optuna.TrialPruned``).
        log: Line printer (``None``: quiet).

    Returns:
        The model with the best validation loss (on CPU, eval mode), ``training_info`` filled in
        (``best_epoch``: the 0-based index of that epoch in ``history``; the epoch lines and the CLI's
        summary count epochs from 1).

    Raises:
        ValueError: on bad inputs (NaN or inf anywhere, negative times), a resume state made with another
            configuration, or a training whose validation loss was never finite (it diverged; nothing is
            written to ``out`` then, so ``out`` never holds a non-finite model).
    """
    import torch

    from ..time import TimeModel

    dev = torch_device(device)
    q0, q1, t = np.asarray(q0), np.asarray(q1), np.asarray(t, dtype=np.float64)
    if q0.ndim != 2 or q0.shape != q1.shape or t.shape != (q0.shape[0],) or q0.shape[0] < 4:
        raise ValueError(f"need q0, q1 (N, dof) and t (N,) with N >= 4, got {q0.shape}, {q1.shape}, {t.shape}")
    _check_finite_data(q0, q1, t)
    tr, va = split_indices(q0.shape[0], config.val_fraction, config.seed)
    torch.manual_seed(config.seed)
    model = TimeModel(q0.shape[1], width=config.width, depth=config.depth, activation=config.activation,
                      signature=signature, base=config.base).fit_normalization(q0[tr], q1[tr], t[tr]).to(dev)
    train, val = _tensors(model, q0[tr], q1[tr], t[tr], dev), _tensors(model, q0[va], q1[va], t[va], dev)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = _make_scheduler(opt, config)
    ident = {"config": asdict(config), "pairs": int(q0.shape[0]), "data_sha256": _fingerprint(q0, q1, t),
             **(training_info or {}).get("data_identity", {})}
    st = _load_state(state_path, ident, model, opt, sched, log) if resume and state_path else _State(history=[])
    t_start = time.perf_counter()
    while st.epoch < config.epochs and st.bad_epochs < config.patience:
        loss = _epoch(model, opt, train, config, st.epoch)
        vloss = _val_loss(model, val)
        _step_schedule(sched, vloss)
        _record(st, model, loss, vloss, opt, out, signature, training_info, config)
        if log:
            log(f"epoch {st.epoch:4d}  train {loss:.3e}  val {vloss:.3e}  lr {opt.param_groups[0]['lr']:.2e}"
                f"{'  *' if st.best_epoch == st.epoch - 1 else ''}")
        if state_path:
            _save_state(state_path, ident, st, model, opt, sched, st.seconds + time.perf_counter() - t_start)
        if on_epoch is not None:
            on_epoch(st.epoch - 1, loss, vloss)
    return _finish(model, st, config, training_info, st.seconds + time.perf_counter() - t_start, len(tr), len(va))


def _check_finite_data(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> None:
    """Refuse training data with NaN or inf in ``q0``, ``q1`` or ``t``, or negative times."""
    for name, x in (("q0", q0), ("q1", q1), ("t", t)):
        bad = ~np.isfinite(np.asarray(x, dtype=np.float64))
        bad = bad.reshape(bad.shape[0], -1).any(axis=1)
        if name == "t":
            bad |= np.asarray(t) < 0.0
        if bad.any():
            rows = np.nonzero(bad)[0]
            raise ValueError(f"training data: {len(rows)} rows of {name} are "
                             f"{'NaN, inf or negative' if name == 't' else 'NaN or inf'} (first at row {rows[0]}); "
                             "refusing to train on them")


def _step_schedule(sched, vloss: float) -> None:
    import torch

    if isinstance(sched, torch.optim.lr_scheduler.ReduceLROnPlateau):
        sched.step(vloss)
    else:
        sched.step()


def _finite_state(model) -> bool:
    return all(bool(v.isfinite().all()) for v in model.state_dict().values() if v.is_floating_point())


def _record(st: _State, model, loss, vloss, opt, out, signature, training_info, config) -> None:
    st.history.append([st.epoch, loss, vloss, opt.param_groups[0]["lr"]])
    if math.isfinite(vloss) and vloss < st.best_val * (1.0 - 1e-4) and _finite_state(model):
        st.best_val, st.best_epoch, st.bad_epochs = vloss, st.epoch, 0
        st.best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if out:
            best = _copy_model(model, st.best_state)
            best.training_info = {**(training_info or {}), "config": asdict(config), "best_epoch": st.best_epoch,
                                  "best_val_loss": st.best_val, "finished": False}
            best.save(out)
    else:
        st.bad_epochs += 1
    st.epoch += 1


def _copy_model(model: TimeModel, state: dict) -> TimeModel:
    from ..time import TimeModel

    m = TimeModel(model.dof, width=model.width, depth=model.depth, activation=model.activation,
                  signature=model.signature, base=model.base)
    m.load_state_dict(state)
    return m.eval()


def _finish(model, st: _State, config, training_info, seconds, n_train, n_val) -> TimeModel:
    if st.best_state is None:
        raise ValueError(f"training diverged: the validation loss was not finite in any of the {st.epoch} epochs "
                         f"(last {st.history[-1][2] if st.history else float('nan'):.3e}), so no model was saved; "
                         "lower --lr or check the data")
    best = _copy_model(model, st.best_state)
    best.training_info = {**(training_info or {}), "config": asdict(config), "best_epoch": st.best_epoch,
                          "best_val_loss": st.best_val, "epochs_run": st.epoch, "train_pairs": n_train,
                          "val_pairs": n_val, "train_seconds": round(seconds, 2), "history": st.history,
                          "stopped_early": st.epoch < config.epochs, "finished": True}
    best.training_info.pop("data_identity", None)
    return best


def _save_state(path: str, ident: dict, st: _State, model, opt, sched, seconds: float) -> None:
    from ..time import atomic_torch_save

    atomic_torch_save({"identity": ident, "epoch": st.epoch, "best_val": st.best_val, "best_epoch": st.best_epoch,
                        "best_state": st.best_state, "bad_epochs": st.bad_epochs, "history": st.history,
                        "seconds": seconds,
                        "model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict()},
                       path)


def _load_state(path: str, ident: dict, model, opt, sched, log) -> _State:
    import torch

    if not os.path.exists(path):
        if log:
            log(f"no resume state at {path}; starting from scratch")
        return _State(history=[])
    try:
        s = torch.load(path, map_location="cpu", weights_only=True)
        old = s["identity"]
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise ValueError(f"{path} is damaged ({type(e).__name__}); delete it to start the training over") from None
    if old != ident:
        differ = sorted(k for k in set(old) | set(ident) if old.get(k) != ident.get(k))
        if "config" in differ:
            was = old.get("config") or {}
            differ += [f"config.{k}" for k in sorted(ident["config"]) if was.get(k) != ident["config"][k]]
        raise ValueError(f"{path} was written by a run with another data set or configuration (differs: "
                         f"{', '.join(differ)}); delete it or rerun with the original options")
    model.load_state_dict(s["model"])
    opt.load_state_dict(s["optimizer"])
    sched.load_state_dict(s["scheduler"])
    if log:
        log(f"resuming from {path} at epoch {s['epoch']} (best val {s['best_val']:.3e})")
    return _State(s["epoch"], s["best_val"], s["best_epoch"], s["best_state"], s["bad_epochs"], s["history"],
                  float(s.get("seconds", 0.0)))  # states written before the time was kept: 0


# ---------------------------------------------------------------------------
# sweep
# ---------------------------------------------------------------------------


def run_sweep(q0, q1, t, *, signature: dict | None, base: TrainConfig, trials: int, trial_epochs: int,
              device: str | None = None, log: Callable | None = print) -> tuple[TrainConfig, list[dict]]:
    """Optuna TPE study over width, depth and learning rate, each trial a short training.

    Args:
        q0, q1, t: Training pairs and labels (see :func:`train_model`).
        signature: System signature.
        base: Configuration the trials start from (epochs replaced by ``trial_epochs``).
        trials: Number of trials.
        trial_epochs: Epochs per trial (median pruning after 2 epochs).
        device: torch device.
        log: Line printer.

    Returns:
        ``(best configuration with base.epochs, trial records)``.
    """
    try:
        import optuna
    except ImportError as e:  # pragma: no cover - optional dependency
        raise RuntimeError("--sweep needs optuna: pip install -e .[sweep]") from e
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=base.seed),
                                pruner=optuna.pruners.MedianPruner(n_warmup_steps=2))

    def objective(trial) -> float:
        cfg = replace(base, epochs=trial_epochs, patience=max(trial_epochs, 1),
                      width=trial.suggest_categorical("width", [64, 128, 256, 512]),
                      depth=trial.suggest_int("depth", 2, 6), lr=trial.suggest_float("lr", 3e-4, 1e-2, log=True))

        def report(epoch, _loss, vloss):
            trial.report(vloss, epoch)
            if trial.should_prune():
                raise optuna.TrialPruned()

        model = train_model(q0, q1, t, signature=signature, config=cfg, device=device, on_epoch=report, log=None)
        return float(model.training_info["best_val_loss"])

    for _ in range(int(trials)):
        study.optimize(objective, n_trials=1)
        tr = study.trials[-1]
        if log:
            val = "pruned" if tr.value is None else f"{tr.value:.3e}"
            log(f"sweep trial {tr.number}: width {tr.params['width']} depth {tr.params['depth']} "
                f"lr {tr.params['lr']:.2e} -> val {val}")
    records = [{"number": tr.number, "params": tr.params, "value": tr.value, "state": tr.state.name}
               for tr in study.trials]
    best = study.best_params
    return replace(base, width=best["width"], depth=best["depth"], lr=best["lr"]), records
