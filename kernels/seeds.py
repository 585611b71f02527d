"""The first point of every seed row: the problem's start, a point near the start, or a global Halton sample.

Seed ``s`` of problem ``p`` (row ``r = p S + s``) starts at

- ``q_start[p]`` for ``s = 0`` when ``include_start``;
- ``clamp(q_start[p] + seeds[s], lower, upper)`` for the *local* seeds ``include_start <= s < local_end``: the
  table holds their offsets [rad] (a scrambled-Halton box of a fraction of each joint's range, built by
  :meth:`warp_etaik.Solver.seed_table`), so they sample the neighbourhood of the start, where the motions that
  execute fastest are;
- ``seeds[s]`` (a collision-free Halton sample of the whole joint box) for the rest.

Every value depends only on the seed's index and its own problem's start, so a problem's seeds do not depend on
the other problems of a batch.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

__all__ = ["seed_rows_kernel", "seed_value"]


@wp.func
def seed_value(
    seeds: wp.array2d(dtype=wp.float32),  # (S, dof) Halton samples; offsets [rad] in the local rows
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    p: int,  # problem
    s: int,  # seed within the problem
    j: int,  # joint
    include_start: int,
    local_end: int,  # local seeds: include_start <= s < local_end
) -> float:
    """Joint ``j`` of seed ``s`` of problem ``p`` (see the module docstring) [rad]."""
    if include_start != 0 and s == 0:
        return q_start[p, j]
    v = seeds[s, j]
    if s < local_end:
        v = wp.clamp(q_start[p, j] + v, lower[j], upper[j])
    return v


@wp.kernel
def seed_rows_kernel(
    seeds: wp.array2d(dtype=wp.float32),  # (S, dof) seeds of every problem (offsets in the local rows)
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    include_start: int,  # 1: seed 0 of problem p is q_start[p]
    local_end: int,  # seeds include_start .. local_end - 1 are offsets from the start
    # outputs
    q: wp.array2d(dtype=wp.float32),  # (P * S, dof)
):
    r, j = wp.tid()
    S = seeds.shape[0]
    q[r, j] = seed_value(seeds, q_start, lower, upper, r // S, r % S, j, include_start, local_end)
