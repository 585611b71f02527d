"""What a solve returns (:class:`SolveResult`) and the float64 check of the poses it reached."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.system import DualArmSystem
from ..model.transforms import quat_to_matrix, rotation_angle

__all__ = ["SolveResult"]


@dataclass
class SolveResult:
    """Result of :meth:`Solver.solve` for P problems.

    Attributes:
        q: (P, dof) selected configuration per problem [rad].
        success: (P,) within tolerances (certified in float64), within limits and collision-free.
        position_error: (P,) [m]; rotation_error: (P,) [rad] (both from float64 FK of ``q``); min_distance: (P,)
            [m].
        cost: (P,) total cost of the selected seed.
        terms: per-term values of the selected seed, each (P,): ``position``,
            ``orientation``, ``limits``, ``collision`` (weighted) and ``time`` (the raw
            time-term value in its own unit, e.g. seconds).
        seed_index: (P,) which seed won.
        solutions: (P, k, dof) the best ``k`` distinct solutions (``top_k``, default 1), best first;
            ``solutions_success`` (P, k) and ``solutions_metric`` (P, k) beside them
            (rows past the distinct solutions found repeat the best one, with success False).
        compute_time: wall-clock seconds of the solve (synchronised).
        info: how the solve ran: ``num_seeds``, ``problems``, ``objective``, ``select`` (the one used),
            ``absolute``, ``device``, ``graph`` (``"warp"``, ``"torch"`` or ``"eager"``),
            ``time_line_search`` (the mode ``"auto"`` chose), ``overlap_time_term``,
            ``lbfgs_iterations`` (those that ran), ``refine_iterations``, ``refine_seeds`` and ``refine_warmup`` (the
            refinement's iterations, rows a problem and iterations on every row before the pick; 0 without it),
            ``prune_seeds``, ``prune_iters`` and ``prune_spread`` (the seeds a problem kept after the pruning's
            iterations, and the fraction of them kept whatever their cost; ``num_seeds``, 0 and 0 without it),
            ``fused`` (the one-launch path ran) and, fused, ``schedule`` (how the seeds were split over blocks: the
            fields of :class:`warp_etaik._src.ik.fused.Schedule`).
    """

    q: np.ndarray
    success: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    min_distance: np.ndarray
    cost: np.ndarray
    terms: dict
    seed_index: np.ndarray
    solutions: np.ndarray | None = None  # (always set by Solver.solve)
    solutions_success: np.ndarray | None = None
    solutions_metric: np.ndarray | None = None
    compute_time: float = 0.0
    info: dict = field(default_factory=dict)


#: Most rows (problems x seeds) of one solve: row indices travel as float32 in the gathered result.
MAX_ROWS = (1 << 24) - 1


def _pose_errors64(system: DualArmSystem, q: np.ndarray, target: np.ndarray, absolute: bool):
    """Position [m] and rotation [rad] errors of configurations ``q`` (B, dof) against ``target`` (B, 7) relative
    or (B, 2, 7) absolute poses, from float64 FK (``RobotModel.tcp_transform``): what success is certified on,
    so a tolerance below float32 resolution is met in float64, not only in the kernels' float32."""
    na = system.reference.dof
    xr = system.reference.tcp_transform(q[:, :na])
    xt = system.tool.tcp_transform(q[:, na:])
    t = np.asarray(target, dtype=np.float64)
    goal_p, goal_r = t[..., :3], quat_to_matrix(t[..., 3:])  # (normalised)

    def err(r, p, gr, gp):
        return np.linalg.norm(p - gp, axis=-1), rotation_angle(np.swapaxes(gr, -1, -2) @ r)

    if not absolute:  # the tool TCP in the reference TCP frame (rigid inverse: R^T, -R^T p)
        rt = np.swapaxes(xr[:, :3, :3], 1, 2)
        p = (rt @ (xt[:, :3, 3] - xr[:, :3, 3])[:, :, None])[:, :, 0]
        return err(rt @ xt[:, :3, :3], p, goal_r, goal_p)
    pa, ra = err(xr[:, :3, :3], xr[:, :3, 3], goal_r[:, 0], goal_p[:, 0])
    pb, rb = err(xt[:, :3, :3], xt[:, :3, 3], goal_r[:, 1], goal_p[:, 1])
    return np.maximum(pa, pb), np.maximum(ra, rb)
