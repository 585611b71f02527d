"""The fused solve's per-row functions with the joint count compiled in: a row's vectors in registers.

In the fused kernel (``kernels/solve.py``) a row's time term and its addition to the cost each run on one thread
while the block waits at the next barrier, so their length is the latency of the solve. The generic versions
(``kernels.time.distance_row``, ``kernels.cost.add_time_kernel``'s) loop over the joints with bounds read at run time:
every iteration waits for its loads (about 70 cycles an L1 hit on an H200, measured with ``tools/profile_fused.py``'s
clock). :func:`row_funcs` builds the same arithmetic, in the same order, for a fixed joint count: the loops unroll, a
row's loads are issued together, and the row stays in registers. The results equal the generic functions' (the same
operations on the same values). (A seed's L-BFGS step, the same way with its joints over lanes:
:mod:`kernels.step_lanes`.)
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

_FUNCS: dict = {}


def row_funcs(dof: int):
    """The per-row functions for ``dof`` joints (built once per joint count): a namespace with ``load_row``,
    ``store_row``, ``distance_row`` (the distance time term and its gradient),
    and ``add_time_row`` (the weighted time term and the distance regulariser added to a row's cost and gradient)."""
    key = int(dof)
    hit = _FUNCS.get(key)
    if hit is not None:
        return hit
    D = int(dof)
    dvec = wp.types.vector(length=D, dtype=wp.float32)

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

    @wp.func(name=f"solve_rows_store_row_d{D}")
    def store_row(v: dvec, a: wp.array2d(dtype=wp.float32), r: int):
        for j in range(wp.static(D)):
            a[r, j] = v[j]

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

    class Funcs:
        pass

    ns = Funcs()
    ns.dvec, ns.load_row, ns.store_row = dvec, load_row, store_row
    ns.distance_row, ns.add_time_row = distance_row, add_time_row
    _FUNCS[key] = ns
    return ns
