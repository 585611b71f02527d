"""Rows of a smaller solve: the refinement's (each problem's best distinct rows, gathered and scattered back) and
the pruning's (each problem's lowest-cost rows beside a fixed spread of its seeds, ``Solver(prune_seeds=...)``).

``top_distinct_kernel`` picks, per problem, ``k`` rows greedily by cost, each more than ``threshold`` (max norm)
from the rows picked before it; when fewer than ``k`` rows are that far apart, the best remaining rows fill the
rest. ``lowest_rows_kernel`` keeps each problem's ``k`` rows of lowest cost, the rows a mask forces counting as
lowest (by bisection over the costs' order keys: at most 35 sweeps of the rows whatever ``k``).
``gather_rows_kernel`` copies the picked rows' joints into the smaller solve, ``scatter_rows_kernel`` copies its
results back to their rows.
"""

import warp as wp

from . import policy

wp.set_module_options({"enable_backward": False})

FREE = wp.constant(0)  # not picked and farther than the threshold from every picked row
NEAR = wp.constant(1)  # not picked, within the threshold of a picked row
PICKED = wp.constant(2)
_NONE = wp.constant(3.0e38)  # the key of a row that cannot be picked (a NaN cost counts as 1e38)
FORCED_KEY = wp.constant(-0x7FFFFFFF - 1)  # the order key of a forced row: below every cost's (cost_key)


@wp.kernel
def top_distinct_kernel(
    cost: wp.array(dtype=wp.float32),  # (R,) R = P seeds, rows of problem p are p * seeds .. p * seeds + seeds - 1
    q: wp.array2d(dtype=wp.float32),  # (R, dof) [rad]
    seeds: int,  # rows a problem
    k: int,  # rows to pick a problem (k <= seeds)
    threshold: float,  # [rad] max-norm distance a picked row keeps from the earlier ones
    # outputs
    flag: wp.array(dtype=wp.int32),  # (R,) scratch: FREE, NEAR or PICKED
    picked: wp.array(dtype=wp.int32),  # (P k,) rows picked for problem p at p * k .. p * k + k - 1, best first
):
    """Launch ``wp.launch_tiled(dim=[P], block_dim=T)``: a block a problem, thread t owns its rows t, t + T, ...
    (any T, one on the CPU). Ties go to the lower thread's row."""
    p, t = wp.tid()
    nt = wp.block_dim()
    r0 = p * seeds
    ndof = q.shape[1]
    for s in range(t, seeds, nt):
        flag[r0 + s] = FREE
    for j in range(k):
        b0 = float(_NONE)  # best free row of this thread
        i0 = int(-1)
        b1 = float(_NONE)  # best near row
        i1 = int(-1)
        for s in range(t, seeds, nt):
            r = r0 + s
            f = flag[r]
            c = cost[r]
            c = wp.where(c == c, wp.min(c, 1.0e38), 1.0e38)
            if f == FREE and (i0 < 0 or c < b0):
                b0 = c
                i0 = r
            elif f == NEAR and (i1 < 0 or c < b1):
                b1 = c
                i1 = r
        any_free = wp.tile_extract(wp.tile_max(wp.tile(i0)), 0) >= 0
        bk = b0  # this thread's candidate: its best free row, or its best near row when no thread has a free one
        ik = i0
        if not any_free:
            bk = b1
            ik = i1
        lane = wp.tile_extract(wp.tile_argmin(wp.tile(bk)), 0)
        row = wp.tile_extract(wp.tile(ik), lane)
        if t == 0:
            picked[p * k + j] = row
        for s in range(t, seeds, nt):  # the rows this thread owns: picked, or near the picked one
            r = r0 + s
            if r == row:
                flag[r] = PICKED
            elif flag[r] == FREE:
                far = int(0)
                for d in range(ndof):
                    if wp.abs(q[r, d] - q[row, d]) > threshold:
                        far = 1
                        break
                if far == 0:
                    flag[r] = NEAR


@wp.func
def cost_key(c: float):
    """An int32 that orders like the float32 ``c`` (its bits, the negative ones' magnitude flipped), NaN last."""
    b = wp.cast(c, wp.int32)
    if b < 0:
        b = b ^ 0x7FFFFFFF
    if c == 0.0:  # -0 and +0 tie
        b = 0
    if c != c:
        b = 0x7FFFFFFF
    return b


@wp.func
def row_key(cost: wp.array(dtype=wp.float32), forced: wp.array(dtype=wp.int32), r0: int, s: int):
    """The order key of seed ``s`` of the problem whose rows start at ``r0``: :data:`FORCED_KEY` if the mask forces
    it, else its cost's :func:`cost_key`."""
    key = cost_key(cost[r0 + s])
    if forced[s] != 0:
        key = FORCED_KEY
    return key


@wp.kernel
def lowest_rows_kernel(
    cost: wp.array(dtype=wp.float32),  # (R,) R = P seeds, rows of problem p are p * seeds .. p * seeds + seeds - 1
    forced: wp.array(dtype=wp.int32),  # (seeds,) 1: every problem keeps this seed whatever its cost (at most k)
    seeds: int,  # rows a problem
    k: int,  # rows to keep a problem (k <= seeds)
    # outputs
    picked: wp.array(dtype=wp.int32),  # (P k,) the kept rows of problem p at p * k .. p * k + k - 1, in row order
):
    """Launch ``wp.launch_tiled(dim=[P], block_dim=T)``: a block a problem keeps its ``k`` rows of lowest cost (NaN
    last; of equal costs the lower rows; the ``forced`` seeds first, whatever their cost), listed in row order.
    Thread t owns the contiguous rows ``t c .. t c + c - 1`` (c = ceil(seeds / T)); the k-th smallest key
    (:func:`row_key`) is found by bisection over the keys (at most 32 counting sweeps, and three more), then each
    thread writes its kept rows after those of the threads before it. Any T (one on the CPU); the result does not
    depend on T."""
    p, t = wp.tid()
    nt = wp.block_dim()
    r0 = p * seeds
    c = (seeds + nt - 1) // nt
    a = wp.min(t * c, seeds)
    e = wp.min(a + c, seeds)
    lo = int(0x7FFFFFFF)
    hi = int(-0x7FFFFFFF - 1)
    for s in range(a, e):
        key = row_key(cost, forced, r0, s)
        lo = wp.min(lo, key)
        hi = wp.max(hi, key)
    # the smallest key v with count(key <= v) >= k lies in [lo, hi] (int64: no overflow of the midpoint)
    lo64 = wp.int64(wp.tile_extract(wp.tile_min(wp.tile(lo)), 0))
    hi64 = wp.int64(wp.tile_extract(wp.tile_max(wp.tile(hi)), 0))
    while lo64 < hi64:
        mid = lo64 + (hi64 - lo64) // wp.int64(2)
        n = int(0)
        for s in range(a, e):
            if wp.int64(row_key(cost, forced, r0, s)) <= mid:
                n += 1
        if wp.tile_extract(wp.tile_sum(wp.tile(n)), 0) >= k:
            hi64 = mid
        else:
            lo64 = mid + wp.int64(1)
    kth = int(hi64)
    below = int(0)  # this thread's rows under the k-th key, and at it
    at = int(0)
    for s in range(a, e):
        key = row_key(cost, forced, r0, s)
        if key < kth:
            below += 1
        elif key == kth:
            at += 1
    tb = wp.tile(below)
    ta = wp.tile(at)
    before_below = int(0)  # the same counts of the threads before this one
    before_at = int(0)
    total_below = int(0)
    for u in range(nt):
        x = wp.tile_extract(tb, u)  # (every thread extracts: no extract under a divergent branch)
        y = wp.tile_extract(ta, u)
        total_below += x
        if u < t:
            before_below += x
            before_at += y
    need = k - total_below  # rows at the k-th key that are kept (the lowest ones)
    out = p * k + before_below + wp.min(before_at, need)
    seen = before_at
    for s in range(a, e):
        key = row_key(cost, forced, r0, s)
        keep = int(0)
        if key < kth:
            keep = 1
        elif key == kth:
            if seen < need:
                keep = 1
            seen += 1
        if keep != 0:
            picked[out] = r0 + s
            out += 1


@wp.kernel
def gather_rows_kernel(
    picked: wp.array(dtype=wp.int32),  # (M,) source rows
    src: wp.array2d(dtype=wp.float32),  # (R, dof)
    # outputs
    dst: wp.array2d(dtype=wp.float32),  # (M, dof)
):
    """Launch dim (M, dof): ``dst[i] = src[picked[i]]``."""
    i, j = wp.tid()
    dst[i, j] = src[picked[i], j]


@wp.kernel
def scatter_rows_kernel(
    picked: wp.array(dtype=wp.int32),  # (M,) destination rows (distinct)
    q: wp.array2d(dtype=wp.float32),  # (M, dof) refined rows [rad]
    pos_err: wp.array(dtype=wp.float32),  # (M,) their final evaluation
    rot_err: wp.array(dtype=wp.float32),  # (M,)
    min_dist: wp.array(dtype=wp.float32),  # (M,)
    cost: wp.array(dtype=wp.float32),  # (M,)
    time_value: wp.array(dtype=wp.float32),  # (M,)
    terms: wp.array2d(dtype=wp.float32),  # (M, 4)
    # outputs
    q_out: wp.array2d(dtype=wp.float32),  # (R, dof)
    pos_err_out: wp.array(dtype=wp.float32),  # (R,)
    rot_err_out: wp.array(dtype=wp.float32),  # (R,)
    min_dist_out: wp.array(dtype=wp.float32),  # (R,)
    cost_out: wp.array(dtype=wp.float32),  # (R,)
    time_value_out: wp.array(dtype=wp.float32),  # (R,)
    terms_out: wp.array2d(dtype=wp.float32),  # (R, 4)
):
    """Launch dim M: row ``picked[i]`` of every output takes row i of its input."""
    i = wp.tid()
    r = picked[i]
    for j in range(q.shape[1]):
        q_out[r, j] = q[i, j]
    pos_err_out[r] = pos_err[i]
    rot_err_out[r] = rot_err[i]
    min_dist_out[r] = min_dist[i]
    cost_out[r] = cost[i]
    time_value_out[r] = time_value[i]
    for j in range(4):
        terms_out[r, j] = terms[i, j]


def pick_and_gather(cost, q, seeds: int, k: int, threshold: float, flag, picked, q_out, device) -> None:
    """Launch :func:`top_distinct_kernel` (a block of ``policy.subset_threads`` a problem) and
    :func:`gather_rows_kernel`: each problem's ``k`` best distinct rows of ``q (P seeds, dof)`` into
    ``q_out (P k, dof)``, their source rows in ``picked (P k,)``; ``flag (P seeds,)`` is scratch."""
    problems = q.shape[0] // seeds
    wp.launch_tiled(top_distinct_kernel, dim=[problems], block_dim=policy.subset_threads(seeds, device),
                    inputs=[cost, q, seeds, k, threshold], outputs=[flag, picked], device=device)
    wp.launch(gather_rows_kernel, dim=(problems * k, q.shape[1]), inputs=[picked, q], outputs=[q_out], device=device)


def keep_lowest_and_gather(cost, q, forced, seeds: int, k: int, picked, q_out, device) -> None:
    """Launch :func:`lowest_rows_kernel` (a block of ``policy.subset_threads`` a problem) and
    :func:`gather_rows_kernel`: each problem's ``k`` rows of lowest cost of ``q (P seeds, dof)``, the seeds of the
    mask ``forced (seeds,)`` first, in row order, into ``q_out (P k, dof)``, their source rows in ``picked (P k,)``."""
    problems = q.shape[0] // seeds
    wp.launch_tiled(lowest_rows_kernel, dim=[problems], block_dim=policy.subset_threads(seeds, device),
                    inputs=[cost, forced, seeds, k], outputs=[picked], device=device)
    wp.launch(gather_rows_kernel, dim=(problems * k, q.shape[1]), inputs=[picked, q], outputs=[q_out], device=device)


def scatter_rows(picked, q, src, q_out, dst, device) -> None:
    """Launch :func:`scatter_rows_kernel`: the refined rows ``q (M, dof)`` and their evaluation ``src`` back to rows
    ``picked (M,)`` of ``q_out`` and ``dst``; ``src`` and ``dst`` have ``pos_err``, ``rot_err``, ``min_dist``,
    ``cost``, ``time_value`` and ``terms`` (``kernels.cost.EvalBuffers`` or ``kernels.solve.SeedState``)."""
    fields = ("pos_err", "rot_err", "min_dist", "cost", "time_value", "terms")
    wp.launch(scatter_rows_kernel, dim=picked.shape[0], inputs=[picked, q, *(getattr(src, f) for f in fields)],
              outputs=[q_out, *(getattr(dst, f) for f in fields)], device=device)
