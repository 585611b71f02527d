"""A seed's L-BFGS step in the fused kernel, with its joints over lanes: a half warp on CUDA, one thread on the CPU.

In the fused kernel (``kernels/solve.py``) the rest of the block waits at a barrier while a seed's step runs, so the
step's length is the solve's latency. On one thread it is one chain: the acceptance's dot products over the K trials,
the two-loop recursion's 2m dot products and updates over the history, the Gauss-Newton start's 27 dot products and
6 x 6 Cholesky solve, the trial points (12.6 us an L-BFGS iteration of a 20-seed closed-form solve on an H100,
``tools/profile_fused.py``). :func:`step_funcs` builds the step for ``dof`` joints over ``lanes`` consecutive threads:
lane ``l`` holds joints ``l W .. l W + W - 1`` (``W = ceil(dof / lanes)``) of the point, the gradient, the
direction, the history pairs and the factor's rows in registers, and a dot product is each lane's partial sum
summed over the lanes by a butterfly of warp shuffles (:func:`kernels.lanes.lane_sum16`). Each level of the
butterfly adds the same two values on both lanes of a pair (in either order, which float addition does not see), so
every lane ends with the same bits and all lanes take the same branches and compute the same scalars; each lane
stores the scalars (``rho``, ``alpha``, ``head``, ``count``, ``cost``) alike, and reads back only what it stored
itself.

On the CPU the fused kernel runs a block as one thread: ``lanes = 1`` (``W = dof``) and no shuffle is compiled. With
one lane and ``dof = LANES`` the step is ``kernels.lbfgs.step_row``, the staged path's one-thread step for any number
of variables up to LANES: the loads and stores stop at the arrays' columns, and the lanes past them hold zeros, which
add nothing to the sums (the fused kernel's fixed joint count and the padded step give the same bits;
``tests/test_step_lanes.py``). On CUDA (:data:`CUDA_LANES`) a dot product's 16 partial products are summed
pairwise instead of in the joints' order, which moves the step's values within float32 rounding
(``tests/test_cuda.py`` checks them against the one-lane step). Joints past ``dof`` in the last lanes hold zeros and
are never stored.

The Gauss-Newton start (``docs/design.md``, "L-BFGS with a Gauss-Newton initial matrix"): the two-loop recursion
starts from ``(J^T J + sigma I)^-1`` (``kernels.gauss_newton``), one block per arm in absolute mode.

The time term's addition to a row's cost and gradient (``add_time``: the weighted time and the distance
regulariser) runs the same way: a lane's joints on each lane, the row's sum over the lanes, added by lane 0.
"""

import types

import warp as wp

from .gauss_newton import GN_ROWS, SIGMA_FLOOR, gn_vec
from .lanes import CUDA_LANES, lane_max16, lane_sum16

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

_FUNCS: dict = {}


def step_funcs(dof: int, lanes: int):
    """The fused kernel's L-BFGS step for ``dof`` joints over ``lanes`` threads (1, or :data:`CUDA_LANES` for at
    most 16 joints), built once per pair: a namespace with ``step`` (``step(lane, row, trial0, ...)``, the lane index
    ``0 <= lane < lanes`` first, called by the ``lanes`` threads of a seed together, the lanes a half warp's aligned
    threads on CUDA; with one lane for LANES variables it is ``kernels.lbfgs.step_row``), ``add_time`` (a row's time
    term and distance regulariser added to its cost, called the same way), ``chol_solve6`` and the vector type
    ``wvec`` (a lane's W joints)."""
    D, L = int(dof), int(lanes)
    key = (D, L)
    hit = _FUNCS.get(key)
    if hit is not None:
        return hit
    if L not in (1, CUDA_LANES) or (L > 1 and D > L):
        raise ValueError(f"lanes must be 1 or {CUDA_LANES} (for at most {CUDA_LANES} joints), got {lanes} for {dof}")
    W = -(-D // L)  # joints a lane
    SPLIT = L > 1
    wvec = wp.types.vector(length=W, dtype=wp.float32)
    wmat = wp.types.matrix(shape=(GN_ROWS, W), dtype=wp.float32)
    tag = f"d{D}_l{L}"

    @wp.func(name=f"step_lanes_sum_{tag}")
    def lsum(x: float):
        """``x`` summed over the seed's lanes."""
        s = x
        if wp.static(SPLIT):
            s = lane_sum16(x)
        return s

    @wp.func(name=f"step_lanes_dot_{tag}")
    def ldot(a: wvec, b: wvec):
        """The dot product of two row vectors held a part a lane."""
        return lsum(wp.dot(a, b))

    @wp.func(name=f"step_lanes_load_{tag}")
    def load(a: wp.array2d(dtype=wp.float32), r: int, lane: int):
        """The lane's joints of row ``r`` of ``a`` (zeros past D and past the array's columns)."""
        v = wvec()
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            if j < wp.static(D) and j < a.shape[1]:
                v[w] = a[r, j]
        return v

    @wp.func(name=f"step_lanes_load_vec_{tag}")
    def load_vec(a: wp.array(dtype=wp.float32), lane: int, pad: float):
        """The lane's joints of ``a``, ``pad`` past D and past its length (1 for a divisor's padding)."""
        v = wvec()
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            v[w] = pad
            if j < wp.static(D) and j < a.shape[0]:
                v[w] = a[j]
        return v

    @wp.func(name=f"step_lanes_load_pair_{tag}")
    def load_pair(a: wp.array3d(dtype=wp.float32), r: int, i: int, lane: int):
        v = wvec()
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            if j < wp.static(D) and j < a.shape[2]:
                v[w] = a[r, i, j]
        return v

    @wp.func(name=f"step_lanes_store_{tag}")
    def store(v: wvec, a: wp.array2d(dtype=wp.float32), r: int, lane: int):
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            if j < wp.static(D) and j < a.shape[1]:
                a[r, j] = v[w]

    @wp.func(name=f"step_lanes_store_pair_{tag}")
    def store_pair(v: wvec, a: wp.array3d(dtype=wp.float32), r: int, i: int, lane: int):
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            if j < wp.static(D) and j < a.shape[2]:
                a[r, i, j] = v[w]

    @wp.func(name=f"step_lanes_load_jac_{tag}")
    def load_jac(jac: wp.array3d(dtype=wp.float32), r: int, lane: int):
        J = wmat()
        for i in range(wp.static(GN_ROWS)):
            for w in range(wp.static(W)):
                j = lane * wp.static(W) + w
                if j < wp.static(D) and j < jac.shape[2]:
                    J[i, w] = jac[r, i, j]
        return J

    @wp.func(name=f"step_lanes_jac_row_{tag}")
    def jac_row(J: wmat, i: int):
        v = wvec()
        for w in range(wp.static(W)):
            v[w] = J[i, w]
        return v

    @wp.func(name=f"step_lanes_between_{tag}")
    def between(v: wvec, first: int, last: int, lane: int):
        """``v`` with the joints outside ``first <= j < last`` zeroed."""
        out = wvec()
        for w in range(wp.static(W)):
            j = lane * wp.static(W) + w
            if j >= first and j < last:
                out[w] = v[w]
        return out

    @wp.func(name=f"step_lanes_chol_solve6_{tag}")
    def chol_solve6(A: wp.spatial_matrix, b: gn_vec):
        """``kernels.gauss_newton.chol_solve`` for n = 6, unrolled. (Every loop runs over all six indices with the
        triangle as a condition on the unrolled indices, not ``range(wp.static(j))``: a static expression of a loop
        variable is resolved only when a module is compiled, which would change this function's hash, and with it
        the cache name of every kernel that calls it, once any module of the process has been compiled.)"""
        Lm = wp.spatial_matrix()
        for j in range(wp.static(GN_ROWS)):
            sj = A[j, j]
            for k in range(wp.static(GN_ROWS)):
                if k < j:
                    sj -= Lm[j, k] * Lm[j, k]
            Lm[j, j] = wp.sqrt(wp.max(sj, 1.0e-30))
            for i in range(wp.static(GN_ROWS)):
                if i > j:
                    t = A[i, j]
                    for k in range(wp.static(GN_ROWS)):
                        if k < j:
                            t -= Lm[i, k] * Lm[j, k]
                    Lm[i, j] = t / Lm[j, j]
        y = gn_vec()
        for i in range(wp.static(GN_ROWS)):
            t = b[i]
            for k in range(wp.static(GN_ROWS)):
                if k < i:
                    t -= Lm[i, k] * y[k]
            y[i] = t / Lm[i, i]
        x = gn_vec()
        for ii in range(wp.static(GN_ROWS)):
            i = wp.static(GN_ROWS - 1) - ii
            t = y[i]
            for k in range(wp.static(GN_ROWS)):
                if k > i:
                    t -= Lm[k, i] * x[k]
            x[i] = t / Lm[i, i]
        return x

    @wp.func(name=f"step_lanes_gn_block_apply_{tag}")
    def gn_block_apply(J: wmat, sigma: float, v: wvec, first: int, last: int, lane: int):
        """``kernels.gauss_newton.gn_block_apply``: ``(J_b^T J_b + sigma I)^-1 v_b`` of the joints ``first ..
        last - 1`` (zero elsewhere), by the 6 x 6 system of the Woodbury identity."""
        vb = between(v, first, last, lane)
        A = wp.spatial_matrix()
        u = gn_vec()
        for i in range(wp.static(GN_ROWS)):
            ji = between(jac_row(J, i), first, last, lane)
            u[i] = ldot(ji, vb)
            A[i, i] = ldot(ji, ji) + sigma
            for k in range(wp.static(GN_ROWS)):
                if k < i:  # (not range(wp.static(i)): see chol_solve6)
                    a = ldot(ji, between(jac_row(J, k), first, last, lane))
                    A[i, k] = a
                    A[k, i] = a
        x = chol_solve6(A, u)
        for i in range(wp.static(GN_ROWS)):
            vb = vb - x[i] * between(jac_row(J, i), first, last, lane)
        return vb / sigma

    @wp.func(name=f"step_lanes_gn_apply_{tag}")
    def gn_apply(J: wmat, sigma: float, v: wvec, arm_split: int, lane: int):
        if arm_split <= 0:
            return gn_block_apply(J, sigma, v, 0, wp.static(D), lane)
        return (gn_block_apply(J, sigma, v, 0, arm_split, lane)
                + gn_block_apply(J, sigma, v, arm_split, wp.static(D), lane))

    @wp.func(name=f"step_lanes_gn_sigma_{tag}")
    def gn_sigma(J: wmat, sv: wvec, yv: wvec, gv: wvec, n_pairs: int, arm_split: int, lane: int):
        """``kernels.gauss_newton.gn_sigma``: the initial matrix's ``sigma`` from the newest pair."""
        if n_pairs == 0:
            return wp.max(wp.sqrt(ldot(gv, gv)) / 0.1, 1.0e-12)
        sy = ldot(sv, yv)
        sa = sv
        sb = wvec()
        if arm_split > 0:
            sa = between(sv, 0, arm_split, lane)
            sb = between(sv, arm_split, wp.static(D), lane)
        sgs = float(0.0)
        for i in range(wp.static(GN_ROWS)):
            ji = jac_row(J, i)
            ua = ldot(ji, sa)
            ub = ldot(ji, sb)
            sgs += ua * ua + ub * ub
        return wp.max(sy - sgs, SIGMA_FLOOR * sy) / wp.max(ldot(sv, sv), 1.0e-30)

    @wp.func(inline=False, name=f"step_lanes_step_{tag}")
    def step(
        lane: int,  # this thread's lane of the seed, 0 .. lanes - 1
        row: int,  # the point's row in q, cost, grad, jac and the history
        trial0: int,  # its first line-search point in q_trial, cost_trial, grad_trial, jac_trial (K consecutive)
        cost_trial: wp.array(dtype=wp.float32),  # (T,) costs of the last line-search points
        grad_trial: wp.array2d(dtype=wp.float32),  # (T, D) their gradients
        scales: wp.array(dtype=wp.float32),  # (K,) line-search step scales
        lower: wp.array(dtype=wp.float32),  # (D,) joint bounds [rad]
        upper: wp.array(dtype=wp.float32),  # (D,)
        c1: float,  # Armijo constant
        max_step: float,  # largest step component [rad]
        accept: int,  # 1: first accept the last line search's best trial
        update_history: int,  # 1: the acceptance pushes the curvature pair (exact trial gradients)
        direction: int,  # 1: then the next direction and its line-search points
        jac_trial: wp.array3d(dtype=wp.float32),  # (T, 6, D) the trials' Gauss-Newton factors (read with use_jac)
        use_jac: int,  # 1: the Gauss-Newton initial matrix from jac (and accepted trials' jac_trial copied there)
        arm_split: int,  # Gauss-Newton blocks: joints before / from this index (absolute mode), 0: one block
        # outputs
        q: wp.array2d(dtype=wp.float32),  # (R, D) current points
        cost: wp.array(dtype=wp.float32),  # (R,)
        grad: wp.array2d(dtype=wp.float32),  # (R, D)
        jac: wp.array3d(dtype=wp.float32),  # (R, 6, D) the points' Gauss-Newton factors (with use_jac)
        s_hist: wp.array3d(dtype=wp.float32),  # (R, m, D)
        y_hist: wp.array3d(dtype=wp.float32),  # (R, m, D)
        rho: wp.array2d(dtype=wp.float32),  # (R, m)
        count: wp.array(dtype=wp.int32),  # (R,)
        head: wp.array(dtype=wp.int32),  # (R,) slot of the newest pair
        alpha: wp.array2d(dtype=wp.float32),  # (R, m) scratch
        d: wp.array2d(dtype=wp.float32),  # (R, D) direction
        q_trial: wp.array2d(dtype=wp.float32),  # (T, D) line-search points (read, then written)
    ):
        """One seed's end of an L-BFGS iteration and the start of the next, this lane's joints in registers: with
        ``accept``, the lowest-cost trial ``trial0 .. trial0 + K - 1`` that satisfies Armijo's condition is taken
        (and, with ``update_history``, its curvature pair pushed if ``s . y > 0``), or, if none does, the point is
        kept and the history dropped; with ``direction``, the two-loop direction (from the Gauss-Newton initial
        matrix with ``use_jac``), capped at ``max_step``, and its K clamped trial points."""
        m = rho.shape[1]
        qv = load(q, row, lane)
        gv = load(grad, row, lane)
        n = count[row]
        hd = head[row]
        if accept != 0:
            k_count = scales.shape[0]
            c0 = cost[row]
            best = int(-1)
            best_c = c0
            for k in range(k_count):
                tt = trial0 + k
                ct = cost_trial[tt]
                if ct <= c0 + c1 * ldot(gv, load(q_trial, tt, lane) - qv) and ct < best_c:
                    best = tt
                    best_c = ct
            if best < 0:
                n = 0
                count[row] = 0
            else:
                qb = load(q_trial, best, lane)
                gb = load(grad_trial, best, lane)
                if update_history != 0:
                    sv = qb - qv
                    yv = gb - gv
                    sy = ldot(sv, yv)
                    if sy > 1.0e-10:
                        hd = (hd + 1) % m
                        n = wp.min(n + 1, m)
                        store_pair(sv, s_hist, row, hd, lane)
                        store_pair(yv, y_hist, row, hd, lane)
                        rho[row, hd] = 1.0 / sy
                        head[row] = hd
                        count[row] = n
                qv = qb
                gv = gb
                store(qv, q, row, lane)
                store(gv, grad, row, lane)
                cost[row] = best_c
                if use_jac != 0 and update_history != 0:
                    for i in range(wp.static(GN_ROWS)):
                        store_pair(load_pair(jac_trial, best, i, lane), jac, row, i, lane)
        if direction != 0:
            dv = gv
            for k in range(n):
                i = (hd - k + m) % m
                si = load_pair(s_hist, row, i, lane)
                yi = load_pair(y_hist, row, i, lane)
                a = rho[row, i] * ldot(si, dv)
                alpha[row, i] = a
                dv = dv - a * yi
            if use_jac != 0:
                J = load_jac(jac, row, lane)
                sigma = gn_sigma(J, load_pair(s_hist, row, hd, lane), load_pair(y_hist, row, hd, lane), gv, n,
                                 arm_split, lane)
                dv = gn_apply(J, sigma, dv, arm_split, lane)
            else:
                gamma = float(1.0)
                if n > 0:
                    yh = load_pair(y_hist, row, hd, lane)
                    gamma = ldot(load_pair(s_hist, row, hd, lane), yh) / wp.max(ldot(yh, yh), 1.0e-20)
                else:
                    gamma = 0.1 / wp.max(wp.sqrt(ldot(gv, gv)), 1.0e-12)
                dv = dv * gamma
            for kk in range(n):
                i = (hd - (n - 1 - kk) + m) % m
                yi = load_pair(y_hist, row, i, lane)
                si = load_pair(s_hist, row, i, lane)
                b = rho[row, i] * ldot(yi, dv)
                dv = dv + (alpha[row, i] - b) * si
            dv = -dv
            if ldot(dv, gv) >= 0.0:
                dv = -(0.1 / wp.max(wp.sqrt(ldot(gv, gv)), 1.0e-12)) * gv
            dmax = float(0.0)
            for w in range(wp.static(W)):
                dmax = wp.max(dmax, wp.abs(dv[w]))
            if wp.static(SPLIT):
                dmax = lane_max16(dmax)
            if dmax > max_step:
                dv = dv * (max_step / dmax)
            store(dv, d, row, lane)
            lo = load_vec(lower, lane, 0.0)
            hi = load_vec(upper, lane, 0.0)
            k_count = scales.shape[0]
            for k in range(k_count):
                qt = qv + scales[k] * dv
                for w in range(wp.static(W)):
                    qt[w] = wp.clamp(qt[w], lo[w], hi[w])
                store(qt, q_trial, trial0 + k, lane)

    @wp.func(name=f"step_lanes_add_time_{tag}")
    def add_time(
        lane: int,  # this thread's lane of the row, 0 .. lanes - 1
        q: wp.array2d(dtype=wp.float32),  # (R, D) rows [rad]
        row: int,
        q_start: wp.array2d(dtype=wp.float32),  # (P, D) problem starts [rad]
        p: int,  # the row's problem
        vlim: wp.array(dtype=wp.float32),  # (D,) joint speed limits [rad/s]
        wt: float,  # the time term's weight
        w_dist: float,  # the distance regulariser's weight
        with_grad: int,
        tv: wp.array(dtype=wp.float32),  # (R,) the time term's values [s]
        tg: wp.array2d(dtype=wp.float32),  # (R, D) and gradients
        # outputs
        cost: wp.array(dtype=wp.float32),  # (R,)
        grad: wp.array2d(dtype=wp.float32),  # (R, D)
    ):
        """``cost[row] += wt tv[row] + w_dist |(q - q_start) / vlim|^2`` and the gradient's (``with_grad``), a lane's
        joints on each lane; lane 0 adds the row's sum (with one lane: ``kernels.cost.add_time_kernel``'s order)."""
        c = float(0.0)
        if wt != 0.0 and lane == 0:
            c = wt * tv[row]
        gr = wvec()
        tgv = wvec()
        if with_grad != 0:
            gr = load(grad, row, lane)
            if wt != 0.0:
                tgv = load(tg, row, lane)
        qv = load(q, row, lane)
        q0 = load(q_start, p, lane)
        vv = load_vec(vlim, lane, 1.0)
        for w in range(wp.static(W)):  # no branches in the loop (a zero weight adds exact zeros): their joins
            # spilled the sums in the fused kernel (tools/kernel_resources.py --sass)
            v = (qv[w] - q0[w]) / vv[w]
            c += w_dist * v * v
            gr[w] = gr[w] + (wt * tgv[w] + 2.0 * w_dist * v / vv[w])
        c = lsum(c)
        if with_grad != 0:
            store(gr, grad, row, lane)
        if lane == 0:
            cost[row] = cost[row] + c

    ns = types.SimpleNamespace(lanes=L, wvec=wvec, step=step, add_time=add_time, chol_solve6=chol_solve6)
    _FUNCS[key] = ns
    return ns
