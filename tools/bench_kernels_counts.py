"""FLOP and byte counts of ``tools/bench_kernels.py``'s rows: what the floor fractions (% BW, % fp32) are of.

Per row of a batch: FK of all links, the relative-pose residual and Jacobian, the fused cost evaluation with
gradient (and its spilled scratch), the MLP time term's value and input gradient, and one L-BFGS iteration in
each time line-search mode. The counting conventions are in the comment below.
"""

from __future__ import annotations

# ----------------------------------------------------------------------------- counting
# FLOPs are counted at the level of Warp's builtins (warp/native/quat.h), one per fp32 add, sub or
# mul; sin, cos, sqrt, atan2 and a division count as one each:
#   quaternion product 16 mul + 12 add = 28; quat_rotate(q, v) = 33 (c: 3, d: 6, 8 per component);
#   transform composition T1 * T2 = quat_rotate + 3 + quaternion product = 64;
#   transform_point = transform_vector + 3 = 36; transform_inverse = 36; axis-angle quaternion = 6.
# Bytes that must move are the inputs a row reads and the outputs it must write to global memory;
# per-row scratch that a fused kernel could keep in registers (X, sphere centres...) is not counted
# (the current evaluate kernel's spilled scratch is reported as ``scratch_bytes_per_row``).
# The collision count is the dense work (every checked pair evaluated); a broad phase that skips
# far pairs does less, so its FLOP fraction is of the dense work it replaces.
F_QMUL, F_QROT = 28, 33
F_XFORM = F_QROT + 3 + F_QMUL
F_XPOINT = F_XINV = F_QROT + 3
F_AXANG = 6
F_RESIDUAL = F_XINV + F_XFORM + 3 + F_QMUL + 12  # inv(T_ref) T_tool, pose error, quaternion log
F_JRINV = 90  # inverse right Jacobian of SO(3): skew, k^2 (45), coefficients, sums
F_JCOL = 45 + 36 + 36 + 15  # per joint: axis to world + cross, two quat_rotate_inv, Jr^-1 * w
F_JMOTION = 45 + 36 + 36  # joint_pose_derivative (no Jr^-1)
F_PAIR = 16  # self pair: difference, length, radii, min, hinge (gradient only when active: not counted)
F_WORLD = 130  # sphere-obstacle pair: inverse pose, point, sdf, gradient to world, hinge
F_BACKPROP_SPHERE, F_BACKPROP_JOINT = 15, 57


def fk_flops(parent, jtype) -> int:
    """Per row: revolute body = axis-angle + origin * joint + parent * local; prismatic 3 + 64 + 64; fixed 64."""
    f = 0
    for p, t in zip(parent, jtype, strict=True):
        if t == 1:
            f += F_AXANG + F_XFORM
        elif t == 2:
            f += 3 + F_XFORM
        if p >= 0:
            f += F_XFORM
    return f


def fk_bytes(dof: int, bodies: int) -> int:
    return 4 * dof + 28 * bodies  # read q, write one transform (7 floats) per body


def jacobian_flops(dof: int) -> int:
    return F_RESIDUAL + F_JRINV + dof * F_JCOL


def evaluate_flops(system) -> int:
    """The cost evaluation of one row with gradient (kernels/cost.py launch_evaluate)."""
    n, L, S = system.dof, len(system._body_parent), system.num_spheres
    f = fk_flops(system._body_parent, system._body_type)
    f += F_RESIDUAL + 4 * 15 + 12  # residual, four pseudo-Huber terms, error norms
    f += n * (10 + F_JMOTION + 16)  # limits, pose derivative and gradient per joint
    f += S * (F_XPOINT + F_BACKPROP_SPHERE) + 6 * L + n * F_BACKPROP_JOINT
    f += F_PAIR * len(system._pairs) + F_WORLD * len(system._world_pairs)
    return f


def evaluate_bytes(dof: int) -> int:
    return 4 * (dof + 1 + dof + 4 + 3)  # read q; write cost, grad, 4 terms, 3 errors


def evaluate_scratch_bytes(system) -> int:
    L, S = len(system._body_parent), system.num_spheres
    return 2 * (28 * L + 24 * S + 24 * L)  # X, C, G, F, M written and read back at least once


def mlp_counts(model) -> tuple[int, int]:
    """(FLOPs per row, weight bytes per call) of value + input gradient: 2 * in * out per Linear
    forward, the same again for the input gradient (no weight gradients); elementwise work ignored."""
    from torch import nn

    macs = sum(m.in_features * m.out_features for m in model.modules() if isinstance(m, nn.Linear))
    wbytes = sum(p.numel() * p.element_size() for p in model.parameters())
    return 2 * 2 * macs, wbytes


def time_term_flops(objective: str, dof: int, mlp_flops: int) -> int:
    return {"distance": 7 * dof, "mlp": mlp_flops}.get(objective, 0)


def iteration_counts(system, solver, objective: str, mlp_flops: int, mlp_wbytes: int,
                     mode: str) -> tuple[int, int, int]:
    """(FLOPs per row, bytes per row, fixed bytes) of one L-BFGS iteration (kernels/lbfgs.py + one
    evaluation of all K trials) with line-search ``mode`` (the ``time_line_search`` the solve ran). Must
    move per row: read q, grad, the s/y history (m pairs), rho, count, head; write q, grad, cost, one new
    s/y pair, rho, count, head. Trial points, their costs and gradients can stay on chip; the MLP weights
    are read once per iteration.

    ``"exact"``: the cost and time term with gradient at every trial. ``"values"``: the time term's value
    alone at the trials (half of ``mlp_flops``, its forward pass), then the accepted point again with
    gradient. ``"linear"``: a first-order model of the time term at the trials (4 n per trial), the
    accepted point with gradient (plus the time value and gradient at the current point: n + 1 floats
    read and written)."""
    n, m, K = system.dof, solver.history, len(solver.line_search_scales)
    has_time = solver.time_term is not None
    mode = mode if has_time else "exact"
    f_add = 2 * n + 2 if has_time else 0
    f_time = time_term_flops(objective, n, mlp_flops) + f_add
    f_eval = evaluate_flops(system)
    f_dir = 8 * m * n + 4 * n + 2 * m
    f_accept = K * (2 * n + 3) + 5 * n
    by = 4 * (2 * m * n + 6 * n + m + 6)
    if mode == "linear":
        flops = f_dir + K * (3 * n + f_eval + 4 * n) + f_accept + f_eval + f_time
        by += 4 * 2 * (n + 1)
    elif mode == "values":
        f_value = time_term_flops(objective, n, mlp_flops // 2) + 1  # the MLP's forward pass; add_value
        flops = f_dir + K * (3 * n + f_eval + f_value) + f_accept + f_eval + f_time
    else:
        flops = f_dir + K * (3 * n + f_eval + f_time) + f_accept
    return flops, by, (mlp_wbytes if objective == "mlp" else 0)
