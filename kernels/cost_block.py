"""The IK cost of a batch of rows in one launch: one block of threads a row, block barriers between the stages.

The stages and their outputs are those of :func:`warp_etaik.kernels.evaluate.launch_evaluate`'s four kernels, which
selects this kernel with ``block_threads`` > 0 (see ``docs/design.md``, "Cost evaluation: one launch"). Its own
module, so that Warp builds it only where it is used.
"""

import warp as wp

from .collision import Spheres, collision_groups, subtree_joint_grad
from .cost import CostParams, spread_row
from .fk import Chain, arm_bodies, body_local, body_world

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

BLOCK_MAX_BODIES = wp.constant(64)
"""Most bodies :data:`evaluate_block_kernel` takes (their joint transforms sit in a shared-memory tile of this
size, 1.8 kB); ``evaluate.launch_evaluate`` runs the four kernels for larger trees."""


@wp.kernel
def evaluate_block_kernel(
    chain: Chain,
    sph: Spheres,
    groups: wp.array(dtype=wp.vec4i),  # (Gs,) sph.groups, or sph.groups_split for many threads per row
    world_groups: wp.array(dtype=wp.vec4i),  # (Gw,) the matching world table
    params: CostParams,
    q: wp.array2d(dtype=wp.float32),  # (R, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    target: wp.array2d(dtype=wp.transform),  # (P, 2)
    rows_per_problem: int,
    width: int,  # W = max(dof, S, L)
    cull: float,
    with_grad: int,
    # outputs
    X: wp.array2d(dtype=wp.transform),  # (R, L)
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
    """The four stages of :func:`launch_evaluate` in one launch, one block of T threads a row
    (``wp.launch_tiled(dim=[R], block_dim=T)``), with a block barrier between stages: every lane computes
    joint transforms (one body a lane, into shared memory), lanes 0 and 1 multiply them along the two arms'
    chains, every lane spreads items (:func:`spread_row`) and pair groups
    (:func:`~warp_etaik.kernels.collision.collision_groups`), the block sums the collision cost and takes
    the minimum distance (tile reductions, no atomics on ``terms``), and lanes 0 and 1 sum the subtrees.
    With T = 1 (the CPU device's blocks) one lane does every stage in the order of the four kernels."""
    row, t = wp.tid()
    nt = wp.block_dim()
    nb = chain.num_bodies
    local = wp.tile_zeros(shape=BLOCK_MAX_BODIES, dtype=wp.transform, storage="shared")
    for k0 in range(0, nb, nt):  # every body's joint motion at once, one lane a body
        b = k0 + t
        x = wp.transform_identity()
        if b < nb:
            x = body_local(chain, q, row, b)
        wp.tile_scatter_masked(local, wp.min(b, nb - 1), x, b < nb)  # (ends with a block barrier)
    for arm in range(t, 2, nt):  # then each arm's chain of products, from shared memory
        first, last = arm_bodies(chain, arm)
        prev = wp.transform_identity()
        for b in range(first, last):
            prev = body_world(chain, X, row, first, b, prev, wp.tile_extract(local, b))
            X[row, b] = prev
    barrier = wp.tile_zeros(shape=1, dtype=wp.int32, storage="shared")
    wp.tile_scatter_masked(barrier, 0, 0, False)  # X complete (the call is a block barrier)
    spread_row(chain, sph, params, q, lower, upper, X, target, row // rows_per_problem, width, row, t, nt, with_grad,
               int(jac.shape[0] > 0), C, F, M, cost, grad, jac, terms, pos_err, rot_err, min_dist)
    wp.tile_scatter_masked(barrier, 0, 0, False)  # C complete, F and M cleared, the pose cost written
    c, d = collision_groups(sph, groups, world_groups, C, row, t, nt, params.margin, params.beta, cull,
                            with_grad, F, M)
    # the reductions end with block barriers: after them every lane's force and moment sums are added too
    c_row = wp.tile_extract(wp.tile_sum(wp.tile(c)), 0)
    d_row = wp.tile_extract(wp.tile_min(wp.tile(d)), 0)
    if t == 0:
        wc = params.w_collision * c_row
        terms[row, 3] = wc
        cost[row] = cost[row] + wc
        min_dist[row] = d_row
    if with_grad != 0 and params.w_collision > 0.0:
        for arm in range(t, 2, nt):
            subtree_joint_grad(chain, X, row, arm, params.w_collision, F, M, grad)
