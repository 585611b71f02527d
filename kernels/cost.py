"""The IK cost of a batch of rows: FK, pose, joint limits and collision, value and gradient.

Four launches (:func:`launch_evaluate`): FK (``kernels.fk.fk_kernel``, one thread per row and arm,
along that arm's chain); a kernel for the joint limits and the pose (each joint's limit and pose
gradient in parallel, the row's limit sum, pose residual and terms), the sphere centres and the
bodies' bounding-sphere centres (one item a thread on CUDA, a row a thread on the CPU); a
collision kernel that splits the sphere pairs of each row over several threads with a body-pair
broad phase on the precomputed bounding spheres and adds each pair's gradient to its bodies'
force and moment sums; and a kernel with one thread per row and arm for the subtree sums and
joint projections. Only FK and the subtree pass stay serial, along one arm's chain.

The pose terms use a pseudo-Huber penalty ``w * delta * (sqrt(1 + |e|^2 / delta^2) - 1)``:
quadratic inside ``delta`` and linear (slope ``w``) outside, so a time term with a
bounded gradient cannot pull the optimum away from the target by more than a
fraction of ``delta``. The execution-time term is added by its own kernel or torch
function afterwards.
"""

import warp as wp

from .collision import Spheres, collision_groups, subtree_joint_grad
from .fk import Chain
from .pose import MODE_RELATIVE, joint_pose_derivative, right_jacobian_inv, row_residual

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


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


@wp.func
def joint_limit(params: CostParams, qj: float, lo_j: float, hi_j: float):
    """Joint-limit penalty of one joint [rad]: the parts above the upper and below the lower shrunk limit, and
    the slope."""
    act = params.limit_activation * (hi_j - lo_j)
    hi = qj - (hi_j - act)
    lo = (lo_j + act) - qj
    c_hi = float(0.0)
    c_lo = float(0.0)
    g = float(0.0)
    if hi > 0.0:
        c_hi = params.w_limits * hi * hi
        g = 2.0 * params.w_limits * hi
    if lo > 0.0:
        c_lo = params.w_limits * lo * lo
        g = -2.0 * params.w_limits * lo
    return c_hi, c_lo, g


@wp.func
def spread_row(
    chain: Chain,
    sph: Spheres,
    params: CostParams,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    X: wp.array2d(dtype=wp.transform),  # (R, L) from FK
    target: wp.array2d(dtype=wp.transform),  # (P, 2)
    problem: int,  # the row's problem (its target)
    width: int,  # W = max(dof, S, L): the items of a row
    row: int,
    t: int,  # the thread's lane in its row
    threads: int,  # T, threads per row
    with_grad: int,
    with_jac: int,  # 1 (with with_grad): also write the pose terms' Gauss-Newton factor into jac
    # outputs
    C: wp.array2d(dtype=wp.vec3),  # (R, S + L) sphere centres, then the bodies' bounding-sphere centres [m]
    F: wp.array2d(dtype=wp.vec3),  # (R, L) body force sums, zeroed
    M: wp.array2d(dtype=wp.vec3),  # (R, L) body moment sums, zeroed
    cost: wp.array(dtype=wp.float32),  # (R,) limit and pose cost
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) limit and pose gradient
    jac: wp.array3d(dtype=wp.float32),  # (R, 6, dof) weighted pose Jacobian (written with with_jac)
    terms: wp.array2d(dtype=wp.float32),  # (R, 4) position, orientation, limits, collision (zeroed)
    pos_err: wp.array(dtype=wp.float32),  # (R,) [m]
    rot_err: wp.array(dtype=wp.float32),  # (R,) [rad]
    min_dist: wp.array(dtype=wp.float32),  # (R,) [m], reset to 1e9
):
    """Lane t of a row's T lanes does the items k = t, t + T, ... < W. Item k is joint k's limit and pose
    gradient (item 0 also writes the cost and the terms: the joints' limit penalties summed in order, the pose
    penalties), sphere k's centre, body k's bounding-sphere centre (read by the broad phase of every body pair
    and obstacle of body k), and clearing body k's force and moment sums. A lane with a pose item evaluates
    the row's pose residual and penalty slopes itself, once. With ``with_jac`` (and the gradient), item k also
    writes column k of the pose terms' Gauss-Newton factor (:class:`EvalBuffers`, ``jac``)."""
    ndof = chain.dof_body.shape[0]
    ns = sph.body.shape[0]
    e_p = wp.vec3(0.0)
    phi = wp.vec3(0.0)
    e_pb = wp.vec3(0.0)
    phi_b = wp.vec3(0.0)
    dcp = float(0.0)
    dco = float(0.0)
    dcpb = float(0.0)
    dcob = float(0.0)
    jinv = wp.identity(3, dtype=float)  # d phi = Jr^-1(phi) w, for the Gauss-Newton factor
    jinv_b = wp.identity(3, dtype=float)
    if t == 0 or (with_grad != 0 and t < ndof):  # t is the thread's first item
        e_p, phi, e_pb, phi_b = row_residual(chain, X, row, target, problem, params.mode)
        if with_grad != 0 and with_jac != 0:
            jinv = right_jacobian_inv(phi)
            jinv_b = right_jacobian_inv(phi_b)
        cp, dcp = pseudo_huber(wp.dot(e_p, e_p), params.w_position, params.delta_position)
        co, dco = pseudo_huber(wp.dot(phi, phi), params.w_orientation, params.delta_orientation)
        cpb, dcpb = pseudo_huber(wp.dot(e_pb, e_pb), params.w_position, params.delta_position)
        cob, dcob = pseudo_huber(wp.dot(phi_b, phi_b), params.w_orientation, params.delta_orientation)
        if t == 0:
            climit = float(0.0)
            for j in range(ndof):  # the two sides added one by one (zero where inside the limits)
                c_hi, c_lo, g_j = joint_limit(params, q[row, j], lower[j], upper[j])
                climit += c_hi
                climit += c_lo
            perr = wp.length(e_p)
            rerr = wp.length(phi)
            if params.mode != MODE_RELATIVE:
                perr = wp.max(perr, wp.length(e_pb))
                rerr = wp.max(rerr, wp.length(phi_b))
            terms[row, 0] = cp + cpb
            terms[row, 1] = co + cob
            terms[row, 2] = climit
            terms[row, 3] = 0.0
            cost[row] = climit + cp + cpb + co + cob
            pos_err[row] = perr
            rot_err[row] = rerr
            min_dist[row] = 1.0e9
    for k in range(t, width, threads):
        if with_grad != 0 and k < ndof:
            c_hi, c_lo, g_lim = joint_limit(params, q[row, k], lower[k], upper[k])
            dp, dw = joint_pose_derivative(chain, X, row, k, params.mode)
            ek = e_p
            phik = phi
            jinvk = jinv
            sp = dcp
            so = dco
            if params.mode != MODE_RELATIVE and k >= chain.num_ref_dof:
                ek = e_pb
                phik = phi_b
                jinvk = jinv_b
                sp = dcpb
                so = dcob
            grad[row, k] = g_lim + 2.0 * (sp * wp.dot(ek, dp) + so * wp.dot(phik, dw))
            if with_jac != 0:  # the pose terms' Gauss-Newton factor: J~^T J~ = 2 sp dp dp^T + 2 so dphi dphi^T
                a = wp.sqrt(2.0 * sp)
                b = wp.sqrt(2.0 * so)
                dphi = jinvk * dw
                for i in range(3):
                    jac[row, i, k] = a * dp[i]
                    jac[row, 3 + i, k] = b * dphi[i]
        if k < ns:
            C[row, k] = wp.transform_point(X[row, sph.body[k]], sph.center[k])
        if k < chain.num_bodies:
            C[row, ns + k] = wp.transform_point(X[row, k], sph.body_center[k])
            if with_grad != 0:
                F[row, k] = wp.vec3(0.0)
                M[row, k] = wp.vec3(0.0)


@wp.kernel
def spread_kernel(
    chain: Chain,
    sph: Spheres,
    params: CostParams,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    X: wp.array2d(dtype=wp.transform),  # (R, L) from fk_kernel
    target: wp.array2d(dtype=wp.transform),  # (P, 2)
    rows_per_problem: int,
    width: int,  # W = max(dof, S, L)
    threads: int,  # T, threads per row
    with_grad: int,
    # outputs
    C: wp.array2d(dtype=wp.vec3),  # (R, S + L)
    F: wp.array2d(dtype=wp.vec3),  # (R, L)
    M: wp.array2d(dtype=wp.vec3),  # (R, L)
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    jac: wp.array3d(dtype=wp.float32),  # (R, 6, dof) or (0, 6, dof)
    terms: wp.array2d(dtype=wp.float32),  # (R, 4)
    pos_err: wp.array(dtype=wp.float32),  # (R,)
    rot_err: wp.array(dtype=wp.float32),  # (R,)
    min_dist: wp.array(dtype=wp.float32),  # (R,)
):
    """Stage 2, launch dim (R, T): :func:`spread_row` for lane t of row r."""
    row, t = wp.tid()
    spread_row(chain, sph, params, q, lower, upper, X, target, row // rows_per_problem, width, row, t, threads,
               with_grad, int(jac.shape[0] > 0), C, F, M, cost, grad, jac, terms, pos_err, rot_err, min_dist)


@wp.kernel
def collision_kernel(
    sph: Spheres,
    groups: wp.array(dtype=wp.vec4i),  # (Gs,) sph.groups, or sph.groups_split for many threads per row
    world_groups: wp.array(dtype=wp.vec4i),  # (Gw,) the matching world table
    params: CostParams,
    C: wp.array2d(dtype=wp.vec3),  # (R, S + L) sphere centres, then body bounding-sphere centres
    cull: float,
    threads: int,
    with_grad: int,
    # outputs
    F: wp.array2d(dtype=wp.vec3),  # (R, L) += sphere cost gradients per body
    M: wp.array2d(dtype=wp.vec3),  # (R, L) += their moments about the world origin
    terms: wp.array2d(dtype=wp.float32),  # (R, 4): raw collision cost accumulated into column 3
    min_dist: wp.array(dtype=wp.float32),  # (R,)
):
    """Stage 3: sphere pairs of a row split over ``T`` threads (launch dim (R, T)), broad phase per body pair;
    each group's pair gradients are summed in registers, then added to its bodies' force and moment sums."""
    row, t = wp.tid()
    c, d = collision_groups(sph, groups, world_groups, C, row, t, threads, params.margin, params.beta, cull,
                            with_grad, F, M)
    if c > 0.0:
        wp.atomic_add(terms, row, 3, c)
    wp.atomic_min(min_dist, row, d)


@wp.kernel
def collision_finish_kernel(
    chain: Chain,
    params: CostParams,
    X: wp.array2d(dtype=wp.transform),  # (R, L)
    with_grad: int,
    # outputs
    F: wp.array2d(dtype=wp.vec3),  # (R, L) subtree sums (in place)
    M: wp.array2d(dtype=wp.vec3),  # (R, L)
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
    terms: wp.array2d(dtype=wp.float32),  # (R, 4)
):
    """Stage 4, launch dim (R, 2): arm 0 weights the collision cost; thread (row, arm) sums that arm's forces
    and moments over its subtrees and projects them on its joint axes."""
    row, arm = wp.tid()
    if arm == 0:
        wc = params.w_collision * terms[row, 3]
        terms[row, 3] = wc
        cost[row] = cost[row] + wc
    if with_grad != 0 and params.w_collision > 0.0:
        subtree_joint_grad(chain, X, row, arm, params.w_collision, F, M, grad)


class EvalBuffers:
    """Outputs and scratch of :func:`launch_evaluate` over ``rows`` rows, and a time term's value and gradient.

    Attributes (float32 unless stated): ``X (rows, L)`` body transforms; ``C (rows, S + L)`` sphere centres, then
    the bodies' bounding-sphere centres [m]; ``F, M`` (rows, L) force and moment sums (one row without
    gradient); ``cost (rows,)``, ``grad (rows, dof)``, ``terms (rows, 4)``, ``pos_err`` [m], ``rot_err`` [rad],
    ``min_dist`` [m] (rows,); ``time_value (rows,)``, ``time_grad (rows, dof)``; with ``jacobian`` (and
    ``with_grad``), ``jac (rows, 6, dof)``: the pose terms' Jacobian weighted by the square roots of their
    Gauss-Newton weights, rows ``sqrt(2 s_p) d e_p / dq`` and ``sqrt(2 s_o) d phi / dq`` (``s`` the pseudo-Huber
    slope ``d penalty / d |e|^2``, ``phi`` the rotation vector of the residual; in absolute mode column k belongs
    to joint k's own arm), so that ``jac^T jac`` is their Gauss-Newton Hessian; else ``jac`` has no rows.
    """

    def __init__(self, rows: int, system, device, with_grad: bool, *, jacobian: bool = False):
        L, S, dof = len(system.body_names), system.num_spheres, system.dof
        g = rows if with_grad else 1
        self.rows = rows
        self.X = wp.empty((rows, L), dtype=wp.transform, device=device)
        self.C = wp.empty((rows, S + L), dtype=wp.vec3, device=device)
        self.F = wp.empty((g, L), dtype=wp.vec3, device=device)
        self.M = wp.empty((g, L), dtype=wp.vec3, device=device)
        self.cost = wp.zeros(rows, dtype=wp.float32, device=device)
        self.grad = wp.zeros((rows, dof), dtype=wp.float32, device=device)
        self.jac = wp.zeros((rows if jacobian and with_grad else 0, 6, dof), dtype=wp.float32, device=device)
        self.terms = wp.zeros((rows, 4), dtype=wp.float32, device=device)
        self.pos_err = wp.zeros(rows, dtype=wp.float32, device=device)
        self.rot_err = wp.zeros(rows, dtype=wp.float32, device=device)
        self.min_dist = wp.zeros(rows, dtype=wp.float32, device=device)
        self.time_value = wp.zeros(rows, dtype=wp.float32, device=device)
        self.time_grad = wp.zeros((rows, dof), dtype=wp.float32, device=device)


@wp.kernel
def add_time_kernel(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) rows [rad]
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof) problem starts [rad], row r belongs to r // seeds
    seeds: int,  # rows per problem
    value: wp.array(dtype=wp.float32),  # (R,) time-term value
    value_grad: wp.array2d(dtype=wp.float32),  # (R, dof) its gradient
    vmax: wp.array(dtype=wp.float32),  # (dof,) velocity limits [rad/s]
    weight: float,  # of the time term (0: not added)
    weight_distance: float,  # of the distance tie-breaker sum_k ((q_k - q0_k) / v_k)^2 (0: none)
    with_grad: int,
    # outputs
    cost: wp.array(dtype=wp.float32),  # (R,)
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
):
    """cost += weight * value + weight_distance * dist; grad likewise (one thread per row)."""
    row = wp.tid()
    p = row / seeds
    c = float(0.0)
    if weight != 0.0:
        c = weight * value[row]
    for j in range(q.shape[1]):
        g = float(0.0)
        if weight != 0.0 and with_grad != 0:
            g = weight * value_grad[row, j]
        if weight_distance != 0.0:
            u = (q[row, j] - q_start[p, j]) / vmax[j]
            c += weight_distance * u * u
            g += 2.0 * weight_distance * u / vmax[j]
        if with_grad != 0:
            grad[row, j] = grad[row, j] + g
    cost[row] = cost[row] + c


@wp.kernel
def add_linearized_kernel(
    q_trial: wp.array2d(dtype=wp.float32),  # (R * K, dof)
    q: wp.array2d(dtype=wp.float32),  # (R, dof) expansion points
    value: wp.array(dtype=wp.float32),  # (R,) term value at q
    value_grad: wp.array2d(dtype=wp.float32),  # (R, dof) term gradient at q
    weight: float,
    # outputs
    cost: wp.array(dtype=wp.float32),  # (R * K,)
):
    """cost += weight * (value + value_grad . (q_trial - q)), the term's first-order model at the trial (the
    line search reads only the trials' costs)."""
    t = wp.tid()
    row = t / (q_trial.shape[0] / q.shape[0])
    lin = value[row]
    for j in range(q.shape[1]):
        lin += value_grad[row, j] * (q_trial[t, j] - q[row, j])
    cost[t] = cost[t] + weight * lin


@wp.kernel
def add_value_kernel(
    value: wp.array(dtype=wp.float32),  # (R * K,) term value at each trial
    weight: float,
    # outputs
    cost: wp.array(dtype=wp.float32),  # (R * K,)
):
    """cost += weight * value: the term's exact value at the trial."""
    t = wp.tid()
    cost[t] = cost[t] + weight * value[t]
