"""The staged solve: one launch (or a few) per stage, seeding, MPPI, L-BFGS with its line-search modes and early
exit, polish and selection, on the buffers of one solve shape, optionally as one CUDA graph; the path that CUDA
runs by default (the fused one-launch path is ``fused.py``).
"""

from __future__ import annotations

import warnings

import warp as wp

from ...kernels import cost as kcost
from ...kernels import early_exit as kexit
from ...kernels import evaluate as keval
from ...kernels import lbfgs as klbfgs
from ...kernels import mppi as kmppi
from ...kernels import policy as kpolicy
from ...kernels import polish as kpolish
from ...kernels import seeds as kseeds
from ...kernels import select as ksel
from ...kernels import subset as ksub
from ...kernels.cost import EvalBuffers
from ...kernels.polish import POLISH_DAMPING, POLISH_DAMPING_FACTOR, POLISH_DAMPING_START, POLISH_MAX_STEP
from ..optim import lbfgs
from .buffers import _Buffers
from .config import REFINE_DISTINCT
from .costs import params_from_weights

__all__ = ["StagedSolve"]


class StagedSolve:
    """The stages of :class:`~warp_etaik.Solver` (its base class): methods that read the solver's options and the
    buffers they are given."""

    # ------------------------------------------------------------------ evaluation
    def _evaluate(self, q: wp.array, ev: EvalBuffers, bufs: _Buffers, rows_per_problem: int, with_grad: bool,
                  params, cull: float | None = None, with_time: bool = True):
        chain, sph, lower, upper = self.system.device_tables(self.device)
        wg = int(with_grad)
        with_time = self.time_term is not None and with_time

        def kinematic():
            keval.launch_evaluate(chain, sph, params, q, bufs.target, lower, upper, rows_per_problem, with_grad, ev,
                                  cull=params.margin if cull is None else cull, device=self.device)

        if with_time:
            self._beside(q.shape[0], kinematic, lambda: self.time_term(q, bufs.q_start, rows_per_problem, with_grad,
                                                                        ev.time_value, ev.time_grad))
        else:
            kinematic()
        # the distance tie-breaker is exact everywhere, also where the time term is modelled (in the refinement
        # weighted by refine_regularization)
        w_dist = float(self.weights.time) * self.distance_regularization * (
            self.refine_regularization if self._refining else 1.0)
        if with_time or w_dist > 0.0:
            wp.launch(kcost.add_time_kernel, dim=ev.rows,
                      inputs=[q, bufs.q_start, rows_per_problem, ev.time_value, ev.time_grad, self._vlim,
                              float(self.weights.time) if with_time else 0.0, w_dist, wg],
                      outputs=[ev.cost, ev.grad], device=self.device)

    def _beside(self, rows: int, main, side) -> None:
        """Run ``side`` (time-term work on ``rows`` rows) concurrently with ``main`` (Warp kernels) and join, or
        one after the other.

        With ``overlap_time_term`` the side work goes to a second stream that first waits for everything
        queued so far (``wp.ScopedStream`` synchronises on entry); the current stream then waits for it
        before anything later reads the side's outputs. Under a CUDA graph capture (Warp's or torch's) this
        fork and join become two parallel branches of the graph.
        """
        if self._side_stream is None or self._in_window or rows > self._overlap_max_rows:
            main()
            side()
            return
        self._forked = True
        current = wp.get_stream(self.device)
        with wp.ScopedStream(self._side_stream):
            side()
        main()
        current.wait_stream(self._side_stream)

    # ------------------------------------------------------------------ stages
    def _mppi(self, bufs: _Buffers, params):
        _, _, lower, upper = self.system.device_tables(self.device)
        S, N, R, dof = self.num_seeds, self.mppi_particles, bufs.rows, self.system.dof
        wp.copy(bufs.sigma, bufs.sigma0)
        bufs.best_cost.fill_(1.0e30)
        wp.copy(bufs.best_q, bufs.q)
        mean = bufs.q
        for it in range(self.mppi_iters):
            wp.launch(kmppi.mppi_sample_kernel, dim=(R * N, dof),
                      inputs=[mean, bufs.sigma, lower, upper, N, S, self.seed * 7919 + it], outputs=[bufs.particles],
                      device=self.device)
            self._evaluate(bufs.particles, bufs.part, bufs, S * N, False, params)
            wp.launch(kmppi.mppi_update_kernel, dim=(R, dof),
                      inputs=[bufs.particles, bufs.part.cost, N, 0.2, 1e-3, 1.0],
                      outputs=[mean, bufs.sigma, bufs.best_q, bufs.best_cost], device=self.device)
        wp.copy(bufs.q, bufs.best_q)

    def _lbfgs(self, bufs: _Buffers, params, iters: int | None = None):
        """``bufs.first_iters`` iterations from a fresh history (``lbfgs_iters``, less those before the pruning);
        with ``early_exit``, windows of ``early_exit_every`` that stop once no problem's best seed improves
        (``wp.capture_while``: a conditional node in a Warp graph, one flag read back a window when eager); the full
        count inside a torch capture and when ``bufs.first_iters < 2 * early_exit_every``. ``iters``: a fixed count
        instead (the refinement, the iterations before the pruning)."""
        S = bufs.rows_per_problem
        bufs.lbfgs.reset()
        self._evaluate(bufs.q, bufs.main, bufs, S, True, params)
        if bufs.line_search == "exact":  # the first direction; each iteration's acceptance computes the next
            self._step_kernel(bufs, params, accept=False, direction=True)
        if iters is not None:
            for _ in range(iters):
                self._lbfgs_step(bufs, params)
            return
        n, w = bufs.first_iters, self.early_exit_every
        if self.early_exit is None or self._full_count or n < 2 * w:
            for _ in range(n):
                self._lbfgs_step(bufs, params)
            bufs.iterations_run = n
            return
        windows, head = n // w, n % w
        for _ in range(head):
            self._lbfgs_step(bufs, params)
        P = bufs.problems
        wp.launch(kexit.window_init_kernel, dim=P, inputs=[bufs.main.cost, S, windows, head],
                  outputs=[bufs.snapshot, bufs.loop_state, bufs.loop_cond], device=self.device)

        def window():
            self._in_window = True  # no second stream inside a conditional graph node
            try:
                for _ in range(w):
                    self._lbfgs_step(bufs, params)
            finally:
                self._in_window = False
            wp.launch(kexit.window_progress_kernel, dim=P, inputs=[bufs.main.cost, S, self.early_exit],
                      outputs=[bufs.snapshot, bufs.loop_state], device=self.device)
            wp.launch(kexit.window_loop_kernel, dim=1, inputs=[w], outputs=[bufs.loop_state, bufs.loop_cond],
                      device=self.device)

        wp.capture_while(bufs.loop_cond, window)
        bufs.iterations_run = None  # on the device: loop_state[2]

    def _step_kernel(self, bufs: _Buffers, params, *, accept: bool, direction: bool):
        """Acceptance of the last line search and/or the next direction with its trial points (one launch)."""
        chain, _, lower, upper = self.system.device_tables(self.device)
        exact = bufs.line_search == "exact"
        arm_split = chain.num_ref_dof if params.mode != 0 else 0  # absolute: one Gauss-Newton block an arm
        threads = kpolicy.step_threads(bufs.rows, self.system.dof, self.device)
        lbfgs.step(bufs.lbfgs, bufs.q, bufs.main.cost, bufs.main.grad, bufs.main.jac, bufs.trial.cost, bufs.trial.grad,
                   bufs.trial.jac, self._scales, lower, upper, max_step=self.max_step, accept=accept, exact=exact,
                   direction=direction, arm_split=arm_split, threads=threads, device=self.device)

    def _lbfgs_step(self, bufs: _Buffers, params):
        """One L-BFGS iteration of every row: parallel line search along the current direction, acceptance,
        history; with the exact line search the acceptance launch also computes the next direction."""
        S, K, R = bufs.rows_per_problem, len(self.line_search_scales), bufs.rows
        mode = bufs.line_search
        prev = bufs.previous
        if mode != "exact":
            wp.copy(prev.q, bufs.q)
            wp.copy(prev.grad, bufs.main.grad)
        if mode == "linear":
            for a, b in ((prev.cost, bufs.main.cost), (prev.time_value, bufs.main.time_value),
                         (prev.time_grad, bufs.main.time_grad)):
                wp.copy(a, b)
        if mode != "exact":
            self._step_kernel(bufs, params, accept=False, direction=True)
        tr = bufs.trial
        # the trials' gradients feed the next direction only in the exact mode; the others evaluate the accepted
        # points again, gradient included, so their trials need values alone
        trial_cost = lambda: self._evaluate(bufs.lbfgs.trial_x, tr, bufs, S * K, mode == "exact", params,  # noqa: E731
                                            with_time=mode == "exact")
        if mode == "values":  # the term's exact values at the trials, beside their kinematic cost
            self._beside(R * K, trial_cost, lambda: self.time_term(bufs.lbfgs.trial_x, bufs.q_start, S * K, False,
                                                                    tr.time_value, tr.time_grad))
        else:
            trial_cost()
        if mode == "linear":  # first-order model of the time term around the current points
            wp.launch(kcost.add_linearized_kernel, dim=R * K,
                      inputs=[bufs.lbfgs.trial_x, bufs.q, bufs.main.time_value, bufs.main.time_grad,
                              float(self.weights.time)], outputs=[tr.cost], device=self.device)
        elif mode == "values":
            wp.launch(kcost.add_value_kernel, dim=R * K, inputs=[tr.time_value, float(self.weights.time)],
                      outputs=[tr.cost], device=self.device)
        self._step_kernel(bufs, params, accept=True, direction=mode == "exact")
        if mode != "exact":  # the exact cost and gradient at the accepted points
            self._evaluate(bufs.q, bufs.main, bufs, S, True, params)
        if mode == "linear":  # undo steps that the model accepted but made the exact cost worse
            wp.launch(klbfgs.guard_kernel, dim=R,
                      inputs=[prev.q, prev.cost, prev.grad, prev.time_value, prev.time_grad],
                      outputs=[bufs.q, bufs.main.cost, bufs.main.grad, bufs.main.time_value,
                               bufs.main.time_grad, bufs.lbfgs.count], device=self.device)
        if mode != "exact":  # curvature pair from exact gradients
            lbfgs.append_history(bufs.lbfgs, prev.q, prev.grad, bufs.q, bufs.main.grad, device=self.device)

    def _polish(self, bufs: _Buffers, mode: int):
        if self.polish_iters <= 0:
            return
        chain, _, lower, upper = self.system.device_tables(self.device)
        wp.launch(kpolish.polish_kernel, dim=bufs.rows,
                  inputs=[chain, bufs.target, lower, upper, self._metric, bufs.rows_per_problem, mode,
                          self.polish_iters, POLISH_DAMPING_START, POLISH_DAMPING, POLISH_DAMPING_FACTOR,
                          POLISH_MAX_STEP],
                  outputs=[bufs.main.X, bufs.lbfgs.d, bufs.q], device=self.device)  # scratch once L-BFGS is done

    def _core(self, bufs: _Buffers, mode: int, select: int) -> None:
        """Every launch of a solve after the inputs are uploaded (no host synchronisation); with the pruning, the
        solve's end runs on the kept rows (``bufs.pruned``)."""
        sysm = self.system
        self._forked = False
        _, _, lower, upper = sysm.device_tables(self.device)
        bufs.start_check.launch(bufs.q_start)
        wp.launch(kseeds.seed_rows_kernel, dim=(bufs.rows, sysm.dof), inputs=[bufs.seeds, bufs.q_start, lower, upper,
                  int(self.include_start), int(self.local_end)], outputs=[bufs.q], device=self.device)
        if self.mppi_iters > 0:
            self._mppi(bufs, params_from_weights(self.weights, mode=mode, limit_activation=0.05,
                                                 margin=sysm.collision_margin))
        params = params_from_weights(self.weights, mode=mode, margin=sysm.collision_margin)
        if bufs.pruned is not None:  # the first iterations on every seed, then each problem's best prune_seeds
            self._lbfgs(bufs, params, iters=self.prune_iters)
            kept = bufs.pruned
            ksub.keep_lowest_and_gather(bufs.main.cost, bufs.q, self.prune_mask, bufs.rows_per_problem,
                                        kept.rows_per_problem, bufs.kept_rows, kept.q, self.device)
            self._finish(kept, params, mode, select)
            bufs.overlapped = self._forked
            return
        self._finish(bufs, params, mode, select)

    def _finish(self, bufs: _Buffers, params, mode: int, select: int) -> None:
        """From the L-BFGS stage on: L-BFGS, polish, the refinement, the final evaluation and the selection."""
        S = bufs.rows_per_problem
        self._lbfgs(bufs, params)
        self._polish(bufs, mode)
        # the refinement: L-BFGS again and the polish, the tie-breaker weighted refine_regularization (also in the
        # final cost), on every row or on each problem's refine_seeds best distinct rows (bufs.refine)
        self._refining = self.refine_iters > 0
        try:
            sub = bufs.refine if self._refining else None
            if self._refining and sub is None:
                self._lbfgs(bufs, params, iters=self.refine_iters)
                self._polish(bufs, mode)
            if sub is not None and self.refine_warmup > 0:  # the warm-up on every row, then the pick
                self._lbfgs(bufs, params, iters=self.refine_warmup)
                self._polish(bufs, mode)
            self._evaluate(bufs.q, bufs.main, bufs, S, False, params, cull=1.0e9)  # exact min distances
            if sub is not None:
                self._refine_subset(bufs, sub, params, mode)
        finally:
            self._refining = False
        ev = bufs.main
        wp.launch(ksel.select_kernel, dim=bufs.chunk_best.shape,
                  inputs=[ev.pos_err, ev.rot_err, ev.min_dist, ev.cost, ev.time_value, S, bufs.chunk,
                          self.position_tolerance, self.rotation_tolerance, select],
                  outputs=[bufs.success, bufs.metric, bufs.chunk_best], device=self.device)
        wp.launch(ksel.select_finish_kernel, dim=bufs.problems, inputs=[bufs.metric, bufs.chunk_best],
                  outputs=[bufs.best], device=self.device)
        bufs.overlapped = self._forked  # a replayed graph keeps what its capture did
        wp.launch(ksel.gather_best_kernel, dim=bufs.gathered.shape,
                  inputs=[bufs.best, bufs.q, bufs.success, ev.pos_err, ev.rot_err, ev.min_dist, ev.cost, ev.terms,
                          ev.time_value, bufs.metric, bufs.start_check.min_dist, bufs.loop_state, 2],
                  outputs=[bufs.gathered], device=self.device)

    def _refine_subset(self, bufs: _Buffers, sub: _Buffers, params, mode: int) -> None:
        """The refinement of each problem's ``refine_seeds`` best distinct rows (by the cost of the evaluation just
        made, after the ``refine_warmup`` refining iterations on every row; ``REFINE_DISTINCT`` apart): gathered into
        ``sub``, refined and polished there, evaluated, and their results scattered back to their rows, the other
        rows keeping theirs."""
        k = sub.rows_per_problem
        ksub.pick_and_gather(bufs.main.cost, bufs.q, bufs.rows_per_problem, k, REFINE_DISTINCT, bufs.flag, bufs.picked,
                             sub.q, self.device)
        self._lbfgs(sub, params, iters=self.refine_iters - self.refine_warmup)
        self._polish(sub, mode)
        self._evaluate(sub.q, sub.main, sub, k, False, params, cull=1.0e9)
        ksub.scatter_rows(bufs.picked, sub.q, sub.main, bufs.q, bufs.main, self.device)

    def _run(self, bufs: _Buffers, mode: int, select: int) -> None:
        """Run :meth:`_core` eagerly, or capture it once per (problems, mode, select) and replay the graph.

        With the MLP time term the capture is made by torch (``torch.cuda.graph``, private
        memory pool) with the Warp launches on the same stream; otherwise by Warp. If a
        capture fails, the solver warns once and stays eager.
        """
        if not self.use_graph:
            self._core(bufs, mode, select)
            return
        key = (bufs.problems, mode, select)
        entry = self._graphs.get(key)
        if entry is None:
            # warm-up: loads modules, fills torch's allocator; a torch graph runs the full count (no conditional
            # nodes), so its warm-up does too and the first call returns what the replays will
            self._full_count = self._uses_torch()
            try:
                self._core(bufs, mode, select)
            finally:
                self._full_count = False
            try:
                entry = self._graphs[key] = self._capture(bufs, mode, select)
            except Exception as e:  # noqa: BLE001 - any capture failure falls back to eager launches
                self.use_graph = False
                self.graph_mode = "eager"
                warnings.warn(f"CUDA graph capture failed ({type(e).__name__}: {e}); solving without graphs",
                              stacklevel=3)
                return
            return  # this call's results come from the warm-up run
        kind, graph, stream = entry
        if kind == "torch":
            import torch

            with torch.cuda.stream(stream):
                graph.replay()
        else:
            wp.capture_launch(graph)

    def _uses_torch(self) -> bool:
        return self.time_term is not None and bool(getattr(self.time_term, "uses_torch", False))

    def _capture(self, bufs: _Buffers, mode: int, select: int):
        if self._uses_torch():
            import torch

            if not self.device.is_cuda:
                raise RuntimeError("torch time terms are captured only on CUDA")
            tstream = wp.stream_to_torch(wp.get_stream(self.device))
            graph = torch.cuda.CUDAGraph()
            self._full_count = True  # no wp.capture_while inside torch's capture: the full count runs
            try:
                with torch.cuda.graph(graph, stream=tstream, capture_error_mode="thread_local"):
                    self._core(bufs, mode, select)
            finally:
                self._full_count = False
            self.graph_mode = "torch"
            return "torch", graph, tstream
        with wp.ScopedCapture(device=self.device) as cap:
            self._core(bufs, mode, select)
        self.graph_mode = "warp"
        return "warp", cap.graph, None

    @staticmethod
    def _iterations_run(bufs: _Buffers, counted: float) -> int:
        """L-BFGS iterations of the last solve: fixed when the loop ran on the host (also in a replayed graph,
        whose capture decided it), else ``counted`` on the device (``loop_state[2]``, gathered)."""
        if bufs.iterations_run is not None:
            return int(bufs.iterations_run)
        return int(round(counted))
