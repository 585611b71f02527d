"""Joint-space polylines: their smallest clearance along dense samples, shortcutting, and the estimated time of a
waypoint path.
"""

from __future__ import annotations

import numpy as np

from ..model.system import DualArmSystem, as_numpy

__all__ = ["estimated_time", "polyline_min_distance"]


def _as_pairs(system: DualArmSystem, q0, q1) -> tuple[np.ndarray, np.ndarray]:
    """(E, dof) float64 start and goal arrays (a single row broadcasts); raises on bad shapes only."""
    a, b = as_numpy(q0, name="q0"), as_numpy(q1, name="q1")
    for name, x in (("q0", a), ("q1", b)):
        if x.ndim not in (1, 2) or x.shape[-1] != system.dof:
            raise ValueError(f"{name} must have shape ({system.dof},) or (E, {system.dof}) for system "
                             f"{system.name!r}, got {x.shape}")
    a, b = a.reshape(-1, system.dof), b.reshape(-1, system.dof)
    if a.shape[0] != b.shape[0]:
        if a.shape[0] == 1:
            a = np.repeat(a, b.shape[0], axis=0)
        elif b.shape[0] == 1:
            b = np.repeat(b, a.shape[0], axis=0)
        else:
            raise ValueError(f"q0 and q1 have different batch sizes: {a.shape[0]} and {b.shape[0]}")
    return np.ascontiguousarray(a), np.ascontiguousarray(b)


def _end_reason(system: DualArmSystem, q: np.ndarray, which: str) -> str:
    """Why one end configuration is unusable before any distance check ('' if it is fine)."""
    if not np.all(np.isfinite(q)):
        return f"{which} contains NaN or inf"
    bad = np.nonzero((q < system.lower - 1e-6) | (q > system.upper + 1e-6))[0]
    if len(bad):
        return f"{which} outside the joint limits at {[system.joint_names[j] for j in bad]}"
    return ""


def _validate(system: DualArmSystem, q0: np.ndarray, q1: np.ndarray, margin: float, device) -> list[str]:
    """(E,) failure reasons of the inputs ('' for a usable pair)."""
    reasons = []
    for a, b in zip(q0, q1, strict=True):
        reasons.append(_end_reason(system, a, "start") or _end_reason(system, b, "goal"))
    ok = np.array([r == "" for r in reasons])
    if not np.any(ok):
        return reasons
    d = system.min_distance(np.concatenate([q0[ok], q1[ok]]), device=device).reshape(2, -1)
    for e, d0, d1 in zip(np.nonzero(ok)[0], d[0], d[1], strict=True):
        for which, dist in (("start", d0), ("goal", d1)):
            if dist < 0.0 and not reasons[e]:
                reasons[e] = f"{which} in collision (min distance {dist:.3f} m)"
            elif dist < margin and not reasons[e]:
                reasons[e] = f"{which} closer than safety_margin (min distance {dist:.4f} m < {margin:.4f} m)"
    return reasons


def polyline_min_distance(system: DualArmSystem, polylines, *, step: float = 0.01, device=None,
                          chunk: int = 1 << 18) -> np.ndarray:
    """Smallest signed distance along piecewise-linear joint paths, checked densely.

    Each segment is sampled at ``max(1, ceil(max_j |dq_j| / step)) + 1`` equally spaced
    points, ends included (the sampling of :func:`warp_etaik.plan.straight_line_clear`).

    Args:
        system: The dual-arm system.
        polylines: A sequence of (n_i, dof) joint paths [rad], n_i >= 1.
        step: Largest joint motion between two checked configurations [rad].
        device: Warp device of the distance kernel.
        chunk: Configurations per kernel call (bounds the scratch memory).

    Returns:
        (len(polylines),) float64 smallest signed distances [m] (negative: collision).
    """
    polys = [np.asarray(p, dtype=np.float64).reshape(-1, system.dof) for p in polylines]
    if not polys:
        return np.zeros(0)
    a, b, owner = [], [], []
    for i, p in enumerate(polys):
        q = p if len(p) > 1 else np.repeat(p, 2, axis=0)
        a.append(q[:-1])
        b.append(q[1:])
        owner.append(np.full(len(q) - 1, i))
    a, b, owner = np.concatenate(a), np.concatenate(b), np.concatenate(owner)
    n = np.maximum(1, np.ceil(np.abs(b - a).max(axis=1) / step).astype(np.int64))
    seg = np.repeat(np.arange(len(n)), n + 1)
    first = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
    frac = (np.arange(len(seg)) - first[seg]) / n[seg]
    pts = a[seg] + frac[:, None] * (b - a)[seg]
    d = np.concatenate([system.min_distance(pts[i:i + chunk], device=device) for i in range(0, len(pts), chunk)])
    out = np.full(len(polys), np.inf)
    np.minimum.at(out, owner[seg], d)
    return out


def _shortcut(system: DualArmSystem, paths: list[np.ndarray], margin: float, step: float, passes: int,
              device) -> list[np.ndarray]:
    """Remove waypoints while the segment that replaces them stays free (all paths batched per pass).

    One pass checks every "skip one" segment ``n_{k-1} -> n_{k+1}`` and removes a set of
    non-adjacent free ones, so every segment of the result has been checked.
    """
    paths = [p.copy() for p in paths]
    for _ in range(passes):
        cand = [(i, k) for i, p in enumerate(paths) for k in range(1, len(p) - 1)]
        if not cand:
            break
        md = polyline_min_distance(system, [paths[i][[k - 1, k + 1]] for i, k in cand], step=step, device=device)
        drop: dict[int, list[int]] = {}
        for (i, k), d in zip(cand, md, strict=True):
            if d >= margin and (not drop.get(i) or drop[i][-1] != k - 1):
                drop.setdefault(i, []).append(k)
        if not drop:
            break
        for i, ks in drop.items():
            paths[i] = np.delete(paths[i], ks, axis=0)
    return paths


def estimated_time(nodes: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """Closed-form time [s] of a straight move whose joint displacements are the paths' total variations.

    Ranks candidate paths: every joint must travel at least its total variation within its
    velocity and acceleration limits, so detours and back-and-forth motion cost time here as
    they do after time parameterisation.

    Args:
        nodes: (..., N, dof) joint paths [rad].
        velocity, acceleration: (dof,) limits [rad/s], [rad/s^2].

    Returns:
        (...,) times [s].
    """
    d = np.sum(np.abs(np.diff(nodes, axis=-2)), axis=-2)
    tau_v, tau_a = np.max(d / velocity, axis=-1), np.max(d / acceleration, axis=-1)
    u = np.maximum(tau_v, np.sqrt(tau_a))
    return np.where(u > 0.0, u + tau_a / np.maximum(u, 1e-300), 0.0)
