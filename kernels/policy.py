"""Threads-per-row rules of the kernels, in one place: how many threads a row each staged launch takes on a GPU,
and the lane widths of the block kernels. Every rule is one on the CPU device (which runs a block as one thread);
the CUDA choices are measured (each function's docstring says where), and the fused solve (``kernels/solve.py``)
takes its own schedule (``warp_etaik._src.ik.fused.schedule``). Callers read these through the module
(``policy.step_threads(...)``), so a test or a benchmark can replace one.
"""

import warp as wp

__all__ = ["COLLISION_THREADS", "COST_BLOCK", "COST_BLOCK_MAX_ROWS", "LANES", "SPLIT_GROUPS_THREADS", "STEP_BLOCK",
           "STEP_BLOCK_ROWS", "TERM_BLOCK", "TERM_BLOCK_MAX_ROWS", "TERM_LANES", "collision_threads",
           "cost_block_threads", "cost_term_threads", "step_threads", "subset_threads"]

LANES = 16
"""Problems with at most this many variables (the solver's 13-14 joints) keep a row's vectors in registers."""

TERM_LANES = 16
"""Joints a row may have for :data:`smooth_time_block_kernel` (tiles of this many lanes)."""

#: Threads per row from which :func:`kernels.evaluate.launch_evaluate` uses the split pair groups (with few
#: threads a row the pieces' repeated bounding-sphere tests only add work).
SPLIT_GROUPS_THREADS = 16


COLLISION_THREADS = ((1024, 64), (4096, 16), (16384, 4))
"""(most rows, threads a row) steps of :func:`collision_threads` on CUDA, in order; more rows take 1 thread."""


def collision_threads(rows: int, device) -> int:
    """Threads per row for :func:`kernels.cost.collision_kernel`: 1 on the CPU; on CUDA by
    :data:`COLLISION_THREADS`: 64 up to 1,024 rows, 16 up to 4,096, 4 up to 16,384, then 1.

    Measured on an H100 (``ur5_iiwa``, pair groups of at most 8), the collision-only evaluation [ms]:

    ========  =====  =====  =====  =====  =====  =====
    rows      1      2      4      16     32     64
    ========  =====  =====  =====  =====  =====  =====
    2,000     0.348  0.256  0.204  0.102  0.111  0.120
    20,000    0.506  0.523  0.539  0.593  0.659  0.769
    200,000   3.73   4.15   4.90   6.08   6.61   7.88
    ========  =====  =====  =====  =====  =====  =====

    The thresholds between the measured sizes (4,096 and 16,384 rows) are not measured. Up to 1,024 rows CUDA
    takes the one-launch evaluation (:func:`cost_block_threads`) by default; where it does not, 64 threads made
    the 20-seed solve (80 trial rows) 8% faster than 32.
    """
    if not wp.get_device(device).is_cuda:
        return 1
    return next((threads for most, threads in COLLISION_THREADS if rows <= most), 1)


COST_BLOCK = 64
"""Threads a row of the one-launch evaluation where :func:`cost_block_threads` picks it."""

COST_BLOCK_MAX_ROWS = 1024
"""Most rows for which :func:`cost_block_threads` picks the one-launch evaluation on CUDA."""


def cost_block_threads(rows: int, device) -> int:
    """Threads per row of ``cost_block.evaluate_block_kernel``, the one-launch evaluation (0: the four kernels):
    0 on the CPU; on CUDA :data:`COST_BLOCK` up to :data:`COST_BLOCK_MAX_ROWS` rows, else 0.

    Measured on an H100 (``ur5_iiwa``, 2026-12-22, ``tools/bench_kernels.py``): the one launch made the 20-seed
    solves 4-26% faster (their evaluations have 20-320 rows) and the collision-only evaluation of 20 rows 33%
    faster, but the 2,000-seed solves 30-76% slower and the 20,000-row evaluation twice as slow, where the
    four kernels' many threads a row fill the card better.
    """
    if not wp.get_device(device).is_cuda or rows > COST_BLOCK_MAX_ROWS:
        return 0
    return COST_BLOCK


STEP_BLOCK = 32
"""Threads of one row in :data:`kernels.lbfgs.lbfgs_step_block_kernel` (one warp; a row's LANES lanes, one per
thread)."""


STEP_BLOCK_ROWS = (1024, 4096)
"""Rows (least, most) for which :func:`step_threads` picks :data:`STEP_BLOCK` threads a row on CUDA."""


def step_threads(rows: int, dof: int, device) -> int:
    """Threads per row of the L-BFGS step: 1 (:data:`kernels.lbfgs.lbfgs_step_kernel`, the row's vectors in one
    thread's registers) or :data:`STEP_BLOCK` (:data:`kernels.lbfgs.lbfgs_step_block_kernel`, one warp per row; at
    most ``LANES`` variables). 1 on the CPU; on CUDA the block for rows within :data:`STEP_BLOCK_ROWS`.

    Measured on an H100 (``ur5_iiwa``, 2026-12-22, ``tools/bench_kernels.py``, medians of 3 solves): one warp a
    row made the 2,000-seed solves 1-6% faster; at 1 and 20 seeds it was within 3% either way (one 1-seed
    solve 35% slower, among outliers), and at 20,000 seeds 4-22% slower.
    """
    lo, hi = STEP_BLOCK_ROWS
    if not wp.get_device(device).is_cuda or dof > LANES or not lo <= rows <= hi:
        return 1
    return STEP_BLOCK



TERM_BLOCK = 32
"""Threads of one row in :data:`kernels.time.smooth_time_block_kernel` (one warp)."""


TERM_BLOCK_MAX_ROWS = 16384
"""Most rows for which :func:`cost_term_threads` picks :data:`TERM_BLOCK` threads a row on CUDA."""


def cost_term_threads(rows: int, dof: int, device) -> int:
    """Threads per row of the float32 smooth time: 1 (:data:`kernels.time.smooth_time`, the joints one after
    another in one thread) or :data:`TERM_BLOCK` (:data:`kernels.time.smooth_time_block_kernel`, one lane a joint;
    at most ``TERM_LANES`` joints). 1 on the CPU; on CUDA the block up to :data:`TERM_BLOCK_MAX_ROWS` rows.

    Measured on an H100 (``ur5_iiwa``, 2026-12-22, ``tools/bench_kernels.py``): one warp a row made the MLP
    solves 10-15% faster at 1 and 20 seeds and 3% faster at 2,000 seeds, the closed form's 12-16% and 6%; at
    20,000 seeds and more, rows enough to fill the card one thread a row, it was 1-2% slower.
    """
    if not wp.get_device(device).is_cuda or dof > TERM_LANES or rows > TERM_BLOCK_MAX_ROWS:
        return 1
    return TERM_BLOCK


def subset_threads(seeds: int, device) -> int:
    """Threads a problem of ``kernels.subset.top_distinct_kernel`` (picking the refinement's rows): 1 on the CPU;
    on CUDA a multiple of 32 covering ``seeds`` rows, at most 256 (each thread sweeps its rows once a pick).
    Not tuned: the pick is a small part of a solve (32 picks of 2,000 seeds sweep 8 rows a thread each)."""
    if not wp.get_device(device).is_cuda:
        return 1
    return int(min(256, max(32, 32 * ((int(seeds) + 31) // 32))))
