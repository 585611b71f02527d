"""Joint limits of a timed move: the :class:`Limits` container, tightened limits and the limits of the path
coordinate along a straight line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Limits", "line_limits", "tightened_limits"]


def _limit_vector(name: str, value, dof: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=np.float64, copy=True).reshape(-1) if value is not None else None
    if arr is None or arr.size == 0:
        raise ValueError(f"{name} limits must be a non-empty (dof,) array")
    if np.ndim(value) > 1:
        raise ValueError(f"{name} limits must be 1-D (dof,), got shape {np.shape(value)}")
    if dof is not None and arr.size != dof:
        raise ValueError(f"{name} limits must have {dof} entries (one per DoF), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} limits must be finite, got {arr}")
    if np.any(arr <= 0.0):
        raise ValueError(f"{name} limits must be positive, got {arr}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Limits:
    """Joint limits of a system for timing.

    Attributes:
        velocity: (dof,) velocity limits [rad/s], positive.
        acceleration: (dof,) acceleration limits [rad/s^2], positive.
        jerk: (dof,) jerk limits [rad/s^3], positive, or ``None``.
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray | None = None

    def __post_init__(self) -> None:
        vel = _limit_vector("velocity", self.velocity)
        acc = _limit_vector("acceleration", self.acceleration, vel.size)
        jerk = None if self.jerk is None else _limit_vector("jerk", self.jerk, vel.size)
        object.__setattr__(self, "velocity", vel)
        object.__setattr__(self, "acceleration", acc)
        object.__setattr__(self, "jerk", jerk)

    @property
    def dof(self) -> int:
        """Number of joints."""
        return int(self.velocity.size)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Limits):
            return NotImplemented
        same_jerk = (self.jerk is None and other.jerk is None) or (
            self.jerk is not None and other.jerk is not None and np.array_equal(self.jerk, other.jerk)
        )
        return (
            np.array_equal(self.velocity, other.velocity)
            and np.array_equal(self.acceleration, other.acceleration)
            and same_jerk
        )

    def __hash__(self) -> int:
        jerk = b"" if self.jerk is None else self.jerk.tobytes()
        return hash((self.velocity.tobytes(), self.acceleration.tobytes(), jerk))

    # duck-typing aliases so a Limits can stand in for a system
    @property
    def velocity_limits(self) -> np.ndarray:
        """Alias of :attr:`velocity`."""
        return self.velocity

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Alias of :attr:`acceleration`."""
        return self.acceleration

    @property
    def jerk_limits(self) -> np.ndarray | None:
        """Alias of :attr:`jerk`."""
        return self.jerk

    @classmethod
    def of(cls, system) -> Limits:
        """Limits of a system-like object (attributes ``velocity_limits``, ``acceleration_limits``, ``jerk_limits``).

        Raises:
            ValueError: if the attributes are missing or invalid, or ``system.dof`` disagrees with them.
        """
        if isinstance(system, Limits):
            return system
        try:
            vel = system.velocity_limits
            acc = system.acceleration_limits
        except AttributeError as exc:
            raise ValueError(
                "system must be a Limits or have velocity_limits and acceleration_limits attributes"
            ) from exc
        jerk = getattr(system, "jerk_limits", None)
        lim = cls(_to_numpy(vel), _to_numpy(acc), None if jerk is None else _to_numpy(jerk))
        dof = getattr(system, "dof", None)
        if dof is not None and int(dof) != lim.dof:
            raise ValueError(f"system.dof is {dof} but its limits have {lim.dof} entries")
        return lim


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "numpy") and not isinstance(x, np.ndarray):
        if hasattr(x, "detach"):  # torch
            x = x.detach().cpu()
        x = x.numpy()
    return np.asarray(x, dtype=np.float64)


def tightened_limits(velocity: np.ndarray, acceleration: np.ndarray, ratio_v: float, ratio_a: float,
                     tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Limits divided by the overshoot ratios of a timed path (and a quarter of ``tol`` more), for a re-timing."""
    shrink = 1.0 + 0.25 * tol
    return velocity / (max(ratio_v, 1.0) * shrink), acceleration / (max(ratio_a, 1.0) * shrink)


def line_limits(delta: np.ndarray, lim: Limits) -> tuple[float, float, float, float]:
    """Length and limits of the straight move ``delta`` on its path coordinate.

    The path coordinate is ``s`` in ``[0, L]`` with ``L = max_k |delta_k|`` and ``q = q0 + s * delta / L``,
    so every joint moves by the fraction ``|delta_k| / L`` <= 1 of ``s``.

    Args:
        delta: (dof,) joint displacement [rad], not all zero.
        lim: the joint limits; ``lim.jerk`` must not be ``None``.

    Returns:
        ``(L, v, a, j)``: the length [rad] and the velocity [rad/s], acceleration [rad/s^2] and jerk
        [rad/s^3] limits of ``s`` (the tightest joint's along the line).
    """
    length = float(np.max(np.abs(delta)))
    u = np.abs(delta) / length
    moving = u > 0.0
    return (length, float(np.min(lim.velocity[moving] / u[moving])),
            float(np.min(lim.acceleration[moving] / u[moving])), float(np.min(lim.jerk[moving] / u[moving])))
