"""The solve and batch items of ``tools/bench_kernels.py``.

``make_solve``: one problem of ``rows`` seeds through ``Solver.solve`` (end to end, or its launches alone),
with any option changed (iterations, line search, MLP backend and precision, threads per row, the
Levenberg-Marquardt polish alone, or ``--solve-configs``' Solver options); ``make_solve_batch``:
``--batch-problems`` problems in one call; ``_solve_config`` parses a ``--solve-configs`` entry.
"""

from __future__ import annotations

import dataclasses

from bench_kernels_context import Ctx, Op, Skip, _solver, _with_threads
from bench_kernels_counts import iteration_counts, mlp_counts


def make_solve(ctx: Ctx, rows: int, objective: str, iters: int | None, use_graph: bool | None = None,
               line_search: str | None = None, mlp_backend: str | None = None, history: int | None = None,
               collision_threads: int | None = None, mlp_precision: str | None = None,
               overlap: bool | None = None, step_threads: int | None = None,
               term_threads: int | None = None, cost_block: int | None = None, lm_only: bool = False,
               core_only: bool = False, solver_kw: dict | None = None) -> Op:
    """A solve of one problem; ``lm_only``: no MPPI and no L-BFGS, only ``--newton-ik-iters`` iterations of the
    Levenberg-Marquardt pose polish (the bare problem, as ``newton.ik`` solves it); ``core_only``: time the
    launches of the solve alone (the CUDA graph's replay on CUDA), without the host checks, the upload and the
    readback, as the ``newton.ik`` row times its step alone; ``solver_kw``: more :class:`Solver` options
    (``--solve-configs``)."""
    import inspect

    from warp_etaik import Solver
    from warp_etaik._src.ik import fused as fused_module
    from warp_etaik._src.ik import solver as solver_module
    from warp_etaik.kernels import polish as kpolish

    options = set(inspect.signature(Solver).parameters)  # the Solver's options: its keywords or its config's
    import warp_etaik

    config = getattr(warp_etaik, "SolverConfig", None)  # (trees before SolverConfig: the keywords only)
    if config is not None:
        options |= {f.name for f in dataclasses.fields(config)}
    kw = {} if iters is None else dict(lbfgs_iters=iters)
    if lm_only:
        if not hasattr(kpolish, "POLISH_DAMPING_START"):
            raise Skip("this tree's pose polish is not Levenberg-Marquardt")
        kw.update(mppi_iters=0, lbfgs_iters=0, polish_iters=ctx.args.newton_ik_iters)
    if line_search is not None:
        kw["time_line_search"] = line_search
    if history is not None:
        kw["history"] = history
    if overlap is not None:
        kw["overlap_time_term"] = overlap
    for key in solver_kw or {}:
        if key not in options:
            raise Skip(f"this Solver has no {key} option")
    kw.update(solver_kw or {})
    if use_graph is not None:
        if "use_graph" not in options:
            raise Skip("this Solver has no use_graph option")
        kw["use_graph"] = use_graph
    solver = _solver(ctx, objective, rows, mlp_backend=mlp_backend, mlp_precision=mlp_precision, **kw)
    target, q_start = ctx.target, ctx.q_start
    out = {}

    def solve():
        out["res"] = solver.solve(target, q_start)

    if core_only:
        solve()  # buffers, modules and (on CUDA) the graph's capture
        select = solver_module._SELECT["time" if solver.time_term is not None else "pose"]
        fused = getattr(solver, "_fused", None)
        bufs = fused.buffers(1) if fused is not None else solver._buffers[1]

        def core():
            if fused is not None:
                fused.run(bufs, 0, select)
            else:
                solver._run(bufs, 0, select)

        fn = _with_threads(core, collision=collision_threads, step=step_threads, term=term_threads, block=cost_block)
    else:
        fn = _with_threads(solve, collision=collision_threads, step=step_threads, term=term_threads,
                           block=cost_block)

    def after():
        if core_only:
            solve()
        r = out["res"]
        pose_ok = bool(r.position_error[0] <= solver.position_tolerance and
                       r.rotation_error[0] <= solver.rotation_tolerance)
        mlp_fl, mlp_wb = mlp_counts(ctx.time_model()) if objective == "mlp" else (0, 0)
        mode = (r.info or {}).get("time_line_search", "exact")
        fl, by, fixed = iteration_counts(ctx.system, solver, objective if objective != "pose-only" else "none",
                                         mlp_fl, mlp_wb, mode)
        graph = (r.info or {}).get("graph", "eager")
        fused = ", fused" if (r.info or {}).get("fused") else ""
        extra = {}
        if objective == "mlp":  # the network's matrix-product precision (the FLOP fraction is also of its rate)
            term = solver.time_term
            extra["mlp_precision"] = (fused_module.mlp_precision(term, cuda=solver.device.is_cuda) if fused
                                      else term.precision_for(rows * len(solver.line_search_scales)))
        return dict(**extra, mode=("eager" if graph == "eager" else f"graph (Solver, {graph})") + fused,
                    success=float(r.success[0]), pose_success=float(pose_ok),
                    position_error=float(r.position_error[0]), rotation_error=float(r.rotation_error[0]),
                    lbfgs_iters=solver.lbfgs_iters, mppi_iters=solver.mppi_iters,
                    solver_graph=graph,
                    time_line_search=mode,
                    line_search_trials=len(solver.line_search_scales),
                    iteration_counts=dict(flops_per_row=fl, bytes_per_row=by, fixed_bytes=fixed))

    what = ("solve launches only (graph replay on CUDA), no host work" if core_only
            else "end to end (host checks, upload, solve, readback)")
    if lm_only:
        what += f"; no MPPI, no L-BFGS: {solver.polish_iters} Levenberg-Marquardt polish iterations"
    return Op(fn, graph=None, heavy=True, after=after, note=f"1 problem x {rows} seeds, {what}")


def make_solve_batch(ctx: Ctx, rows: int, objective: str, solver_kw: dict | None = None) -> Op:
    """``--batch-problems`` random reachable problems of ``rows`` seeds each in one ``Solver.solve`` (end to end);
    the throughput is problems / median seconds."""
    solver = _solver(ctx, objective, rows, **(solver_kw or {}))
    s, P = ctx.system, ctx.args.batch_problems
    q_target = s.sample_configurations(P, seed=303)
    q_start = s.sample_configurations(P, seed=404)
    target = s.relative_pose(q_target)
    out = {}

    def fn():
        out["res"] = solver.solve(target, q_start)

    def after():
        r = out["res"]
        return dict(success=float(r.success.mean()), pose_success=float(r.success.mean()), problems=P, seeds=rows,
                    position_error=float(r.position_error.max()), rotation_error=float(r.rotation_error.max()),
                    solver_graph=(r.info or {}).get("graph", "eager"), fused=bool((r.info or {}).get("fused")),
                    time_line_search=(r.info or {}).get("time_line_search"))

    return Op(fn, graph=None, heavy=True, after=after,
              note=f"{P} problems x {rows} seeds in one call, end to end (problems/s = {P} / time)")


def _solve_config(text: str) -> tuple[str, dict]:
    """``--solve-configs`` entry ``NAME:key=value,...`` -> (NAME, Solver options)."""
    from compare_solvers import parse_config  # tools/ beside this script

    return parse_config(text)
