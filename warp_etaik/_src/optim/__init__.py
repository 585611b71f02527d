"""Optimisation: the one batched L-BFGS (state and launches) that the IK solver and the planner share."""

from .lbfgs import LbfgsState

__all__ = ["LbfgsState"]
