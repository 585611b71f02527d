"""The early exit of a staged solve's L-BFGS loop: windows of iterations repeated while some problem improves.

The loop state of an early-exit solve, ``state`` (3,) int32: windows left, problems whose best seed still improved in
the last window, L-BFGS iterations run so far; ``cond`` (1,) int32 is the condition of ``wp.capture_while`` (1: run
another window). Rows ``p * S .. p * S + S - 1`` are the seeds of problem ``p``; only its best seed's cost decides
whether the problem still improves.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

@wp.func
def best_seed_cost(cost: wp.array(dtype=wp.float32), p: int, seeds: int):
    best = cost[p * seeds]
    for s in range(1, seeds):
        best = wp.min(best, cost[p * seeds + s])
    return best


@wp.kernel
def window_init_kernel(
    cost: wp.array(dtype=wp.float32),  # (P * S,)
    seeds: int,
    windows: int,
    iterations: int,
    # outputs
    snapshot: wp.array(dtype=wp.float32),  # (>= P,) best seed's cost at the start of the window
    state: wp.array(dtype=wp.int32),  # (3,)
    cond: wp.array(dtype=wp.int32),  # (1,)
):
    """Start the windowed loop; launch with ``dim=P``."""
    p = wp.tid()
    snapshot[p] = best_seed_cost(cost, p, seeds)
    if p == 0:
        state[0] = windows
        state[1] = 0
        state[2] = iterations
        cond[0] = 1


@wp.kernel
def window_progress_kernel(
    cost: wp.array(dtype=wp.float32),  # (P * S,)
    seeds: int,
    tol: float,
    # outputs
    snapshot: wp.array(dtype=wp.float32),  # (>= P,)
    state: wp.array(dtype=wp.int32),  # (3,)
):
    """Count the problems whose best cost fell by more than ``tol * (1 + |cost|)``; launch with ``dim=P``."""
    p = wp.tid()
    c = best_seed_cost(cost, p, seeds)
    if snapshot[p] - c > tol * (1.0 + wp.abs(c)):
        wp.atomic_add(state, 1, 1)
    snapshot[p] = c


@wp.kernel
def window_loop_kernel(
    window: int,
    # outputs
    state: wp.array(dtype=wp.int32),  # (3,)
    cond: wp.array(dtype=wp.int32),  # (1,)
):
    """After a window: another one while windows are left and some problem still improves; ``dim=1``."""
    state[0] = state[0] - 1
    state[2] = state[2] + window
    if state[0] > 0 and state[1] > 0:
        cond[0] = 1
    else:
        cond[0] = 0
    state[1] = 0
