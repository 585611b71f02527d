"""warp_etaik: execution-time-aware inverse kinematics for dual-arm robots on NVIDIA Warp.

Poses are ``[x, y, z, qx, qy, qz, qw]``; joint vectors are reference-robot joints
first, then tool-robot joints; SI units throughout.
"""

from ._src.errors import EtaikError, InputError, InputTypeError
from ._src.ik.config import LineSearch, Objective, Select, SolverConfig
from .costs import CostJointLimits, CostPose, CostSphereCollision, Weights
from .obstacles import ObstacleBox, ObstacleCapsule, ObstacleSphere
from .robot import RobotModel
from .solver import Solver, SolveResult
from .system import Attachment, DualArmSystem, bundled_system_names, load_system
from .time_model import TimeModel, TimeTermMLP
from .time_terms import TimeTerm, TimeTermClosedForm, TimeTermDistance
from .timing import Limits, TimedTrajectory, execution_time
from .topp import toppra_splines
from .trajopt import PlanResult, execution_times_straight_and_collision_free, plan_collision_free
from .urdf import UrdfError

__version__ = "0.1.0"

__all__ = [
    "EtaikError",
    "InputError",
    "InputTypeError",
    "LineSearch",
    "Objective",
    "Select",
    "SolverConfig",
    "Attachment",
    "CostJointLimits",
    "CostPose",
    "CostSphereCollision",
    "DualArmSystem",
    "ObstacleBox",
    "ObstacleCapsule",
    "ObstacleSphere",
    "RobotModel",
    "SolveResult",
    "Solver",
    "TimeTerm",
    "TimeTermClosedForm",
    "TimeTermDistance",
    "TimeTermMLP",
    "TimeModel",
    "TimedTrajectory",
    "Limits",
    "execution_time",
    "execution_times_straight_and_collision_free",
    "plan_collision_free",
    "toppra_splines",
    "PlanResult",
    "UrdfError",
    "Weights",
    "bundled_system_names",
    "load_system",
]
