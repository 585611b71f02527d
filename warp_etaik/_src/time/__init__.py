"""Time: limits and timed trajectories, the straight move's execution time (closed form, jerk-limited, Ruckig,
TOPP-RA), TOPP-RA along paths, the time terms of the IK objective, the learned time model (network, checkpoint,
signature, its time term), the data sets' label registry and the export for controllers."""

from .limits import Limits
from .mlp_term import TimeTermMLP
from .time_model import TimeModel
from .time_terms import TimeTerm, TimeTermClosedForm, TimeTermDistance, TimeTermTwoSided
from .timing import execution_time
from .topp import toppra_splines
from .trajectory import TimedTrajectory

__all__ = [
    "Limits",
    "TimeModel",
    "TimeTerm",
    "TimeTermClosedForm",
    "TimeTermDistance",
    "TimeTermMLP",
    "TimeTermTwoSided",
    "TimedTrajectory",
    "execution_time",
    "toppra_splines",
]
