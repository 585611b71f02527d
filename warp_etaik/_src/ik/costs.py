"""Cost terms of the ETA-IK objective as small frozen dataclasses.

``f(q) = w_p * pose_position + w_o * pose_orientation + w_t * time_term
+ w_b * joint_limits + w_c * collision``. The kinematic terms run in one fused
Warp kernel (``kernels/cost.py``); the time term is pluggable (``warp_etaik.time``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..core.checks import check_real
from ..model.cost_params import make_cost_params

__all__ = ["CostPose", "CostJointLimits", "CostSphereCollision", "Weights", "params_from_weights"]


#: Largest weight or scale a cost accepts, and the smallest positive one: the solver works in float32 (largest
#: 3.4e38), where the L-BFGS curvature products of a cost scaled by more than about 1e15 overflow.
LARGEST, SMALLEST = 1e12, 1e-12


def _check(owner: str, **values) -> None:
    """Raise a ValueError naming ``owner.field`` unless every value is a finite number in ``[0, LARGEST]``."""
    for name, v in values.items():
        check_real(f"{owner}.{name}", v, upper=LARGEST, what=f"a finite number in [0, {LARGEST:g}]")


def _check_positive(owner: str, **values) -> None:
    _check(owner, **values)
    for name, v in values.items():
        if v < SMALLEST:
            raise ValueError(f"{owner}.{name} must be >= {SMALLEST:g}, got {v!r}")


@dataclass(frozen=True)
class CostPose:
    """Relative (or absolute) pose error, pseudo-Huber on the position [m] and rotation [rad] error norms.

    Attributes:
        weight_position: slope far from the target [cost / m].
        weight_orientation: slope far from the target [cost / rad].
        delta_position: quadratic zone half-width [m].
        delta_orientation: quadratic zone half-width [rad].

    The defaults are the paper's. Half of them (1000 / 1250) gives 1-7% faster motions on random
    problems, since the final pose polish reaches the target to microns anyway, but a slower
    bundled scan (BENCHMARKS.md, "Motion quality on random problems").
    """

    weight_position: float = 2000.0
    weight_orientation: float = 2500.0
    delta_position: float = 2e-3
    delta_orientation: float = 5e-3

    def __post_init__(self):
        _check("CostPose", weight_position=self.weight_position, weight_orientation=self.weight_orientation)
        _check_positive("CostPose", delta_position=self.delta_position, delta_orientation=self.delta_orientation)


@dataclass(frozen=True)
class CostJointLimits:
    """Quadratic penalty outside the limits shrunk by ``activation`` x range (cuRobo's bound cost).

    Attributes:
        weight: cost per squared radian beyond the shrunk limits.
        activation: fraction of each joint's range by which both limits are moved inwards, in [0, 0.5).
    """

    weight: float = 5000.0
    activation: float = 0.001

    def __post_init__(self):
        _check("CostJointLimits", weight=self.weight, activation=self.activation)
        if self.activation >= 0.5:
            raise ValueError(f"CostJointLimits.activation must be < 0.5 (a fraction of each range moved inwards "
                             f"from both limits), got {self.activation!r}")


@dataclass(frozen=True)
class CostSphereCollision:
    """Smooth hinge on ``margin - distance`` summed over self and world sphere pairs.

    Attributes:
        weight: cost per metre of penetration beyond the margin.
        margin: clearance [m] below which a pair is penalised; ``None``: the system's ``collision_margin``.
        beta: hinge smoothing width [m].
    """

    weight: float = 5000.0
    margin: float | None = None
    beta: float = 0.005

    def __post_init__(self):
        _check("CostSphereCollision", weight=self.weight)
        if self.margin is not None:
            _check("CostSphereCollision", margin=self.margin)
        _check_positive("CostSphereCollision", beta=self.beta)


@dataclass(frozen=True)
class Weights:
    """All cost weights of a solve (defaults: the paper's ablation weights, cuRobo's bound weight)."""

    pose: CostPose = CostPose()
    limits: CostJointLimits = CostJointLimits()
    collision: CostSphereCollision = CostSphereCollision()
    time: float = 500.0

    def __post_init__(self):
        for name, cls in (("pose", CostPose), ("limits", CostJointLimits), ("collision", CostSphereCollision)):
            v = getattr(self, name)
            if not isinstance(v, cls):
                raise TypeError(f"Weights.{name} must be a {cls.__name__}, got {type(v).__name__}")
        _check("Weights", time=self.time)

    def with_(self, **kw) -> Weights:
        return replace(self, **kw)


def params_from_weights(weights: Weights, *, mode: int = 0, limit_activation: float | None = None,
                        margin: float = 0.01):
    """``CostParams`` for a :class:`Weights` (``margin`` is used where ``weights.collision.margin`` is None)."""
    w = weights
    return make_cost_params(
        w_position=w.pose.weight_position,
        w_orientation=w.pose.weight_orientation,
        delta_position=w.pose.delta_position,
        delta_orientation=w.pose.delta_orientation,
        w_limits=w.limits.weight,
        limit_activation=w.limits.activation if limit_activation is None else limit_activation,
        w_collision=w.collision.weight,
        margin=margin if w.collision.margin is None else w.collision.margin,
        beta=w.collision.beta,
        mode=mode,
    )
