"""Object-centric perception poses: views on a sphere around the held object, and view files.

A view is the relative pose of the tool TCP (the sensor) in the reference TCP frame
(the held object's centre): the sensor stands ``standoff`` metres from the centre and
its +z axis looks at the centre.

View files (``--views-file``):

- JSON: ``{"views": [[x, y, z, qx, qy, qz, qw], ...]}`` or a bare list of such rows;
- CSV: one view per line, ``x,y,z,qx,qy,qz,qw`` (a header line of names is allowed).
"""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np

from ..utils import check_real, look_at_pose, validate_poses

__all__ = ["sphere_views", "load_views", "order_views_next_best"]


def _fibonacci_directions(n: int, cap_angle: float) -> np.ndarray:
    """(n, 3) near-uniform unit vectors within ``cap_angle`` [rad] of +z."""
    i = np.arange(n) + 0.5
    cos_min = math.cos(cap_angle)
    z = 1.0 - (1.0 - cos_min) * i / n  # cos of the angle from the cap axis
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return local


def order_views_next_best(dirs: np.ndarray) -> np.ndarray:
    """Order view directions like a coverage-driven next-best-view planner: each next view is the one
    farthest (in angle) from all views taken so far, starting from the cap centre."""
    n = len(dirs)
    order = [int(np.argmax(dirs[:, 2]))]
    best = dirs @ dirs[order[0]]
    for _ in range(n - 1):
        best_masked = best.copy()
        best_masked[order] = np.inf
        k = int(np.argmin(best_masked))
        order.append(k)
        best = np.maximum(best, dirs @ dirs[k])
    return np.array(order)


def sphere_views(n: int = 12, *, standoff: float = 0.45, cap_angle: float = math.radians(75.0),
                 axis=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """``n`` views on a spherical cap around the object, in next-best-view order.

    Args:
        n: Number of views.
        standoff: Sensor distance from the object centre [m].
        cap_angle: Half-angle of the cap [rad] (pi for the full sphere).
        axis: Cap axis in the reference TCP (object) frame.
        roll: Rotation of every sensor about its viewing axis [rad].

    Returns:
        (n, 7) relative poses [x, y, z, qx, qy, qz, qw] of the tool TCP in the reference TCP frame.
    """
    if n < 1:
        raise ValueError(f"need at least one view, got {n}")
    check_real("standoff", standoff, positive=True, what="a finite distance > 0 [m]")
    check_real("cap_angle", cap_angle, positive=True, upper=math.pi,
               what="in (0, pi] [rad] (cap half-angle in (0, 180] deg)")
    local = _fibonacci_directions(n, cap_angle)
    a = np.asarray(axis, dtype=np.float64)
    a /= np.linalg.norm(a)
    # rotate the cap's +z onto `axis`
    tmp = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(tmp, a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    dirs = local @ np.stack([x, y, a])
    dirs = dirs[order_views_next_best(dirs)]
    views = np.array([look_at_pose(standoff * d, np.zeros(3), up=_up(d)) for d in dirs])
    if roll:
        from ..utils import matrix_to_pose, pose_to_matrix

        rz = np.eye(4)
        rz[:2, :2] = [[math.cos(roll), -math.sin(roll)], [math.sin(roll), math.cos(roll)]]
        views = matrix_to_pose(pose_to_matrix(views) @ rz)
    return views


def _up(d):
    return (0.0, 0.0, 1.0) if abs(d[2]) < 0.95 else (1.0, 0.0, 0.0)


def load_views(path: str) -> np.ndarray:
    """Read a JSON or CSV view file (see the module docstring) -> (n, 7), validated.

    Raises:
        ValueError: unreadable file, a malformed row (naming its index), NaN or non-unit quaternions.
    """
    if not os.path.isfile(path):
        raise ValueError(f"views file not found: {path}")
    rows = []
    try:
        if path.lower().endswith(".json"):
            with open(path) as f:
                data = json.load(f)
            rows = data["views"] if isinstance(data, dict) else data
        else:
            with open(path, newline="") as f:
                for rec in csv.reader(f):
                    if not rec or rec[0].strip().startswith("#"):
                        continue
                    try:
                        rows.append([float(v) for v in rec])
                    except ValueError:
                        if rows:  # only the first line may be a header
                            raise
    except (ValueError, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read views: {e}") from None
    for i, r in enumerate(rows):
        if (not isinstance(r, (list, tuple)) or len(r) != 7
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)):
            raise ValueError(f"{path}: view {i} must be 7 numbers [x, y, z, qx, qy, qz, qw], got {r!r}")
    if not rows:
        raise ValueError(f"{path}: no views")
    return validate_poses(np.asarray(rows, dtype=np.float64), name=f"{path}: views")
