"""The fused IK cost of one row: FK, pose, joint limits and collision, value and gradient.

The pose terms use a pseudo-Huber penalty ``w * delta * (sqrt(1 + |e|^2 / delta^2) - 1)``:
quadratic inside ``delta`` and linear (slope ``w``) outside, so a time term with a
bounded gradient cannot pull the optimum away from the target by more than a
fraction of ``delta``. The execution-time term is added by its own kernel or torch
function afterwards.
"""

import warp as wp

from .collision import Spheres, backprop_sphere_grad, collision_row, sphere_world_centers
from .fk import Chain, fk_row
from .pose import MODE_RELATIVE, joint_pose_derivative, row_residual


@wp.struct
class CostParams:
    """Weights and shape parameters of the kinematic cost terms.

    Attributes:
        w_position, w_orientation: pose weights [1/m, 1/rad].
        delta_position [m], delta_orientation [rad]: pseudo-Huber widths.
        w_limits: joint-limit weight [1/rad^2]; limit_activation: fraction of each range
            by which the limits are shrunk before the penalty starts.
        w_collision: collision weight [1/m]; margin [m]: clearance below which a pair is
            penalised; beta [m]: hinge smoothing width.
        mode: 0 relative target, 1 absolute (one world pose per arm).
    """

    w_position: wp.float32
    w_orientation: wp.float32
    delta_position: wp.float32
    delta_orientation: wp.float32
    w_limits: wp.float32
    limit_activation: wp.float32
    w_collision: wp.float32
    margin: wp.float32
    beta: wp.float32
    mode: wp.int32


@wp.func
def pseudo_huber(u: float, w: float, delta: float):
    """Value and d/du of w * delta * (sqrt(1 + u / delta^2) - 1), u = |e|^2."""
    s = wp.sqrt(1.0 + u / (delta * delta))
    return w * delta * (s - 1.0), w / (2.0 * delta * s)


@wp.kernel
def evaluate_kernel(
    chain: Chain,
    sph: Spheres,
    params: CostParams,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    target: wp.array2d(dtype=wp.transform),  # (P, 2)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    rows_per_problem: int,
    with_grad: int,
    # outputs
    X: wp.array2d(dtype=wp.transform),  # (R, L) scratch: body transforms
    C: wp.array2d(dtype=wp.vec3),  # (R, S) scratch: sphere centres
    G: wp.array2d(dtype=wp.vec3),  # (R, S) scratch: sphere gradients
    F: wp.array2d(dtype=wp.vec3),  # (R, L) scratch
    M: wp.array2d(dtype=wp.vec3),  # (R, L) scratch
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    terms: wp.array2d(dtype=wp.float32),  # (R, 4) position, orientation, limits, collision
    pos_err: wp.array(dtype=wp.float32),  # (R,) [m]
    rot_err: wp.array(dtype=wp.float32),  # (R,) [rad]
    min_dist: wp.array(dtype=wp.float32),  # (R,) [m]
):
    row = wp.tid()
    problem = row / rows_per_problem
    ndof = chain.dof_body.shape[0]
    fk_row(chain, q, row, X)

    e_p, phi, e_pb, phi_b = row_residual(chain, X, row, target, problem, params.mode)
    cp, dcp = pseudo_huber(wp.dot(e_p, e_p), params.w_position, params.delta_position)
    co, dco = pseudo_huber(wp.dot(phi, phi), params.w_orientation, params.delta_orientation)
    cpb, dcpb = pseudo_huber(wp.dot(e_pb, e_pb), params.w_position, params.delta_position)
    cob, dcob = pseudo_huber(wp.dot(phi_b, phi_b), params.w_orientation, params.delta_orientation)
    perr = wp.length(e_p)
    rerr = wp.length(phi)
    if params.mode != MODE_RELATIVE:
        perr = wp.max(perr, wp.length(e_pb))
        rerr = wp.max(rerr, wp.length(phi_b))

    climit = float(0.0)
    for j in range(ndof):
        qj = q[row, j]
        act = params.limit_activation * (upper[j] - lower[j])
        hi = qj - (upper[j] - act)
        lo = (lower[j] + act) - qj
        g = float(0.0)
        if hi > 0.0:
            climit += params.w_limits * hi * hi
            g = 2.0 * params.w_limits * hi
        if lo > 0.0:
            climit += params.w_limits * lo * lo
            g = -2.0 * params.w_limits * lo
        if with_grad != 0:
            dp, dw = joint_pose_derivative(chain, X, row, j, params.mode)
            if params.mode == MODE_RELATIVE or j < chain.num_ref_dof:
                g += 2.0 * (dcp * wp.dot(e_p, dp) + dco * wp.dot(phi, dw))
            else:
                g += 2.0 * (dcpb * wp.dot(e_pb, dp) + dcob * wp.dot(phi_b, dw))
            grad[row, j] = g

    sphere_world_centers(sph, X, row, C)
    ccol, dmin = collision_row(sph, C, row, params.margin, params.beta, with_grad, G)
    if with_grad != 0 and params.w_collision > 0.0:
        backprop_sphere_grad(chain, sph, X, C, G, row, params.w_collision, F, M, grad)

    terms[row, 0] = cp + cpb
    terms[row, 1] = co + cob
    terms[row, 2] = climit
    terms[row, 3] = params.w_collision * ccol
    cost[row] = cp + cpb + co + cob + climit + params.w_collision * ccol
    pos_err[row] = perr
    rot_err[row] = rerr
    min_dist[row] = dmin


@wp.kernel
def add_scaled_kernel(
    value: wp.array(dtype=wp.float32),  # (R,)
    value_grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    weight: float,
    with_grad: int,
    # outputs
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
):
    """cost += weight * value; grad += weight * value_grad (one thread per row)."""
    row = wp.tid()
    cost[row] = cost[row] + weight * value[row]
    if with_grad != 0:
        for j in range(grad.shape[1]):
            grad[row, j] = grad[row, j] + weight * value_grad[row, j]
