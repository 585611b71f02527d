"""Waypoint paths optimised away from collisions on Warp: every pair's seeds as rows of one batched L-BFGS
(smoothness and the sphere collision cost along the path), then the best collision-free path of each pair.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ...kernels import evaluate as keval
from ...kernels import trajopt as ktraj
from ...kernels.cost import EvalBuffers
from ...kernels.gauss_newton import GN_ROWS
from ..model.cost_params import make_cost_params
from ..model.system import DualArmSystem
from ..optim import lbfgs
from .options import TrajOptOptions
from .paths import estimated_time, polyline_min_distance

__all__ = ["initial_paths", "waypoint_bounds"]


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
        self.trial_cost, self.trial_grad = z(R * K), z(R * K, V)
        self.trial_terms, self.trial_min_dist = z(R * K, 2), z(R * K)
        self.points = z(R * K * self.points_per_row, dof)
        self.ev = EvalBuffers(R * K * self.points_per_row, system, device, True)
        self.lbfgs = lbfgs.LbfgsState(R, V, history=m, trials=K, device=device)
        self.no_jac = z(0, GN_ROWS, V)  # plain L-BFGS: no Gauss-Newton factor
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
        K = len(self.opts.line_search_scales)
        b.lbfgs.reset()
        self._evaluate(b, b.x, b.cost, b.grad, b.terms, b.min_dist, b.seeds, True)

        def launch_step(*, accept: bool, direction: bool):
            lbfgs.step(b.lbfgs, b.x, b.cost, b.grad, b.no_jac, b.trial_cost, b.trial_grad, b.no_jac, b.scales,
                       b.lower, b.upper, max_step=self.opts.max_step, accept=accept, exact=True,
                       direction=direction, device=self.device)

        lbfgs.minimize(b.lbfgs, iterations, launch_step,
                       lambda: self._evaluate(b, b.lbfgs.trial_x, b.trial_cost, b.trial_grad, b.trial_terms,
                                              b.trial_min_dist, b.seeds * K, True),
                       last_direction=False)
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
