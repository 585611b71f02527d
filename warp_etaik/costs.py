"""Cost terms of the ETA-IK objective as small frozen dataclasses.

``f(q) = w_p * pose_position + w_o * pose_orientation + w_t * time_term
+ w_b * joint_limits + w_c * collision``. The kinematic terms run in one fused
Warp kernel (``kernels/cost.py``); the time term is pluggable (``warp_etaik.time_terms``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["CostPose", "CostJointLimits", "CostSphereCollision", "Weights", "make_cost_params"]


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
    bundled scan (BENCHMARKS.md, "Iterations against quality").
    """

    weight_position: float = 2000.0
    weight_orientation: float = 2500.0
    delta_position: float = 2e-3
    delta_orientation: float = 5e-3


@dataclass(frozen=True)
class CostJointLimits:
    """Quadratic penalty outside the limits shrunk by ``activation`` x range (cuRobo's bound cost)."""

    weight: float = 5000.0
    activation: float = 0.001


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


@dataclass(frozen=True)
class Weights:
    """All cost weights of a solve (defaults: the paper's ablation weights, cuRobo's bound weight)."""

    pose: CostPose = CostPose()
    limits: CostJointLimits = CostJointLimits()
    collision: CostSphereCollision = CostSphereCollision()
    time: float = 500.0

    def with_(self, **kw) -> Weights:
        return replace(self, **kw)


def make_cost_params(
    *,
    w_position: float = 2000.0,
    w_orientation: float = 2500.0,
    delta_position: float = 2e-3,
    delta_orientation: float = 5e-3,
    w_limits: float = 5000.0,
    limit_activation: float = 0.001,
    w_collision: float = 5000.0,
    margin: float = 0.01,
    beta: float = 0.005,
    mode: int = 0,
):
    """Build the ``CostParams`` Warp struct of ``kernels/cost.py``."""
    from .kernels.cost import CostParams

    p = CostParams()
    p.w_position = float(w_position)
    p.w_orientation = float(w_orientation)
    p.delta_position = float(delta_position)
    p.delta_orientation = float(delta_orientation)
    p.w_limits = float(w_limits)
    p.limit_activation = float(limit_activation)
    p.w_collision = float(w_collision)
    p.margin = float(margin)
    p.beta = float(beta)
    p.mode = int(mode)
    return p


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
