"""Batched TOPP-RA on Warp: time-optimal rest-to-rest trajectories along many spline paths at once.

:func:`toppra_splines` does what ``toppra_time_along_path(nodes, limits, interpolation="spline")``
(``toppra`` 0.6 on one CPU core per path) does, for a whole batch of paths in one kernel launch
(``kernels/toppra.py``, one thread per path, float64):

* the path is the cubic spline through the waypoints (``scipy`` ``CubicSpline``, not-a-knot, the
  interpolator ``toppra.SplineInterpolator`` builds), parameterised by the time each chord takes at
  full velocity;
* the grid has ``gridpoints`` points at least, spread evenly over the spline's knot intervals
  (``subdivisions`` points per interval at least), instead of ``toppra``'s adaptive
  ``propose_gridpoints``;
* joint velocity and acceleration limits in ``toppra``'s interpolation discretisation, the
  backward (controllable sets) and forward passes of the reachability algorithm, and the
  constant-acceleration parameterisation between grid points (``ParametrizeConstAccel``);
* the trajectory is sampled every ``dt``; where the samples exceed a limit by more than
  ``tolerance`` (the constraints hold on the grid only), the path is timed again with that limit
  divided by the overshoot (``retries`` times at most), as the CPU path does.

Durations agree with ``toppra`` within its own grid error (``tests/test_trajopt.py`` compares
them on random splines). Used by :func:`warp_etaik.plan_collision_free` for its spline
candidates, where one call replaces thousands of ``toppra`` runs on a process pool.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ...kernels.toppra import toppra_kernel
from ..core.sampling import sample_times
from .limits import Limits, tightened_limits
from .toppra_path import chord_knots, distinct_waypoints
from .trajectory import TimedTrajectory

__all__ = ["SplinePath", "spline_path", "toppra_splines"]


class SplinePath:
    """A cubic spline through joint waypoints, parameterised by chord time.

    Attributes:
        nodes: (N, dof) waypoints [rad], consecutive repeats dropped
            (:func:`~warp_etaik._src.time.toppra_path.distinct_waypoints`).
        knots: (N,) path parameter at the waypoints [s] (cumulative chord time at full velocity).
        spline: The ``scipy.interpolate.CubicSpline`` (``None`` for a single waypoint or a bad spline).
        bad: scipy could not build the spline (waypoints that differ by round-off only).
    """

    def __init__(self, nodes: np.ndarray, velocity: np.ndarray):
        from scipy.interpolate import CubicSpline

        self.nodes = distinct_waypoints(np.asarray(nodes, dtype=np.float64))
        self.knots = chord_knots(self.nodes, velocity)
        self.spline = None
        self.bad = False
        if len(self.nodes) > 1:
            try:
                self.spline = CubicSpline(self.knots, self.nodes, bc_type="not-a-knot")
            except ValueError:  # knots not strictly increasing after round-off
                self.bad = True

    @property
    def length(self) -> float:
        """Range of the path parameter [s]."""
        return float(self.knots[-1])

    def grid(self, gridpoints: int, subdivisions: int) -> np.ndarray:
        """Grid over the parameter: every knot interval split into the same number of equal steps."""
        m = max(int(subdivisions), math.ceil((gridpoints - 1) / max(1, len(self.knots) - 1)))
        f = np.arange(m) / m
        inner = self.knots[:-1, None] + f[None, :] * np.diff(self.knots)[:, None]
        return np.append(inner.ravel(), self.knots[-1])


def spline_path(nodes, limits) -> SplinePath:
    """The spline of ``nodes`` (``(N, dof)`` [rad]) with chords timed at ``limits``' velocities."""
    lim = Limits.of(limits)
    pts = np.asarray(nodes, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != lim.dof or len(pts) < 1:
        raise ValueError(f"path must have shape (N, {lim.dof}) with N >= 1, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("path contains NaN or infinite values")
    return SplinePath(pts, lim.velocity)


def _solve(paths: list[SplinePath], grids: list[np.ndarray], vel: np.ndarray, acc: np.ndarray, device):
    """One launch: (durations (P,), per-path sd^2 on its grid)."""
    counts = np.array([len(g) if p.spline is not None else 1 for p, g in zip(paths, grids, strict=True)])
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    dof = vel.shape[1]
    ss = np.zeros(start[-1])
    qs = np.zeros((start[-1], dof))
    qss = np.zeros((start[-1], dof))
    for k, (p, g) in enumerate(zip(paths, grids, strict=True)):
        sl = slice(start[k], start[k + 1])
        if p.spline is None:
            continue
        ss[sl] = g
        qs[sl] = p.spline(g, 1)
        qss[sl] = p.spline(g, 2)
    dev = wp.get_device(device)
    inputs = [wp.array(a, dtype=wp.float64, device=dev) for a in (ss, qs, qss)]
    inputs.insert(3, wp.array(start, dtype=wp.int32, device=dev))
    inputs += [wp.array(a, dtype=wp.float64, device=dev) for a in (vel, acc)]
    hi, x = (wp.zeros(len(ss), dtype=wp.float64, device=dev) for _ in range(2))
    dur = wp.zeros(len(paths), dtype=wp.float64, device=dev)
    wp.launch(toppra_kernel, dim=len(paths), inputs=inputs, outputs=[hi, x, dur], device=dev)
    xs = x.numpy()
    return dur.numpy(), [np.maximum(xs[start[k]:start[k + 1]], 0.0) for k in range(len(paths))]


def _sample(path: SplinePath, grid: np.ndarray, x: np.ndarray, dt: float) -> TimedTrajectory:
    """Sample the constant-acceleration parameterisation ``(grid, x = sd^2)`` every ``dt``."""
    if path.spline is None:
        z = np.zeros((1, path.nodes.shape[1]))
        return TimedTrajectory(np.zeros(1), path.nodes[:1].copy(), z, z.copy())
    sd = np.sqrt(x)
    ds = np.diff(grid)
    seg_t = 2.0 * ds / (sd[:-1] + sd[1:])
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    t_knots = np.concatenate([[0.0], np.cumsum(seg_t)])
    t = sample_times(float(t_knots[-1]), dt)
    i = np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, len(ds) - 1)
    tau = t - t_knots[i]
    s = np.clip(grid[i] + sd[i] * tau + 0.5 * u[i] * tau**2, grid[0], grid[-1])
    s[-1] = grid[-1]
    sdot = np.maximum(sd[i] + u[i] * tau, 0.0)
    sdot[-1] = 0.0
    q = path.spline(s)
    d1 = path.spline(s, 1)
    qd = d1 * sdot[:, None]
    qdd = path.spline(s, 2) * (sdot**2)[:, None] + d1 * u[i][:, None]
    q[0], q[-1] = path.nodes[0], path.nodes[-1]
    return TimedTrajectory(t=t, q=q, qd=qd, qdd=qdd)


def toppra_splines(
    paths,
    limits,
    *,
    dt: float = 0.01,
    gridpoints: int = 129,
    subdivisions: int = 8,
    tolerance: float = 0.005,
    retries: int = 2,
    device=None,
) -> list[TimedTrajectory | None]:
    """Time-optimal rest-to-rest trajectories along the cubic splines through each path's waypoints.

    Args:
        paths: Sequence of (N_k, dof) waypoint arrays [rad] (N_k >= 1; consecutive rows within
            :data:`~warp_etaik._src.time.toppra_path.WAYPOINT_TOLERANCE` are one waypoint; one waypoint gives a single
            static sample).
        limits: A :class:`~warp_etaik.time.Limits` or a system (velocity [rad/s] and
            acceleration [rad/s^2] limits of all dof joints).
        dt: Sampling period of the trajectories [s] (the end point is always included).
        gridpoints: Smallest number of grid points per path.
        subdivisions: Smallest number of grid steps per spline interval.
        tolerance: Relative overshoot of the velocity or acceleration limits the samples may show.
        retries: Re-timings with tightened limits for paths whose samples overshoot more.
        device: Warp device of the kernel (``None``: Warp's default).

    Returns:
        One trajectory per path (``q[0]`` and ``q[-1]`` are the end waypoints exactly), or ``None``
        where the path cannot be timed: not controllable, a non-finite derivative, a spline scipy
        cannot build, or samples that still overshoot after the retries. A point where the path
        stops (all derivatives zero) is fine.

    Raises:
        ValueError: bad shapes, NaN waypoints, bad ``dt``, ``gridpoints``, ``subdivisions``,
            ``tolerance`` or ``retries``.
    """
    lim = Limits.of(limits)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    for name, v, lo in (("gridpoints", gridpoints, 3), ("subdivisions", subdivisions, 1), ("retries", retries, 0)):
        if int(v) != v or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v}")
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError(f"tolerance must be finite and >= 0, got {tolerance}")
    splines = [spline_path(p, lim) for p in paths]  # raises on bad shapes or NaN
    n = len(splines)
    out: list[TimedTrajectory | None] = [None] * n
    grids: list = [None] * n
    for k, sp in enumerate(splines):
        if sp.bad:  # a spline scipy cannot build (knots closer than round-off): this path fails alone
            continue
        grids[k] = sp.grid(gridpoints, subdivisions)
    todo = np.array([k for k in range(n) if grids[k] is not None], dtype=int)
    vel = np.tile(lim.velocity, (n, 1))
    acc = np.tile(lim.acceleration, (n, 1))
    for attempt in range(int(retries) + 1):
        if not len(todo):
            break
        dur, xs = _solve([splines[k] for k in todo], [grids[k] for k in todo], vel[todo], acc[todo], device)
        again = []
        for k, d, x in zip(todo, dur, xs, strict=True):
            if not np.isfinite(d):
                out[k] = None
                continue
            tr = _sample(splines[k], grids[k], x, dt)
            rv = float(np.max(np.abs(tr.qd) / lim.velocity))
            ra = float(np.max(np.abs(tr.qdd) / lim.acceleration))
            if not (np.isfinite(rv) and np.isfinite(ra) and np.all(np.isfinite(tr.q))):
                out[k] = None
                continue
            out[k] = tr
            if max(rv, ra) > 1.0 + tolerance:
                if attempt == retries:
                    out[k] = None
                else:
                    vel[k], acc[k] = tightened_limits(vel[k], acc[k], rv, ra, tolerance)
                    again.append(k)
        if not again:
            break
        todo = np.array(again)
    return out
