"""What a time model was trained for: the system's signature (DoF, limits, robots, obstacles) stored in a checkpoint,
and the differences that refuse a load for another system.
"""

from __future__ import annotations

import numpy as np

__all__ = ["system_signature"]


def system_signature(system) -> dict:
    """What a time model depends on: ``system.fingerprint()`` plus the joint limits.

    Returns:
        A JSON-able dict: ``name``, ``dof``, ``hash`` (whole system incl. collision model),
        ``reference`` / ``tool`` (robot fingerprints: kinematics, position/velocity/acceleration
        limits, base and TCP), ``velocity``, ``acceleration``, ``jerk`` ((dof,) lists).
    """
    fp = dict(system.fingerprint())
    jerk = getattr(system, "jerk_limits", None)
    fp["velocity"] = np.asarray(system.velocity_limits, dtype=float).tolist()
    fp["acceleration"] = np.asarray(system.acceleration_limits, dtype=float).tolist()
    fp["jerk"] = None if jerk is None else np.asarray(jerk, dtype=float).tolist()
    return fp


def _robot_name(fp: dict | None) -> str:
    return "?" if not fp else f"{fp.get('name')} ({fp.get('dof')} DoF, hash {fp.get('hash')})"


def _same_vector(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-9, atol=0.0))


def signature_differences(saved: dict, current: dict, *, collision_aware: bool = True) -> list[str]:
    """Human-readable differences between two :func:`system_signature` dicts (empty if they fit).

    Args:
        saved: Signature stored with a model.
        current: Signature of the system it is used with.
        collision_aware: Also compare the collision model (the whole-system hash); set for
            labels that depend on obstacles and attachments (collision-free planners).
    """
    out = []
    if saved.get("dof") != current.get("dof"):
        out.append(f"DoF ({saved.get('dof')} vs {current.get('dof')})")
    for arm in ("reference", "tool"):
        a, b = saved.get(arm) or {}, current.get(arm) or {}
        if a.get("hash") != b.get("hash"):
            out.append(f"{arm} robot ({_robot_name(a)} vs {_robot_name(b)})")
    for lim in ("velocity", "acceleration", "jerk"):
        if lim in saved and not _same_vector(saved.get(lim), current.get(lim)):
            out.append(f"{lim} limits")
    if collision_aware and saved.get("hash") != current.get("hash") and not out:
        out.append(f"collision model (system hash {saved.get('hash')} vs {current.get('hash')})")
    return out
