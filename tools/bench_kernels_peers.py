"""The peers of ``tools/bench_kernels.py``, on the same robot and batch as its own rows.

``newton.eval_fk`` on a model of B worlds, Newton's batched FK (the one ``newton.ik`` uses), ``newton.ik``
(Levenberg-Marquardt, analytic Jacobian, through ``NewtonRelativeIK``) and ``pytorch-kinematics`` FK and
Jacobian (the tool arm's URDF alone). Each FK peer is checked against this project's FK (``tcp_check_m``);
their floor fractions are of this project's counts.
"""

from __future__ import annotations

import time

import numpy as np
from bench_kernels_context import Ctx, Op, Skip
from bench_kernels_counts import fk_bytes, fk_flops, jacobian_flops


def _tool_tcp_rel(X: np.ndarray, robot, offset: int = 0) -> np.ndarray:
    """(B, 3) position of the tool's tcp_link in the arm's root frame from (B, L, 7) world transforms."""
    from warp_etaik._src.model.transforms import pose_to_matrix

    root = pose_to_matrix(X[:, offset].astype(np.float64))
    link = pose_to_matrix(X[:, offset + robot.body_index(robot.tcp_link)].astype(np.float64))
    return (np.linalg.inv(root) @ link)[:, :3, 3]


def _newton_worlds_model(ctx: Ctx, worlds: int):
    """The system's two arms imported as in ``build_newton_model`` (same URDFs, bases, joint order), without
    collision shapes (FK does not read them), replicated into ``worlds`` worlds."""
    import xml.etree.ElementTree as ET

    import newton

    from warp_etaik._src.sim import scene as sim

    def no_shapes(text):
        root = ET.fromstring(text)
        for link in root.findall("link"):
            for c in link.findall("collision"):
                link.remove(c)
        return ET.tostring(root, encoding="unicode")

    one = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    for i, robot in enumerate((ctx.system.reference, ctx.system.tool)):
        arm = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
        arm.add_urdf(no_shapes(sim._collision_urdf(robot.urdf_path, None)), floating=False,
                     collapse_fixed_joints=False)
        one.add_builder(arm, xform=sim._wp_transform(sim._root_pose(robot, None)), label_prefix=sim._ARM_NAMES[i])
    big = newton.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    big.replicate(one, worlds)
    return big.finalize(device=ctx.device), one.body_count


def _newton_tcp_check(ctx: Ctx, body_q: np.ndarray, q: np.ndarray) -> float:
    """Largest tool-TCP position difference [m] between Newton's body poses (B, bodies, 7) and ours."""
    from warp_etaik._src.model.transforms import pose_to_matrix

    scene, s = ctx.newton_scene(), ctx.system
    b = scene.body_labels.index(f"tool/{s.tool.tcp_link}")
    tcp = pose_to_matrix(body_q[:, b].astype(np.float64)) @ pose_to_matrix(s.tool.tcp_offset)
    ours = s.fk(q.astype(np.float64), device=ctx.device)[1][:, :3]
    return float(np.abs(tcp[:, :3, 3] - ours).max())


def make_newton_fk_worlds(ctx: Ctx, rows: int) -> Op:
    import newton
    import warp as wp

    if rows > ctx.args.newton_worlds_max:
        raise Skip(f"B worlds > --newton-worlds-max {ctx.args.newton_worlds_max} (host model build grows with B)")
    t = time.perf_counter()
    model, nb = _newton_worlds_model(ctx, rows)
    build_s = time.perf_counter() - t
    qn = ctx.newton_q(ctx.q(rows))
    jq = wp.array(qn.reshape(-1), dtype=wp.float32, device=ctx.device)
    state = model.state()
    qd = model.joint_qd

    def fn():
        newton.eval_fk(model, jq, qd, state)

    def after():
        fn()
        k = min(rows, 64)
        body_q = state.body_q.numpy().reshape(rows, nb, 7)[:k]
        return dict(tcp_check_m=_newton_tcp_check(ctx, body_q, ctx.q(rows)[:k]), model_build_s=build_s)

    s = ctx.system
    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)), flops_per_row=fk_flops(s._body_parent,
                                                                                           s._body_type),
              after=after, note=f"{rows} worlds, {nb} bodies each, body_q and body_qd written; floor: our counts")


def make_newton_fk_batched(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    try:
        from newton._src.sim.ik.ik_common import eval_fk_batched
    except ImportError as e:
        raise Skip(f"newton's batched FK not found ({e})") from None
    model = ctx.newton_scene().model
    q = ctx.q(rows)
    jq = wp.array(ctx.newton_q(q), dtype=wp.float32, device=ctx.device)
    jqd = wp.zeros((rows, model.joint_dof_count), dtype=wp.float32, device=ctx.device)
    body_q = wp.zeros((rows, model.body_count), dtype=wp.transform, device=ctx.device)
    body_qd = wp.zeros((rows, model.body_count), dtype=wp.spatial_vector, device=ctx.device)

    def fn():
        eval_fk_batched(model, jq, jqd, body_q, body_qd)

    def after():
        k = min(rows, 64)
        return dict(tcp_check_m=_newton_tcp_check(ctx, body_q.numpy()[:k], q[:k]))

    s = ctx.system
    return Op(fn, bytes_per_row=fk_bytes(s.dof, len(s._body_parent)),
              flops_per_row=fk_flops(s._body_parent, s._body_type), after=after,
              note=f"newton._src.sim.ik.ik_common.eval_fk_batched on build_newton_model ({model.body_count} bodies)")


def _pk_inputs(ctx: Ctx, rows: int):
    import torch

    pk, chain, serial = ctx.pk()
    r = ctx.system.tool
    q = ctx.q(rows)[:, ctx.system.reference.dof:]
    names = list(r.joint_names)
    cols = [names.index(n) for n in chain.get_joint_parameter_names()]
    scols = [names.index(n) for n in serial.get_joint_parameter_names()]
    th = torch.as_tensor(q[:, cols].copy(), device=ctx.tdev)
    sth = torch.as_tensor(q[:, scols].copy(), device=ctx.tdev)
    return pk, chain, serial, q, th, sth


def _arm_fk_rel(ctx: Ctx, q_arm: np.ndarray) -> np.ndarray:
    import warp as wp

    from warp_etaik.kernels import fk as kfk

    r = ctx.system.tool
    qd = ctx.warp(q_arm.astype(np.float32))
    X = wp.empty((len(q_arm), len(r.body_names)), dtype=wp.transform, device=ctx.device)
    wp.launch(kfk.fk_kernel, dim=(len(q_arm), 1), inputs=[ctx.arm_chain(), qd], outputs=[X], device=ctx.device)
    return _tool_tcp_rel(X.numpy(), r)


def make_pk_fk(ctx: Ctx, rows: int) -> Op:
    pk, chain, _, q, th, _ = _pk_inputs(ctx, rows)
    r = ctx.system.tool
    out = {}

    def fn():
        out["fk"] = chain.forward_kinematics(th)

    def after():
        fn()
        k = min(rows, 64)
        m = {n: t.get_matrix()[:k].double().cpu().numpy() for n, t in out["fk"].items()}
        root = m[chain.get_link_names()[0]] if hasattr(chain, "get_link_names") else np.eye(4)
        rel = (np.linalg.inv(root) @ m[r.tcp_link])[:, :3, 3]
        return dict(tcp_check_m=float(np.abs(rel - _arm_fk_rel(ctx, q[:k])).max()))

    return Op(fn, graph="torch" if ctx.args.pk_graph else None, bytes_per_row=fk_bytes(r.dof, len(r.body_names)),
              flops_per_row=fk_flops(r.body_parent, r.body_type), after=after,
              note=f"tool arm {r.name} URDF ({len(chain.get_link_names())} links); floor: our counts")


def make_pk_jac(ctx: Ctx, rows: int) -> Op:
    _, _, serial, _, _, sth = _pk_inputs(ctx, rows)
    r = ctx.system.tool

    def fn():
        serial.jacobian(sth)

    n = r.dof
    return Op(fn, graph="torch" if ctx.args.pk_graph else None,
              bytes_per_row=4 * n + 4 * (6 + 6 * n) + 28 * len(r.body_names),
              flops_per_row=fk_flops(r.body_parent, r.body_type) + jacobian_flops(n),
              note=f"tool arm {r.name}, SerialChain.jacobian to {r.tcp_link}; floor: our counts")


def make_newton_ik(ctx: Ctx, rows: int) -> Op:
    import warp as wp

    from warp_etaik.apps.baselines import NewtonRelativeIK

    s = ctx.system
    ik = NewtonRelativeIK(s, num_seeds=rows, iterations=ctx.args.newton_ik_iters, problems=1, device=ctx.device)
    first = ik.solve(ctx.target, ctx.q_start)  # uploads the inputs step_only() reuses

    def fn():
        ik.step_only()

    def after():
        res = ik.solve(ctx.target, ctx.q_start)
        ok = (res["position_error"] <= 1e-3) & (res["rotation_error"] <= 1e-2) & s.within_limits(res["q"])
        return dict(success=float(ok.mean()), pose_success=float(ok.mean()),
                    position_error=float(res["position_error"][0]), rotation_error=float(res["rotation_error"][0]),
                    first_solve_s=float(first["compute_time"]))

    wp.synchronize_device(ctx.device)
    return Op(fn, graph="warp", heavy=False, after=after,
              note=f"1 problem x {rows} seeds, {ctx.args.newton_ik_iters} LM iterations, analytic Jacobian, "
                   "relative pose + joint limits (no time term, no collision); step only; tolerance 1 mm / 0.01 rad")
