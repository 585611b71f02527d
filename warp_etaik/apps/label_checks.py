"""Checks of a data set's labels: their disagreement with the closed-form straight-line time on a sample of pairs,
and the statistics of the straight-line-free pairs.
"""

from __future__ import annotations

import numpy as np


def _relative_disagreement(t: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(t - ref) / np.maximum(np.abs(ref), 1e-9)


def _cross_check(system, q0, q1, t, n: int) -> dict | None:
    """Relative disagreement of the first ``n`` labels with the closed form."""
    if n <= 0 or len(t) == 0:
        return None
    from ..time import execution_time

    k = min(n, len(t))
    ref = execution_time(system, q0[:k], q1[:k], method="closed_form")
    rel = _relative_disagreement(t[:k], ref)
    return {"pairs": int(k), "sum_rel": float(rel.sum()), "max_rel": float(rel.max())}


def _straight_line_stats(t: np.ndarray, extra: dict) -> dict | None:
    """Straight-line collision counts and detour sums of one shard (labels with a ``straight_free`` column).

    Collision-free planner labels (``--labels trajopt``) store per pair ``straight_free`` (the straight
    line is collision-free), ``plan_success`` and ``straight_time`` (closed-form straight-line time [s]).
    The detour penalty of a pair is its label / ``straight_time`` (pairs with ``straight_time > 0``
    that were planned successfully). Returns ``None`` for labels without ``straight_free``.
    """
    if "straight_free" not in extra:
        return None
    t = np.asarray(t, dtype=np.float64)
    free = np.asarray(extra["straight_free"]).astype(bool)
    ok = np.asarray(extra.get("plan_success", np.ones(len(t), dtype=bool))).astype(bool)
    st = np.asarray(extra.get("straight_time", np.full(len(t), np.nan)), dtype=np.float64)
    pos = ok & np.isfinite(st) & (st > 0.0)
    ratio = np.where(pos, t / np.where(pos, st, 1.0), 0.0)
    planned = pos & ~free
    return {"pairs": int(len(t)), "colliding": int((~free).sum()), "failed": int((~ok).sum()),
            "detour_sum_colliding": float(ratio[planned].sum()), "detour_pairs_colliding": int(planned.sum()),
            "detour_sum_all": float(ratio[pos].sum()), "detour_pairs_all": int(pos.sum())}
