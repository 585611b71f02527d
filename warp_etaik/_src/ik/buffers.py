"""The device buffers of one solve shape (P problems x S seeds): points, costs, line-search trials, L-BFGS history,
MPPI particles, the early-exit state and the selection.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ...kernels import select as ksel
from ...kernels.cost import EvalBuffers
from ...kernels.evaluate import launch_evaluate
from ..optim.lbfgs import LbfgsState
from .costs import params_from_weights


class _Buffers:
    """All device buffers of a solve with P problems x S seeds, sized by ``solver`` (a :class:`Solver`).

    ``seeds`` and ``parent``: the buffers of the refinement's rows (``Solver(refine_seeds=...)``), S = ``seeds``
    rows a problem, sharing the parent's targets and starts, without MPPI's, the early exit's and the selection's;
    ``refine`` holds them (``None`` when the refinement runs on every row), ``picked`` their rows in the parent and
    ``flag`` the picking's scratch.

    ``pruned_from``: these are the buffers of the rows the pruning (``Solver(prune_seeds=...)``) keeps of that
    solve, ``prune_seeds`` rows a problem: a whole solve of its own (the rest of the L-BFGS stage, the polish, the
    refinement, the selection) without MPPI's buffers, sharing the targets and starts; ``pruned`` holds them
    (``None`` without the pruning), ``kept_rows`` their rows in this solve. ``first_iters``: the L-BFGS stage's
    iterations on these rows.
    """

    def __init__(self, solver, problems: int, *, seeds: int | None = None, parent: _Buffers | None = None,
                 pruned_from: _Buffers | None = None):

        dev, sysm, dof = solver.device, solver.system, solver.system.dof
        S = solver.num_seeds if seeds is None else int(seeds)
        share = parent if parent is not None else pruned_from
        R = problems * S
        K, N, m = len(solver.line_search_scales), solver.mppi_particles, solver.history
        self.problems, self.rows, self.rows_per_problem = problems, R, S
        if share is None:
            self.target = wp.zeros((problems, 2), dtype=wp.transform, device=dev)
            self.q_start = wp.zeros((problems, dof), dtype=wp.float32, device=dev)
        else:
            self.target, self.q_start = share.target, share.q_start
        prune = solver.prune and share is None  # these rows are pruned after a few iterations
        self.first_iters = solver.prune_iters if prune else solver.lbfgs_iters - solver.prune_iters  # (0: no pruning)
        self.q = wp.zeros((R, dof), dtype=wp.float32, device=dev)
        gn = solver.pose_gauss_newton
        self.main = EvalBuffers(R, sysm, dev, True, jacobian=gn)
        self.line_search = solver.line_search_for(S)
        self.lbfgs = LbfgsState(R, dof, history=m, trials=K, device=dev)  # its trial_x: the line search's points
        self.trial = EvalBuffers(R * K, sysm, dev, self.line_search == "exact", jacobian=gn)  # (see _lbfgs_step)
        if solver.mppi_iters > 0 and share is None:
            self.particles = wp.zeros((R * N, dof), dtype=wp.float32, device=dev)
            self.part = EvalBuffers(R * N, sysm, dev, False)
            self.sigma = wp.zeros((R, dof), dtype=wp.float32, device=dev)
            rng = (sysm.upper - sysm.lower).astype(np.float32)
            self.sigma0 = wp.array(np.tile(solver.mppi_sigma * rng, (R, 1)), dtype=wp.float32, device=dev)
            self.best_q = wp.zeros((R, dof), dtype=wp.float32, device=dev)
            self.best_cost = wp.zeros((R, dof), dtype=wp.float32, device=dev)
        self.previous = None
        if self.line_search != "exact":
            from types import SimpleNamespace

            z = lambda *shape: wp.zeros(shape, dtype=wp.float32, device=dev)  # noqa: E731
            self.previous = SimpleNamespace(q=z(R, dof), grad=z(R, dof))
            if self.line_search == "linear":  # what the guard restores
                self.previous.cost, self.previous.time_value, self.previous.time_grad = z(R), z(R), z(R, dof)
        self.refine = self.pruned = None
        if parent is not None:  # a fixed count of iterations, no seeding, no selection: the parent's
            return
        self.overlapped = False  # some evaluation of the last solve ran its time term on the second stream
        if pruned_from is None:
            self.seeds = wp.array(solver.seed_table(), dtype=wp.float32, device=dev)  # (S, dof), see kernels.seeds
            self.start_check = StartCheck(problems, sysm, solver.weights, dev)
        else:  # the solve's start check, read by the kept rows' selection
            self.start_check = pruned_from.start_check
        if prune:  # the kept rows finish the solve, and select
            self.iterations_run = self.first_iters
            self.pruned = _Buffers(solver, problems, seeds=solver.prune_seeds, pruned_from=self)
            self.kept_rows = wp.zeros(problems * solver.prune_seeds, dtype=wp.int32, device=dev)
            return
        self.snapshot = wp.zeros(problems, dtype=wp.float32, device=dev)  # early exit: best cost per problem
        self.loop_state = wp.zeros(3, dtype=wp.int32, device=dev)  # windows left, improving problems, iterations
        self.loop_cond = wp.zeros(1, dtype=wp.int32, device=dev)
        self.iterations_run: int | None = self.first_iters  # None: read loop_state[2]
        self.success = wp.zeros(R, dtype=wp.int32, device=dev)
        self.metric = wp.zeros(R, dtype=wp.float32, device=dev)
        self.best = wp.zeros(problems, dtype=wp.int32, device=dev)
        self.chunk = max(1, int(np.ceil(np.sqrt(S))))  # selection: seeds per thread, then chunks per problem
        self.chunk_best = wp.zeros((problems, (S + self.chunk - 1) // self.chunk), dtype=wp.int32, device=dev)
        self.gathered = wp.zeros((problems, dof + ksel.Gathered.COLUMNS), dtype=wp.float32, device=dev)
        if solver.refine_subset:
            self.refine = _Buffers(solver, problems, seeds=solver.refine_seeds, parent=self)
            self.picked = wp.zeros(problems * solver.refine_seeds, dtype=wp.int32, device=dev)
            self.flag = wp.zeros(R, dtype=wp.int32, device=dev)


class StartCheck:
    """A solve's start check: the starts' exact minimum distances (the cost kernels without a broad phase), evaluated
    among the solve's launches and read back with its results. ``min_dist`` (P,) [m] after :meth:`launch`."""

    def __init__(self, problems: int, system, weights, device):
        self.system, self.device = system, device
        self.eval = EvalBuffers(problems, system, device, False)
        ident = np.tile(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32), (problems, 2, 1))
        self.target = wp.array(ident, dtype=wp.transform, device=device)  # (P, 2) identity: no pose term
        self.params = params_from_weights(weights, mode=0, margin=system.collision_margin)
        self.min_dist = self.eval.min_dist

    def launch(self, q_start: wp.array) -> None:
        """Evaluate the (P, dof) starts; no host synchronisation."""
        chain, sph, lower, upper = self.system.device_tables(self.device)
        launch_evaluate(chain, sph, self.params, q_start, self.target, lower, upper, 1, False, self.eval, cull=1.0e9,
                        device=self.device)


class HostIO:
    """The host's side of a solve's transfers: its inputs (targets, starts) written into their device buffers and
    its one readback (the gathered results, ``kernels.select.gather_best_kernel``).

    On CUDA through pinned host mirrors allocated once: the inputs are written into them and copied asynchronously
    on the device's stream before the launches, the results copied back after them, then the stream synchronised
    once; nothing is allocated a solve. On the CPU device the buffers' own memory is written and read.
    """

    def __init__(self, target: wp.array, q_start: wp.array, gathered: wp.array, *, mirrored: bool | None = None):
        """``mirrored``: copy through host mirrors (default: on CUDA; pinned there)."""
        self.device = gathered.device
        self.mirrored = self.device.is_cuda if mirrored is None else bool(mirrored)
        self._device = (target, q_start, gathered)
        if self.mirrored:
            pinned = self.device.is_cuda
            self._host = tuple(wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=pinned) for a in self._device)
        else:
            self._host = self._device
        self._views = tuple(a.numpy() for a in self._host)  # (P, 2, 7), (P, dof), (P, dof + Gathered.COLUMNS)

    def upload(self, target: np.ndarray, q_start: np.ndarray) -> None:
        """Write (P, 2, 7) targets and (P, dof) starts (converted to float32) for the next launches."""
        self._views[0][...] = target
        self._views[1][...] = q_start
        if self.mirrored:
            wp.copy(self._device[0], self._host[0])
            wp.copy(self._device[1], self._host[1])

    def download(self) -> np.ndarray:
        """The gathered results of the launches before it, (P, dof + Gathered.COLUMNS) float64 (a copy)."""
        if self.mirrored:
            wp.copy(self._host[2], self._device[2])
            if self.device.is_cuda:
                wp.synchronize_stream(wp.get_stream(self.device))
        return self._views[2].astype(np.float64)
