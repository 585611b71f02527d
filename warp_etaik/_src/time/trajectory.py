"""A timed joint trajectory (:class:`TimedTrajectory`): samples of position, velocity and acceleration over time, and
how pieces join.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.sampling import sample_times

__all__ = ["TimedTrajectory"]


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """A joint trajectory sampled in time.

    Attributes:
        t: (N,) sample times [s], starting at 0, increasing, last one at the end of the motion.
        q: (N, dof) positions [rad].
        qd: (N, dof) velocities [rad/s].
        qdd: (N, dof) accelerations [rad/s^2].
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"t must be a non-empty (N,) array, got shape {t.shape}")
        for name in ("q", "qd", "qdd"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 2 or arr.shape[0] != t.size:
                raise ValueError(f"{name} must have shape ({t.size}, dof), got {arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "t", t)

    @property
    def duration(self) -> float:
        """Duration of the motion [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.q.shape[1])

    def to_joint_trajectory(self, system, *, rate_hz: float = 250.0, tolerance: float = 0.01) -> dict[str, dict]:
        """This trajectory as a controller takes it: per arm, a ``trajectory_msgs/JointTrajectory``-shaped dict.

        Args:
            system: the system it moves (a :class:`~warp_etaik.DualArmSystem`: arms ``"reference"`` and
                ``"tool"``; any other system-like object: one arm ``"arm"``).
            rate_hz: control rate [Hz]; points at ``0, 1/rate_hz, ...`` [s] and exactly at the end.
            tolerance: relative tolerance of the velocity and acceleration limit checks.

        Returns:
            ``{arm: {"joint_names": [...], "points": [{"positions", "velocities", "accelerations",
            "time_from_start"}, ...]}}`` ([rad], [rad/s], [rad/s^2], [s]); see :mod:`warp_etaik.time`.

        Raises:
            ValueError: for a bad ``rate_hz`` or ``tolerance``, or a sample beyond the system's position,
                velocity or acceleration limits (the message names the joint and the time).
        """
        from .export import joint_trajectories

        return joint_trajectories(self, system, rate_hz=rate_hz, tolerance=tolerance)


def _sample_segments(segments, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample a piecewise-constant-jerk profile ``s(t)`` every ``dt`` plus the end point."""
    total = float(sum(seg[0] for seg in segments))
    t = sample_times(total, dt)
    s = np.zeros_like(t)
    sd = np.zeros_like(t)
    sdd = np.zeros_like(t)
    t_start, s0, v0 = 0.0, 0.0, 0.0
    for idx, (dur, a0, jk) in enumerate(segments):
        last = idx == len(segments) - 1
        mask = (t >= t_start) & ((t <= t_start + dur) if last else (t < t_start + dur))
        tau = t[mask] - t_start
        s[mask] = s0 + v0 * tau + 0.5 * a0 * tau**2 + jk * tau**3 / 6.0
        sd[mask] = v0 + a0 * tau + 0.5 * jk * tau**2
        sdd[mask] = a0 + jk * tau
        s0 += v0 * dur + 0.5 * a0 * dur**2 + jk * dur**3 / 6.0
        v0 += a0 * dur + 0.5 * jk * dur**2
        t_start += dur
    return t, s, sd, sdd


def _analytic_trajectory(q0: np.ndarray, q1: np.ndarray, segments, dt: float) -> TimedTrajectory:
    delta = q1 - q0
    t, s, sd, sdd = _sample_segments(segments, dt)
    if not segments:
        s = np.zeros(1)
    else:
        s = np.clip(s, 0.0, 1.0)
        s[-1] = 1.0
    return TimedTrajectory(
        t=t,
        q=q0[None, :] + s[:, None] * delta[None, :],
        qd=sd[:, None] * delta[None, :],
        qdd=sdd[:, None] * delta[None, :],
    )


def _static_trajectory(q: np.ndarray) -> TimedTrajectory:
    z = np.zeros((1, q.size))
    return TimedTrajectory(t=np.zeros(1), q=q[None, :].copy(), qd=z, qdd=z.copy())


def _concatenate(parts: list[TimedTrajectory]) -> TimedTrajectory:
    ts, qs, qds, qdds = [], [], [], []
    offset = 0.0
    for idx, part in enumerate(parts):
        sl = slice(0, None) if idx == 0 else slice(1, None)  # drop the duplicated junction sample
        ts.append(part.t[sl] + offset)
        qs.append(part.q[sl])
        qds.append(part.qd[sl])
        qdds.append(part.qdd[sl])
        offset += part.duration
    return TimedTrajectory(t=np.concatenate(ts), q=np.concatenate(qs), qd=np.concatenate(qds), qdd=np.concatenate(qdds))


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    return dt
