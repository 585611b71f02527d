"""Label methods of the data sets: :class:`Labeler`, the registry :data:`LABELERS` and :func:`register_labeler`.

A label method times pairs of configurations (``q0 -> q1``, rest to rest) for the time model's training data. The
built-in ones time the straight joint line (TOPP-RA, the exact trapezoid, the double-S, Ruckig); the collision-free
planner registers ``"trajopt"`` (:func:`warp_etaik.plan.register_trajopt_labeler`). This module depends on
nothing above the timing layer, so the planner can register itself without importing the data-set code.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LABELERS", "RESERVED_COLUMNS", "LabelResult", "Labeler", "get_labeler", "register_labeler"]

#: Column names of a shard that a label method's extra columns may not take.
RESERVED_COLUMNS = frozenset({"q0", "q1", "t"})
_RESERVED = RESERVED_COLUMNS


@dataclass(frozen=True)
class LabelResult:
    """Labels of a batch of pairs.

    Attributes:
        t: (n,) float64 execution times [s].
        extra: extra per-pair columns, each an array with leading dimension n, stored in the shards.
    """

    t: np.ndarray
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Labeler:
    """A named label method.

    Attributes:
        name: Registry name (recorded in ``meta.json``).
        fn: ``fn(system, q0, q1, workers) -> t`` or ``-> (t, extra)`` or ``-> LabelResult`` with
            ``q0``, ``q1`` (n, dof) float64 [rad], ``t`` (n,) [s] and ``extra`` a dict of per-pair columns.
        description: One line for ``--help`` and the docs.
        collision_aware: Whether the labels depend on the collision model (obstacles, attachments);
            a model trained on them only fits systems with the same collision-model hash.
        options: JSON-able settings that change the labels (recorded in and checked against ``meta.json``).
    """

    name: str
    fn: Callable
    description: str = ""
    collision_aware: bool = False
    options: dict = field(default_factory=dict)

    def __call__(self, system, q0, q1, *, workers: int | None = None) -> LabelResult:
        """Label the pairs ``q0[i] -> q1[i]``; returns a validated :class:`LabelResult`.

        Raises:
            ValueError: if the labeller returns the wrong shape, non-finite or negative times,
                or badly shaped extra columns.
        """
        a = np.ascontiguousarray(q0, dtype=np.float64)
        b = np.ascontiguousarray(q1, dtype=np.float64)
        if a.shape != b.shape or a.ndim != 2:
            raise ValueError(f"q0 and q1 must both be (n, dof), got {a.shape} and {b.shape}")
        out = self.fn(system, a, b, workers)
        return _check_label_result(self.name, out, a.shape[0])


def _check_label_result(name: str, out, n: int) -> LabelResult:
    if isinstance(out, LabelResult):
        t, extra = out.t, out.extra
    elif isinstance(out, tuple):
        t, extra = out
    else:
        t, extra = out, {}
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.shape != (n,):
        raise ValueError(f"labeller {name!r} returned {t.shape[0]} times for {n} pairs")
    bad = ~np.isfinite(t) | (t < 0.0)
    if np.any(bad):
        rows = np.nonzero(bad)[0][:10].tolist()
        raise ValueError(f"labeller {name!r} returned non-finite or negative times at rows {rows}")
    cols = {}
    for key, val in dict(extra or {}).items():
        if key in _RESERVED or not str(key).isidentifier():
            raise ValueError(f"labeller {name!r}: extra column name {key!r} is reserved or not an identifier")
        arr = np.asarray(val)
        if arr.ndim == 0 or arr.shape[0] != n:
            raise ValueError(f"labeller {name!r}: extra column {key!r} has shape {arr.shape}, needs ({n}, ...)")
        cols[str(key)] = arr
    return LabelResult(t=t, extra=cols)


def _label_toppra(system, q0, q1, workers):
    # Import TOPP-RA in the parent so that forked workers inherit it instead of importing it each.
    import toppra.algorithm  # noqa: F401
    import toppra.constraint  # noqa: F401
    import toppra.interpolator  # noqa: F401

    from .pool import toppra_times

    return toppra_times(q0, q1, system, workers=workers)


def _label_method(method: str):
    """A labeller timing each pair with ``execution_time(method=method)`` (one call for the whole batch)."""

    def fn(system, q0, q1, workers):
        from .timing import execution_time

        return execution_time(system, q0, q1, method=method)

    return fn


LABELERS: dict[str, Labeler] = {
    "toppra": Labeler("toppra", _label_toppra, "TOPP-RA on the straight joint line (velocity + acceleration "
                      "limits, 129 grid points, ConstAccel output; process pool)", options={"gridpoints": 129}),
    "closed_form": Labeler("closed_form", _label_method("closed_form"), "exact synchronised trapezoid "
                           "(velocity + acceleration limits; Warp kernel)"),
    "jerk": Labeler("jerk", _label_method("jerk"), "exact double-S profile with the system's jerk limits "
                    "(Warp kernel)"),
    "ruckig": Labeler("ruckig", _label_method("ruckig"), "Ruckig's time-optimal jerk-limited straight move "
                      "(velocity, acceleration and jerk limits of the system; about 50 us per pair)"),
}
"""Label methods by name (see :class:`Labeler`)."""


def register_labeler(name: str, fn: Callable, *, description: str = "", collision_aware: bool = False,
                     options: dict | None = None, overwrite: bool = False) -> Labeler:
    """Add a label method to :data:`LABELERS` (e.g. a collision-free planner).

    Args:
        name: Registry name (``--labels NAME``).
        fn: ``fn(system, q0, q1, workers) -> t | (t, extra) | LabelResult`` (see :class:`Labeler`).
        description: One line of help.
        collision_aware: Labels depend on obstacles/attachments (see :class:`Labeler`).
        options: JSON-able settings that change the labels.
        overwrite: Replace an existing entry instead of raising.

    Returns:
        The registered :class:`Labeler`.

    Raises:
        ValueError: if ``name`` is taken (and not ``overwrite``) or not an identifier.
        TypeError: if ``fn`` is not callable.
    """
    if not str(name).isidentifier():
        raise ValueError(f"labeller name must be an identifier, got {name!r}")
    if not callable(fn):
        raise TypeError(f"labeller {name!r}: fn must be callable, got {type(fn).__name__}")
    if name in LABELERS and not overwrite:
        raise ValueError(f"labeller {name!r} is already registered (pass overwrite=True to replace it)")
    json.dumps(options or {})  # must be JSON-able: it goes into meta.json
    lab = Labeler(str(name), fn, description, bool(collision_aware), dict(options or {}))
    LABELERS[lab.name] = lab
    return lab


def get_labeler(labels: str | Labeler) -> Labeler:
    """The :class:`Labeler` for a name (or the labeller itself).

    Raises:
        ValueError: for an unknown name.
    """
    if isinstance(labels, Labeler):
        return labels
    if labels not in LABELERS:
        raise ValueError(f"unknown label method {labels!r}; registered: {sorted(LABELERS)}")
    return LABELERS[labels]
