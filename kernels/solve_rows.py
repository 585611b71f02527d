"""The fused solve's per-row functions with the joint count compiled in: a row's vectors in registers.

In the fused kernel (``kernels/solve.py``) a row's distance time term runs on one thread while the block waits at
the next barrier, so its length is the latency of the solve. The generic version (``kernels.time.distance_row``)
loops over the joints with bounds read at run time: every iteration waits for its loads (about 70 cycles an L1 hit
on an H200, measured with ``tools/profile_fused.py``'s clock). :func:`row_funcs` builds the same arithmetic, in the
same order, for a fixed joint count: the loops unroll, a row's loads are issued together, and the row stays in
registers. The results equal the generic function's (the same operations on the same values). (A seed's L-BFGS
step and a row's time addition to its cost, with the joints over lanes: :mod:`kernels.step_lanes`.)
"""

import types

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile

_FUNCS: dict = {}


def row_funcs(dof: int):
    """The per-row functions for ``dof`` joints (built once per joint count): a namespace with ``load_row``,
    ``store_row`` and ``distance_row`` (the distance time term and its gradient)."""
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

    ns = types.SimpleNamespace(dvec=dvec, load_row=load_row, store_row=store_row, distance_row=distance_row)
    _FUNCS[key] = ns
    return ns
