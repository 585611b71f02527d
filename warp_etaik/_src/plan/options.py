"""The planner's options (:class:`TrajOptOptions`) and its result for one start-goal pair (:class:`PlanResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..time.trajectory import TimedTrajectory

__all__ = ["PlanResult", "TrajOptOptions"]


@dataclass(frozen=True)
class TrajOptOptions:
    """Settings of :func:`plan_collision_free` beyond its keyword arguments.

    Attributes:
        clearance: Extra clearance [m] the optimiser's collision cost keeps beyond
            ``safety_margin`` (a cushion for the straight segments between collision points).
        w_collision: Collision weight [cost / m] of each collision point.
        w_smooth: Weight of the smoothness cost [cost / s^2] (``(W + 1) sum_k |dq_k|^2_M``,
            equal to ``|q1 - q0|^2_M`` on the straight line).
        beta: Hinge smoothing width of the collision cost [m].
        substeps: Collision points per segment (2: midpoint and end point).
        seed_scale: Amplitude of the via-point seeds, as a fraction of each joint's half range.
        line_search_scales: Step scales the parallel line search tries.
        history: L-BFGS memory.
        max_step: Largest change of one waypoint joint per L-BFGS iteration [rad].
        check_step: Dense-check resolution [rad] of the largest joint motion.
        limit_tolerance: Relative tolerance of the velocity / acceleration / jerk check of
            timed samples (TOPP-RA enforces its constraints on a grid; between grid points
            a spline path can exceed them slightly).
        shortcut_passes: Passes of the waypoint-removal shortcut (0 disables it).
        limit_margin: The optimised waypoints stay this far [rad] inside the position limits (at
            most a quarter of each range), so that splines through them do not overshoot the limits.
        candidates: Free optimised paths per pair that are time-parameterised (fastest first by
            :func:`estimated_time`); the fastest verified trajectory wins.
        gridpoints: TOPP-RA grid points (per segment for straight lines).
        timing: Who time-parameterises the spline candidates: ``"warp"`` (the batched TOPP-RA
            kernel of :mod:`warp_etaik.time`, one launch for all candidates) or ``"toppra"`` (the
            ``toppra`` package on the process pool, the reference). Straight lines and the
            piecewise-linear fallback always use ``toppra``.
        spline_subdivisions: Grid steps per spline interval of the Warp TOPP-RA (at least
            ``gridpoints`` in all).
        max_points: Largest number of collision points of one optimisation batch (trial
            rows x points per row); more pairs are split into several batches (bounds the
            device memory to about 4 KB per point).
    """

    clearance: float = 0.02
    w_collision: float = 1000.0
    w_smooth: float = 500.0
    beta: float = 0.005
    substeps: int = 2
    seed_scale: float = 0.5
    line_search_scales: tuple = (0.05, 0.2, 0.5, 1.0)
    history: int = 6
    max_step: float = 0.2
    check_step: float = 0.01
    limit_tolerance: float = 0.005
    shortcut_passes: int = 8
    limit_margin: float = 0.05
    candidates: int = 2
    gridpoints: int = 129
    timing: str = "warp"
    spline_subdivisions: int = 16
    max_points: int = 1 << 21

    def __post_init__(self):
        for name in ("clearance", "w_collision", "w_smooth", "beta", "seed_scale", "max_step", "check_step",
                     "limit_tolerance", "limit_margin"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"TrajOptOptions.{name} must be finite and >= 0, got {v}")
        for name in ("max_step", "check_step", "beta"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"TrajOptOptions.{name} must be > 0")
        for name, lo in (("substeps", 1), ("history", 1), ("shortcut_passes", 0), ("candidates", 1), ("gridpoints", 3),
                         ("max_points", 1), ("spline_subdivisions", 1)):
            v = getattr(self, name)
            if int(v) != v or v < lo:
                raise ValueError(f"TrajOptOptions.{name} must be an integer >= {lo}, got {v}")
        if self.timing not in ("warp", "toppra"):
            raise ValueError(f"TrajOptOptions.timing must be 'warp' or 'toppra', got {self.timing!r}")
        scales = tuple(float(s) for s in self.line_search_scales)
        if not scales or any(not (s > 0.0 and math.isfinite(s)) for s in scales):
            raise ValueError(f"TrajOptOptions.line_search_scales must be positive, got {self.line_search_scales}")
        object.__setattr__(self, "line_search_scales", scales)


@dataclass(eq=False)
class PlanResult:
    """The answer for one start-goal pair.

    Attributes:
        success: A verified collision-free, limit-respecting trajectory was found.
        path: (N, dof) joint path [rad] from q0 to q1 (the straight line: N = 2); the
            trajectory follows it exactly for ``method`` ``"straight"`` / ``"linear"`` and
            as a cubic spline through it for ``"spline"``; ``None`` on failure.
        trajectory: The timed trajectory (samples every ``dt`` plus the end), or ``None``.
        duration: Its duration [s]; ``inf`` on failure.
        straight_line_free: Whether the straight line q0 -> q1 was already collision-free (False
            where it was not checked: invalid inputs).
        reason: Why it failed ("" on success).
        straight_time: Closed-form time of the straight line [s] (TOPP-RA agrees within 0.02%),
            for detour ratios; ``nan`` for invalid inputs.
        method: ``"straight"``, ``"spline"`` or ``"linear"`` ("" on failure).
        min_distance: Smallest signed distance [m] along the returned trajectory (dense), or
            of the best candidate on failure (``nan`` if never checked).
        seed_index: Which optimisation seed the path came from (-1: straight line / none).
    """

    success: bool
    path: np.ndarray | None
    trajectory: TimedTrajectory | None
    duration: float
    straight_line_free: bool
    reason: str = ""
    straight_time: float = float("nan")
    method: str = ""
    min_distance: float = float("nan")
    seed_index: int = -1


def _failure(reason: str, *, straight_free: bool = False, straight_time: float = float("nan"),
             min_distance: float = float("nan"), seed_index: int = -1) -> PlanResult:
    return PlanResult(False, None, None, math.inf, straight_free, reason, straight_time, "", min_distance,
                      seed_index)
