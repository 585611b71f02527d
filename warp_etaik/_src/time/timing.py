"""Execution time of point-to-point joint motions.

Four ways to time the straight joint-space move ``q0 -> q1`` (rest to rest):

* ``"toppra"`` -- TOPP-RA (``toppra`` 0.6.10) on the straight line with joint
  velocity and acceleration constraints, ``ParametrizeConstAccel`` output
  (the default ``ParametrizeSpline`` overshoots the acceleration limit).
  This is the reference the paper labels its data with.
* ``"closed_form"`` -- the exact time-optimal synchronised trapezoid, which
  TOPP-RA converges to (mean relative difference about 1e-4 at 129 grid
  points); a Warp kernel, microseconds per row.
* ``"jerk"`` -- the exact time-optimal double-S profile on the same line with
  an additional jerk limit (Warp kernel). Exact against Ruckig (equal durations
  to 1e-9 relative in float64, float32 rounding in the kernel), and cheaper
  inside kernels: a few dozen flops per row, differentiable, no library call
  (on one CPU core ``execution_time`` takes under 1 ms for 2,000 rows with the
  kernel, about 50 us per row with Ruckig).
* ``"ruckig"`` -- the same jerk-limited straight move computed by Ruckig
  (``ruckig`` 0.19), the field's standard time-optimal jerk-limited
  point-to-point generator: one Ruckig call per row, on the host.

Ruckig and the straight line: Ruckig's phase synchronisation keeps a
rest-to-rest move on the straight joint line only where the limiting joint's
profile, scaled to every other joint, stays within that joint's limits; where it
does not, Ruckig falls back to time synchronisation: the joints finish together
on a curved path in the largest single-joint minimum time. On 2,000 random
Franka Panda pairs with the Panda's velocity and acceleration limits that
fallback happened for 41 % of the pairs at 500 rad/s^3 per joint and 35 % at
the data sheet's jerk limits (3,750 to 10,000 rad/s^3); there the straight
move takes 1.3 % and 2.0 % longer in the median (at most 9 % and 11 %). The
``"ruckig"`` method keeps the straight line for every pair: it runs Ruckig on
the path coordinate, whose velocity, acceleration and jerk limits are the
tightest joint's along the line (:func:`line_limits`). Its times are Ruckig's
own wherever Ruckig phase-synchronises the joints, and equal ``"jerk"``'s.

Also here: :func:`toppra_time_along_path` (time-parameterise any joint path),
:func:`toppra_times` (process-pool batch labeller for data sets) and the small
:class:`Limits` container for users without a robot system object.

Any object with attributes ``dof`` (int), ``velocity_limits``,
``acceleration_limits`` and ``jerk_limits`` (array-likes of shape (dof,),
``jerk_limits`` may be ``None``) can be passed where a ``system`` is expected.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

from warp_etaik.kernels import time as ktime
from warp_etaik.kernels.time import DEFAULT_EPS, DEFAULT_TEMPERATURE, smooth_time_error_bound

from ..core.sampling import POSITION_LIMIT_TOLERANCE, sample_times
from ..model.system import _check_magnitude

__all__ = [
    "DEFAULT_EPS",
    "DEFAULT_GRIDPOINTS",
    "DEFAULT_TEMPERATURE",
    "POSITION_LIMIT_TOLERANCE",
    "TOPPRA_MIN_MOVE",
    "Limits",
    "TimedTrajectory",
    "chord_knots",
    "execution_time",
    "line_limits",
    "smooth_time_error_bound",
    "tightened_limits",
    "toppra_time_along_path",
    "toppra_times",
]

DEFAULT_GRIDPOINTS = 129
"""Default number of uniform TOPP-RA grid points on a straight line.

TOPP-RA's own automatic choice for a straight line; about 2.5 ms per move on one core and
0.01 % mean (0.03 % max) above the exact closed form on random Panda moves (65 points: 0.04 %).
"""

TOPPRA_MIN_MOVE = 1.0e-9
"""Moves whose largest joint displacement is below this [rad] are timed with the closed form, not TOPP-RA."""

_METHODS = ("toppra", "closed_form", "jerk", "ruckig")


# ---------------------------------------------------------------------------
# data containers
# ---------------------------------------------------------------------------


def _limit_vector(name: str, value, dof: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=np.float64, copy=True).reshape(-1) if value is not None else None
    if arr is None or arr.size == 0:
        raise ValueError(f"{name} limits must be a non-empty (dof,) array")
    if np.ndim(value) > 1:
        raise ValueError(f"{name} limits must be 1-D (dof,), got shape {np.shape(value)}")
    if dof is not None and arr.size != dof:
        raise ValueError(f"{name} limits must have {dof} entries (one per DoF), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} limits must be finite, got {arr}")
    if np.any(arr <= 0.0):
        raise ValueError(f"{name} limits must be positive, got {arr}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Limits:
    """Joint limits of a system for timing.

    Attributes:
        velocity: (dof,) velocity limits [rad/s], positive.
        acceleration: (dof,) acceleration limits [rad/s^2], positive.
        jerk: (dof,) jerk limits [rad/s^3], positive, or ``None``.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray | None = None

    def __post_init__(self) -> None:
        vel = _limit_vector("velocity", self.velocity)
        acc = _limit_vector("acceleration", self.acceleration, vel.size)
        jerk = None if self.jerk is None else _limit_vector("jerk", self.jerk, vel.size)
        object.__setattr__(self, "velocity", vel)
        object.__setattr__(self, "acceleration", acc)
        object.__setattr__(self, "jerk", jerk)

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.velocity.size)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Limits):
            return NotImplemented
        same_jerk = (self.jerk is None and other.jerk is None) or (
            self.jerk is not None and other.jerk is not None and np.array_equal(self.jerk, other.jerk)
        )
        return (
            np.array_equal(self.velocity, other.velocity)
            and np.array_equal(self.acceleration, other.acceleration)
            and same_jerk
        )

    def __hash__(self) -> int:
        jerk = b"" if self.jerk is None else self.jerk.tobytes()
        return hash((self.velocity.tobytes(), self.acceleration.tobytes(), jerk))

    # duck-typing aliases so a Limits can stand in for a system
    @property
    def velocity_limits(self) -> np.ndarray:
        """Alias of :attr:`velocity`."""
        return self.velocity

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Alias of :attr:`acceleration`."""
        return self.acceleration

    @property
    def jerk_limits(self) -> np.ndarray | None:
        """Alias of :attr:`jerk`."""
        return self.jerk

    @classmethod
    def of(cls, system) -> Limits:
        """Limits of a system-like object (attributes ``velocity_limits``, ``acceleration_limits``, ``jerk_limits``).

        Raises:
            ValueError: if the attributes are missing or invalid, or ``system.dof`` disagrees with them.
        """
        if isinstance(system, Limits):
            return system
        try:
            vel = system.velocity_limits
            acc = system.acceleration_limits
        except AttributeError as exc:
            raise ValueError(
                "system must be a Limits or have velocity_limits and acceleration_limits attributes"
            ) from exc
        jerk = getattr(system, "jerk_limits", None)
        lim = cls(_to_numpy(vel), _to_numpy(acc), None if jerk is None else _to_numpy(jerk))
        dof = getattr(system, "dof", None)
        if dof is not None and int(dof) != lim.dof:
            raise ValueError(f"system.dof is {dof} but its limits have {lim.dof} entries")
        return lim


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "numpy") and not isinstance(x, np.ndarray):
        if hasattr(x, "detach"):  # torch
            x = x.detach().cpu()
        x = x.numpy()
    return np.asarray(x, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """A joint trajectory sampled in time.

    Attributes:
        t: (N,) sample times [s], starting at 0, increasing, last one at the end of the motion.
        q: (N, dof) positions [rad].
        qd: (N, dof) velocities [rad/s].
        qdd: (N, dof) accelerations [rad/s^2].
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"t must be a non-empty (N,) array, got shape {t.shape}")
        for name in ("q", "qd", "qdd"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 2 or arr.shape[0] != t.size:
                raise ValueError(f"{name} must have shape ({t.size}, dof), got {arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "t", t)

    @property
    def duration(self) -> float:
        """Duration of the motion [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    def to_joint_trajectory(self, system, *, rate_hz: float = 250.0, tolerance: float = 0.01) -> dict[str, dict]:
        """This trajectory as a controller takes it: per arm, a ``trajectory_msgs/JointTrajectory``-shaped dict.

        Args:
            system: the system it moves (a :class:`~warp_etaik.DualArmSystem`: arms ``"reference"`` and
                ``"tool"``; any other system-like object: one arm ``"arm"``).
            rate_hz: control rate [Hz]; points at ``0, 1/rate_hz, ...`` [s] and exactly at the end.
            tolerance: relative tolerance of the velocity and acceleration limit checks.

        Returns:
            ``{arm: {"joint_names": [...], "points": [{"positions", "velocities", "accelerations",
            "time_from_start"}, ...]}}`` ([rad], [rad/s], [rad/s^2], [s]); see :mod:`warp_etaik.export`.

        Raises:
            ValueError: for a bad ``rate_hz`` or ``tolerance``, or a sample beyond the system's position,
                velocity or acceleration limits (the message names the joint and the time).
        """
        from .export import joint_trajectories

        return joint_trajectories(self, system, rate_hz=rate_hz, tolerance=tolerance)


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _pairs(q0, q1, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate and broadcast ``q0``, ``q1`` to (B, dof) float64."""
    a = np.asarray(_to_numpy(q0), dtype=np.float64)
    b = np.asarray(_to_numpy(q1), dtype=np.float64)
    for name, x in (("q0", a), ("q1", b)):
        if x.ndim not in (1, 2) or x.shape[-1] != dof:
            raise ValueError(f"{name} must have shape ({dof},) or (B, {dof}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} contains NaN or infinite values")
        _check_magnitude(x.reshape(-1, dof), name, lambda k: f"joint {k}")  # 1e39 would overflow float32
    a = a.reshape(-1, dof)
    b = b.reshape(-1, dof)
    if a.shape[0] != b.shape[0]:
        if a.shape[0] == 1:
            a = np.broadcast_to(a, b.shape)
        elif b.shape[0] == 1:
            b = np.broadcast_to(b, a.shape)
        else:
            raise ValueError(f"q0 and q1 have different batch sizes: {a.shape[0]} and {b.shape[0]}")
    return np.ascontiguousarray(a), np.ascontiguousarray(b)




def _check_position_limits(system, **rows: np.ndarray) -> None:
    """Raise ``ValueError`` naming the first joint of ``rows`` (name -> (B, dof)) outside the position limits
    of ``system`` (attributes ``lower`` and ``upper``; objects without them, such as :class:`Limits`, pass)."""
    lower, upper = getattr(system, "lower", None), getattr(system, "upper", None)
    if lower is None or upper is None:
        return
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    names = list(getattr(system, "joint_names", None) or [f"#{k}" for k in range(lo.size)])
    for name, q in rows.items():
        bad = (q < lo - POSITION_LIMIT_TOLERANCE) | (q > hi + POSITION_LIMIT_TOLERANCE)
        if np.any(bad):
            i, k = (int(x[0]) for x in np.nonzero(bad))
            raise ValueError(f"{name} row {i} is outside the joint limits: joint {names[k]!r} = {q[i, k]:.6g}, limits "
                             f"[{lo[k]:.6g}, {hi[k]:.6g}] ({int(np.any(bad, axis=1).sum())} row(s) outside)")


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    return dt


def _check_gridpoints(gridpoints: int) -> int:
    n = int(gridpoints)
    if n < 3 or n != gridpoints:
        raise ValueError(f"gridpoints must be an integer >= 3, got {gridpoints}")
    return n


# ---------------------------------------------------------------------------
# analytic profiles (numpy float64)
# ---------------------------------------------------------------------------


def _taus(delta: np.ndarray, lim: Limits, with_jerk: bool) -> tuple[float, float, float]:
    d = np.abs(delta)
    tau_v = float(np.max(d / lim.velocity))
    tau_a = float(np.max(d / lim.acceleration))
    tau_j = float(np.max(d / lim.jerk)) if with_jerk else 0.0
    return tau_v, tau_a, tau_j


def _trapezoid_segments(tau_v: float, tau_a: float) -> list[tuple[float, float, float]]:
    """Segments ``(duration, start acceleration, jerk)`` of the unit-path trapezoid."""
    if tau_a <= 0.0:
        return []
    u = max(tau_v, math.sqrt(tau_a))
    t_acc = tau_a / u
    a = 1.0 / tau_a
    return [(t_acc, a, 0.0), (u - t_acc, 0.0, 0.0), (t_acc, -a, 0.0)]


def _double_s_segments(tau_v: float, tau_a: float, tau_j: float) -> list[tuple[float, float, float]]:
    """Segments ``(duration, start acceleration, jerk)`` of the unit-path double-S (see ``ktime.double_s_time``)."""
    if tau_a <= 0.0:
        return []
    if 2.0 * tau_j * tau_j <= tau_a**3:
        r = tau_j / tau_a
        tau_p = 0.5 * (r + math.sqrt(r * r + 4.0 * tau_a))
    else:
        tau_p = (4.0 * tau_j) ** (1.0 / 3.0)
    u = max(tau_v, tau_p)
    if u * tau_j <= tau_a * tau_a:
        tj = tau_j / tau_a
        ta = tau_a / u + tj
    else:
        tj = math.sqrt(tau_j / u)
        ta = 2.0 * tj
    jm = 1.0 / tau_j
    tc = max(ta - 2.0 * tj, 0.0)
    tv = max(u - ta, 0.0)
    jerks = [jm, 0.0, -jm, 0.0, -jm, 0.0, jm]
    durs = [tj, tc, tj, tv, tj, tc, tj]
    segs = []
    acc = 0.0
    for dur, jk in zip(durs, jerks, strict=True):
        segs.append((dur, acc, jk))
        acc += jk * dur
    return segs


def _sample_segments(segments, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample a piecewise-constant-jerk profile ``s(t)`` every ``dt`` plus the end point."""
    total = float(sum(seg[0] for seg in segments))
    t = sample_times(total, dt)
    s = np.zeros_like(t)
    sd = np.zeros_like(t)
    sdd = np.zeros_like(t)
    t_start, s0, v0 = 0.0, 0.0, 0.0
    for idx, (dur, a0, jk) in enumerate(segments):
        last = idx == len(segments) - 1
        mask = (t >= t_start) & ((t <= t_start + dur) if last else (t < t_start + dur))
        tau = t[mask] - t_start
        s[mask] = s0 + v0 * tau + 0.5 * a0 * tau**2 + jk * tau**3 / 6.0
        sd[mask] = v0 + a0 * tau + 0.5 * jk * tau**2
        sdd[mask] = a0 + jk * tau
        s0 += v0 * dur + 0.5 * a0 * dur**2 + jk * dur**3 / 6.0
        v0 += a0 * dur + 0.5 * jk * dur**2
        t_start += dur
    return t, s, sd, sdd


def _analytic_trajectory(q0: np.ndarray, q1: np.ndarray, segments, dt: float) -> TimedTrajectory:
    delta = q1 - q0
    t, s, sd, sdd = _sample_segments(segments, dt)
    if not segments:
        s = np.zeros(1)
    else:
        s = np.clip(s, 0.0, 1.0)
        s[-1] = 1.0
    return TimedTrajectory(
        t=t,
        q=q0[None, :] + s[:, None] * delta[None, :],
        qd=sd[:, None] * delta[None, :],
        qdd=sdd[:, None] * delta[None, :],
    )


def _static_trajectory(q: np.ndarray) -> TimedTrajectory:
    z = np.zeros((1, q.size))
    return TimedTrajectory(t=np.zeros(1), q=q[None, :].copy(), qd=z, qdd=z.copy())


# ---------------------------------------------------------------------------
# TOPP-RA
# ---------------------------------------------------------------------------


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


def _closed_form_np(delta: np.ndarray, lim: Limits) -> float:
    tau_v, tau_a, _ = _taus(delta, lim, False)
    if tau_a <= 0.0:
        return 0.0
    u = max(tau_v, math.sqrt(tau_a))
    return u + tau_a / u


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


def tightened_limits(velocity: np.ndarray, acceleration: np.ndarray, ratio_v: float, ratio_a: float,
                     tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Limits divided by the overshoot ratios of a timed path (and a quarter of ``tol`` more), for a re-timing."""
    shrink = 1.0 + 0.25 * tol
    return velocity / (max(ratio_v, 1.0) * shrink), acceleration / (max(ratio_a, 1.0) * shrink)


def _concatenate(parts: list[TimedTrajectory]) -> TimedTrajectory:
    ts, qs, qds, qdds = [], [], [], []
    offset = 0.0
    for idx, part in enumerate(parts):
        sl = slice(0, None) if idx == 0 else slice(1, None)  # drop the duplicated junction sample
        ts.append(part.t[sl] + offset)
        qs.append(part.q[sl])
        qds.append(part.qd[sl])
        qdds.append(part.qdd[sl])
        offset += part.duration
    return TimedTrajectory(t=np.concatenate(ts), q=np.concatenate(qs), qd=np.concatenate(qds), qdd=np.concatenate(qdds))


# ---------------------------------------------------------------------------
# batch labeller (process pool)
# ---------------------------------------------------------------------------


def _toppra_chunk(args) -> np.ndarray:
    q0, q1, vel, acc, gridpoints = args
    solver = _Toppra(vel, acc, gridpoints)
    out = np.empty(q0.shape[0], dtype=np.float64)
    for i in range(q0.shape[0]):
        out[i] = solver.line_time(q0[i], q1[i])
    return out


def _pool_worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent (which stops the pool) and, on Linux, die with it even when it
    is killed (``PR_SET_PDEATHSIG``), instead of finishing their chunk and printing broken-pipe tracebacks."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass


def worker_pool(n: int, context: str | None = None):
    """A ``multiprocessing`` pool of ``n`` label workers (fork on Linux) that stop with their parent."""
    return mp.get_context(context or _default_context()).Pool(n, initializer=_pool_worker_init)


def _default_context() -> str:
    if sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods():
        return "fork"
    return "spawn"


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def toppra_times(
    q0,
    q1,
    limits,
    *,
    workers: int | None = None,
    chunk: int = 256,
    gridpoints: int = DEFAULT_GRIDPOINTS,
    context: str | None = None,
) -> np.ndarray:
    """TOPP-RA times of many straight moves on a process pool (data-set labelling).

    Args:
        q0: (B, dof) or (dof,) start configurations [rad].
        q1: (B, dof) or (dof,) goal configurations [rad] (a single row broadcasts).
        limits: a :class:`Limits` or any system-like object.
        workers: number of processes; ``None`` uses every core available to this
            process, ``1`` runs inline without a pool.
        chunk: moves per task.
        gridpoints: uniform TOPP-RA grid points per move.
        context: multiprocessing start method (``"fork"``, ``"spawn"``, ``"forkserver"``);
            default ``"fork"`` on Linux (safe from a CLI without a ``__main__`` guard),
            ``"spawn"`` elsewhere.

    Returns:
        (B,) float64 execution times [s]; moves below :data:`TOPPRA_MIN_MOVE` and
        moves TOPP-RA fails on get the closed-form time (the latter with a warning).

    Raises:
        ValueError: on bad shapes, NaN, bad limits or options.
    """
    lim = Limits.of(limits)
    a, b = _pairs(q0, q1, lim.dof)
    gridpoints = _check_gridpoints(gridpoints)
    if int(chunk) < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    chunk = int(chunk)
    n_workers = _cpu_count() if workers is None else int(workers)
    if n_workers < 1:
        raise ValueError(f"workers must be >= 1 or None, got {workers}")
    batch = a.shape[0]
    if batch == 0:
        return np.zeros(0)
    tasks = [
        (a[i : i + chunk], b[i : i + chunk], lim.velocity, lim.acceleration, gridpoints) for i in range(0, batch, chunk)
    ]
    n_workers = min(n_workers, len(tasks))
    if n_workers == 1:
        return np.concatenate([_toppra_chunk(task) for task in tasks])
    with worker_pool(n_workers, context) as pool:
        results = pool.map(_toppra_chunk, tasks, chunksize=1)
    return np.concatenate(results)


# ---------------------------------------------------------------------------
# Ruckig
# ---------------------------------------------------------------------------


def line_limits(delta: np.ndarray, lim: Limits) -> tuple[float, float, float, float]:
    """Length and limits of the straight move ``delta`` on its path coordinate.

    The path coordinate is ``s`` in ``[0, L]`` with ``L = max_k |delta_k|`` and ``q = q0 + s * delta / L``,
    so every joint moves by the fraction ``|delta_k| / L`` <= 1 of ``s``.

    Args:
        delta: (dof,) joint displacement [rad], not all zero.
        lim: the joint limits; ``lim.jerk`` must not be ``None``.

    Returns:
        ``(L, v, a, j)``: the length [rad] and the velocity [rad/s], acceleration [rad/s^2] and jerk
        [rad/s^3] limits of ``s`` (the tightest joint's along the line).
    """
    length = float(np.max(np.abs(delta)))
    u = np.abs(delta) / length
    moving = u > 0.0
    return (length, float(np.min(lim.velocity[moving] / u[moving])),
            float(np.min(lim.acceleration[moving] / u[moving])), float(np.min(lim.jerk[moving] / u[moving])))


class _Ruckig:
    """Ruckig on the path coordinate of straight rest-to-rest moves (one generator, reused)."""

    def __init__(self, lim: Limits):
        import ruckig

        self._ruckig = ruckig
        self.limits = lim
        self._otg = ruckig.Ruckig(1)
        self._inp = ruckig.InputParameter(1)
        self._traj = ruckig.Trajectory(1)

    def line(self, delta: np.ndarray):
        """The Ruckig trajectory of ``s`` for the move ``delta`` and its length ``L`` [rad]; ``(None, 0.0)`` for a
        zero move. Raises ``RuntimeError`` if Ruckig rejects the input (limits from a validated :class:`Limits`
        never are)."""
        if not np.any(delta != 0.0):
            return None, 0.0
        length, v, a, j = line_limits(delta, self.limits)
        inp = self._inp
        inp.current_position, inp.target_position = [0.0], [length]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
        result = self._otg.calculate(inp, self._traj)
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise RuntimeError(f"Ruckig failed ({result}) on a move of {length:.6g} rad")
        return self._traj, length

    def line_time(self, delta: np.ndarray) -> float:
        """Duration [s] of the straight move ``delta`` (0 for a zero move)."""
        traj, _ = self.line(delta)
        return 0.0 if traj is None else float(traj.duration)

    def line_trajectory(self, q0: np.ndarray, q1: np.ndarray, dt: float) -> TimedTrajectory:
        """The straight move ``q0 -> q1`` sampled every ``dt`` [s] from Ruckig's profile, end point included."""
        delta = q1 - q0
        traj, length = self.line(delta)
        if traj is None:
            return _static_trajectory(q0)
        t = sample_times(float(traj.duration), dt)
        s = np.array([[x[0] for x in traj.at_time(float(ti))] for ti in t])  # (N, 3): s, sd, sdd
        u = delta / length
        s[:, 0] = np.clip(s[:, 0], 0.0, length)
        s[-1, 0] = length
        out = TimedTrajectory(t=t, q=q0[None, :] + s[:, :1] * u[None, :], qd=s[:, 1:2] * u[None, :],
                              qdd=s[:, 2:3] * u[None, :])
        out.q[-1] = q1
        return out


# ---------------------------------------------------------------------------
# public entry point
# ---------------------------------------------------------------------------


def _kernel_times(delta: np.ndarray, lim: Limits, method: str, device) -> np.ndarray:
    dev = wp.get_device(device)
    batch, dof = delta.shape
    # The kernels see q0 = 0 and q1 = q1 - q0 (differences taken in float64): exact d_k up to
    # float32 rounding of d_k itself, even for tiny moves far from the origin.
    zeros = wp.zeros((batch, dof), dtype=wp.float32, device=dev)
    d = wp.array(delta.astype(np.float32), dtype=wp.float32, device=dev)
    vel = wp.array(lim.velocity.astype(np.float32), dtype=wp.float32, device=dev)
    acc = wp.array(lim.acceleration.astype(np.float32), dtype=wp.float32, device=dev)
    out = wp.empty(batch, dtype=wp.float32, device=dev)
    if method == "closed_form":
        wp.launch(ktime.closed_form_time, dim=batch, inputs=[zeros, d, vel, acc], outputs=[out], device=dev)
    else:
        jerk = wp.array(lim.jerk.astype(np.float32), dtype=wp.float32, device=dev)
        wp.launch(ktime.jerk_time, dim=batch, inputs=[zeros, d, vel, acc, jerk], outputs=[out], device=dev)
    return out.numpy().astype(np.float64)


def execution_time(
    system,
    q0,
    q1,
    *,
    method: str = "toppra",
    return_trajectory: bool = False,
    dt: float = 0.01,
    device=None,
    gridpoints: int = DEFAULT_GRIDPOINTS,
):
    """Execution time of the straight rest-to-rest joint moves ``q0 -> q1``.

    Args:
        system: a :class:`Limits` or any object with ``dof``, ``velocity_limits``,
            ``acceleration_limits`` and ``jerk_limits`` ((dof,) arrays).
        q0: (B, dof) or (dof,) start configurations [rad].
        q1: (B, dof) or (dof,) goal configurations [rad]; a single row broadcasts
            against a batch.
        method: ``"toppra"`` (TOPP-RA, inline; see :func:`toppra_times` for a process
            pool), ``"closed_form"`` (exact trapezoid, Warp kernel), ``"jerk"``
            (exact double-S with the system's jerk limits, Warp kernel) or ``"ruckig"``
            (Ruckig's time-optimal jerk-limited move on the straight line, float64,
            one call per row on the host; see the module docstring).
        return_trajectory: also return one :class:`TimedTrajectory` per row (TOPP-RA
            output for ``"toppra"``, Ruckig's profile for ``"ruckig"``, the analytic
            profile for the other methods).
        dt: trajectory sampling period [s] (the end point is always included).
        device: Warp device for the kernels (``None``: Warp's default device).
        gridpoints: uniform TOPP-RA grid points per move.

    Returns:
        (B,) float64 times [s] (B = 1 for two 1-D inputs); exactly 0 for zero moves.
        With ``return_trajectory=True`` a tuple ``(times, trajectories)``.
        Kernel methods compute in float32 (relative error about 1e-7). TOPP-RA times
        exceed the exact closed form by about 1e-4 relative at 129 grid points;
        moves below :data:`TOPPRA_MIN_MOVE` get the closed form.

    Raises:
        ValueError: on bad shapes, DoF mismatch, NaN, a joint value beyond
            :data:`~warp_etaik.system.MAX_MAGNITUDE`, non-positive limits, unknown
            ``method``, ``"jerk"`` or ``"ruckig"`` without jerk limits, non-positive ``dt``, or, for a
            ``system`` with position limits (``lower``, ``upper``: a
            :class:`~warp_etaik.DualArmSystem`), a start or goal more than
            :data:`POSITION_LIMIT_TOLERANCE` outside them (the message names the joint).
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    lim = Limits.of(system)
    a, b = _pairs(q0, q1, lim.dof)
    _check_position_limits(system, q0=a, q1=b)
    dt = _check_dt(dt)
    gridpoints = _check_gridpoints(gridpoints)
    if method in ("jerk", "ruckig") and lim.jerk is None:
        raise ValueError(f"method={method!r} needs jerk limits (system.jerk_limits is None)")
    batch = a.shape[0]
    delta = b - a
    if method == "toppra":
        solver = _Toppra(lim.velocity, lim.acceleration, gridpoints)
        if return_trajectory:
            trajs = [_toppra_line_trajectory(solver, a[i], b[i], dt) for i in range(batch)]
            return np.array([tr.duration for tr in trajs], dtype=np.float64), trajs
        return np.array([solver.line_time(a[i], b[i]) for i in range(batch)], dtype=np.float64)
    if method == "ruckig":
        otg = _Ruckig(lim)
        if return_trajectory:
            trajs = [otg.line_trajectory(a[i], b[i], dt) for i in range(batch)]
            return np.array([tr.duration for tr in trajs], dtype=np.float64), trajs
        return np.array([otg.line_time(delta[i]) for i in range(batch)], dtype=np.float64)

    times = _kernel_times(delta, lim, method, device) if batch > 0 else np.zeros(0)
    times[np.all(delta == 0.0, axis=1)] = 0.0
    if not return_trajectory:
        return times
    trajs = []
    for i in range(batch):
        tau_v, tau_a, tau_j = _taus(delta[i], lim, method == "jerk")
        segs = _double_s_segments(tau_v, tau_a, tau_j) if method == "jerk" else _trapezoid_segments(tau_v, tau_a)
        trajs.append(_analytic_trajectory(a[i], b[i], segs, dt) if segs else _static_trajectory(a[i]))
    return times, trajs
