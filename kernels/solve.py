"""The per-seed stages of a solve in one launch: seeding, MPPI, L-BFGS with its line search, polish, final evaluation.

Every seed's stages depend only on that seed (and on read-only tables: the kinematic chain, the spheres, the time
network's weights); only the selection afterwards looks across seeds. So :func:`solve_kernel` runs them all in
one ``wp.launch_tiled`` (launch dim ``[blocks]``, ``block_dim`` T): a block takes work items of G consecutive seed
rows in turn and runs every stage for them, its threads sharing the work of each stage; block barriers separate
the stages. The cost of a set of rows (:func:`evaluate` inside the factory) is staged in the block's scratch rows
and evaluated by all its threads: FK (each body's joint motion a thread, then the chain products a thread per row
and arm), the pose, limit and sphere items of each row, the sphere pairs (several threads a row, a body-pair broad
phase), the subtree pass, and the time term (the distance surrogate with the row in registers,
:mod:`kernels.solve_rows`' ``distance_row``; the smoothed closed form with the row's joints over the threads,
:mod:`kernels.time_lanes`; or the time network's dense layers as tile products, :mod:`kernels.mlp_block`).
A seed's L-BFGS step is :mod:`kernels.step_lanes`' ``step``, its joints over a half warp's lanes on CUDA (one thread
on the CPU), its vectors in registers.

The cost is inlined where it is called, and called in three places (MPPI, the L-BFGS loop, the final evaluation):
the L-BFGS stage and the refinement are one loop over two passes, and one L-BFGS iteration evaluates its trials and
points at one call site. As a call (``__noinline__``) the cost took about 4 KB of struct arguments a call through
the stack, and the kernel an 18.6 KB stack frame (sm_90, ``tools/kernel_resources.py``); inlined at ten call sites
it compiled for minutes. With few rows the per-row items go item-major (:func:`spread_item`), and the smoothed
closed-form time spreads a row's joints over the threads (:mod:`kernels.time_lanes`).

Row ``r`` is seed ``r % S`` of problem ``r // S``. Randomness (the MPPI noise) is keyed by the seed's index within
its problem, so a problem's answer does not depend on the other problems of the batch, nor on G or the number of
blocks (which only schedule the same per-seed arithmetic).

The stages, per work item (``SolveParams.stages`` says which run: a solve that keeps only each problem's best rows
after a few iterations, or refines only its best rows, is several launches of this kernel on gathered rows; the
host's :class:`warp_etaik._src.ik.fused.FusedSolve` allocates the arrays):

1. seeding (``kernels.seeds``): the start, points near it, and the Halton table's samples;
2. MPPI (``mppi_iters``): ``particles`` per seed around its mean (particle 0 is the mean), their costs (values,
   the time term's value), the exponentially weighted update of mean and spread, the best particle so far;
3. L-BFGS (``lbfgs_iters``): the parallel line search over ``trials`` step scales, with the time term exact at
   the trials (``SEARCH_EXACT``, value and gradient), by value only (``SEARCH_VALUES``) or by its first-order model
   (``SEARCH_LINEAR``, a step whose exact cost rose undone); the two non-exact modes evaluate the accepted point
   again (value, gradient, Gauss-Newton factor) and push the curvature pair from exact gradients;
4. the Levenberg-Marquardt pose polish (``kernels.polish``, a seed's joints over its lanes as the step's);
   then the refinement (``refine_iters`` more L-BFGS iterations and a second polish);
5. the final exact evaluation (min distances without broad-phase culling, the time term's value), for the
   selection kernels.
"""

import warp as wp

from .block_rows import rows_view_func, tile_address_float, tile_address_transform, tile_address_vec3
from .collision import Spheres, collision_groups, subtree_joint_grad
from .cost import CostParams, spread_row
from .fk import Chain, arm_bodies, body_local, body_world
from .lbfgs import block_barrier, push_pair
from .mlp_block import mlp_rows_func
from .mppi import particle_value, update_joint
from .polish import polish_funcs
from .seeds import seed_value
from .solve_rows import row_funcs
from .solve_state import (
    _P,
    PROFILE_SLOTS,
    PROFILE_STAGES,
    SEARCH_EXACT,
    SEARCH_LINEAR,
    SEARCH_VALUES,
    STAGE_FINAL,
    STAGE_LBFGS,
    STAGE_POLISH,
    STAGE_SEED,
    STAGES_ALL,
    TIME_CLOSED_FORM,
    TIME_DISTANCE,
    TIME_MLP,
    TIME_NONE,
    Problems,
    Scratch,
    SeedState,
    SolveParams,
    mlp_struct,
)
from .step_lanes import step_funcs
from .time_lanes import smooth_time_lanes
from .time_mlp import feature_item, output_item
from .timer import cycles, lap, nanoseconds, tally

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

__all__ = ["PROFILE_SLOTS", "PROFILE_STAGES", "SEARCH_EXACT", "SEARCH_LINEAR", "SEARCH_VALUES", "STAGES_ALL",
           "STAGE_FINAL", "STAGE_LBFGS", "STAGE_POLISH", "STAGE_SEED", "TIME_CLOSED_FORM",
           "TIME_DISTANCE", "TIME_MLP", "TIME_NONE", "Problems", "Scratch", "SeedState", "SolveParams", "mlp_struct",
           "solve_kernel", "spread_item"]

_KERNELS: dict = {}


@wp.func
def spread_item(u: int, n: int, width: int, interleave: int):
    """Item ``u`` of the cost's per-row items (``n`` rows of ``width`` items, ``kernels.cost.spread_row``) as
    ``(row, item)``: row-major (a row's items on consecutive threads), or with ``interleave`` item-major (item k of
    every row before item k + 1), which puts each row's pose items (k < dof) on threads of their own when the n dof
    of them fit the block's threads; otherwise, with a row's pose items on consecutive threads, the threads whose
    items wrap onto the next row do two of them in turn."""
    if interleave != 0:
        k = u // n
        return u - k * n, k
    i = u // width
    return i, u - i * width


#: The shared tiles' addresses a kernel passes its stages (the cost's ``X``, ``C``, ``F``, ``M``, the L-BFGS
#: history's ``s``, ``y``, ``rho``, ``alpha``; 0: the global arrays).
_addresses = wp.types.vector(length=8, dtype=wp.uint64)


def solve_kernel(*, dof: int, mlp: tuple | None = None, profile: bool = False, local: tuple | None = None,
                 lanes: int = 1):
    """The fused kernel, with the time network compiled in when ``mlp`` is given (built once per key, then cached).

    Args:
        dof: the system's joints (the per-row vectors of :func:`kernels.solve_rows.row_funcs` have this length).
        mlp: ``None`` (no network: the distance, closed-form and pose-only objectives), or ``(dof, width, activation,
            rows, chunk, dtype, tf32)``: the network's joints and hidden width, its activation, the rows M and weight
            chunk TK of :func:`kernels.mlp_block.mlp_rows_func`, the weight dtype and TF32 products.
        profile: a profiling build: each block's thread 0 adds each stage's cycles to its slots of ``Scratch.prof``
            (block ``b``'s stage ``k`` at ``b * PROFILE_SLOTS + k``, :data:`PROFILE_STAGES`).
        local: ``None`` (the cost's transforms, centres and sums and the L-BFGS history in global memory), or
            ``(rows, bodies, spheres, seeds, history)``: shared tiles (``kernels.block_rows``) of ``rows`` rows for the
            former, used by every evaluation of at most ``rows`` rows (``bodies`` and ``spheres`` the system's: the
            scratch's columns), and of ``seeds`` seeds' ``history`` pairs for the latter, used by every work item of
            at most ``seeds`` seeds (0: none).
        lanes: threads a seed's L-BFGS step takes (:func:`kernels.step_lanes.step_funcs`): 1 on the CPU (a block is
            one thread there), ``step_lanes.CUDA_LANES`` on CUDA; the block's threads must be a multiple of it.

    Returns:
        ``(kernel, Mlp)``: the kernel and the ``wp.struct`` it takes for the network (a struct with unused empty
        arrays when ``mlp`` is None).
    """
    key = ("solve", int(dof), mlp, bool(profile), None if local is None else tuple(int(v) for v in local),
           int(lanes))
    PROFILE = bool(profile)
    DOF = int(dof)
    rows_f = row_funcs(DOF)
    step_f = step_funcs(DOF, lanes)
    lane_step = step_f.step
    polish_row = polish_funcs(lanes).polish_row
    add_time = step_f.add_time
    # A seed's step: threads u = g * LN + lane of the block's loop over its seeds' lanes. A work item of more seeds
    # than the block has LN-lane groups takes their steps in passes (without the network, 256 threads a block: the
    # items of 32 seeds from 20,000 seeds take two), whose latency adds: with 128 threads a block (four passes) the
    # closed form at 20,000 seeds took 167 ms against 151 with a thread a seed (H100). Choosing the lanes by the
    # item's size would make a problem's float32 rounding depend on the other problems of its batch (the item size
    # does).
    LN = int(lanes)
    hit = _KERNELS.get(key)
    if hit is not None:
        return hit
    HAS_MLP = mlp is not None
    if HAS_MLP:
        dof, width, activation, rows, chunk, dtype, tf32 = mlp
        mlp_rows = mlp_rows_func(6 * dof, width, activation, rows=rows, chunk=chunk, dtype=dtype, tf32=tf32)
        DEPTH_ROWS = int(rows)  # net.save rows a layer and block
        Mlp = mlp_struct(dtype)
        name = f"solve_mlp_{activation}_d{dof}_w{width}_m{rows}_k{chunk}_{dtype.__name__}" + (
            "_tf32" if tf32 else "")
    else:
        mlp_rows = None
        DEPTH_ROWS = 1
        Mlp = mlp_struct(wp.float32)
        name = f"solve_d{DOF}"
    if LN > 1:
        name += f"_s{LN}"
    LR, LB, LS, HS, HM = (0, 1, 1, 0, 1) if local is None else (int(v) for v in local)
    LC = LS + LB  # C's columns: the sphere centres, then the body bounds
    HW = HM * DOF  # a seed's s (or y) pairs in a tile row
    if LR > 0:
        name += f"_l{LR}"
    if HS > 0:
        name += f"_h{HS}x{HM}"
    if PROFILE:
        name += "_profile"
    view_x = rows_view_func(wp.transform)
    view_v = rows_view_func(wp.vec3)
    view_f = rows_view_func(wp.float32)
    view_f3 = rows_view_func(wp.float32, 3)

    @wp.func(inline=True)  # three call sites (MPPI, L-BFGS, final): a call would copy its ~4 KB of struct arguments
    def evaluate(
        chain: Chain,
        sph: Spheres,
        groups: wp.array(dtype=wp.vec4i),  # (Gs,) self pair groups (sph.groups or sph.groups_split)
        world_groups: wp.array(dtype=wp.vec4i),  # (Gw,) the matching world table
        params: CostParams,
        sp: SolveParams,
        sc: Scratch,
        net: Mlp,
        pr: Problems,
        base: int,  # the block's first scratch row
        n: int,  # rows staged: base .. base + n - 1
        with_grad: int,
        time_mode: int,  # 0: no time term, 1: its value, 2: value and gradient
        w_dist: float,  # weight of the distance tie-breaker (sp.w_dist, sp.w_dist_refine or sp.w_dist_final)
        cull: float,  # broad-phase distance [m]
        sbase: int,  # the block's first row of net.save
        loc: _addresses,  # the block's shared tiles for X, C, F, M (0: the global scratch)
        t: int,  # thread of the block
        nt: int,  # threads of the block
    ):
        """The cost of the staged rows (every thread of the block calls it): ``sc.cost``, ``sc.grad`` (with
        ``with_grad``), ``sc.jac`` (with the gradient and ``sp.use_jac``), ``sc.terms``, the errors and min distances,
        and the time term's ``sc.tv``, ``sc.tg``; the same terms and order of operations as
        ``kernels.evaluate.launch_evaluate`` followed by the time term and ``kernels.cost.add_time_kernel``."""
        ndof = pr.lower.shape[0]
        nb = chain.num_bodies
        width = wp.max(ndof, wp.max(sph.body.shape[0], nb))
        wj = with_grad * sp.use_jac
        X = view_x(sc.X, loc[0], wp.static(LR), base, n)  # the block's shared rows where they hold the call's
        C = view_v(sc.C, loc[1], wp.static(LR), base, n)
        F = view_v(sc.F, loc[2], wp.static(LR), base, n)
        M = view_v(sc.M, loc[3], wp.static(LR), base, n)
        on = int(0)
        pb = int(0)  # the block's first profile slot
        last = wp.float64(0.0)
        if wp.static(PROFILE):
            on = int(t == 0)  # every block's thread 0, into the block's slots
            pb = (base // sp.scratch_rows) * wp.static(PROFILE_SLOTS)
            last = cycles()
            tally(sc.prof, pb + wp.static(_P["evaluations"]), wp.float64(1.0), on)
            tally(sc.prof, pb + wp.static(_P["rows"]), wp.float64(float(n)), on)
        for u in range(t, n * nb, nt):  # FK: every body's joint motion at once (a thread a row and body) ...
            i = u // nb
            X[base + i, u - i * nb] = body_local(chain, sc.q, base + i, u - i * nb)
        block_barrier()
        for u in range(t, 2 * n, nt):  # ... then each arm's chain of products, in place (a thread a row and arm)
            i = u // 2
            row = base + i
            first, last_body = arm_bodies(chain, u - 2 * i)
            prev = wp.transform_identity()
            for b in range(first, last_body):
                prev = body_world(chain, X, row, first, b, prev, X[row, b])
                X[row, b] = prev
        block_barrier()
        if wp.static(PROFILE):
            last = lap(sc.prof, pb + wp.static(_P["fk"]), last, on)
        interleave = int(n * ndof <= nt)  # few rows: item k of every row first, so no thread has two pose items
        for u in range(t, n * width, nt):  # the pose, limit, sphere and body items of every row
            i, k = spread_item(u, n, width, interleave)
            row = base + i
            spread_row(chain, sph, params, sc.q, pr.lower, pr.upper, X, pr.target, sc.prob[row], width, row, k,
                       width, with_grad, wj, C, F, M, sc.cost, sc.grad, sc.jac, sc.terms, sc.pos_err,
                       sc.rot_err, sc.min_dist)
        block_barrier()
        if wp.static(PROFILE):
            last = lap(sc.prof, pb + wp.static(_P["spread"]), last, on)
        lanes = wp.max(nt // wp.max(n, 1), 1)  # threads a row for the sphere pairs
        per_round = nt // lanes
        for i0 in range(0, n, per_round):
            i = i0 + t // lanes
            if t < per_round * lanes and i < n:
                row = base + i
                c, d = collision_groups(sph, groups, world_groups, C, row, t - (t // lanes) * lanes, lanes,
                                        params.margin, params.beta, cull, with_grad, F, M)
                if c > 0.0:
                    wp.atomic_add(sc.terms, row, 3, c)
                wp.atomic_min(sc.min_dist, row, d)
        block_barrier()
        if wp.static(PROFILE):
            last = lap(sc.prof, pb + wp.static(_P["collision"]), last, on)
        for u in range(t, 2 * n, nt):  # the collision weight, and each arm's subtree sums on its joints
            i = u // 2
            arm = u - 2 * i
            row = base + i
            if arm == 0:
                wc = params.w_collision * sc.terms[row, 3]
                sc.terms[row, 3] = wc
                sc.cost[row] = sc.cost[row] + wc
            if with_grad != 0 and params.w_collision > 0.0:
                subtree_joint_grad(chain, X, row, arm, params.w_collision, F, M, sc.grad)
        if wp.static(PROFILE):
            block_barrier()
            last = lap(sc.prof, pb + wp.static(_P["subtree"]), last, on)
        timed = int(0)
        if time_mode > 0 and sp.time_kind != TIME_NONE:
            timed = 1
        tgrad = int(0)
        if time_mode == 2:
            tgrad = 1
        if timed != 0:
            if wp.static(HAS_MLP):
                for u in range(t, n * ndof, nt):
                    i = u // ndof
                    row = base + i
                    feature_item(sc.q, row, pr.q_start, sc.prob[row], u - i * ndof, net.lo, net.inv_span, sc.x)
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["features"]), last, on)
                mlp_rows(sc.x, base, n, net.wf0, net.wfh, net.wbh, net.w0, net.bias, net.w_out, net.b_out, net.n_res,
                         tgrad, net.save, sbase, t, nt, sc.y, sc.dx)
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["mlp"]), last, on)
                for u in range(t, n * ndof, nt):
                    i = u // ndof
                    output_item(sc.q, base + i, u - i * ndof, sc.y, sc.dx, net.inv_span, net.t_lo, net.t_span, tgrad,
                                sc.tv, sc.tg)
                if wp.static(PROFILE):
                    block_barrier()
                    last = lap(sc.prof, pb + wp.static(_P["mlp_output"]), last, on)
                if sp.mlp_base != 0:
                    block_barrier()
                    smooth_time_lanes(sc.q, base, n, pr.q_start, sc.prob, net.vmax, net.amax, 1.0, sp.temperature,
                                      sp.eps, 1, sc.tw, sc.tr, t, nt, sc.tv, sc.tg)
            elif sp.time_kind == TIME_CLOSED_FORM:  # the joints over the block's threads
                smooth_time_lanes(sc.q, base, n, pr.q_start, sc.prob, pr.vlim, pr.alim, 1.0, sp.temperature, sp.eps,
                                  0, sc.tw, sc.tr, t, nt, sc.tv, sc.tg)
            else:
                for u in range(t, n, nt):
                    row = base + u
                    rows_f.distance_row(sc.q, row, pr.q_start, sc.prob[row], pr.vlim, sc.tv, sc.tg)
            block_barrier()
            if wp.static(PROFILE):
                if wp.static(HAS_MLP):
                    last = lap(sc.prof, pb + wp.static(_P["mlp_base"]), last, on)
                else:
                    last = lap(sc.prof, pb + wp.static(_P["time_row"]), last, on)
        wt = float(0.0)
        if timed != 0:
            wt = sp.w_time
        if wt != 0.0 or w_dist > 0.0:
            for u in range(t, n * wp.static(LN), nt):  # cost += w_t time + w_d distance, a row's joints over lanes
                i = u // wp.static(LN)
                row = base + i
                add_time(u - i * wp.static(LN), sc.q, row, pr.q_start, sc.prob[row], pr.vlim, wt, w_dist, with_grad,
                         sc.tv, sc.tg, sc.cost, sc.grad)
        block_barrier()
        if wp.static(PROFILE):
            last = lap(sc.prof, pb + wp.static(_P["add_time"]), last, on)

    @wp.func
    def stage_points(sp: SolveParams, st: SeedState, sc: Scratch, r0: int, gn: int, base: int, t: int, nt: int):
        """Copy the work item's current points into its scratch rows ``base .. base + gn - 1``."""
        ndof = st.q.shape[1]
        for u in range(t, gn * ndof, nt):
            g = u // ndof
            j = u - g * ndof
            sc.q[base + g, j] = st.q[r0 + g, j]
            if j == 0:
                sc.prob[base + g] = (r0 + g) // sp.seeds
        block_barrier()

    @wp.func
    def mppi(chain: Chain, sph: Spheres, groups: wp.array(dtype=wp.vec4i), world_groups: wp.array(dtype=wp.vec4i),
             params: CostParams, sp: SolveParams, st: SeedState, sc: Scratch, net: Mlp, pr: Problems, r0: int,
             gn: int, base: int, sbase: int, loc: _addresses, t: int, nt: int):
        """The MPPI stage of a work item (``kernels.mppi``): the particles of its seeds in chunks of E rows."""
        ndof = st.q.shape[1]
        N = sp.particles
        on = int(0)
        pb = int(0)  # the block's first profile slot
        last = wp.float64(0.0)
        if wp.static(PROFILE):
            on = int(t == 0)  # every block's thread 0, into the block's slots
            pb = (base // sp.scratch_rows) * wp.static(PROFILE_SLOTS)
        for u in range(t, gn * ndof, nt):
            g = u // ndof
            j = u - g * ndof
            r = r0 + g
            st.mean[r, j] = st.q[r, j]
            st.sigma[r, j] = pr.sigma0[j]
            st.best_q[r, j] = st.q[r, j]
            st.best_cost[r, j] = 1.0e30
        block_barrier()
        if wp.static(PROFILE):
            last = cycles()
        total = gn * N
        for it in range(sp.mppi_iters):
            key = sp.mppi_key + it
            for c0 in range(0, total, sp.scratch_rows):
                nc = wp.min(sp.scratch_rows, total - c0)
                for u in range(t, nc * ndof, nt):
                    i = u // ndof
                    j = u - i * ndof
                    pidx = c0 + i
                    g = pidx // N
                    k = pidx - g * N
                    r = r0 + g
                    v = particle_value(st.mean, st.sigma, pr.lower, pr.upper, r, k, j, r % sp.seeds, N, key)
                    sc.q[base + i, j] = v
                    st.particles[r * N + k, j] = v
                    if j == 0:
                        sc.prob[base + i] = r // sp.seeds
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["mppi_sample"]), last, on)
                evaluate(chain, sph, groups, world_groups, params, sp, sc, net, pr, base, nc, 0, 1, sp.w_dist,
                         params.margin, sbase, loc, t, nt)
                if wp.static(PROFILE):
                    last = cycles()
                for u in range(t, nc, nt):
                    pidx = c0 + u
                    g = pidx // N
                    st.cost_p[(r0 + g) * N + pidx - g * N] = sc.cost[base + u]
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["mppi_cost"]), last, on)
            for u in range(t, gn * ndof, nt):
                g = u // ndof
                update_joint(st.particles, st.cost_p, r0 + g, u - g * ndof, N, sp.mppi_temperature, sp.mppi_sigma_min,
                             sp.mppi_sigma_max, st.mean, st.sigma, st.best_q, st.best_cost)
            block_barrier()
            if wp.static(PROFILE):
                last = lap(sc.prof, pb + wp.static(_P["mppi_update"]), last, on)
        for u in range(t, gn * ndof, nt):
            g = u // ndof
            j = u - g * ndof
            st.q[r0 + g, j] = st.best_q[r0 + g, j]
        block_barrier()

    @wp.func
    def copy_point(cost: wp.array(dtype=wp.float32), tv: wp.array(dtype=wp.float32),
                   q: wp.array2d(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32),
                   tg: wp.array2d(dtype=wp.float32), r: int,
                   # outputs
                   cost_to: wp.array(dtype=wp.float32), tv_to: wp.array(dtype=wp.float32),
                   q_to: wp.array2d(dtype=wp.float32), grad_to: wp.array2d(dtype=wp.float32),
                   tg_to: wp.array2d(dtype=wp.float32)):
        """Seed r's point, cost, gradient and time term into another copy (the ``prev_*`` ones, or back)."""
        cost_to[r] = cost[r]
        tv_to[r] = tv[r]
        for j in range(q.shape[1]):
            q_to[r, j] = q[r, j]
            grad_to[r, j] = grad[r, j]
            tg_to[r, j] = tg[r, j]

    @wp.func
    def take_evaluation(sp: SolveParams, st: SeedState, sc: Scratch, r: int, row: int, with_jac: int):
        """The seed state at row r from the evaluation in scratch row ``row``: cost, gradient, the time term and,
        with ``with_jac``, the Gauss-Newton factor."""
        ndof = st.q.shape[1]
        st.cost[r] = sc.cost[row]
        st.tv[r] = sc.tv[row]
        for j in range(ndof):
            st.grad[r, j] = sc.grad[row, j]
            st.tg[r, j] = sc.tg[row, j]
        if with_jac != 0:
            for i in range(6):
                for j in range(ndof):
                    st.jac[r, i, j] = sc.jac[row, i, j]

    @wp.func
    def lbfgs(chain: Chain, sph: Spheres, groups: wp.array(dtype=wp.vec4i), world_groups: wp.array(dtype=wp.vec4i),
              params: CostParams, sp: SolveParams, st: SeedState, sc: Scratch, net: Mlp, pr: Problems, r0: int,
              gn: int, base: int, sbase: int, loc: _addresses, t: int, nt: int, iters: int, w_dist: float,
              early_exit: float):
        """The L-BFGS stage of a work item (``kernels.step_lanes``' step for each seed between evaluations):
        at most ``iters`` iterations from a fresh history, the distance tie-breaker weighted ``w_dist``, each seed
        stopping after a window in which its cost fell by no more than ``early_exit`` relative (< 0: never). Returns
        the iterations run.

        One call site of the cost: iteration ``it = -1`` evaluates the start points; each iteration then evaluates
        the line search's trials (part 0) and, in the non-exact modes, the accepted points again (part 1)."""
        ndof = st.q.shape[1]
        K = sp.trials
        # the item's history in the block's shared tiles where they hold its seeds (a fresh history every call)
        s_hist = view_f3(st.s_hist, loc[4], wp.static(HS), r0, gn)
        y_hist = view_f3(st.y_hist, loc[5], wp.static(HS), r0, gn)
        rho = view_f(st.rho, loc[6], wp.static(HS), r0, gn)
        alpha = view_f(st.alpha, loc[7], wp.static(HS), r0, gn)
        timed = int(sp.time_kind != TIME_NONE)
        exact = int(sp.line_search == SEARCH_EXACT)
        values = int(sp.line_search == SEARCH_VALUES)
        on = int(0)
        pb = int(0)  # the block's first profile slot
        last = wp.float64(0.0)
        if wp.static(PROFILE):
            on = int(t == 0)  # every block's thread 0, into the block's slots
            pb = (base // sp.scratch_rows) * wp.static(PROFILE_SLOTS)
        ran = int(0)
        for it in range(-1, iters):
            part = int(0)
            if it < 0:
                part = 1
            while part < 2:  # (a while loop: never unrolled, so the cost below is compiled once)
                n = gn
                wg = int(1)
                tm = 2 * timed
                if part == 0:  # the trials of the line search (sc.q holds the exact mode's from the last step)
                    n = gn * K
                    if exact == 0:
                        if wp.static(PROFILE):
                            last = cycles()
                        for u in range(t, gn * wp.static(LN), nt):  # a seed's lanes on consecutive threads
                            g = u // wp.static(LN)
                            lane = u - g * wp.static(LN)
                            r = r0 + g
                            if lane == 0:
                                copy_point(st.cost, st.tv, st.q, st.grad, st.tg, r, st.prev_cost, st.prev_tv,
                                           st.prev_q, st.prev_grad, st.prev_tg)
                            lane_step(lane, r, base + g * K, sc.cost, sc.grad, pr.scales, pr.lower, pr.upper, sp.c1,
                                     sp.max_step, 0, 0, 1, sc.jac, sp.use_jac, sp.arm_split, st.q, st.cost, st.grad,
                                     st.jac, s_hist, y_hist, rho, st.count, st.head, alpha, st.d, sc.q)
                        block_barrier()
                        if wp.static(PROFILE):
                            last = lap(sc.prof, pb + wp.static(_P["step"]), last, on)
                        wg = 0
                        tm = values * timed
                else:  # the points: the start, or the accepted ones evaluated exactly
                    stage_points(sp, st, sc, r0, gn, base, t, nt)
                evaluate(chain, sph, groups, world_groups, params, sp, sc, net, pr, base, n, wg, tm, w_dist,
                         params.margin, sbase, loc, t, nt)
                if wp.static(PROFILE):
                    last = cycles()
                if part == 0:  # the step: the exact mode's next trials, or the other modes' accepted points
                    if sp.line_search == SEARCH_LINEAR and timed != 0:
                        for u in range(t, gn * K, nt):  # the time term's first-order model at each trial
                            g = u // K
                            r = r0 + g
                            tr = base + u
                            lin = st.tv[r]
                            for j in range(ndof):
                                lin += st.tg[r, j] * (sc.q[tr, j] - st.q[r, j])
                            sc.cost[tr] = sc.cost[tr] + sp.w_time * lin
                        block_barrier()
                    for u in range(t, gn * wp.static(LN), nt):
                        g = u // wp.static(LN)
                        lane = u - g * wp.static(LN)
                        r = r0 + g
                        if st.active[r] != 0:
                            lane_step(lane, r, base + g * K, sc.cost, sc.grad, pr.scales, pr.lower, pr.upper, sp.c1,
                                     sp.max_step, 1, exact, exact, sc.jac, sp.use_jac, sp.arm_split, st.q, st.cost,
                                     st.grad, st.jac, s_hist, y_hist, rho, st.count, st.head, alpha, st.d,
                                     sc.q)
                    block_barrier()
                    if wp.static(PROFILE):
                        last = lap(sc.prof, pb + wp.static(_P["step"]), last, on)
                    if exact != 0:
                        part = 1  # the exact mode's iteration ends here
                elif it < 0:  # the start: a fresh history
                    for g in range(t, gn, nt):
                        r = r0 + g
                        take_evaluation(sp, st, sc, r, base + g, sp.use_jac)
                        st.count[r] = 0
                        st.head[r] = 0
                        st.active[r] = 1
                        st.snapshot[r] = st.cost[r]
                    block_barrier()
                    for g in range(t, gn, nt):  # the trials' problems
                        r = r0 + g
                        for k in range(K):
                            sc.prob[base + g * K + k] = r // sp.seeds
                    if exact != 0:  # the exact mode's first direction
                        for u in range(t, gn * wp.static(LN), nt):
                            g = u // wp.static(LN)
                            lane = u - g * wp.static(LN)
                            lane_step(lane, r0 + g, base + g * K, sc.cost, sc.grad, pr.scales, pr.lower, pr.upper,
                                     sp.c1, sp.max_step, 0, 0, 1, sc.jac, sp.use_jac, sp.arm_split, st.q, st.cost,
                                     st.grad, st.jac, s_hist, y_hist, rho, st.count, st.head, alpha, st.d, sc.q)
                    block_barrier()
                else:
                    for g in range(t, gn, nt):
                        r = r0 + g
                        row = base + g
                        if sp.line_search == SEARCH_LINEAR and sc.cost[row] > st.prev_cost[r]:
                            # the model accepted a step whose exact cost rose: undo it, drop the history
                            copy_point(st.prev_cost, st.prev_tv, st.prev_q, st.prev_grad, st.prev_tg, r, st.cost,
                                       st.tv, st.q, st.grad, st.tg)
                            st.count[r] = 0
                        else:
                            take_evaluation(sp, st, sc, r, row, sp.use_jac)
                            push_pair(st.q, st.grad, r, st.prev_q, st.prev_grad, r, r, s_hist, y_hist, rho,
                                      st.count, st.head)
                        for k in range(K):
                            sc.prob[base + g * K + k] = r // sp.seeds
                    block_barrier()
                    if wp.static(PROFILE):
                        last = lap(sc.prof, pb + wp.static(_P["lbfgs_other"]), last, on)
                part += 1
            if it >= 0:
                ran = it + 1
                if early_exit >= 0.0 and ran % sp.early_exit_every == 0 and ran < iters:
                    if t == 0:
                        sc.flag[base // sp.scratch_rows] = 0
                    block_barrier()
                    for g in range(t, gn, nt):
                        r = r0 + g
                        if st.active[r] != 0:
                            c = st.cost[r]
                            if st.snapshot[r] - c <= early_exit * (1.0 + wp.abs(c)):
                                st.active[r] = 0
                            else:
                                wp.atomic_add(sc.flag, base // sp.scratch_rows, 1)
                            st.snapshot[r] = c
                    block_barrier()
                    if sc.flag[base // sp.scratch_rows] == 0:
                        break
        if wp.static(PROFILE):
            tally(sc.prof, pb + wp.static(_P["iterations"]), wp.float64(float(ran)), on)
        return ran

    @wp.func
    def polish(chain: Chain, sp: SolveParams, st: SeedState, sc: Scratch, pr: Problems, mode: int, r0: int, gn: int,
               base: int, loc: _addresses, t: int, nt: int):
        """The pose polish of a work item's seeds (``kernels.polish``, a seed's joints over its lanes)."""
        ndof = st.q.shape[1]
        X = view_x(sc.X, loc[0], wp.static(LR), base, gn)
        for u in range(t, gn * wp.static(LN), nt):
            g = u // wp.static(LN)
            lane = u - g * wp.static(LN)
            r = r0 + g
            row = base + g
            for j in range(lane, ndof, wp.static(LN)):
                sc.q[row, j] = st.q[r, j]
            if lane == 0:
                sc.prob[row] = r // sp.seeds
            if sp.polish_iters > 0:
                polish_row(lane, chain, pr.target, pr.lower, pr.upper, pr.metric, row, r // sp.seeds, mode,
                           sp.polish_iters, sp.polish_damping_start, sp.polish_damping, sp.polish_damping_factor,
                           sp.polish_max_step, X, sc.grad, sc.q)
                for j in range(lane, ndof, wp.static(LN)):
                    st.q[r, j] = sc.q[row, j]
        block_barrier()

    @wp.kernel(enable_backward=False, module="unique", name=name)
    def solve(
        chain: Chain,
        sph: Spheres,
        groups: wp.array(dtype=wp.vec4i),  # (Gs,) self pair groups
        world_groups: wp.array(dtype=wp.vec4i),  # (Gw,) world pair groups
        params: CostParams,  # L-BFGS, polish and final evaluation
        params_mppi: CostParams,  # MPPI (wider joint-limit activation)
        mode: int,  # 0 relative target, 1 absolute
        sp: SolveParams,
        pr: Problems,
        net: Mlp,
        # outputs
        st: SeedState,
        sc: Scratch,
    ):
        """Launch ``wp.launch_tiled(dim=[sp.blocks], block_dim=T)``: block b runs the work items b, b + blocks, ..."""
        blk, t = wp.tid()
        nt = wp.block_dim()
        ndof = st.q.shape[1]
        base = blk * sp.scratch_rows
        sbase = blk * wp.static(DEPTH_ROWS) * net.bias.shape[0]
        on = int(0)
        pb = int(0)  # the block's first profile slot
        last = wp.float64(0.0)
        start = wp.float64(0.0)
        start_ns = wp.float64(0.0)
        if wp.static(PROFILE):
            on = int(t == 0)  # every block's thread 0, into the block's slots
            pb = blk * wp.static(PROFILE_SLOTS)
            start = cycles()
            start_ns = nanoseconds()
            last = start
        loc = _addresses()
        if wp.static(LR > 0):  # the block's rows of X, C, F and M in shared memory (kernels.block_rows)
            tx = wp.tile_empty(shape=(LR, LB), dtype=wp.transform, storage="shared")
            tc = wp.tile_empty(shape=(LR, LC), dtype=wp.vec3, storage="shared")
            tf = wp.tile_empty(shape=(LR, LB), dtype=wp.vec3, storage="shared")
            tmo = wp.tile_empty(shape=(LR, LB), dtype=wp.vec3, storage="shared")
            loc[0] = tile_address_transform(tx)
            loc[1] = tile_address_vec3(tc)
            loc[2] = tile_address_vec3(tf)
            loc[3] = tile_address_vec3(tmo)
        if wp.static(HS > 0):  # the work item's L-BFGS history in shared memory
            ts = wp.tile_empty(shape=(HS, HW), dtype=wp.float32, storage="shared")
            ty = wp.tile_empty(shape=(HS, HW), dtype=wp.float32, storage="shared")
            trho = wp.tile_empty(shape=(HS, HM), dtype=wp.float32, storage="shared")
            talpha = wp.tile_empty(shape=(HS, HM), dtype=wp.float32, storage="shared")
            loc[4] = tile_address_float(ts)
            loc[5] = tile_address_float(ty)
            loc[6] = tile_address_float(trho)
            loc[7] = tile_address_float(talpha)
        for item in range(blk, sp.items, sp.blocks):
            r0 = item * sp.group
            gn = wp.min(sp.group, sp.rows - r0)
            if (sp.stages & STAGE_SEED) != 0:  # seeding and MPPI
                for u in range(t, gn * ndof, nt):  # seeding
                    g = u // ndof
                    j = u - g * ndof
                    r = r0 + g
                    st.q[r, j] = seed_value(pr.seeds, pr.q_start, pr.lower, pr.upper, r // sp.seeds, r % sp.seeds, j,
                                            sp.include_start, sp.local_end)
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["seeding"]), last, on)
                if sp.mppi_iters > 0:
                    mppi(chain, sph, groups, world_groups, params_mppi, sp, st, sc, net, pr, r0, gn, base, sbase,
                         loc, t, nt)
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["mppi"]), last, on)
            ps = int(0)
            while ps < 2:  # the L-BFGS stage and its polish, then the refinement (L-BFGS again) and a second polish
                iters = sp.lbfgs_iters
                w_dist = sp.w_dist
                early_exit = sp.early_exit
                runs = int((sp.stages & STAGE_LBFGS) != 0)
                polishes = int((sp.stages & STAGE_POLISH) != 0)
                if ps == 1:  # the tie-breaker weighted w_dist_refine, a fixed count
                    iters = sp.refine_iters
                    w_dist = sp.w_dist_refine
                    early_exit = -1.0
                    runs = int(sp.refine_iters > 0)
                    polishes = runs
                if runs != 0:
                    ran = lbfgs(chain, sph, groups, world_groups, params, sp, st, sc, net, pr, r0, gn, base, sbase, loc,
                                t, nt, iters, w_dist, early_exit)
                    if ps == 0:
                        if t == 0:
                            wp.atomic_max(st.iterations, 0, ran)
                        if wp.static(PROFILE):
                            last = lap(sc.prof, pb + wp.static(_P["lbfgs"]), last, on)
                if polishes != 0:
                    polish(chain, sp, st, sc, pr, mode, r0, gn, base, loc, t, nt)
                    if wp.static(PROFILE):
                        if ps == 0:
                            last = lap(sc.prof, pb + wp.static(_P["polish"]), last, on)
                        else:
                            last = lap(sc.prof, pb + wp.static(_P["refine"]), last, on)
                ps += 1
            if (sp.stages & STAGE_FINAL) != 0:  # the final exact evaluation, for the selection
                timed = int(sp.time_kind != TIME_NONE)
                evaluate(chain, sph, groups, world_groups, params, sp, sc, net, pr, base, gn, 0, timed,
                         sp.w_dist_final, 1.0e9, sbase, loc, t, nt)
                for g in range(t, gn, nt):
                    r = r0 + g
                    row = base + g
                    st.pos_err[r] = sc.pos_err[row]
                    st.rot_err[r] = sc.rot_err[row]
                    st.min_dist[r] = sc.min_dist[row]
                    st.cost[r] = sc.cost[row]
                    st.time_value[r] = float(timed) * sc.tv[row]
                    for k in range(4):
                        st.terms[r, k] = sc.terms[row, k]
                block_barrier()
                if wp.static(PROFILE):
                    last = lap(sc.prof, pb + wp.static(_P["final"]), last, on)
        if wp.static(PROFILE):
            tally(sc.prof, pb + wp.static(_P["kernel"]), cycles() - start, on)
            tally(sc.prof, pb + wp.static(_P["kernel_ns"]), nanoseconds() - start_ns, on)

    _KERNELS[key] = (solve, Mlp)
    return solve, Mlp
