"""How well a time model predicts: errors against the labels (seconds and relative), on straight-line-free and
colliding pairs apart, and same-start ranking accuracy against the distance surrogate and the closed form.
"""

from __future__ import annotations

import math

import numpy as np

from ..time import TimeModel
from .train import _limits_from_meta

__all__ = ["evaluate_predictors", "format_metrics", "ranking_accuracy", "ranking_warning"]


def ranking_accuracy(t_true: np.ndarray, t_pred: np.ndarray, *, tie: float = 1e-6, include=None,
                     require_one=None) -> float:
    """Fraction of same-group pairs that a predictor orders like the labels.

    Args:
        t_true: (S, G) label times [s], one row per start (group).
        t_pred: (S, G) predicted times (any unit, monotone in time).
        tie: Label pairs closer than this [s] are skipped (their order is label noise).
        include: (S, G) bool, or ``None`` for all: only pairs of two included goals count.
        require_one: (S, G) bool, or ``None``: only pairs with at least one such goal count (e.g.
            goals whose straight line collides).

    Returns:
        Accuracy in [0, 1]; a predicted tie counts one half. NaN if no pair qualifies.
    """
    return _ranking(t_true, t_pred, tie, include, require_one)[0]


def _ranking(t_true, t_pred, tie=1e-6, include=None, require_one=None) -> tuple[float, int]:
    """(ranking accuracy, number of qualifying pairs); see :func:`ranking_accuracy`."""
    t_true, t_pred = np.asarray(t_true, dtype=np.float64), np.asarray(t_pred, dtype=np.float64)
    i, j = np.triu_indices(t_true.shape[1], k=1)
    dt = t_true[:, i] - t_true[:, j]
    dp = t_pred[:, i] - t_pred[:, j]
    keep = np.abs(dt) > tie
    if include is not None:
        inc = np.asarray(include, dtype=bool)
        keep &= inc[:, i] & inc[:, j]
    if require_one is not None:
        one = np.asarray(require_one, dtype=bool)
        keep &= one[:, i] | one[:, j]
    if not np.any(keep):
        return float("nan"), 0
    agree = np.where(dp == 0.0, 0.5, (np.sign(dp) == np.sign(dt)).astype(float))
    return float(agree[keep].mean()), int(keep.sum())


def _point_metrics(t: np.ndarray, p: np.ndarray, *, seconds: bool) -> dict:
    import warnings

    from scipy.stats import spearmanr

    with warnings.catch_warnings():  # constant or tiny inputs (a small split): NaN, not a warning
        warnings.simplefilter("ignore")
        rho = float(spearmanr(t, p).statistic) if len(t) >= 2 else float("nan")
    out = {"spearman": rho}
    if seconds:
        err = np.abs(p - t)
        out["mae_s"] = float(err.mean()) if len(t) else float("nan")
        out["mape_pct"] = float(100.0 * np.mean(err / np.maximum(t, 1e-9))) if len(t) else float("nan")
    else:
        out["mae_s"] = out["mape_pct"] = None
    return out


def _distance(q0: np.ndarray, q1: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """The paper's surrogate: ``sum_k (q1_k - q0_k)^2 / v_k^2`` [s^2]."""
    d = (np.asarray(q1, dtype=np.float64) - np.asarray(q0, dtype=np.float64)) / velocity
    return np.sum(d * d, axis=-1)


def _random_groups(n: int, seed: int, pairs: int = 100_000) -> np.ndarray:
    """(pairs, 2) row indices of random validation-row pairs (the fallback ranking set)."""
    rng = np.random.default_rng([int(seed), 0x4A4E4B])
    a = rng.integers(0, n, size=pairs)
    b = (a + rng.integers(1, max(n, 2), size=pairs)) % max(n, 1)
    return np.stack([a, b], axis=1)


#: Names of the straight-line splits of :func:`evaluate_predictors`.
SPLITS = ("straight_free", "straight_colliding")


def evaluate_predictors(model: TimeModel, meta: dict, q0, q1, t, *, rank_set=None, seed: int = 0,
                        straight_free=None) -> dict:
    """Metrics of the model and the two baselines on held-out pairs.

    Args:
        model: The trained model.
        meta: The data set's ``meta.json`` (limits for the baselines).
        q0, q1: (N, dof) held-out starts and goals [rad].
        t: (N,) their label times [s].
        rank_set: ``(starts (S, dof), goals (S, G, dof), t (S, G))`` held-out same-start groups
            (from :func:`~warp_etaik.apps.dataset_files.load_rank_set`), optionally with a fourth item, the
            dict of its extra columns (``load_rank_set(..., columns=True)``), or ``None`` to rank
            random pairs of held-out rows instead. Goals whose ``plan_success`` column is False
            (the planner found no path, so the label is no execution time) are left out.
        seed: Seed of the random pairs (fallback ranking set).
        straight_free: (N,) bool, whether each held-out pair's straight line is collision-free
            (the ``straight_free`` column of ``--labels trajopt`` data sets), or ``None``. If
            given, every metric is also computed for the free and for the colliding pairs.

    Returns:
        ``{"val_pairs", "ranking": {"kind", "groups", "pairs_per_group", "pairs"}, "model": {...},
        "closed_form": {...}, "distance": {...}}`` with ``mae_s``, ``mape_pct`` (``None`` for the
        distance, which is not in seconds), ``spearman`` and ``rank_acc`` per predictor. With
        ``straight_free``, also ``"split": {"straight_free": {...}, "straight_colliding": {...}}``,
        each of the same form: the point metrics over the held-out pairs of that kind, and the
        ranking accuracy over goal pairs of one start that are both free (``straight_free``) or of
        which at least one collides (``straight_colliding``). Those use the ranking set's own
        ``straight_free`` column where it has one, else random pairs of held-out rows
        (``ranking.kind`` says which).
    """
    from ..time import execution_time

    lim = _limits_from_meta(meta)
    t = np.asarray(t, dtype=np.float64)
    preds = {"model": model.predict(q0, q1), "closed_form": execution_time(lim, q0, q1, method="closed_form"),
             "distance": _distance(q0, q1, lim.velocity)}
    out = {"val_pairs": int(len(t))}
    for name, p in preds.items():
        out[name] = _point_metrics(t, p, seconds=name != "distance")
    groups, rank_preds, kind, cols = _ranking_inputs(model, lim, q0, q1, t, rank_set, seed)
    usable = cols.get("plan_success")
    usable = None if usable is None else np.asarray(usable, dtype=bool)
    out["ranking"] = {"kind": kind, "groups": int(groups.shape[0]), "pairs_per_group": int(groups.shape[1])}
    for name, p in rank_preds.items():
        out[name]["rank_acc"], out["ranking"]["pairs"] = _ranking(groups, p, include=usable)
    if straight_free is not None:
        out["split"] = _split_metrics(model, lim, q0, q1, t, preds, np.asarray(straight_free, dtype=bool),
                                      (groups, rank_preds, kind, cols), seed)
    return out


def _split_metrics(model, lim, q0, q1, t, preds, free, ranking, seed) -> dict:
    """The metrics of :func:`evaluate_predictors` for held-out pairs whose straight line is free / collides."""
    if free.shape != t.shape:
        raise ValueError(f"straight_free must have shape {t.shape}, got {free.shape}")
    groups, rank_preds, kind, cols = ranking
    if "straight_free" in cols:  # the ranking set says which of its lines collide
        rfree = np.asarray(cols["straight_free"], dtype=bool)
        usable = np.asarray(cols.get("plan_success", np.ones_like(rfree)), dtype=bool)
    else:  # random pairs of held-out rows, whose flags are known
        kind = "random_rows"
        idx = _random_groups(len(t), seed)
        groups, rank_preds = t[idx], {k: v[idx] for k, v in preds.items()}
        rfree, usable = free[idx], np.ones(idx.shape, dtype=bool)
    out = {}
    for split, rows in zip(SPLITS, (free, ~free), strict=True):
        m = {"val_pairs": int(rows.sum())}
        for name, p in preds.items():
            m[name] = _point_metrics(t[rows], p[rows], seconds=name != "distance")
        if split == "straight_free":
            inc, one = usable & rfree, None
        else:
            inc, one = usable, ~rfree
        m["ranking"] = {"kind": kind, "groups": int(groups.shape[0]), "pairs_per_group": int(groups.shape[1])}
        for name, p in rank_preds.items():
            m[name]["rank_acc"], m["ranking"]["pairs"] = _ranking(groups, p, include=inc, require_one=one)
        out[split] = m
    return out


def _ranking_inputs(model, lim, q0, q1, t, rank_set, seed):
    """(label groups, predictions per predictor, kind, the rank set's extra columns) for the ranking metric."""
    from ..time import execution_time

    if rank_set is not None:
        starts, goals, tg = rank_set[:3]
        cols = dict(rank_set[3]) if len(rank_set) > 3 and rank_set[3] is not None else {}
        s, g = starts.shape[0], goals.shape[1]
        a = np.repeat(np.asarray(starts, dtype=np.float64), g, axis=0)
        b = np.asarray(goals, dtype=np.float64).reshape(s * g, -1)
        preds = {"model": model.predict(a, b), "closed_form": execution_time(lim, a, b, method="closed_form"),
                 "distance": _distance(a, b, lim.velocity)}
        return tg, {k: v.reshape(s, g) for k, v in preds.items()}, "same_start", cols
    idx = _random_groups(len(t), seed)
    preds = {"model": model.predict(q0, q1), "closed_form": execution_time(lim, q0, q1, method="closed_form"),
             "distance": _distance(q0, q1, lim.velocity)}
    return np.asarray(t)[idx], {k: v[idx] for k, v in preds.items()}, "random_rows", {}


def _metric_rows(metrics: dict) -> list[str]:
    head = f"{'predictor':<12} {'MAE [s]':>9} {'MAPE [%]':>9} {'Spearman':>9} {'rank acc':>9}"
    lines = [head, "-" * len(head)]
    for name in ("model", "closed_form", "distance"):
        m = metrics[name]
        mae = "-" if m["mae_s"] is None else f"{m['mae_s']:.4f}"
        mape = "-" if m["mape_pct"] is None else f"{m['mape_pct']:.3f}"
        lines.append(f"{name.replace('_', ' '):<12} {mae:>9} {mape:>9} {m['spearman']:>9.4f} {m['rank_acc']:>9.4f}")
    return lines


def format_metrics(metrics: dict) -> str:
    """The metrics of :func:`evaluate_predictors` as a text table (plus one per straight-line split)."""
    rk = metrics.get("ranking", {})
    kind = rk.get("kind", "same_start")
    pairs = f", {rk['pairs']} pairs" if "pairs" in rk else ""
    lines = [f"held-out pairs: {metrics['val_pairs']}; ranking: {kind.replace('_', ' ')} "
             f"({rk['groups']} groups{pairs})", *_metric_rows(metrics)]
    titles = {"straight_free": "straight line free", "straight_colliding": "straight line collides"}
    for split, m in metrics.get("split", {}).items():
        r = m["ranking"]
        lines += ["", f"{titles.get(split, split)}: {m['val_pairs']} held-out pairs; ranking: "
                  f"{r['kind'].replace('_', ' ')} ({r['pairs']} pairs)", *_metric_rows(m)]
    return "\n".join(lines)


def ranking_warning(metrics: dict) -> str | None:
    """A warning when the model ranks held-out goals of one start worse than the distance surrogate (the
    decision the solver makes with it), else ``None``. ``metrics``: from :func:`evaluate_predictors`."""
    model, dist = metrics["model"].get("rank_acc"), metrics["distance"].get("rank_acc")
    if model is None or dist is None or not (math.isfinite(model) and math.isfinite(dist)) or model >= dist:
        return None
    return (f"the model ranks held-out goals worse than the distance surrogate (rank acc {model:.4f} against "
            f"{dist:.4f}): with it the solver would pick slower goals than with objective 'distance'. Train on "
            "more pairs or for more epochs (or try --base closed_form) before using it")
