"""warp_etaik: execution-time-aware inverse kinematics for dual-arm robots on NVIDIA Warp.

Poses are ``[x, y, z, qx, qy, qz, qw]``; joint vectors are reference-robot joints
first, then tool-robot joints; SI units throughout.
"""

from ._src.core.errors import EtaikError, InputError, InputTypeError
from ._src.core.versions import __version__ as __version__
from ._src.ik.config import PRUNE_ITERS, PRUNE_SPREAD, LineSearch, Objective, Select, SolverConfig
from ._src.ik.costs import CostJointLimits, CostPose, CostSphereCollision, Weights
from ._src.ik.result import SolveResult
from ._src.ik.solver import REFINE_ITERS, Solver
from ._src.model.obstacles import ObstacleBox, ObstacleCapsule, ObstacleSphere
from ._src.model.robot import RobotModel
from ._src.model.system import Attachment, DualArmSystem
from ._src.model.system_files import bundled_system_names, load_system, system_options
from ._src.model.urdf import UrdfError
from ._src.plan.options import PlanResult
from ._src.plan.trajopt import execution_times_straight_and_collision_free, plan_collision_free
from ._src.time.limits import Limits
from ._src.time.mlp_term import TimeTermMLP
from ._src.time.time_model import TimeModel
from ._src.time.time_terms import TimeTerm, TimeTermClosedForm, TimeTermDistance
from ._src.time.timing import execution_time
from ._src.time.topp import toppra_splines
from ._src.time.trajectory import TimedTrajectory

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
    "PRUNE_ITERS",
    "PRUNE_SPREAD",
    "REFINE_ITERS",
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
    "system_options",
]
