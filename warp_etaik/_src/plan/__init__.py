"""Plan: the collision-free planner (options, paths, the optimisation on Warp, retiming, the planner and its
execution times and labels)."""

from .options import PlanResult, TrajOptOptions
from .trajopt import execution_times_straight_and_collision_free, plan_collision_free

__all__ = ["PlanResult", "TrajOptOptions", "execution_times_straight_and_collision_free", "plan_collision_free"]
