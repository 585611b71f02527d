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
   (:func:`warp_etaik.topp.toppra_splines`, ``options.timing="warp"``, the default); the straight
   lines, the piecewise-linear fallback and ``options.timing="toppra"`` use the ``toppra`` package on
   a process pool (``workers``), like :func:`warp_etaik.timing.toppra_times`.

:func:`collision_aware_time` gives the durations only (``inf`` for failures);
:func:`execution_times_straight_and_collision_free` gives, per start-goal row, the straight-line
TOPP-RA time beside the collision-free one (the two columns of the paper's Table exp_2); and the
data-set label method ``"trajopt"`` (registered by :mod:`warp_etaik.dataset` in :mod:`warp_etaik.labels`,
see :func:`register_trajopt_labeler`) labels start-goal pairs with them.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ...kernels import evaluate as keval
from ...kernels import lbfgs as klbfgs
from ...kernels import trajopt as ktraj
from ...kernels.cost import EvalBuffers
from ...kernels.lbfgs import GN_ROWS
from ..model.cost_params import make_cost_params
from ..model.system import DualArmSystem, as_numpy
from ..time.labels import register_labeler
from ..time.timing import Limits, TimedTrajectory, execution_time, tightened_limits, toppra_time_along_path
from ..time.topp import toppra_splines

__all__ = [
    "ExecutionTimes",
    "PlanResult",
    "TrajOptOptions",
    "collision_aware_time",
    "estimated_time",
    "execution_times_straight_and_collision_free",
    "initial_paths",
    "waypoint_bounds",
    "limit_ratios",
    "plan_collision_free",
    "polyline_min_distance",
    "register_trajopt_labeler",
]


# ---------------------------------------------------------------------------
# options and results
# ---------------------------------------------------------------------------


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
            kernel of :mod:`warp_etaik.topp`, one launch for all candidates) or ``"toppra"`` (the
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


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _as_pairs(system: DualArmSystem, q0, q1) -> tuple[np.ndarray, np.ndarray]:
    """(E, dof) float64 start and goal arrays (a single row broadcasts); raises on bad shapes only."""
    a, b = as_numpy(q0, name="q0"), as_numpy(q1, name="q1")
    for name, x in (("q0", a), ("q1", b)):
        if x.ndim not in (1, 2) or x.shape[-1] != system.dof:
            raise ValueError(f"{name} must have shape ({system.dof},) or (E, {system.dof}) for system "
                             f"{system.name!r}, got {x.shape}")
    a, b = a.reshape(-1, system.dof), b.reshape(-1, system.dof)
    if a.shape[0] != b.shape[0]:
        if a.shape[0] == 1:
            a = np.repeat(a, b.shape[0], axis=0)
        elif b.shape[0] == 1:
            b = np.repeat(b, a.shape[0], axis=0)
        else:
            raise ValueError(f"q0 and q1 have different batch sizes: {a.shape[0]} and {b.shape[0]}")
    return np.ascontiguousarray(a), np.ascontiguousarray(b)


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


def _end_reason(system: DualArmSystem, q: np.ndarray, which: str) -> str:
    """Why one end configuration is unusable before any distance check ('' if it is fine)."""
    if not np.all(np.isfinite(q)):
        return f"{which} contains NaN or inf"
    bad = np.nonzero((q < system.lower - 1e-6) | (q > system.upper + 1e-6))[0]
    if len(bad):
        return f"{which} outside the joint limits at {[system.joint_names[j] for j in bad]}"
    return ""


def _validate(system: DualArmSystem, q0: np.ndarray, q1: np.ndarray, margin: float, device) -> list[str]:
    """(E,) failure reasons of the inputs ('' for a usable pair)."""
    reasons = []
    for a, b in zip(q0, q1, strict=True):
        reasons.append(_end_reason(system, a, "start") or _end_reason(system, b, "goal"))
    ok = np.array([r == "" for r in reasons])
    if not np.any(ok):
        return reasons
    d = system.min_distance(np.concatenate([q0[ok], q1[ok]]), device=device).reshape(2, -1)
    for e, d0, d1 in zip(np.nonzero(ok)[0], d[0], d[1], strict=True):
        for which, dist in (("start", d0), ("goal", d1)):
            if dist < 0.0 and not reasons[e]:
                reasons[e] = f"{which} in collision (min distance {dist:.3f} m)"
            elif dist < margin and not reasons[e]:
                reasons[e] = f"{which} closer than safety_margin (min distance {dist:.4f} m < {margin:.4f} m)"
    return reasons


# ---------------------------------------------------------------------------
# dense collision checks
# ---------------------------------------------------------------------------


def polyline_min_distance(system: DualArmSystem, polylines, *, step: float = 0.01, device=None,
                          chunk: int = 1 << 18) -> np.ndarray:
    """Smallest signed distance along piecewise-linear joint paths, checked densely.

    Each segment is sampled at ``max(1, ceil(max_j |dq_j| / step)) + 1`` equally spaced
    points, ends included (the sampling of :func:`warp_etaik.sequence.straight_line_clear`).

    Args:
        system: The dual-arm system.
        polylines: A sequence of (n_i, dof) joint paths [rad], n_i >= 1.
        step: Largest joint motion between two checked configurations [rad].
        device: Warp device of the distance kernel.
        chunk: Configurations per kernel call (bounds the scratch memory).

    Returns:
        (len(polylines),) float64 smallest signed distances [m] (negative: collision).
    """
    polys = [np.asarray(p, dtype=np.float64).reshape(-1, system.dof) for p in polylines]
    if not polys:
        return np.zeros(0)
    a, b, owner = [], [], []
    for i, p in enumerate(polys):
        q = p if len(p) > 1 else np.repeat(p, 2, axis=0)
        a.append(q[:-1])
        b.append(q[1:])
        owner.append(np.full(len(q) - 1, i))
    a, b, owner = np.concatenate(a), np.concatenate(b), np.concatenate(owner)
    n = np.maximum(1, np.ceil(np.abs(b - a).max(axis=1) / step).astype(np.int64))
    seg = np.repeat(np.arange(len(n)), n + 1)
    first = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    frac = (np.arange(len(seg)) - first[seg]) / n[seg]
    pts = a[seg] + frac[:, None] * (b - a)[seg]
    d = np.concatenate([system.min_distance(pts[i:i + chunk], device=device) for i in range(0, len(pts), chunk)])
    out = np.full(len(polys), np.inf)
    np.minimum.at(out, owner[seg], d)
    return out


def _shortcut(system: DualArmSystem, paths: list[np.ndarray], margin: float, step: float, passes: int,
              device) -> list[np.ndarray]:
    """Remove waypoints while the segment that replaces them stays free (all paths batched per pass).

    One pass checks every "skip one" segment ``n_{k-1} -> n_{k+1}`` and removes a set of
    non-adjacent free ones, so every segment of the result has been checked.
    """
    paths = [p.copy() for p in paths]
    for _ in range(passes):
        cand = [(i, k) for i, p in enumerate(paths) for k in range(1, len(p) - 1)]
        if not cand:
            break
        md = polyline_min_distance(system, [paths[i][[k - 1, k + 1]] for i, k in cand], step=step, device=device)
        drop: dict[int, list[int]] = {}
        for (i, k), d in zip(cand, md, strict=True):
            if d >= margin and (not drop.get(i) or drop[i][-1] != k - 1):
                drop.setdefault(i, []).append(k)
        if not drop:
            break
        for i, ks in drop.items():
            paths[i] = np.delete(paths[i], ks, axis=0)
    return paths


def estimated_time(nodes: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """Closed-form time [s] of a straight move whose joint displacements are the paths' total variations.

    Ranks candidate paths: every joint must travel at least its total variation within its
    velocity and acceleration limits, so detours and back-and-forth motion cost time here as
    they do after time parameterisation.

    Args:
        nodes: (..., N, dof) joint paths [rad].
        velocity, acceleration: (dof,) limits [rad/s], [rad/s^2].

    Returns:
        (...,) times [s].
    """
    d = np.sum(np.abs(np.diff(nodes, axis=-2)), axis=-2)
    tau_v, tau_a = np.max(d / velocity, axis=-1), np.max(d / acceleration, axis=-1)
    u = np.maximum(tau_v, np.sqrt(tau_a))
    return np.where(u > 0.0, u + tau_a / np.maximum(u, 1e-300), 0.0)


# ---------------------------------------------------------------------------
# trajectory optimisation on Warp
# ---------------------------------------------------------------------------


class _TrajOptBuffers:
    """Device buffers of one optimisation batch: ``pairs`` x ``seeds`` rows of ``W * dof`` variables."""

    def __init__(self, system: DualArmSystem, pairs: int, seeds: int, num_waypoints: int, opts: TrajOptOptions,
                 device):
        dof, W, K, m = system.dof, num_waypoints, len(opts.line_search_scales), opts.history
        R, V = pairs * seeds, num_waypoints * system.dof
        self.rows, self.seeds, self.points_per_row = R, seeds, (W + 1) * opts.substeps

        def z(*shape, dtype=wp.float32):
            return wp.zeros(shape, dtype=dtype, device=device)

        self.q0, self.q1 = z(pairs, dof), z(pairs, dof)
        self.x, self.cost, self.grad, self.terms, self.min_dist = z(R, V), z(R), z(R, V), z(R, 2), z(R)
        self.trial_x, self.trial_cost, self.trial_grad = z(R * K, V), z(R * K), z(R * K, V)
        self.trial_terms, self.trial_min_dist = z(R * K, 2), z(R * K)
        self.points = z(R * K * self.points_per_row, dof)
        self.ev = EvalBuffers(R * K * self.points_per_row, system, device, True)
        self.d, self.alpha, self.rho = z(R, V), z(R, m), z(R, m)
        self.no_jac = z(0, GN_ROWS, V)  # plain L-BFGS: no Gauss-Newton factor
        self.s_hist, self.y_hist = z(R, m, V), z(R, m, V)
        self.count, self.head = z(R, dtype=wp.int32), z(R, dtype=wp.int32)
        lo, hi = waypoint_bounds(system, opts.limit_margin)
        self.lower = wp.array(np.tile(lo, W).astype(np.float32), dtype=wp.float32, device=device)
        self.upper = wp.array(np.tile(hi, W).astype(np.float32), dtype=wp.float32, device=device)
        self.metric = wp.array((1.0 / system.velocity_limits ** 2).astype(np.float32), dtype=wp.float32,
                               device=device)
        self.scales = wp.array(np.array(opts.line_search_scales, dtype=np.float32), dtype=wp.float32, device=device)
        self.target = wp.array(np.tile([0, 0, 0, 0, 0, 0, 1.0], (1, 2, 1)).astype(np.float32), dtype=wp.transform,
                               device=device)


class _TrajOpt:
    """Launch sequence of the batched optimisation (no host synchronisation inside the loop)."""

    def __init__(self, system: DualArmSystem, opts: TrajOptOptions, margin: float, device):
        self.system, self.opts, self.device = system, opts, device
        self.params = make_cost_params(w_position=0.0, w_orientation=0.0, w_limits=0.0,
                                       w_collision=opts.w_collision, margin=margin, beta=opts.beta)

    def _evaluate(self, b: _TrajOptBuffers, x, cost, grad, terms, min_dist, rows_per_pair: int, with_grad: bool):
        chain, sph, lower, upper = self.system.device_tables(self.device)
        rows, dof, S = x.shape[0], self.system.dof, self.opts.substeps
        n = rows * b.points_per_row
        ev = b.ev
        wp.launch(ktraj.path_points_kernel, dim=(n, dof), inputs=[x, b.q0, b.q1, rows_per_pair, S],
                  outputs=[b.points], device=self.device)
        keval.launch_evaluate(chain, sph, self.params, b.points, b.target, lower, upper, n, with_grad, ev,
                              cull=self.params.margin, device=self.device)
        wp.launch(ktraj.path_cost_kernel, dim=rows,
                  inputs=[x, b.q0, b.q1, ev.cost, ev.grad, ev.min_dist, b.metric, rows_per_pair, S,
                          self.opts.w_smooth, int(with_grad)],
                  outputs=[cost, grad, terms, min_dist], device=self.device)

    def run(self, b: _TrajOptBuffers, iterations: int):
        """L-BFGS on ``b.x`` for a fixed number of iterations; leaves cost / min_dist of the final rows."""
        R, K = b.rows, len(self.opts.line_search_scales)
        b.count.zero_()
        b.head.zero_()
        self._evaluate(b, b.x, b.cost, b.grad, b.terms, b.min_dist, b.seeds, True)
        for it in range(iterations + 1):  # launch i accepts line search i - 1 and starts line search i
            wp.launch(klbfgs.lbfgs_step_kernel, dim=R,
                      inputs=[b.trial_cost, b.trial_grad, b.scales, b.lower, b.upper, 1e-4, self.opts.max_step,
                              int(it > 0), 1, int(it < iterations), b.no_jac, 0],
                      outputs=[b.x, b.cost, b.grad, b.no_jac, b.s_hist, b.y_hist, b.rho, b.count, b.head, b.alpha,
                               b.d, b.trial_x], device=self.device)
            if it < iterations:
                self._evaluate(b, b.trial_x, b.trial_cost, b.trial_grad, b.trial_terms, b.trial_min_dist,
                               b.seeds * K, True)
        self._evaluate(b, b.x, b.cost, b.grad, b.terms, b.min_dist, b.seeds, False)


def waypoint_bounds(system: DualArmSystem, limit_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(dof,) bounds [rad] of the optimised waypoints: the position limits shrunk by ``limit_margin``
    (at most a quarter of each range), so that a spline through waypoints on a bound stays within the limits."""
    m = np.minimum(limit_margin, 0.25 * (system.upper - system.lower))
    return system.lower + m, system.upper - m


def initial_paths(system: DualArmSystem, q0: np.ndarray, q1: np.ndarray, num_seeds: int, num_waypoints: int, *,
                  seed: int = 0, seed_scale: float = 0.5, limit_margin: float = 0.0) -> np.ndarray:
    """Seed paths: the straight line and ``num_seeds - 1`` smooth via-point bumps, clamped to the bounds.

    Seed ``s > 0`` adds ``sin(pi k / (W + 1)) * o_s`` to waypoint ``k`` of the straight line,
    with ``o_s`` uniform in ``+-seed_scale`` half ranges per joint, drawn from ``seed`` alone
    (the same offsets for every pair, so a pair's answer does not depend on its batch).

    Args:
        system: The dual-arm system.
        q0, q1: (E, dof) start and goal [rad].
        num_seeds: Paths per pair.
        num_waypoints: Interior waypoints W.
        seed: Seed of the offsets.
        seed_scale: Offset amplitude as a fraction of each joint's half range.
        limit_margin: Clamp to the limits shrunk by this much [rad] (see :func:`waypoint_bounds`).

    Returns:
        (E, num_seeds, W, dof) interior waypoints [rad].
    """
    W = num_waypoints
    s = np.arange(1, W + 1) / (W + 1)
    line = q0[:, None, :] + s[None, :, None] * (q1 - q0)[:, None, :]
    half = 0.5 * (system.upper - system.lower)
    offsets = np.random.default_rng(seed).uniform(-1.0, 1.0, (num_seeds - 1, system.dof)) * seed_scale * half
    offsets = np.concatenate([np.zeros((1, system.dof)), offsets])
    bump = np.sin(np.pi * s)
    paths = line[:, None] + bump[None, None, :, None] * offsets[None, :, None, :]
    return np.clip(paths, *waypoint_bounds(system, limit_margin))


def _optimise(system: DualArmSystem, q0: np.ndarray, q1: np.ndarray, num_seeds: int, num_waypoints: int,
              iterations: int, margin: float, seed: int, opts: TrajOptOptions, device):
    """Optimised paths of E pairs: nodes (E, S, W + 2, dof) [rad] and the min distance of their collision points."""
    E, dof, W = len(q0), system.dof, num_waypoints
    init = initial_paths(system, q0, q1, num_seeds, W, seed=seed, seed_scale=opts.seed_scale,
                         limit_margin=opts.limit_margin)
    per_pair = num_seeds * len(opts.line_search_scales) * (W + 1) * opts.substeps
    batch = max(1, opts.max_points // per_pair)
    opt = _TrajOpt(system, opts, margin, device)
    xs, mds = [], []
    bufs = None
    for i in range(0, E, batch):
        n = min(batch, E - i)
        if bufs is None or bufs.q0.shape[0] != n:
            bufs = _TrajOptBuffers(system, n, num_seeds, W, opts, device)
        bufs.q0.assign(q0[i:i + n].astype(np.float32))
        bufs.q1.assign(q1[i:i + n].astype(np.float32))
        bufs.x.assign(init[i:i + n].reshape(n * num_seeds, W * dof).astype(np.float32))
        opt.run(bufs, iterations)
        xs.append(bufs.x.numpy().astype(np.float64).reshape(n, num_seeds, W, dof))
        mds.append(bufs.min_dist.numpy().astype(np.float64).reshape(n, num_seeds))
    x = np.concatenate(xs)
    ends = np.broadcast_to(q0[:, None, None, :], (E, num_seeds, 1, dof)), np.broadcast_to(
        q1[:, None, None, :], (E, num_seeds, 1, dof))
    return np.concatenate([ends[0], x, ends[1]], axis=2), np.concatenate(mds)


def _select_paths(system: DualArmSystem, nodes: np.ndarray, sample_md: np.ndarray, margin: float, step: float,
                  keep: int, device) -> tuple[list[list[int]], np.ndarray]:
    """Per pair, up to ``keep`` densely free paths, fastest first by :func:`estimated_time`.

    Candidates are checked in rounds in that order (those whose collision points already collide
    are skipped), so most pairs need ``keep`` dense checks.

    Returns:
        ``(chosen, best_md)``: per pair the seed indices of the free paths (may be empty), and (E,)
        the largest dense min distance [m] among its checked paths (their collision points'
        min distance where none was checked).
    """
    E, S = sample_md.shape
    est = estimated_time(nodes, system.velocity_limits, system.acceleration_limits)
    order = np.argsort(np.where(sample_md >= margin, est, np.inf), axis=1, kind="stable")
    chosen: list[list[int]] = [[] for _ in range(E)]
    best_md = np.full(E, -np.inf)
    for r in range(S):
        todo = [e for e in range(E) if len(chosen[e]) < keep and sample_md[e, order[e, r]] >= margin]
        if not todo:
            break
        md = polyline_min_distance(system, [nodes[e, order[e, r]] for e in todo], step=step, device=device)
        for e, d in zip(todo, md, strict=True):
            best_md[e] = max(best_md[e], d)
            if d >= margin:
                chosen[e].append(int(order[e, r]))
    unchecked = np.isneginf(best_md)
    best_md[unchecked] = sample_md[unchecked].max(axis=1)
    return chosen, best_md


# ---------------------------------------------------------------------------
# time parameterisation (process pool) and verification
# ---------------------------------------------------------------------------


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

    ``"straight"`` is exactly :func:`~warp_etaik.timing.execution_time` (TOPP-RA) on the line. For a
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
    from ..time.timing import _cpu_count, worker_pool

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
    from ..time.timing import toppra_times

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
        The registered :class:`~warp_etaik.labels.Labeler`.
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
