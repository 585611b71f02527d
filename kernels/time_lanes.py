"""The smoothed closed-form time of a block's rows with each row's joints over the block's threads.

:func:`kernels.time.smooth_time_row` (and the fused kernel's fixed-joint-count copy in :mod:`kernels.solve_rows`)
runs a row's three passes over its joints on one thread: four exponentials, five square roots and nine divisions a
joint in one chain (10 us of every cost evaluation of a 20-seed fused solve on an H200, ``tools/profile_fused.py``).
:func:`smooth_time_lanes` computes the same values in five barrier-separated steps, a thread per row and joint for
the per-joint work (the displacements, the exponentials, the gradient) and a thread per row for what joins the
joints (the maxima and the two sums, in the joints' order): the same operations on the same values as the one-thread
version, so the same results.

Block scratch: ``tw`` (rows, 2, dof) holds each joint's ``d / v_max`` and ``d / a_max``, then its two
exponentials; ``tr`` (rows, 5) each row's ``mu``, ``ms``, ``c``, and the gradient's two coefficients.
"""

import warp as wp

from .lbfgs import block_barrier

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.func
def _displacement(q: wp.array2d(dtype=wp.float32), row: int, q_start: wp.array2d(dtype=wp.float32), p: int, j: int,
                  eps2: float):
    """Joint j's displacement and its smoothed magnitude ``sqrt(dl^2 + eps^2)`` [rad]."""
    dl = q[row, j] - q_start[p, j]
    return dl, wp.sqrt(dl * dl + eps2)


@wp.func
def smooth_time_lanes(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) rows [rad]
    base: int,  # the block's first row
    n: int,  # rows base .. base + n - 1
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof) problem starts [rad]
    prob: wp.array(dtype=wp.int32),  # (R,) each row's problem
    vmax: wp.array(dtype=wp.float32),  # (dof,) [rad/s]
    amax: wp.array(dtype=wp.float32),  # (dof,) [rad/s^2]
    weight: float,
    temperature: float,  # [s], > 0
    eps: float,  # [rad], > 0
    accumulate: int,  # 0: overwrite the outputs, 1: add to them
    tw: wp.array3d(dtype=wp.float32),  # (R, 2, dof) scratch
    tr: wp.array2d(dtype=wp.float32),  # (R, 5) scratch
    t: int,  # thread of the block
    nt: int,  # threads of the block
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) weight * smoothed time [s]
    grad: wp.array2d(dtype=wp.float32),  # (R, dof)
):
    """:func:`kernels.time.smooth_time_row` of rows ``base .. base + n - 1`` (every thread of the block calls it;
    it ends at a block barrier)."""
    ndof = q.shape[1]
    inv_t = 1.0 / temperature
    eps2 = eps * eps
    for u in range(t, n * ndof, nt):  # each joint's d / v_max and d / a_max
        i = u // ndof
        j = u - i * ndof
        row = base + i
        dl, dd = _displacement(q, row, q_start, prob[row], j, eps2)
        tw[row, 0, j] = dd / vmax[j]
        tw[row, 1, j] = dd / amax[j]
    block_barrier()
    for i in range(t, n, nt):  # each row's maxima, for a stable log-sum-exp
        row = base + i
        mx = float(0.0)
        mya = float(0.0)
        for k in range(ndof):
            mx = wp.max(mx, tw[row, 0, k])
            mya = wp.max(mya, tw[row, 1, k])
        ms = wp.sqrt(mya)
        mu = wp.max(mx, ms)
        tr[row, 0] = mu
        tr[row, 1] = ms
        tr[row, 2] = wp.exp((ms - mu) * inv_t)
    block_barrier()
    for u in range(t, n * ndof, nt):  # each joint's two exponentials
        i = u // ndof
        j = u - i * ndof
        row = base + i
        ey = wp.exp((wp.sqrt(tw[row, 1, j]) - tr[row, 1]) * inv_t)
        tw[row, 0, j] = wp.exp((tw[row, 0, j] - tr[row, 0]) * inv_t)
        tw[row, 1, j] = ey
    block_barrier()
    for i in range(t, n, nt):  # each row's sums in the joints' order, the time and the gradient's coefficients
        row = base + i
        mu = tr[row, 0]
        ms = tr[row, 1]
        c = tr[row, 2]
        su = float(0.0)
        ss = float(0.0)
        for k in range(ndof):
            ey = tw[row, 1, k]
            su = su + tw[row, 0, k] + ey * c
            ss = ss + ey
        big_u = mu + temperature * wp.log(su)
        big_s = ms + temperature * wp.log(ss)
        ratio = big_s / big_u
        t_s = big_u + big_s * ratio
        tr[row, 3] = weight * (1.0 - ratio * ratio) / su
        tr[row, 4] = weight * ((1.0 - ratio * ratio) * c / su + 2.0 * ratio / ss)
        if accumulate != 0:
            value[row] = value[row] + weight * t_s
        else:
            value[row] = weight * t_s
    block_barrier()
    for u in range(t, n * ndof, nt):  # each joint's gradient
        i = u // ndof
        j = u - i * ndof
        row = base + i
        dl, dd = _displacement(q, row, q_start, prob[row], j, eps2)
        y = wp.sqrt(dd / amax[j])
        g = (tr[row, 3] * tw[row, 0, j] / vmax[j] + tr[row, 4] * tw[row, 1, j] * 0.5 / (amax[j] * y)) * dl / dd
        if accumulate != 0:
            grad[row, j] = grad[row, j] + g
        else:
            grad[row, j] = g
    block_barrier()
