"""Planning a chain of motions: the collision-free planner between two configurations, and the views of a
scan in sequence.

``plan_collision_free`` optimises waypoint paths away from collisions and times them with TOPP-RA
(:class:`PlanResult` per pair). The sequence functions choose one IK candidate per view by dynamic programming
over straight-line times (``plan_sequence``), reorder the views by 2-opt (``reorder_views``) and optimise every
view's configuration for the chain's total time (``solve_sequence``, sequence-level ETA-IK).
"""

from ._src.ik.sequence import (
    COLLISION_PENALTY,
    ChainPlan,
    EdgeCostTable,
    SequenceResult,
    best_chain,
    chain_cost,
    edge_costs,
    pair_costs,
    plan_sequence,
    reorder_views,
    solve_sequence,
    straight_line_clear,
)
from ._src.plan.options import PlanResult, TrajOptOptions
from ._src.plan.paths import polyline_min_distance
from ._src.plan.trajopt import (
    ExecutionTimes,
    collision_aware_time,
    execution_times_straight_and_collision_free,
    plan_collision_free,
    register_trajopt_labeler,
)

__all__ = [
    "COLLISION_PENALTY",
    "ChainPlan",
    "EdgeCostTable",
    "ExecutionTimes",
    "PlanResult",
    "SequenceResult",
    "TrajOptOptions",
    "best_chain",
    "chain_cost",
    "collision_aware_time",
    "edge_costs",
    "execution_times_straight_and_collision_free",
    "pair_costs",
    "plan_collision_free",
    "plan_sequence",
    "polyline_min_distance",
    "register_trajopt_labeler",
    "reorder_views",
    "solve_sequence",
    "straight_line_clear",
]
