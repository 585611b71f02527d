"""The parameters of the fused IK cost kernel (``kernels/cost.py``): weights, scales, the collision margin and the
pose mode, as its ``CostParams`` Warp struct."""

from __future__ import annotations

from ...kernels.cost import CostParams

__all__ = ["make_cost_params"]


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
