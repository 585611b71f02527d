"""Execution time of joint-space motions.

Joint limits (:class:`Limits`), the time of the straight move ``q0 -> q1`` (``execution_time``: closed form,
jerk-limited, Ruckig, TOPP-RA; seconds, shape ``(B,)``), TOPP-RA along many spline paths in one launch, the
differentiable time terms of the IK objective, the learned time model (:class:`TimeModel`, its checkpoints and
the bundled models), the registry of dataset labels, and the export of timed trajectories as a controller takes
them (``trajectory_msgs/JointTrajectory``-shaped JSON and CSV).
"""

from ._src.time.export import (
    DEFAULT_RATE_HZ,
    export_moves,
    joint_trajectories,
    resample,
    write_joint_trajectory_csv,
    write_joint_trajectory_json,
)
from ._src.time.labels import LABELERS, RESERVED_COLUMNS, Labeler, LabelResult, get_labeler, register_labeler
from ._src.time.limits import Limits
from ._src.time.mlp_term import TimeTermMLP
from ._src.time.pool import toppra_times
from ._src.time.signature import system_signature
from ._src.time.time_model import TimeModel, atomic_torch_save, bundled_model_names, bundled_model_path
from ._src.time.time_terms import TimeTerm, TimeTermClosedForm, TimeTermDistance, TimeTermTwoSided
from ._src.time.timing import execution_time
from ._src.time.topp import SplinePath, spline_path, toppra_splines
from ._src.time.toppra_path import toppra_time_along_path
from ._src.time.trajectory import TimedTrajectory

__all__ = [
    "DEFAULT_RATE_HZ",
    "LABELERS",
    "RESERVED_COLUMNS",
    "LabelResult",
    "Labeler",
    "Limits",
    "SplinePath",
    "TimeModel",
    "TimeTerm",
    "TimeTermClosedForm",
    "TimeTermDistance",
    "TimeTermMLP",
    "TimeTermTwoSided",
    "TimedTrajectory",
    "atomic_torch_save",
    "bundled_model_names",
    "bundled_model_path",
    "execution_time",
    "export_moves",
    "get_labeler",
    "joint_trajectories",
    "register_labeler",
    "resample",
    "spline_path",
    "system_signature",
    "toppra_splines",
    "toppra_time_along_path",
    "toppra_times",
    "write_joint_trajectory_csv",
    "write_joint_trajectory_json",
]
