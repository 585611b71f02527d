"""Host-side (numpy, float64) rigid-transform helpers.

Poses are ``[x, y, z, qx, qy, qz, qw]`` (Warp/scipy order); transforms are
(4, 4) homogeneous matrices, batched as (..., 4, 4).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "matrix_to_pose",
    "pose_to_matrix",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotation_log",
    "validate_poses",
    "look_at_pose",
]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions [qx, qy, qz, qw] -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions [qx, qy, qz, qw], qw >= 0."""
    r = np.asarray(r, dtype=np.float64)
    shape = r.shape[:-2]
    r = r.reshape(-1, 3, 3)
    out = np.empty((r.shape[0], 4))
    for i, m in enumerate(r):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1.0
    return out.reshape(shape + (4,))


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(..., 7) poses -> (..., 4, 4) transforms."""
    pose = np.asarray(pose, dtype=np.float64)
    t = np.zeros(pose.shape[:-1] + (4, 4))
    t[..., :3, :3] = quat_to_matrix(pose[..., 3:])
    t[..., :3, 3] = pose[..., :3]
    t[..., 3, 3] = 1.0
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transforms -> (..., 7) poses with qw >= 0."""
    t = np.asarray(t, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], matrix_to_quat(t[..., :3, :3])], axis=-1)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (...,) rotation angles [rad] in [0, pi]: ``|rotation_log(r)|``, from
    ``atan2(|vee(R - R^T)| / 2, (trace R - 1) / 2)`` (accurate at every angle, no per-rotation branches)."""
    r = np.asarray(r, dtype=np.float64)
    v = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    c = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0)
    return np.arctan2(0.5 * np.linalg.norm(v, axis=-1), c)


def rotation_log(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) rotation vectors (axis * angle, angle in [0, pi])."""
    q = matrix_to_quat(r)
    v, w = q[..., :3], q[..., 3]
    n = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    scale = np.where(n > 1e-12, angle / np.maximum(n, 1e-300), 2.0 / np.maximum(w, 1e-300))
    return v * scale[..., None]


def validate_poses(pose, *, name: str = "pose", unit_tol: float = 1e-3) -> np.ndarray:
    """Check a (B, 7) or (7,) pose array and return it as (B, 7) float64 with normalised quaternions.

    Raises:
        ValueError: wrong shape, NaN/inf, or a quaternion whose norm differs from 1
            by more than ``unit_tol``.
    """
    p = np.asarray(pose, dtype=np.float64)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 7:
        raise ValueError(f"{name}: expected shape (B, 7) [x, y, z, qx, qy, qz, qw], got {np.shape(pose)}")
    if not np.all(np.isfinite(p)):
        bad = np.unique(np.nonzero(~np.isfinite(p))[0])
        raise ValueError(f"{name}: NaN or inf in rows {bad[:10].tolist()}")
    norms = np.linalg.norm(p[:, 3:], axis=1)
    off = np.abs(norms - 1.0) > unit_tol
    if np.any(off):
        i = int(np.nonzero(off)[0][0])
        raise ValueError(
            f"{name}: quaternion in row {i} has norm {norms[i]:.6f}, not 1 (order is [qx, qy, qz, qw]); "
            "normalise it before passing it"
        )
    p = p.copy()
    p[:, 3:] /= norms[:, None]
    return p


def look_at_pose(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose at ``position`` whose +z axis points at ``target`` ((7,) [x, y, z, qx, qy, qz, qw])."""
    p, t = np.asarray(position, float), np.asarray(target, float)
    z = t - p
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    if abs(np.dot(up, z)) > 0.99:
        up = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, z], axis=1)
    m[:3, 3] = p
    return matrix_to_pose(m)
