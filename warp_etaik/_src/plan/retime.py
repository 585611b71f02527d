"""Timing the planner's candidate paths: TOPP-RA along each spline path (on Warp, or the toppra package in a process
pool), checked against the limits and the collision model, with a jerk-limited fallback.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..model.system import DualArmSystem
from ..time.limits import Limits, tightened_limits
from ..time.timing import execution_time
from ..time.topp import toppra_splines
from ..time.toppra_path import toppra_time_along_path
from ..time.trajectory import TimedTrajectory
from .options import TrajOptOptions
from .paths import polyline_min_distance

__all__ = ["limit_ratios"]


def limit_ratios(tr: TimedTrajectory, velocity: np.ndarray, acceleration: np.ndarray,
                 jerk: np.ndarray | None = None) -> tuple[float, float, float]:
    """Largest ``|qd| / v_max``, ``|qdd| / a_max`` and (finite-difference) ``|dqdd/dt| / j_max`` of the samples.

    Args:
        tr: A timed trajectory.
        velocity, acceleration: (dof,) limits [rad/s], [rad/s^2].
        jerk: (dof,) jerk limits [rad/s^3], or ``None`` to skip (the third ratio is then 0).

    Returns:
        The three ratios (1.0: exactly at the limit).
    """
    rv = float(np.max(np.abs(tr.qd) / velocity)) if tr.qd.size else 0.0
    ra = float(np.max(np.abs(tr.qdd) / acceleration)) if tr.qdd.size else 0.0
    rj = 0.0
    if jerk is not None and len(tr.t) > 1:
        dt = np.maximum(np.diff(tr.t), 1e-12)[:, None]
        rj = float(np.max(np.abs(np.diff(tr.qdd, axis=0)) / dt / jerk))
    return rv, ra, rj


def _time_task(task) -> tuple[TimedTrajectory | None, str]:
    """One TOPP-RA job ``(kind, nodes, velocity, acceleration, dt, gridpoints, tol)`` -> (trajectory, error).

    ``"straight"`` is exactly :func:`~warp_etaik.time.execution_time` (TOPP-RA) on the line. For a
    path, where the samples exceed a limit by more than ``tol`` (TOPP-RA enforces its constraints
    on a grid only), TOPP-RA runs again with that limit divided by the overshoot (twice at most).
    """
    kind, nodes, vel, acc, dt, grid, tol = task
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if kind == "straight":
                _, trajs = execution_time(Limits(vel, acc), nodes[0], nodes[-1], method="toppra",
                                          return_trajectory=True, dt=dt, gridpoints=grid)
                return trajs[0], ""
            v, a = vel, acc
            for _ in range(3):
                tr = toppra_time_along_path(nodes, Limits(v, a), dt=dt, interpolation=kind, gridpoints=grid)
                rv, ra, _ = limit_ratios(tr, vel, acc)
                if max(rv, ra) <= 1.0 + tol:
                    break
                v, a = tightened_limits(v, a, rv, ra, tol)
            return tr, ""
    except (RuntimeError, ValueError, ArithmeticError) as e:
        return None, f"TOPP-RA failed: {e}"


def _time_chunk(tasks: list) -> list:
    return [_time_task(t) for t in tasks]


def _run_time_tasks(tasks: list, workers: int | None) -> list:
    """TOPP-RA jobs on a process pool (inline for one worker or few jobs), results in order."""
    from ..time.pool import _cpu_count, worker_pool

    if not tasks:
        return []
    n = _cpu_count() if workers is None else int(workers)
    n = min(n, max(1, len(tasks) // 4))
    if n <= 1:
        return _time_chunk(tasks)
    import toppra.algorithm  # noqa: F401  (imported before the fork, inherited by the workers)

    size = max(1, math.ceil(len(tasks) / (4 * n)))
    chunks = [tasks[i:i + size] for i in range(0, len(tasks), size)]
    with worker_pool(n) as pool:
        out = pool.map(_time_chunk, chunks, chunksize=1)
    return [r for part in out for r in part]


def _time_candidates(system: DualArmSystem, cands: list, dt: float, opts: TrajOptOptions, workers,
                     device) -> list:
    """``(trajectory | None, error)`` per ``(kind, nodes)`` candidate: splines on Warp (``opts.timing``
    ``"warp"``) in one batch, everything else with ``toppra`` on the process pool."""
    lim = (system.velocity_limits, system.acceleration_limits)
    on_warp_flags = [opts.timing == "warp" and kind == "spline" for kind, _ in cands]
    on_warp = [i for i, f in enumerate(on_warp_flags) if f]
    rest = [i for i, f in enumerate(on_warp_flags) if not f]
    out: list = [None] * len(cands)
    if on_warp:
        trajs = toppra_splines([cands[i][1] for i in on_warp], Limits(*lim), dt=dt, gridpoints=opts.gridpoints,
                               subdivisions=opts.spline_subdivisions, tolerance=opts.limit_tolerance,
                               device=device)
        for i, tr in zip(on_warp, trajs, strict=True):
            out[i] = (tr, "" if tr is not None else "TOPP-RA (Warp) failed: not controllable or overshoots")
    for i, res in zip(rest, _run_time_tasks([(cands[i][0], cands[i][1], *lim, dt, opts.gridpoints,
                                              opts.limit_tolerance) for i in rest], workers), strict=True):
        out[i] = res
    return out


def _violation(system: DualArmSystem, tr: TimedTrajectory, tol: float, jerk: bool) -> str:
    """Which limit the timed samples break ('' if none)."""
    if np.any(tr.q < system.lower - 1e-6) or np.any(tr.q > system.upper + 1e-6):
        return "leaves the joint position limits"
    ratios = limit_ratios(tr, system.velocity_limits, system.acceleration_limits,
                          system.jerk_limits if jerk else None)
    for name, r in zip(("velocity", "acceleration", "jerk"), ratios, strict=True):
        if not (r <= 1.0 + tol):  # NaN samples fail too
            return f"exceeds the {name} limit by {100.0 * (r - 1.0):.1f}%"
    return ""


def _verify(system: DualArmSystem, trajs: list, margin: float, opts: TrajOptOptions, jerk: bool,
            device) -> tuple[list[str], np.ndarray]:
    """Dense collision and limit check of timed trajectories: (reasons, min distances); None entries skipped."""
    idx = [i for i, tr in enumerate(trajs) if tr is not None]
    md = np.full(len(trajs), np.nan)
    if idx:
        md[idx] = polyline_min_distance(system, [trajs[i].q for i in idx], step=opts.check_step, device=device)
    reasons = []
    for i, tr in enumerate(trajs):
        if tr is None:
            reasons.append("no trajectory")
        elif md[i] < margin:
            reasons.append(f"leaves free space (min distance {md[i]:.4f} m)")
        else:
            reasons.append(_violation(system, tr, opts.limit_tolerance, jerk))
    return reasons, md


def _jerk_trajectory(system: DualArmSystem, nodes: np.ndarray, dt: float, device) -> TimedTrajectory:
    """Rest-to-rest jerk-limited (double-S) moves along every straight segment of ``nodes``."""
    _, parts = execution_time(system, nodes[:-1], nodes[1:], method="jerk", return_trajectory=True, dt=dt,
                              device=device)
    t, q, qd, qdd, offset = [], [], [], [], 0.0
    for k, p in enumerate(parts):
        sl = slice(0, None) if k == 0 else slice(1, None)
        t.append(p.t[sl] + offset)
        q.append(p.q[sl])
        qd.append(p.qd[sl])
        qdd.append(p.qdd[sl])
        offset += p.duration
    return TimedTrajectory(np.concatenate(t), np.concatenate(q), np.concatenate(qd), np.concatenate(qdd))


def _subdivide(nodes: np.ndarray, k: int) -> np.ndarray:
    """Insert ``k - 1`` equally spaced points into every segment of a (N, dof) path."""
    s = np.arange(k) / k
    inner = nodes[:-1, None, :] + s[None, :, None] * np.diff(nodes, axis=0)[:, None, :]
    return np.concatenate([inner.reshape(-1, nodes.shape[1]), nodes[-1:]])


@dataclass
class _Job:
    """Time-parameterisation candidates ``(kind, nodes, seed)`` of one pair.

    Attributes:
        index: The pair.
        candidates: ``(kind, (N, dof) nodes, seed index)``; kind "straight", "spline" or "linear".
        fallback: ``(nodes, seed)`` of the shortcut path for the second round.
        tried: Why each tried candidate failed.
    """

    index: int
    candidates: list
    fallback: tuple | None = None
    tried: list = field(default_factory=list)


def _best_timed(system: DualArmSystem, jobs: list[_Job], margin: float, jerk: bool, dt: float, opts: TrajOptOptions,
                workers, device) -> list:
    """Per job, the fastest verified ``(trajectory, kind, nodes, min_distance, seed)`` candidate, or None."""
    flat = [(j, *cand) for j, job in enumerate(jobs) for cand in job.candidates]
    if jerk:
        out = [(_jerk_trajectory(system, nodes, dt, device), "") for _, _, nodes, _ in flat]
    else:
        out = _time_candidates(system, [(kind, nodes) for _, kind, nodes, _ in flat], dt, opts, workers, device)
    reasons, md = _verify(system, [tr for tr, _ in out], margin, opts, jerk, device)
    best = [None] * len(jobs)
    for (j, kind, nodes, seed), (tr, err), why, d in zip(flat, out, reasons, md, strict=True):
        if err or why:
            jobs[j].tried.append(f"{kind} ({len(nodes)} nodes, seed {seed}): {err or why}")
        elif best[j] is None or tr.duration < best[j][0].duration:
            best[j] = (tr, kind, nodes, float(d), seed)
    return best
