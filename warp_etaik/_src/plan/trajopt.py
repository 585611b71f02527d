"""Collision-free point-to-point motions for many start-goal pairs: batched trajectory optimisation on Warp.

:func:`plan_collision_free` answers, for every pair ``q0[e] -> q1[e]``, with a collision-free
joint path, its time-optimal (TOPP-RA) trajectory and the duration, or a clear failure:

1. *Validation* per pair: finite, within the joint limits, both ends at least
   ``safety_margin`` from any collision (a bad pair fails with a reason; the batch goes on).
2. *Straight line*: checked densely (every ``check_step`` rad of the largest joint motion);
   a free pair keeps the straight-line TOPP-RA trajectory, exactly what
   ``execution_time(system, q0, q1, method="toppra", return_trajectory=True)`` returns.
3. *Trajectory optimisation* of the other pairs on Warp: ``num_seeds`` paths per pair of
   ``num_waypoints`` interior waypoints (the straight line and smooth via-point bumps),
   all rows at once with the existing L-BFGS kernels for a fixed number of iterations.
   The cost is the sphere collision cost of every waypoint and of the points between
   them (``substeps`` per segment, through the fused IK cost kernel) plus a smoothness
   (length) cost in the metric ``M = diag(1 / v_max^2)`` (see ``kernels/trajopt.py``).
4. *Selection*: the optimised paths are checked densely as polylines, in order of
   :func:`estimated_time` (the closed-form time of each joint's total variation); the
   ``options.candidates`` fastest free ones are shortcut (waypoints removed while the new
   segment stays free) and time-parameterised with TOPP-RA as cubic splines through the
   optimised and through the shortcut waypoints; the fastest trajectory that passes the
   checks wins. If none passes: a spline through the subdivided shortcut path, and
   piecewise-linear TOPP-RA along it (every segment verified). Every returned trajectory
   is checked at its own samples (densely interpolated) for collisions and for position,
   velocity and acceleration limits (and jerk with ``jerk=True``). Nothing unverified is
   returned as a success.
5. TOPP-RA of the spline candidates runs on Warp, all candidates of the batch in one launch
   (:func:`warp_etaik.time.toppra_splines`, ``options.timing="warp"``, the default); the straight
   lines, the piecewise-linear fallback and ``options.timing="toppra"`` use the ``toppra`` package on
   a process pool (``workers``), like :func:`warp_etaik.time.toppra_times`.

:func:`collision_aware_time` gives the durations only (``inf`` for failures);
:func:`execution_times_straight_and_collision_free` gives, per start-goal row, the straight-line
TOPP-RA time beside the collision-free one (the two columns of the paper's Table exp_2); and the
data-set label method ``"trajopt"`` (registered by :mod:`warp_etaik.apps.dataset` in :mod:`warp_etaik.time`,
see :func:`register_trajopt_labeler`) labels start-goal pairs with them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..model.system import DualArmSystem
from ..time.labels import register_labeler
from ..time.limits import Limits
from ..time.timing import execution_time
from .optimise import _optimise, _select_paths
from .options import PlanResult, TrajOptOptions, _failure
from .paths import _as_pairs, _shortcut, _validate, polyline_min_distance
from .retime import _best_timed, _Job, _subdivide

__all__ = [
    "ExecutionTimes",
    "collision_aware_time",
    "execution_times_straight_and_collision_free",
    "plan_collision_free",
    "register_trajopt_labeler",
]


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _check_args(num_seeds, num_waypoints, iterations, safety_margin, dt, workers) -> None:
    for name, v, lo in (("num_seeds", num_seeds, 1), ("num_waypoints", num_waypoints, 1),
                        ("iterations", iterations, 0)):
        if isinstance(v, bool) or int(v) != v or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v}")
    if not (math.isfinite(float(safety_margin)) and safety_margin >= 0.0):
        raise ValueError(f"safety_margin must be finite and >= 0 [m], got {safety_margin}")
    if not (math.isfinite(float(dt)) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite [s], got {dt}")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 or None, got {workers}")


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------


def plan_collision_free(
    system: DualArmSystem,
    q0,
    q1,
    *,
    num_seeds: int = 8,
    num_waypoints: int = 24,
    iterations: int = 100,
    safety_margin: float = 0.0,
    jerk: bool = False,
    dt: float = 0.01,
    device=None,
    seed: int = 0,
    workers: int | None = None,
    options: TrajOptOptions | None = None,
    stats: dict | None = None,
) -> list[PlanResult]:
    """Collision-free time-optimal motions for a batch of start-goal pairs (see the module docstring).

    Args:
        system: The dual-arm system (its spheres, obstacles and joint limits).
        q0: (E, dof) or (dof,) start configurations [rad] (a single row broadcasts).
        q1: (E, dof) or (dof,) goal configurations [rad].
        num_seeds: Optimised paths per colliding pair (the straight line and ``num_seeds - 1``
            via-point bumps).
        num_waypoints: Interior waypoints W per path.
        iterations: L-BFGS iterations (fixed count).
        safety_margin: Smallest signed distance [m] every checked configuration must keep.
        jerk: Also respect the system's jerk limits: straight lines get the exact double-S
            profile (``execution_time(method="jerk")``) and planned paths rest-to-rest double-S
            moves along the segments of the shortcut path (no jerk-limited path-following
            parameterisation is available, so this is conservative).
        dt: Sampling period of the returned trajectories [s].
        device: Warp device (``None``: Warp's default).
        seed: Seed of the via-point offsets (same seed, same answer; batch-independent).
        workers: Processes for TOPP-RA (``None``: every available core; 1: inline).
        options: :class:`TrajOptOptions` (weights, margins, line search, check resolution).
        stats: If a dict, filled with wall-clock seconds per stage and counts.

    Returns:
        One :class:`PlanResult` per pair, in order. Failures (bad input, ends in collision,
        no free path found, trajectory not verifiable) have ``success=False``, ``duration=inf``
        and a ``reason``; they never raise.

    Raises:
        ValueError: bad shapes or batch sizes, bad option values.
    """
    opts = options or TrajOptOptions()
    _check_args(num_seeds, num_waypoints, iterations, safety_margin, dt, workers)
    dev = wp.get_device(device)
    a, b = _as_pairs(system, q0, q1)
    st = stats if stats is not None else {}
    st.clear()
    st["_t0"] = t0 = time.perf_counter()
    margin = float(safety_margin)
    reasons = _validate(system, a, b, margin, dev)
    valid = np.array([r == "" for r in reasons], dtype=bool)
    straight_time = np.full(len(a), np.nan)
    if np.any(valid):
        straight_time[valid] = execution_time(system, a[valid], b[valid], method="closed_form", device=dev)
    free = np.zeros(len(a), dtype=bool)
    vi = np.nonzero(valid)[0]
    if len(vi):
        lines = np.stack([a[vi], b[vi]], axis=1)
        free[vi] = polyline_min_distance(system, lines, step=opts.check_step, device=dev) >= margin
    st["validate_straight_s"] = time.perf_counter() - t0
    results: list[PlanResult | None] = [None] * len(a)
    for e in np.nonzero(~valid)[0]:
        results[e] = _failure(reasons[e])
    coll = np.nonzero(valid & ~free)[0]
    jobs = _plan_paths(system, a, b, coll, num_seeds, num_waypoints, iterations, margin, seed, opts, dev, st,
                       results, straight_time)
    t0 = time.perf_counter()
    if jerk:  # no jerk-limited path following: rest-to-rest double-S moves along the shortcut segments
        for job in jobs:
            job.candidates = [("linear", nodes, k) for kind, nodes, k in job.candidates[1::2]]
    lines = [_Job(int(e), [("straight", np.stack([a[e], b[e]]), -1)]) for e in np.nonzero(free)[0]]
    for job, best in zip(lines + jobs, _best_timed(system, lines + jobs, margin, jerk, dt, opts, workers, dev),
                         strict=True):
        if best is not None:
            results[job.index] = _success(best, straight_time[job.index])
    retry = [job for job in jobs if results[job.index] is None]
    for job in lines:
        if results[job.index] is None:
            results[job.index] = _failure("straight line: " + "; ".join(job.tried), straight_free=True,
                                          straight_time=straight_time[job.index])
    _fallback(system, retry, margin, jerk, dt, opts, workers, dev, results, straight_time)
    st["time_verify_s"] = time.perf_counter() - t0
    st.update(pairs=len(a), straight_free=int(free.sum()), colliding=len(coll), invalid=int((~valid).sum()),
              fallback=len(retry), total_s=time.perf_counter() - st.pop("_t0"))
    return results


def _success(best: tuple, straight_time: float) -> PlanResult:
    tr, kind, nodes, md, seed = best
    return PlanResult(True, nodes, tr, tr.duration, kind == "straight", "", straight_time, kind, md, seed)


def _plan_paths(system, a, b, coll, num_seeds, num_waypoints, iterations, margin, seed, opts, dev, st, results,
                straight_time) -> list[_Job]:
    """Optimise, select and shortcut the paths of the colliding pairs ``coll``; failures go into ``results``.

    Returns:
        One job per pair with a free path: splines through the optimised and through the shortcut
        waypoints of its ``opts.candidates`` best free paths; the fallback is the best one's shortcut.
    """
    t0 = time.perf_counter()
    if not len(coll):
        st["optimise_s"] = st["select_s"] = 0.0
        return []
    nodes, sample_md = _optimise(system, a[coll], b[coll], num_seeds, num_waypoints, iterations,
                                 margin + opts.clearance, seed, opts, dev)
    wp.synchronize_device(dev)
    st["optimise_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    chosen, best_md = _select_paths(system, nodes, sample_md, margin, opts.check_step, opts.candidates, dev)
    for i in (i for i in range(len(coll)) if not chosen[i]):
        results[coll[i]] = _failure(f"no collision-free path among {num_seeds} optimised seeds (best min distance "
                                    f"{best_md[i]:.4f} m)", straight_time=straight_time[coll[i]],
                                    min_distance=best_md[i])
    flat = [(i, k) for i in range(len(coll)) for k in chosen[i]]
    shorts = _shortcut(system, [nodes[i, k] for i, k in flat], margin, opts.check_step, opts.shortcut_passes, dev)
    jobs: dict[int, _Job] = {}
    for (i, k), short in zip(flat, shorts, strict=True):
        job = jobs.setdefault(i, _Job(int(coll[i]), [], (short, k)))
        job.candidates += [("spline", nodes[i, k], k), ("spline", short, k)]
    st["select_s"] = time.perf_counter() - t0
    return list(jobs.values())


def _fallback(system, jobs: list[_Job], margin, jerk, dt, opts, workers, dev, results, straight_time) -> None:
    """Second round for pairs whose first candidates failed: a spline through the subdivided shortcut path
    (it hugs the verified segments) and piecewise-linear TOPP-RA along the shortcut path (stops at every
    corner; its segments are verified)."""
    for job in jobs:
        short, k = job.fallback
        job.candidates = [] if jerk else [("spline", _subdivide(short, 3), k), ("linear", short, k)]
    for job, best in zip(jobs, _best_timed(system, jobs, margin, jerk, dt, opts, workers, dev), strict=True):
        if best is not None:
            results[job.index] = _success(best, straight_time[job.index])
        else:
            results[job.index] = _failure("time parameterisation failed: " + "; ".join(job.tried),
                                          straight_time=straight_time[job.index], seed_index=job.fallback[1])


def collision_aware_time(system: DualArmSystem, q0, q1, **kw) -> np.ndarray:
    """Durations of collision-free motions (for data-set labels): (E,) seconds, ``inf`` for failures.

    Args:
        system: The dual-arm system.
        q0, q1: (E, dof) start and goal configurations [rad].
        **kw: Keyword arguments of :func:`plan_collision_free`.
    """
    return np.array([r.duration for r in plan_collision_free(system, q0, q1, **kw)], dtype=np.float64)


@dataclass(eq=False)
class ExecutionTimes:
    """Per row, the straight-line and the collision-free execution time (the paper's Table exp_2).

    Attributes:
        straight: (B,) time [s] of the straight joint line, TOPP-RA under the velocity and
            acceleration limits (``jerk=True``: the exact double-S time), whether or not the line
            collides; ``nan`` where an end is not finite.
        collision_free: (B,) duration [s] of the collision-free trajectory of
            :func:`plan_collision_free`: equal to ``straight`` where the straight line is free, the
            planned detour where it collides, ``nan`` where planning failed (``failed``).
        straight_collides: (B,) the straight line was not certified collision-free: it collides
            (dense check), or an end is unusable (in collision, closer than ``safety_margin``,
            outside the limits, not finite), so the line was not checked.
        failed: (B,) no collision-free trajectory was found (``collision_free`` is ``nan``).
        reasons: Why each failed row failed ("" elsewhere).
        plans: The :class:`PlanResult` of every row (trajectories, paths, methods).
    """

    straight: np.ndarray
    collision_free: np.ndarray
    straight_collides: np.ndarray
    failed: np.ndarray
    reasons: list
    plans: list

    def __len__(self) -> int:
        return len(self.straight)

    def summary(self, rows=None) -> dict:
        """Means over the rows that did not fail (optionally only ``rows``, a (B,) bool mask or indices).

        Returns:
            ``{"rows", "failed", "straight_colliding", "mean_straight_s", "mean_collision_free_s",
            "mean_detour"}``: counts over the selected rows, then means over those of them that did not
            fail (``mean_detour`` = mean of collision_free / straight over rows with straight > 0;
            ``None`` where no row qualifies).
        """
        sel = np.ones(len(self), dtype=bool) if rows is None else np.zeros(len(self), dtype=bool)
        if rows is not None:
            sel[np.asarray(rows)] = True
        ok = sel & ~self.failed
        pos = ok & (self.straight > 0.0)
        return {
            "rows": int(sel.sum()),
            "failed": int((sel & self.failed).sum()),
            "straight_colliding": int((sel & self.straight_collides).sum()),
            "mean_straight_s": float(self.straight[ok].mean()) if ok.any() else None,
            "mean_collision_free_s": float(self.collision_free[ok].mean()) if ok.any() else None,
            "mean_detour": float(np.mean(self.collision_free[pos] / self.straight[pos])) if pos.any() else None,
        }


def execution_times_straight_and_collision_free(system: DualArmSystem, q0, q1, *, workers: int | None = None,
                                                **plan_kw) -> ExecutionTimes:
    """Straight-line and collision-free execution times of the moves ``q0[e] -> q1[e]`` (Table exp_2).

    For evaluating IK solutions: ``q0`` the start configurations, ``q1`` the solutions. The first
    column is what a straight-line time model sees, the second what the robot has to execute.

    Args:
        system: The dual-arm system.
        q0, q1: (B, dof) or (dof,) start and goal configurations [rad] (a single row broadcasts).
        workers: Processes for TOPP-RA (``None``: every core; 1: inline), for both columns.
        **plan_kw: Keyword arguments of :func:`plan_collision_free` (``device``, ``num_seeds``,
            ``safety_margin``, ``jerk``, ...).

    Returns:
        An :class:`ExecutionTimes` (one entry per row, in order). Nothing raises because of one row:
        a row planning fails on has ``failed`` True and ``collision_free`` ``nan``.

    Raises:
        ValueError: bad shapes or batch sizes, bad option values (as :func:`plan_collision_free`).
    """
    from ..time.pool import toppra_times

    a, b = _as_pairs(system, q0, q1)
    plans = plan_collision_free(system, a, b, workers=workers, **plan_kw)
    straight = np.full(len(a), np.nan)
    finite = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if np.any(finite):
        if plan_kw.get("jerk", False):
            # the system's rate limits without its position limits: no row raises for ending just past one
            straight[finite] = execution_time(Limits.of(system), a[finite], b[finite], method="jerk",
                                              device=plan_kw.get("device"))
        else:
            straight[finite] = toppra_times(a[finite], b[finite], system, workers=workers)
    failed = np.array([not r.success for r in plans], dtype=bool)
    free = np.array([r.straight_line_free for r in plans], dtype=bool)
    planned = np.array([r.duration for r in plans], dtype=np.float64)
    collision_free = np.where(failed, np.nan, np.where(free, straight, planned))
    return ExecutionTimes(straight, collision_free, ~free, failed, [r.reason for r in plans], plans)


# ---------------------------------------------------------------------------
# data-set label method
# ---------------------------------------------------------------------------


def _labeler(plan_kw: dict):
    def fn(system, q0, q1, workers):
        res = plan_collision_free(system, q0, q1, workers=workers, **plan_kw)
        ok = np.array([r.success for r in res])
        t = np.array([r.duration if r.success else r.straight_time for r in res], dtype=np.float64)
        t = np.where(np.isfinite(t), t, 0.0)
        extra = dict(plan_success=ok, straight_free=np.array([r.straight_line_free for r in res]),
                     straight_time=np.array([r.straight_time for r in res], dtype=np.float64))
        return t, extra

    return fn


def register_trajopt_labeler(name: str = "trajopt", *, overwrite: bool = True, **plan_kw):
    """Register :func:`plan_collision_free` as a data-set label method (``--labels trajopt``).

    The labels are the planned durations [s]. The data-set format needs finite labels, so a
    pair the planner fails on is labelled with its straight-line closed-form time and marked
    in the extra column ``plan_success`` (False); ``straight_free`` and ``straight_time`` are
    stored beside it. Filter on ``plan_success`` before training.

    Args:
        name: Registry name.
        overwrite: Replace an existing entry of that name.
        **plan_kw: Keyword arguments of :func:`plan_collision_free` (recorded as the label options).

    Returns:
        The registered :class:`~warp_etaik.time.Labeler`.
    """
    kw = {k: v for k, v in plan_kw.items() if k not in ("workers", "stats")}
    options = {k: v for k, v in kw.items() if k not in ("device", "options")}
    if "options" in kw:
        options["options"] = {k: getattr(kw["options"], k) for k in TrajOptOptions.__dataclass_fields__}
    options.setdefault("num_seeds", 8)
    options.setdefault("num_waypoints", 24)
    options.setdefault("iterations", 100)
    return register_labeler(name, _labeler(kw), description="collision-free trajectory optimisation (Warp) + "
                            "TOPP-RA along the path; failures: straight-line time, plan_success False",
                            collision_aware=True, options=options, overwrite=overwrite)
