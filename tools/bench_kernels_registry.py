"""The one list of what ``tools/bench_kernels.py`` measures: (item, implementation, factory, options, is_peer).

``registry`` builds it from the command line (items, objectives, thread counts, backends, ``--solve-configs``,
peers); ``is_variant`` tells the solve rows with an option changed, which run after every size's defaults.
"""

from __future__ import annotations

from collections.abc import Callable

from bench_kernels_items import make_arm_jac, make_evaluate, make_fk, make_fk_arm, make_mlp, make_resjac
from bench_kernels_peers import (
    make_newton_fk_batched,
    make_newton_fk_worlds,
    make_newton_ik,
    make_pk_fk,
    make_pk_jac,
)
from bench_kernels_solve import make_solve, make_solve_batch


def registry(args) -> list[tuple[str, str, Callable, dict, bool]]:
    """(item, implementation, factory, options, is_peer): the one list of what is measured."""
    arm = "tool arm only"
    R = [
        ("fk", "warp_etaik fk_kernel", make_fk, {}, False),
        ("fk", f"warp_etaik fk_kernel, {arm}", make_fk_arm, {}, False),
        ("fk", "newton.eval_fk (B worlds)", make_newton_fk_worlds, {}, True),
        ("fk", "newton batched FK (newton.ik's)", make_newton_fk_batched, {}, True),
        ("fk", f"pytorch_kinematics FK, {arm}", make_pk_fk, {}, True),
        ("jacobian", "warp_etaik residual_jacobian_kernel", make_resjac, {}, False),
        ("jacobian", "warp_etaik fk + residual_jacobian", make_resjac, dict(with_fk=True), False),
        ("jacobian", f"warp_etaik fk + Jacobian, {arm}", make_arm_jac, {}, False),
        ("jacobian", f"pytorch_kinematics jacobian, {arm}", make_pk_jac, {}, True),
        ("collision", "Solver._evaluate, collision weight only", make_evaluate,
         dict(objective="none", collision_only=True), False),
        *[("collision", f"Solver._evaluate, collision weight only, collision_threads={t}", make_evaluate,
           dict(objective="none", collision_only=True, collision_threads=t), False) for t in args.collision_threads],
        *[("collision", f"Solver._evaluate, collision weight only, cost_block_threads={t}", make_evaluate,
           dict(objective="none", collision_only=True, cost_block=t), False) for t in args.cost_block_threads],
        ("cost", "Solver._evaluate, objective=distance", make_evaluate, dict(objective="distance"), False),
        ("cost", "Solver._evaluate, objective=mlp", make_evaluate, dict(objective="mlp"), False),
        ("mlp", "TimeTermMLP value + grad", make_mlp, {}, False),
    ]
    import warp as wp

    cuda = wp.get_device(args.device).is_cuda
    R += [("mlp", f"TimeTermMLP value + grad, backend={b}", make_mlp, dict(backend=b), False)
          for b in args.mlp_backends]
    if cuda:  # the other backend and precisions beside the defaults (torch, tf32)
        R += [("mlp", "TimeTermMLP value + grad, backend=warp", make_mlp, dict(backend="warp"), False)
              for _ in [0] if "warp" not in args.mlp_backends]
        R += [("mlp", f"TimeTermMLP value + grad, backend=torch, precision={p}", make_mlp,
               dict(backend="torch", precision=p), False) for p in ("fp32", "bf16")]
    for obj in args.objectives:
        R.append(("solve", f"Solver.solve, objective={obj}", make_solve, dict(objective=obj, iters=args.lbfgs_iters),
                  False))
        if args.iters_lo > 0:
            R.append(("solve", f"Solver.solve, objective={obj}, lbfgs_iters={args.iters_lo}", make_solve,
                      dict(objective=obj, iters=args.iters_lo), False))
        if obj != "pose-only":
            R.append(("batch", f"Solver.solve, objective={obj}, {args.batch_problems} problems", make_solve_batch,
                      dict(objective=obj), False))
            R += [("batch", f"Solver.solve, objective={obj}, {args.batch_problems} problems, {name}",
                   make_solve_batch, dict(objective=obj, solver_kw=kw), False) for name, kw in args.solve_configs]
        if obj == "pose-only":  # the bare problem as newton.ik solves it: LM alone, same iterations
            lm = f"Solver.solve, objective={obj}, LM polish only ({args.newton_ik_iters} iterations)"
            R += [("solve", lm, make_solve, dict(objective=obj, iters=0, lm_only=True), False),
                  ("solve", f"{lm}, launches only", make_solve, dict(objective=obj, iters=0, lm_only=True,
                                                                      core_only=True), False)]
        if obj == "mlp":
            R += [("solve", f"Solver.solve, objective={obj}, mlp_backend={b}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, mlp_backend=b), False) for b in args.mlp_backends]
        R += [("solve", f"Solver.solve, objective={obj}, step_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, step_threads=t), False) for t in args.step_threads]
        R += [("solve", f"Solver.solve, objective={obj}, term_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, term_threads=t), False)
              for t in args.term_threads if obj in ("mlp", "closed_form")]
        R += [("solve", f"Solver.solve, objective={obj}, step_threads={t}, term_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, step_threads=t, term_threads=t), False)
              for t in sorted(set(args.step_threads) & set(args.term_threads)) if obj in ("mlp", "closed_form")]
        R += [("solve", f"Solver.solve, objective={obj}, cost_block_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, cost_block=t), False) for t in args.cost_block_threads]
        R += [("solve", f"Solver.solve, objective={obj}, cost_block_threads={t}, step_threads={u}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, cost_block=t, step_threads=u), False)
              for t in args.cost_block_threads for u in args.step_threads if u > 1]
        R += [("solve", f"Solver.solve, objective={obj}, {name}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, solver_kw=kw), False) for name, kw in args.solve_configs]
        if args.no_variants:
            continue
        if cuda and not args.no_graph:  # the solver captures its solve on CUDA: also time it without
            R.append(("solve", f"Solver.solve, objective={obj}, use_graph=False", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, use_graph=False), False))
        R += [("solve", f"Solver.solve, objective={obj}, collision_threads={t}", make_solve,
               dict(objective=obj, iters=args.lbfgs_iters, collision_threads=t), False)
              for t in args.collision_threads if obj == "distance"]
        if cuda and obj == "mlp":  # "auto" runs "exact" for small solves on CUDA: the other mode beside it
            R += [("solve", f"Solver.solve, objective={obj}, time_line_search={m}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, line_search=m), False) for m in ("values", "exact")]
            if "warp" not in args.mlp_backends:
                R.append(("solve", f"Solver.solve, objective={obj}, mlp_backend=warp", make_solve,
                          dict(objective=obj, iters=args.lbfgs_iters, mlp_backend="warp"), False))
            R += [("solve", f"Solver.solve, objective={obj}, overlap_time_term={o}", make_solve,
                   dict(objective=obj, iters=args.lbfgs_iters, overlap=o), False) for o in (False, True)]
            R.append(("solve", f"Solver.solve, objective={obj}, mlp_precision=bf16", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, mlp_precision="bf16"), False))
            R.append(("solve", f"Solver.solve, objective={obj}, history=20", make_solve,
                      dict(objective=obj, iters=args.lbfgs_iters, history=20), False))
    R.append(("solve", f"newton.ik LM, {args.newton_ik_iters} iterations", make_newton_ik, {}, True))
    return [r for r in R if r[0] in args.items and (args.peers or not r[4])]


def is_variant(entry) -> bool:
    """A registry entry that times a solve with some option changed (not a default solve, the staged solve it is
    compared with, the LM-only bare solver or a peer)."""
    _, _, factory, kw, _ = entry
    if set(kw.get("solver_kw") or {}) == {"fused"}:
        return False
    return factory is make_solve and bool(set(kw) - {"objective", "iters", "lm_only", "core_only"})
