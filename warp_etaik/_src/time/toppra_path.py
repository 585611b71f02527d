"""TOPP-RA (the ``toppra`` package) along one joint path: the straight line or any waypoint path, with joint velocity
and acceleration limits.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..core.sampling import sample_times
from .limits import Limits, _to_numpy
from .profiles import _closed_form_np, _taus, _trapezoid_segments
from .trajectory import TimedTrajectory, _analytic_trajectory, _check_dt, _concatenate, _static_trajectory

__all__ = ["DEFAULT_GRIDPOINTS", "TOPPRA_MIN_MOVE", "chord_knots", "toppra_time_along_path"]


DEFAULT_GRIDPOINTS = 129
"""Default number of uniform TOPP-RA grid points on a straight line.

TOPP-RA's own automatic choice for a straight line; about 2.5 ms per move on one core and
0.01 % mean (0.03 % max) above the exact closed form on random Panda moves (65 points: 0.04 %).
"""


TOPPRA_MIN_MOVE = 1.0e-9
"""Moves whose largest joint displacement is below this [rad] are timed with the closed form, not TOPP-RA."""


def _check_gridpoints(gridpoints: int) -> int:
    n = int(gridpoints)
    if n < 3 or n != gridpoints:
        raise ValueError(f"gridpoints must be an integer >= 3, got {gridpoints}")
    return n


class _Toppra:
    """TOPP-RA for one set of limits; constraints are built once and reused."""

    def __init__(self, velocity: np.ndarray, acceleration: np.ndarray, gridpoints: int = DEFAULT_GRIDPOINTS):
        import toppra.algorithm as talgo
        import toppra.constraint as tcon
        import toppra.interpolator as tinterp

        self._algo = talgo
        self._ok = talgo.ParameterizationReturnCode.Ok
        self._interp = tinterp
        self.velocity = np.asarray(velocity, dtype=np.float64)
        self.acceleration = np.asarray(acceleration, dtype=np.float64)
        self.gridpoints = int(gridpoints)
        self.limits = Limits(self.velocity, self.acceleration)
        self._unit_grid = np.linspace(0.0, 1.0, self.gridpoints)
        self._constraints = [
            tcon.JointVelocityConstraint(self.velocity),
            tcon.JointAccelerationConstraint(self.acceleration),
        ]

    def _instance(self, path, grid):
        return self._algo.TOPPRA(
            self._constraints, path, gridpoints=grid, solver_wrapper="seidel", parametrizer="ParametrizeConstAccel"
        )

    def _solve(self, path, grid):
        return self._instance(path, grid).compute_trajectory(0.0, 0.0)

    def _line_instance(self, q0: np.ndarray, q1: np.ndarray):
        # The path parameter runs over [0, L] with L = max(tau_v, sqrt(tau_a)) [s] (the closed-form
        # cruise/peak time) instead of [0, 1]: the duration is invariant under this rescaling, but it
        # keeps the path velocity of order 1. On [0, 1] TOPP-RA returns None for moves of 1e-7 to
        # 1e-5 rad and fails now and then up to 1e-3 rad (2 of 400 random Panda moves at 1e-3 rad).
        d = np.abs(q1 - q0)
        scale = max(float(np.max(d / self.velocity)), math.sqrt(float(np.max(d / self.acceleration))))
        path = self._interp.SplineInterpolator([0.0, scale], np.vstack([q0, q1]))
        return self._instance(path, self._unit_grid * scale)

    def line(self, q0: np.ndarray, q1: np.ndarray):
        """Time-optimal parametrisation (toppra trajectory) of the straight line, or ``None`` if TOPP-RA fails."""
        return self._line_instance(q0, q1).compute_trajectory(0.0, 0.0)

    def line_duration(self, q0: np.ndarray, q1: np.ndarray) -> float | None:
        """Duration [s] of :meth:`line` without building the trajectory object, or ``None`` if TOPP-RA fails.

        Same formula as ``ParametrizeConstAccel``: ``sum 2 (s_{i+1} - s_i) / (sd_i + sd_{i+1})``.
        """
        inst = self._line_instance(q0, q1)
        inst.compute_parameterization(0.0, 0.0)
        data = inst.problem_data
        if data.return_code != self._ok:
            return None
        ss = np.asarray(data.gridpoints, dtype=np.float64)
        sd = np.asarray(data.sd_vec, dtype=np.float64)
        return float(np.sum(2.0 * np.diff(ss) / (sd[:-1] + sd[1:])))

    def line_time(self, q0: np.ndarray, q1: np.ndarray) -> float:
        """Duration [s] of the straight move; closed form below :data:`TOPPRA_MIN_MOVE` or if TOPP-RA fails."""
        delta = q1 - q0
        dmax = float(np.max(np.abs(delta)))
        if dmax < TOPPRA_MIN_MOVE:
            return _closed_form_np(delta, self.limits)
        duration = self.line_duration(q0, q1)
        if duration is None:
            warnings.warn(
                f"TOPP-RA failed on a move of {dmax:.3g} rad; using the closed-form time instead",
                RuntimeWarning,
                stacklevel=3,
            )
            return _closed_form_np(delta, self.limits)
        return duration


def _sample_toppra(traj, dt: float) -> TimedTrajectory:
    total = float(traj.duration)
    t = sample_times(total, dt)
    return TimedTrajectory(t=t, q=np.asarray(traj(t)), qd=np.asarray(traj(t, 1)), qdd=np.asarray(traj(t, 2)))


def _toppra_line_trajectory(solver: _Toppra, q0: np.ndarray, q1: np.ndarray, dt: float) -> TimedTrajectory:
    delta = q1 - q0
    dmax = float(np.max(np.abs(delta)))
    lim = solver.limits
    if dmax == 0.0:
        return _static_trajectory(q0)
    traj = solver.line(q0, q1) if dmax >= TOPPRA_MIN_MOVE else None
    if traj is None:
        if dmax >= TOPPRA_MIN_MOVE:
            warnings.warn(
                f"TOPP-RA failed on a move of {dmax:.3g} rad; using the closed-form profile instead",
                RuntimeWarning,
                stacklevel=3,
            )
        tau_v, tau_a, _ = _taus(delta, lim, False)
        return _analytic_trajectory(q0, q1, _trapezoid_segments(tau_v, tau_a), dt)
    out = _sample_toppra(traj, dt)
    # pin the end points exactly
    out.q[0] = q0
    out.q[-1] = q1
    return out


def toppra_time_along_path(
    path,
    limits,
    *,
    dt: float = 0.01,
    interpolation: str = "linear",
    gridpoints: int = DEFAULT_GRIDPOINTS,
) -> TimedTrajectory:
    """Time-parameterise a joint path with TOPP-RA, rest to rest.

    Args:
        path: (N, dof) waypoints [rad], N >= 1. Repeated consecutive waypoints are dropped.
        limits: a :class:`Limits` or any system-like object (see module docstring).
        dt: sampling period of the returned trajectory [s] (the end point is always included).
        interpolation: ``"linear"`` follows the piecewise-linear path exactly, stopping at
            every interior waypoint (each segment is a time-optimal straight move, so the
            duration is the sum of the segment times); ``"spline"`` passes a cubic spline
            (not-a-knot) through the waypoints, parameterised by the time each chord takes
            at full velocity, and times it in one TOPP-RA run (faster motion, but the path
            leaves the straight segments between waypoints).
        gridpoints: grid points per straight segment (``"linear"``) or the minimum number of
            grid points (``"spline"``; more are added where the spline bends).

    Returns:
        The sampled trajectory; a single sample if the path does not move.

    Raises:
        ValueError: on bad shapes, NaN, bad limits, ``dt`` or ``interpolation``.
        RuntimeError: if TOPP-RA fails on the spline path.
    """
    lim = Limits.of(limits)
    dt = _check_dt(dt)
    gridpoints = _check_gridpoints(gridpoints)
    if interpolation not in ("linear", "spline"):
        raise ValueError(f"interpolation must be 'linear' or 'spline', got {interpolation!r}")
    pts = np.asarray(_to_numpy(path), dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != lim.dof or pts.shape[0] < 1:
        raise ValueError(f"path must have shape (N, {lim.dof}) with N >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("path contains NaN or infinite values")
    pts = distinct_waypoints(pts)
    if pts.shape[0] == 1:
        return _static_trajectory(pts[0])
    solver = _Toppra(lim.velocity, lim.acceleration, gridpoints)
    if interpolation == "linear" or pts.shape[0] == 2:
        parts = [_toppra_line_trajectory(solver, pts[i], pts[i + 1], dt) for i in range(pts.shape[0] - 1)]
        return _concatenate(parts)

    import toppra.interpolator as tinterp

    ss = chord_knots(pts, lim.velocity)
    spline = tinterp.SplineInterpolator(ss, pts)
    grid = tinterp.propose_gridpoints(spline, max_err_threshold=1e-4, min_nb_points=gridpoints)
    traj = solver._solve(spline, grid)
    if traj is None:
        raise RuntimeError("TOPP-RA failed to parameterise the spline path")
    out = _sample_toppra(traj, dt)
    out.q[0] = pts[0]
    out.q[-1] = pts[-1]
    return out


#: Consecutive waypoints closer than this [rad, largest joint difference] are one waypoint.
WAYPOINT_TOLERANCE = 1e-9


def distinct_waypoints(pts: np.ndarray, tol: float = WAYPOINT_TOLERANCE) -> np.ndarray:
    """``(N, dof)`` waypoints without the ones within ``tol`` [rad] of their predecessor.

    The last waypoint is kept exactly (it replaces the kept one it is close to), so a path still ends
    where it was asked to, unless all its waypoints are within ``tol`` of each other: then the first
    alone is returned (a path that does not move).
    """
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.max(np.abs(np.diff(pts, axis=0)), axis=1) > tol
    kept = np.nonzero(keep)[0]
    if kept[-1] != len(pts) - 1 and len(kept) > 1:
        kept[-1] = len(pts) - 1
    return pts[kept]


def chord_knots(pts: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(N,) spline parameter of (N, dof) waypoints [s]: the cumulative time each chord takes at full velocity."""
    chord = np.max(np.abs(np.diff(pts, axis=0)) / velocity[None, :], axis=1)
    return np.concatenate([[0.0], np.cumsum(chord)])
