"""Ruckig's time-optimal jerk-limited straight move, run on the path coordinate with the limits of the tightest joint
along the line (``execution_time(method="ruckig")``).
"""

from __future__ import annotations

import numpy as np

from ..core.sampling import sample_times
from .limits import Limits, line_limits
from .trajectory import TimedTrajectory, _static_trajectory


class _Ruckig:
    """Ruckig on the path coordinate of straight rest-to-rest moves (one generator, reused)."""

    def __init__(self, lim: Limits):
        import ruckig

        self._ruckig = ruckig
        self.limits = lim
        self._otg = ruckig.Ruckig(1)
        self._inp = ruckig.InputParameter(1)
        self._traj = ruckig.Trajectory(1)

    def line(self, delta: np.ndarray):
        """The Ruckig trajectory of ``s`` for the move ``delta`` and its length ``L`` [rad]; ``(None, 0.0)`` for a
        zero move. Raises ``RuntimeError`` if Ruckig rejects the input (limits from a validated :class:`Limits`
        never are)."""
        if not np.any(delta != 0.0):
            return None, 0.0
        length, v, a, j = line_limits(delta, self.limits)
        inp = self._inp
        inp.current_position, inp.target_position = [0.0], [length]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
        result = self._otg.calculate(inp, self._traj)
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise RuntimeError(f"Ruckig failed ({result}) on a move of {length:.6g} rad")
        return self._traj, length

    def line_time(self, delta: np.ndarray) -> float:
        """Duration [s] of the straight move ``delta`` (0 for a zero move)."""
        traj, _ = self.line(delta)
        return 0.0 if traj is None else float(traj.duration)

    def line_trajectory(self, q0: np.ndarray, q1: np.ndarray, dt: float) -> TimedTrajectory:
        """The straight move ``q0 -> q1`` sampled every ``dt`` [s] from Ruckig's profile, end point included."""
        delta = q1 - q0
        traj, length = self.line(delta)
        if traj is None:
            return _static_trajectory(q0)
        t = sample_times(float(traj.duration), dt)
        s = np.array([[x[0] for x in traj.at_time(float(ti))] for ti in t])  # (N, 3): s, sd, sdd
        u = delta / length
        s[:, 0] = np.clip(s[:, 0], 0.0, length)
        s[-1, 0] = length
        out = TimedTrajectory(t=t, q=q0[None, :] + s[:, :1] * u[None, :], qd=s[:, 1:2] * u[None, :],
                              qdd=s[:, 2:3] * u[None, :])
        out.q[-1] = q1
        return out
