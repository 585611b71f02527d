"""The IK cost of a set of rows: the four kernels of :mod:`kernels.cost` or the one launch of
:mod:`kernels.cost_block`, as the threads-per-row policy (``kernels.policy.cost_block_threads``) picks."""

import warp as wp

from . import cost as kcost
from . import cost_block, policy
from .fk import fk_kernel

__all__ = ["launch_evaluate"]


def launch_evaluate(chain, sph, params, q, target, lower, upper, rows_per_problem: int, with_grad: bool, out, *,
                    cull: float, device, threads: int | None = None, spread_threads: int | None = None,
                    block_threads: int | None = None) -> None:
    """The IK cost of ``q.shape[0]`` rows: four launches (or one), no host synchronisation.

    Args:
        out: a :class:`kernels.cost.EvalBuffers` of at least ``q.shape[0]`` rows.
        cull: broad-phase distance [m], at least the collision margin; the returned
            minimum distance is exact below it (pass a large value for exact distances).
        threads: threads per row for the pair loop (default :func:`kernels.policy.collision_threads`).
        spread_threads: threads per row for :func:`kernels.cost.spread_kernel` (default: one per item,
            ``max(dof, S, L)``, on CUDA; one on the CPU, which then evaluates each row's pose residual once instead
            of once per joint).
        block_threads: if > 0, one ``cost_block.evaluate_block_kernel`` launch with a block of that many
            threads a row instead of the four kernels (``threads`` and ``spread_threads`` are then unused;
            default :func:`kernels.policy.cost_block_threads`).
    """
    rows = q.shape[0]
    wg = int(with_grad)
    S = sph.body.shape[0]
    W = max(chain.dof_body.shape[0], S, int(chain.num_bodies))
    cuda = wp.get_device(device).is_cuda
    B = policy.cost_block_threads(rows, device) if block_threads is None else int(block_threads)
    if B > 0:
        if chain.num_bodies <= cost_block.BLOCK_MAX_BODIES:  # (read at call time: a test lowers it)
            # the CPU device runs one lane a block unless wp.config.enable_cpu_blocks: the pair tables for that
            lanes = B if cuda or wp.config.enable_cpu_blocks else 1
            split = lanes >= policy.SPLIT_GROUPS_THREADS
            wp.launch_tiled(cost_block.evaluate_block_kernel, dim=[rows], block_dim=B,
                            inputs=[chain, sph, sph.groups_split if split else sph.groups,
                                    sph.world_groups_split if split else sph.world_groups, params, q, lower, upper,
                                    target, rows_per_problem, W, float(cull), wg],
                            outputs=[out.X, out.C, out.F, out.M, out.cost, out.grad, out.jac, out.terms,
                                     out.pos_err, out.rot_err, out.min_dist], device=device)
            return
    T = policy.collision_threads(rows, device) if threads is None else int(threads)
    wp.launch(fk_kernel, dim=(rows, 2), inputs=[chain, q], outputs=[out.X], device=device)
    Ts = (W if cuda else 1) if spread_threads is None else int(spread_threads)
    wp.launch(kcost.spread_kernel, dim=(rows, Ts),
              inputs=[chain, sph, params, q, lower, upper, out.X, target, rows_per_problem, W, Ts, wg],
              outputs=[out.C, out.F, out.M, out.cost, out.grad, out.jac, out.terms, out.pos_err, out.rot_err,
                       out.min_dist], device=device)
    split = T >= policy.SPLIT_GROUPS_THREADS  # many threads a row: pieces of at most 8 pairs balance them
    wp.launch(kcost.collision_kernel, dim=(rows, T),
              inputs=[sph, sph.groups_split if split else sph.groups,
                      sph.world_groups_split if split else sph.world_groups, params, out.C, float(cull), T, wg],
              outputs=[out.F, out.M, out.terms, out.min_dist], device=device)
    wp.launch(kcost.collision_finish_kernel, dim=(rows, 2), inputs=[chain, params, out.X, wg],
              outputs=[out.F, out.M, out.cost, out.grad, out.terms], device=device)
