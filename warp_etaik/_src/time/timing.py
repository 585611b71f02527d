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

Beside it in this layer: ``toppra_path.py`` (:func:`toppra_time_along_path`, time-parameterise any joint
path), ``pool.py`` (:func:`toppra_times`, the process-pool batch labeller for data sets), ``limits.py`` (the small
:class:`Limits` container for users without a robot system object), ``trajectory.py``, ``profiles.py`` and
``ruckig_move.py``.

Any object with attributes ``dof`` (int), ``velocity_limits``,
``acceleration_limits`` and ``jerk_limits`` (array-likes of shape (dof,),
``jerk_limits`` may be ``None``) can be passed where a ``system`` is expected.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warp_etaik.kernels import time as ktime
from warp_etaik.kernels.time import DEFAULT_EPS, DEFAULT_TEMPERATURE, smooth_time_error_bound

from ..core.sampling import POSITION_LIMIT_TOLERANCE
from ..model.system import _check_magnitude
from .limits import Limits, _to_numpy
from .profiles import _double_s_segments, _taus, _trapezoid_segments
from .ruckig_move import _Ruckig
from .toppra_path import DEFAULT_GRIDPOINTS, _check_gridpoints, _Toppra, _toppra_line_trajectory
from .trajectory import _analytic_trajectory, _check_dt, _static_trajectory

__all__ = [
    "DEFAULT_EPS",
    "DEFAULT_TEMPERATURE",
    "POSITION_LIMIT_TOLERANCE",
    "execution_time",
    "smooth_time_error_bound",
]


_METHODS = ("toppra", "closed_form", "jerk", "ruckig")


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
            :data:`~warp_etaik._src.model.system.MAX_MAGNITUDE`, non-positive limits, unknown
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
