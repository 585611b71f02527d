"""The oracle gap of an evaluation's rows: each row's mean ratio of TOPP-RA time to the oracle's, and the fraction of
instances within 1% of it.

The oracle of an instance is the smaller of the cached oracle time (:mod:`.oracle`) and the TOPP-RA time of every
row that solved that instance on the relative target (rows with absolute targets solve a different problem and do
not count): with few oracle seeds a row may find a faster solution than the oracle, and the gap is then measured
against the faster one, so that no ratio is below 1. The report says on how many instances a row lowered it.

With ``--oracle-instances N`` only the first N instances have an oracle. Per row, over the instances of its prefix
that have an oracle (a finite time):

- ``oracle_ratio_mean``: the mean of ``t / t_oracle`` over the instances the row solved;
- ``oracle_within_1pct``: the fraction of those instances (solved or not) on which the row succeeded with
  ``t <= 1.01 * t_oracle``; a failed instance counts as not within;
- ``oracle_instances``: how many instances the fraction is over.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WITHIN", "effective_oracle", "gap_summary", "add_oracle_gap"]

#: Relative margin of ``oracle_within_1pct``.
WITHIN = 0.01


def effective_oracle(oracle: np.ndarray, rows: dict, covered: int | None = None) -> tuple[np.ndarray, list]:
    """The per-instance oracle after the rows: ``min(oracle, the TOPP-RA time of every relative row that solved the
    instance)``, and per instance the key of the row that lowered it (``None`` where the cached oracle stands).

    Args:
        oracle: (n,) cached oracle times [s], NaN where the oracle found no successful solution.
        rows: row key -> :class:`~warp_etaik.apps.experiments.RowResult` (rows may cover a prefix of the instances).
        covered: The oracle was run on the first ``covered`` instances (default: all); the others have none.
    """
    best = np.where(np.isfinite(oracle), oracle, math.inf).astype(np.float64)
    by: list = [None] * len(best)
    covered = len(best) if covered is None else int(covered)
    best[covered:] = math.inf
    for key, r in rows.items():
        if r.spec.absolute:
            continue
        m = min(r.n, covered)
        t = np.where(r.success[:m] & np.isfinite(r.exec_time[:m]), r.exec_time[:m], math.inf)
        for i in np.nonzero(t < best[:m])[0]:
            best[i], by[i] = t[i], key
    return np.where(np.isfinite(best), best, math.nan), by


def gap_summary(exec_time: np.ndarray, success: np.ndarray, oracle: np.ndarray) -> dict:
    """``oracle_ratio_mean``, ``oracle_within_1pct`` and ``oracle_instances`` of one row (see the module)."""
    n = len(exec_time)
    o = np.asarray(oracle, dtype=np.float64)[:n]
    has = np.isfinite(o)
    t = np.asarray(exec_time, dtype=np.float64)
    ok = np.asarray(success, dtype=bool) & has & np.isfinite(t)
    ratio = t[ok] / o[ok]
    within = ok.copy()
    within[ok] = t[ok] <= (1.0 + WITHIN) * o[ok]
    k = int(has.sum())
    return dict(oracle_ratio_mean=float(ratio.mean()) if len(ratio) else math.nan,
                oracle_within_1pct=float(within.sum() / k) if k else math.nan, oracle_instances=k)


def add_oracle_gap(report: dict, rows: dict, oracle: dict) -> None:
    """Add the gap to every row's summary in ``report["rows"]`` and the effective oracle to ``report["oracle"]``."""
    eff, by = effective_oracle(oracle["time"], rows, oracle["instances"])
    for rj in report["rows"]:
        r = rows[rj["key"]]
        rj["summary"].update(gap_summary(r.exec_time, r.success, eff))
        rj["summary"]["oracle_lowered"] = sum(1 for b in by[: r.n] if b == rj["key"])
    report["oracle"].update(time_effective=eff, lowered_by=by, lowered=sum(b is not None for b in by),
                            without_solution=int(np.sum(~np.isfinite(oracle["time"][: oracle["instances"]]))))
