"""World obstacles (boxes, spheres, capsules) with signed distances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.checks import check_real
from .transforms import pose_to_matrix, validate_poses

__all__ = ["Obstacle", "ObstacleBox", "ObstacleCapsule", "ObstacleSphere", "obstacle_from_dict"]

_IDENTITY = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Obstacle:
    """Base class: a named rigid primitive at ``pose`` ([x, y, z, qx, qy, qz, qw], world frame)."""

    name: str
    pose: tuple = _IDENTITY

    kind_id = -1

    def __post_init__(self):
        object.__setattr__(self, "pose", tuple(validate_poses(self.pose, name=f"obstacle {self.name!r} pose")[0]))

    def _local(self, points) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = np.linalg.inv(pose_to_matrix(np.asarray(self.pose)))
        return p @ t[:3, :3].T + t[:3, 3]

    def signed_distance(self, points) -> np.ndarray:
        """(N, 3) world points -> (N,) signed distance [m], negative inside."""
        raise NotImplementedError

    def kernel_size(self) -> tuple[float, float, float]:
        """The ``obs_size`` vector of the collision kernel."""
        raise NotImplementedError


@dataclass(frozen=True)
class ObstacleSphere(Obstacle):
    radius: float = 0.1
    kind_id = 0

    def signed_distance(self, points):
        return np.linalg.norm(self._local(points), axis=1) - self.radius

    def kernel_size(self):
        return (self.radius, 0.0, 0.0)


@dataclass(frozen=True)
class ObstacleBox(Obstacle):
    """A box of full extents ``size`` (x, y, z) [m] centred at its pose."""

    size: tuple = (1.0, 1.0, 1.0)
    kind_id = 1

    def signed_distance(self, points):
        q = np.abs(self._local(points)) - 0.5 * np.asarray(self.size)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def kernel_size(self):
        return tuple(0.5 * float(s) for s in self.size)


@dataclass(frozen=True)
class ObstacleCapsule(Obstacle):
    """A capsule along its local z: cylindrical part of ``length`` [m], ``radius`` [m]."""

    radius: float = 0.05
    length: float = 0.2
    kind_id = 2

    def signed_distance(self, points):
        p = self._local(points)
        z = np.clip(p[:, 2], -0.5 * self.length, 0.5 * self.length)
        return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], axis=1), axis=1) - self.radius

    def kernel_size(self):
        return (self.radius, 0.5 * self.length, 0.0)


def obstacle_from_dict(d: dict, pose) -> Obstacle:
    """Build an obstacle from a system-file table (``type`` = box | sphere | capsule)."""
    kind = d.get("type")
    name = d.get("name", kind)
    try:
        if kind == "box":
            return ObstacleBox(name=name, pose=pose, size=_box_size(d["size"], f"obstacle {name!r}"))
        if kind == "sphere":
            return ObstacleSphere(name=name, pose=pose, radius=_positive(d["radius"], f"obstacle {name!r}: radius"))
        if kind == "capsule":
            return ObstacleCapsule(name=name, pose=pose, radius=_positive(d["radius"], f"obstacle {name!r}: radius"),
                                   length=_positive(d["length"], f"obstacle {name!r}: length"))
    except KeyError as e:
        raise ValueError(f"obstacle {name!r}: missing field {e}") from None
    raise ValueError(f"obstacle {name!r}: unknown type {kind!r} (box, sphere or capsule)")


def _box_size(size, where: str) -> tuple[float, float, float]:
    """A system file's box ``size`` [m]: 3 finite numbers > 0, or a ValueError naming ``where``."""
    if isinstance(size, str) or not hasattr(size, "__len__") or len(size) != 3:
        raise ValueError(f"{where}: box size must be 3 finite numbers > 0 [m], got {size!r}")
    return tuple(_positive(v, f"{where}: box size") for v in size)


def _positive(v, what):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a finite number > 0, got {v!r}") from None
    check_real(what, v, positive=True)
    return v
