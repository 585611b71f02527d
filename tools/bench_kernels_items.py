"""The kernel items of ``tools/bench_kernels.py``: FK, Jacobian, collision, cost and MLP.

Every factory takes ``(ctx, rows, **options)``, allocates its device arrays once and returns an ``Op`` whose
``fn`` does only the measured work: ``make_fk`` / ``make_fk_arm`` (``kernels.fk.fk_kernel``, both arms or the
tool arm), ``make_resjac`` / ``make_arm_jac`` (``kernels.pose.residual_jacobian_kernel``), ``make_evaluate``
(``Solver._evaluate``: the collision cost alone or the fused cost with a time term) and ``make_mlp``
(``TimeTermMLP`` value + gradient). Re-point them here when the solver's kernels change.
"""

from __future__ import annotations

import numpy as np
from bench_kernels_context import Ctx, Op, _solver, _with_threads
from bench_kernels_counts import (
    evaluate_bytes,
    evaluate_flops,
    evaluate_scratch_bytes,
    fk_bytes,
    fk_flops,
    jacobian_flops,
    mlp_counts,
    time_term_flops,
)


def make_fk(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    s = ctx.system
    q = ctx.warp(ctx.q(rows))
    X = wp.empty((rows, len(s._body_parent)), dtype=wp.transform, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)

    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)),
              flops_per_row=fk_flops(s._body_parent, s._body_type),
              note=f"both arms: {s.dof} DoF, {len(s._body_parent)} bodies")


def make_fk_arm(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    r = ctx.system.tool
    chain = ctx.arm_chain()
    q = ctx.warp(ctx.q(rows)[:, ctx.system.reference.dof:].copy())
    X = wp.empty((rows, len(r.body_names)), dtype=wp.transform, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 1), inputs=[chain, q], outputs=[X], device=ctx.device)

    return Op(fn, bytes_per_row=fk_bytes(r.dof, len(r.body_names)), flops_per_row=fk_flops(r.body_parent, r.body_type),
              note=f"tool arm {r.name}: {r.dof} DoF, {len(r.body_names)} bodies")


def make_resjac(ctx: Ctx, rows: int, with_fk: bool = False) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk
    from warp_etaik.kernels import pose as kpose

    s = ctx.system
    q = ctx.warp(ctx.q(rows))
    X = wp.empty((rows, len(s._body_parent)), dtype=wp.transform, device=ctx.device)
    wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)
    tgt = ctx.target_array()
    r = wp.zeros((rows, 6), dtype=wp.float32, device=ctx.device)
    J = wp.zeros((rows, 6, s.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        if with_fk:
            wp.launch(kfk.fk_kernel, dim=(rows, 2), inputs=[ctx.chain, q], outputs=[X], device=ctx.device)
        wp.launch(kpose.residual_jacobian_kernel, dim=rows, inputs=[ctx.chain, X, tgt, rows, 0], outputs=[r, J],
                  device=ctx.device)

    n = s.dof
    if with_fk:
        by, fl = 4 * n + 4 * (6 + 6 * n), fk_flops(s._body_parent, s._body_type) + jacobian_flops(n)
    else:  # reads the two TCP transforms and each joint's body transform
        by, fl = 28 * (2 + n) + 4 * (6 + 6 * n), jacobian_flops(n)
    return Op(fn, bytes_per_row=by, flops_per_row=fl,
              note="relative mode, 6 x dof Jacobian" + (", 2 launches" if with_fk else ", X precomputed"))


def make_arm_jac(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.kernels import fk as kfk
    from warp_etaik.kernels import pose as kpose

    r = ctx.system.tool
    chain = ctx.arm_chain()
    q = ctx.warp(ctx.q(rows)[:, ctx.system.reference.dof:].copy())
    X = wp.empty((rows, len(r.body_names)), dtype=wp.transform, device=ctx.device)
    tgt = ctx.warp(np.tile(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32), (1, 2, 1)), wp.transform)
    res = wp.zeros((rows, 6), dtype=wp.float32, device=ctx.device)
    J = wp.zeros((rows, 6, r.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        wp.launch(kfk.fk_kernel, dim=(rows, 1), inputs=[chain, q], outputs=[X], device=ctx.device)
        wp.launch(kpose.residual_jacobian_kernel, dim=rows, inputs=[chain, X, tgt, rows, 0], outputs=[res, J],
                  device=ctx.device)

    n = r.dof
    return Op(fn, bytes_per_row=4 * n + 4 * (6 + 6 * n) + 28 * len(r.body_names),
              flops_per_row=fk_flops(r.body_parent, r.body_type) + jacobian_flops(n),
              note=f"tool arm {r.name}: all-link FK + TCP-frame Jacobian, 2 launches")


def make_evaluate(ctx: Ctx, rows: int, objective: str, collision_only: bool = False,
                  collision_threads: int | None = None, cost_block: int | None = None) -> Op:
    from warp_etaik._src.ik.buffers import _Buffers
    from warp_etaik._src.ik.costs import CostJointLimits, CostPose, Weights, params_from_weights

    s = ctx.system
    solver = _solver(ctx, objective, rows, mppi_iters=0)
    bufs = _Buffers(solver, 1)
    bufs.q.assign(ctx.q(rows))
    bufs.target.assign(s.check_target(ctx.target, 1))
    bufs.q_start.assign(ctx.q_start.astype(np.float32))
    w = solver.weights
    if collision_only:
        w = Weights(pose=CostPose(weight_position=0.0, weight_orientation=0.0), limits=CostJointLimits(weight=0.0),
                    collision=w.collision)
    params = params_from_weights(w, margin=s.collision_margin)
    ev = bufs.main

    def evaluate():
        solver._evaluate(bufs.q, ev, bufs, rows, True, params)

    fn = _with_threads(evaluate, collision=collision_threads, block=cost_block)

    n = s.dof
    mlp_fl, mlp_wb = mlp_counts(ctx.time_model()) if objective == "mlp" else (0, 0)
    fl = evaluate_flops(s) + time_term_flops(objective, n, mlp_fl) + (2 * n + 2 if solver.time_term else 0)
    note = ("pose and limit weights 0: _evaluate still runs FK and the pose Jacobian" if collision_only
            else f"_evaluate: kinematic terms + time term {objective}" + (" (torch)" if objective == "mlp" else ""))
    from warp_etaik.kernels.policy import collision_threads as default_threads

    note += (f"; one launch, a block of {cost_block} threads a row" if cost_block
             else f"; {collision_threads or default_threads(rows, ctx.device)} collision threads a row")
    return Op(fn, graph="torch" if objective == "mlp" else "warp", bytes_per_row=evaluate_bytes(n),
              flops_per_row=fl, fixed_bytes=mlp_wb,
              note=f"{note}; {s.num_spheres} spheres, {len(s._pairs)} self + {len(s._world_pairs)} world pairs",
              extra=dict(scratch_bytes_per_row=evaluate_scratch_bytes(s)))


def make_mlp(ctx: Ctx, rows: int, backend: str = "torch", precision: str = "auto") -> Op:
    import warp as wp

    from warp_etaik._src.time.mlp_term import TimeTermMLP

    s = ctx.system
    model = ctx.time_model()
    term = TimeTermMLP(model, backend=backend, precision=precision)
    term.prepare(s, ctx.device)
    prec = term.precision_for(rows)
    q = ctx.warp(ctx.q(rows))
    q0 = ctx.warp(ctx.q_start.astype(np.float32))
    value = wp.zeros(rows, dtype=wp.float32, device=ctx.device)
    grad = wp.zeros((rows, s.dof), dtype=wp.float32, device=ctx.device)

    def fn():
        term(q, q0, rows, True, value, grad)

    def after():  # another backend or precision against the default torch term (same rows)
        if backend == "torch" and precision == "auto":
            return {}
        ref = TimeTermMLP(model)
        ref.prepare(s, ctx.device)
        rv = wp.zeros(rows, dtype=wp.float32, device=ctx.device)
        rg = wp.zeros((rows, s.dof), dtype=wp.float32, device=ctx.device)
        ref(q, q0, rows, True, rv, rg)
        fn()
        v, g, v0, g0 = value.numpy(), grad.numpy(), rv.numpy(), rg.numpy()
        return dict(max_abs_diff_value_s=float(np.abs(v - v0).max()),
                    max_rel_diff_grad=float(np.abs(g - g0).max() / max(np.abs(g0).max(), 1e-12)))

    fl, wb = mlp_counts(model)
    return Op(fn, graph="torch" if backend == "torch" else "warp", bytes_per_row=4 * (2 * s.dof + 1), flops_per_row=fl,
              fixed_bytes=wb, after=after,
              note=f"{6 * s.dof} inputs, {model.depth} x {model.width} {model.activation}, {prec}, "
                   f"value + d/dq, dense layers in {backend}")
