"""The fused solve's per-row functions with the joint count compiled in: a row's vectors in registers.

In the fused kernel (``kernels/solve.py``) a row's time term, its addition to the cost and a seed's L-BFGS step each
run on one thread while the block waits at the next barrier, so their length is the latency of the solve. The
generic versions (``kernels.time.distance_row``, ``kernels.lbfgs.step_row``) loop over the joints with bounds
read at run time: every iteration waits for its loads (about 70 cycles an L1 hit on an H200, measured with
``tools/profile_fused.py``'s clock). :func:`row_funcs` builds the same arithmetic, in the same order, for a fixed
joint count: the loops unroll, a row's loads are issued together, and the vectors (the point, the gradient, the
Gauss-Newton factor's six rows) stay in registers. The results equal the generic functions' (the same operations
on the same values; the generic lanes past the joints only add zeros).
"""

import warp as wp

from .gauss_newton import GN_ROWS, SIGMA_FLOOR, gn_vec

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

_FUNCS: dict = {}


def row_funcs(dof: int):
    """The per-row functions for ``dof`` joints (built once per joint count): a namespace with ``load_row``,
    ``store_row``, ``distance_row`` (the distance time term and its gradient),
    ``add_time_row`` (the weighted time term and the distance regulariser added to a row's cost and gradient) and
    ``step_row`` (``kernels.lbfgs.step_row`` for ``dof`` variables)."""
    key = int(dof)
    hit = _FUNCS.get(key)
    if hit is not None:
        return hit
    D = int(dof)
    dvec = wp.types.vector(length=D, dtype=wp.float32)
    jmat = wp.types.matrix(shape=(GN_ROWS, D), dtype=wp.float32)

    @wp.func(name=f"solve_rows_load_row_d{D}")
    def load_row(a: wp.array2d(dtype=wp.float32), r: int):
        """Row ``r`` of ``a`` (its first D columns)."""
        v = dvec()
        for j in range(wp.static(D)):
            v[j] = a[r, j]
        return v

    @wp.func(name=f"solve_rows_load_vec_d{D}")
    def load_vec(a: wp.array(dtype=wp.float32)):
        v = dvec()
        for j in range(wp.static(D)):
            v[j] = a[j]
        return v

    @wp.func(name=f"solve_rows_load_pair_d{D}")
    def load_pair(a: wp.array3d(dtype=wp.float32), r: int, i: int):
        v = dvec()
        for j in range(wp.static(D)):
            v[j] = a[r, i, j]
        return v

    @wp.func(name=f"solve_rows_store_row_d{D}")
    def store_row(v: dvec, a: wp.array2d(dtype=wp.float32), r: int):
        for j in range(wp.static(D)):
            a[r, j] = v[j]

    @wp.func(name=f"solve_rows_store_pair_d{D}")
    def store_pair(v: dvec, a: wp.array3d(dtype=wp.float32), r: int, i: int):
        for j in range(wp.static(D)):
            a[r, i, j] = v[j]

    @wp.func(name=f"solve_rows_load_jac_d{D}")
    def load_jac(jac: wp.array3d(dtype=wp.float32), r: int):
        J = jmat()
        for i in range(wp.static(GN_ROWS)):
            for j in range(wp.static(D)):
                J[i, j] = jac[r, i, j]
        return J

    @wp.func(name=f"solve_rows_jac_row_d{D}")
    def jac_row(J: jmat, i: int):
        v = dvec()
        for j in range(wp.static(D)):
            v[j] = J[i, j]
        return v

    @wp.func(name=f"solve_rows_between_d{D}")
    def between(v: dvec, first: int, last: int):
        """``v`` with the entries outside ``first <= j < last`` zeroed."""
        out = dvec()
        for j in range(wp.static(D)):
            if j >= first and j < last:
                out[j] = v[j]
        return out

    @wp.func(name=f"solve_rows_distance_time_d{D}")
    def distance_time(q: dvec, q0: dvec, vmax: dvec):
        """``kernels.time.distance_row`` (weight 1): (value, gradient)."""
        weight = float(1.0)
        acc = float(0.0)
        g = dvec()
        for k in range(wp.static(D)):
            w = 1.0 / (vmax[k] * vmax[k])
            dl = q[k] - q0[k]
            acc = acc + w * dl * dl
            g[k] = weight * 2.0 * w * dl
        return weight * acc, g

    @wp.func(name=f"solve_rows_distance_row_d{D}")
    def distance_row(q: wp.array2d(dtype=wp.float32), row: int, q_start: wp.array2d(dtype=wp.float32), p: int,
                     vmax: wp.array(dtype=wp.float32),
                     # outputs
                     tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32)):
        """The velocity-normalised distance time term of ``row`` against problem ``p``'s start, into ``tv[row]``,
        ``tg[row]`` (the smoothed closed form runs with the joints over threads, :mod:`kernels.time_lanes`)."""
        value, g = distance_time(load_row(q, row), load_row(q_start, p), load_vec(vmax))
        tv[row] = value
        store_row(g, tg, row)

    @wp.func(name=f"solve_rows_add_time_row_d{D}")
    def add_time_row(q: wp.array2d(dtype=wp.float32), row: int, q_start: wp.array2d(dtype=wp.float32), p: int,
                     vlim: wp.array(dtype=wp.float32), wt: float, w_dist: float, with_grad: int,
                     tv: wp.array(dtype=wp.float32), tg: wp.array2d(dtype=wp.float32),
                     # outputs
                     cost: wp.array(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
        """``cost[row] += wt tv[row] + w_dist |(q - q_start) / vlim|^2`` and the gradient's (``with_grad``), in the
        order of ``kernels.cost.add_time_kernel``."""
        c = float(0.0)
        if wt != 0.0:
            c = wt * tv[row]
        gr = dvec()
        tgv = dvec()
        if with_grad != 0:
            gr = load_row(grad, row)
            if wt != 0.0:
                tgv = load_row(tg, row)
        qv = load_row(q, row)
        q0 = load_row(q_start, p)
        vv = load_vec(vlim)
        for j in range(wp.static(D)):  # no branches in the loop (a zero weight adds exact zeros): their joins
            # spilled the sums in the fused kernel (tools/kernel_resources.py --sass)
            v = (qv[j] - q0[j]) / vv[j]
            c += w_dist * v * v
            gr[j] = gr[j] + (wt * tgv[j] + 2.0 * w_dist * v / vv[j])
        if with_grad != 0:
            store_row(gr, grad, row)
        cost[row] = cost[row] + c

    @wp.func(name=f"solve_rows_chol_solve6_d{D}")
    def chol_solve6(A: wp.spatial_matrix, b: gn_vec):
        """``kernels.lbfgs.chol_solve`` for n = 6, unrolled. (Every loop runs over all six indices with the triangle
        as a condition on the unrolled indices, not ``range(wp.static(j))``: a static expression of a loop variable
        is resolved only when a module is compiled, which would change this function's hash, and with it the cache
        name of every kernel that calls it, once any module of the process has been compiled.)"""
        L = wp.spatial_matrix()
        for j in range(wp.static(GN_ROWS)):
            sj = A[j, j]
            for k in range(wp.static(GN_ROWS)):
                if k < j:
                    sj -= L[j, k] * L[j, k]
            L[j, j] = wp.sqrt(wp.max(sj, 1.0e-30))
            for i in range(wp.static(GN_ROWS)):
                if i > j:
                    t = A[i, j]
                    for k in range(wp.static(GN_ROWS)):
                        if k < j:
                            t -= L[i, k] * L[j, k]
                    L[i, j] = t / L[j, j]
        y = gn_vec()
        for i in range(wp.static(GN_ROWS)):
            t = b[i]
            for k in range(wp.static(GN_ROWS)):
                if k < i:
                    t -= L[i, k] * y[k]
            y[i] = t / L[i, i]
        x = gn_vec()
        for ii in range(wp.static(GN_ROWS)):
            i = wp.static(GN_ROWS - 1) - ii
            t = y[i]
            for k in range(wp.static(GN_ROWS)):
                if k > i:
                    t -= L[k, i] * x[k]
            x[i] = t / L[i, i]
        return x

    @wp.func(name=f"solve_rows_gn_block_apply_d{D}")
    def gn_block_apply(J: jmat, sigma: float, v: dvec, first: int, last: int):
        """``kernels.lbfgs.gn_block_apply`` with the factor in registers."""
        vb = between(v, first, last)
        A = wp.spatial_matrix()
        u = gn_vec()
        for i in range(wp.static(GN_ROWS)):
            ji = between(jac_row(J, i), first, last)
            u[i] = wp.dot(ji, vb)
            A[i, i] = wp.dot(ji, ji) + sigma
            for k in range(wp.static(GN_ROWS)):
                if k < i:  # (not range(wp.static(i)): see chol_solve6)
                    a = wp.dot(ji, between(jac_row(J, k), first, last))
                    A[i, k] = a
                    A[k, i] = a
        x = chol_solve6(A, u)
        for i in range(wp.static(GN_ROWS)):
            vb = vb - x[i] * between(jac_row(J, i), first, last)
        return vb / sigma

    @wp.func(name=f"solve_rows_gn_apply_d{D}")
    def gn_apply(J: jmat, sigma: float, v: dvec, arm_split: int):
        if arm_split <= 0:
            return gn_block_apply(J, sigma, v, 0, D)
        return gn_block_apply(J, sigma, v, 0, arm_split) + gn_block_apply(J, sigma, v, arm_split, D)

    @wp.func(name=f"solve_rows_gn_sigma_d{D}")
    def gn_sigma(J: jmat, sv: dvec, yv: dvec, gv: dvec, n_pairs: int, arm_split: int):
        """``kernels.lbfgs.gn_sigma`` with the factor in registers."""
        if n_pairs == 0:
            return wp.max(wp.sqrt(wp.dot(gv, gv)) / 0.1, 1.0e-12)
        sy = wp.dot(sv, yv)
        sa = sv
        sb = dvec()
        if arm_split > 0:
            sa = between(sv, 0, arm_split)
            sb = between(sv, arm_split, D)
        sgs = float(0.0)
        for i in range(wp.static(GN_ROWS)):
            ji = jac_row(J, i)
            ua = wp.dot(ji, sa)
            ub = wp.dot(ji, sb)
            sgs += ua * ua + ub * ub
        return wp.max(sy - sgs, SIGMA_FLOOR * sy) / wp.max(wp.dot(sv, sv), 1.0e-30)

    @wp.func(inline=False, name=f"solve_rows_step_row_d{D}")
    def step_row(
        row: int,
        trial0: int,
        cost_trial: wp.array(dtype=wp.float32),  # (T,)
        grad_trial: wp.array2d(dtype=wp.float32),  # (T, D)
        scales: wp.array(dtype=wp.float32),  # (K,)
        lower: wp.array(dtype=wp.float32),  # (D,)
        upper: wp.array(dtype=wp.float32),  # (D,)
        c1: float,
        max_step: float,
        accept: int,
        update_history: int,
        direction: int,
        jac_trial: wp.array3d(dtype=wp.float32),  # (T, 6, D)
        use_jac: int,
        arm_split: int,
        # outputs
        q: wp.array2d(dtype=wp.float32),  # (R, D)
        cost: wp.array(dtype=wp.float32),  # (R,)
        grad: wp.array2d(dtype=wp.float32),  # (R, D)
        jac: wp.array3d(dtype=wp.float32),  # (R, 6, D)
        s_hist: wp.array3d(dtype=wp.float32),  # (R, m, D)
        y_hist: wp.array3d(dtype=wp.float32),  # (R, m, D)
        rho: wp.array2d(dtype=wp.float32),  # (R, m)
        count: wp.array(dtype=wp.int32),  # (R,)
        head: wp.array(dtype=wp.int32),  # (R,)
        alpha: wp.array2d(dtype=wp.float32),  # (R, m)
        d: wp.array2d(dtype=wp.float32),  # (R, D)
        q_trial: wp.array2d(dtype=wp.float32),  # (T, D)
    ):
        """``kernels.lbfgs.step_row`` (same arguments and arithmetic) for D variables held in registers."""
        m = rho.shape[1]
        qv = load_row(q, row)
        gv = load_row(grad, row)
        if accept != 0:
            k_count = scales.shape[0]
            c0 = cost[row]
            best = int(-1)
            best_c = c0
            for k in range(k_count):
                tt = trial0 + k
                ct = cost_trial[tt]
                if ct <= c0 + c1 * wp.dot(gv, load_row(q_trial, tt) - qv) and ct < best_c:
                    best = tt
                    best_c = ct
            if best < 0:
                count[row] = 0
            else:
                qb = load_row(q_trial, best)
                gb = load_row(grad_trial, best)
                if update_history != 0:
                    sv = qb - qv
                    yv = gb - gv
                    sy = wp.dot(sv, yv)
                    if sy > 1.0e-10:
                        h = (head[row] + 1) % m
                        store_pair(sv, s_hist, row, h)
                        store_pair(yv, y_hist, row, h)
                        rho[row, h] = 1.0 / sy
                        head[row] = h
                        count[row] = wp.min(count[row] + 1, m)
                qv = qb
                gv = gb
                store_row(qv, q, row)
                store_row(gv, grad, row)
                cost[row] = best_c
                if use_jac != 0 and update_history != 0:
                    for i in range(wp.static(GN_ROWS)):
                        store_pair(load_pair(jac_trial, best, i), jac, row, i)
        if direction != 0:
            n = count[row]
            hd = head[row]
            dv = gv
            for k in range(n):
                i = (hd - k + m) % m
                si = load_pair(s_hist, row, i)
                yi = load_pair(y_hist, row, i)
                a = rho[row, i] * wp.dot(si, dv)
                alpha[row, i] = a
                dv = dv - a * yi
            if use_jac != 0:
                J = load_jac(jac, row)
                sigma = gn_sigma(J, load_pair(s_hist, row, hd), load_pair(y_hist, row, hd), gv, n, arm_split)
                dv = gn_apply(J, sigma, dv, arm_split)
            else:
                gamma = float(1.0)
                if n > 0:
                    yh = load_pair(y_hist, row, hd)
                    gamma = wp.dot(load_pair(s_hist, row, hd), yh) / wp.max(wp.dot(yh, yh), 1.0e-20)
                else:
                    gamma = 0.1 / wp.max(wp.sqrt(wp.dot(gv, gv)), 1.0e-12)
                dv = dv * gamma
            for kk in range(n):
                i = (hd - (n - 1 - kk) + m) % m
                yi = load_pair(y_hist, row, i)
                si = load_pair(s_hist, row, i)
                b = rho[row, i] * wp.dot(yi, dv)
                dv = dv + (alpha[row, i] - b) * si
            dv = -dv
            if wp.dot(dv, gv) >= 0.0:
                dv = -(0.1 / wp.max(wp.sqrt(wp.dot(gv, gv)), 1.0e-12)) * gv
            dmax = float(0.0)
            for j in range(wp.static(D)):
                dmax = wp.max(dmax, wp.abs(dv[j]))
            if dmax > max_step:
                dv = dv * (max_step / dmax)
            store_row(dv, d, row)
            lo = load_vec(lower)
            hi = load_vec(upper)
            k_count = scales.shape[0]
            for k in range(k_count):
                qt = qv + scales[k] * dv
                for j in range(wp.static(D)):
                    qt[j] = wp.clamp(qt[j], lo[j], hi[j])
                store_row(qt, q_trial, trial0 + k)

    class Funcs:
        pass

    ns = Funcs()
    ns.dvec, ns.load_row, ns.store_row = dvec, load_row, store_row
    ns.distance_row, ns.add_time_row, ns.step_row = distance_row, add_time_row, step_row
    ns.chol_solve6 = chol_solve6
    _FUNCS[key] = ns
    return ns
