"""IK: the solver (options, costs, buffers, the staged and the fused solve, its result) and the sequence-level
solve of a chain of views."""

from .config import LineSearch, Objective, Select, SolverConfig
from .costs import CostJointLimits, CostPose, CostSphereCollision, Weights
from .result import SolveResult
from .sequence import solve_sequence
from .solver import Solver

__all__ = [
    "CostJointLimits",
    "CostPose",
    "CostSphereCollision",
    "LineSearch",
    "Objective",
    "Select",
    "SolveResult",
    "Solver",
    "SolverConfig",
    "Weights",
    "solve_sequence",
]
