"""Independent float64 numpy reference of the kinematic cost terms (for finite differences)."""

import numpy as np

from warp_etaik._src.model.transforms import rotation_log


def body_transforms(system, q):
    """(B, dof) -> (B, L, 4, 4) world transforms of every body of both arms."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    na = system.reference.dof
    return np.concatenate([system.reference.body_transforms(q[:, :na]), system.tool.body_transforms(q[:, na:])],
                          axis=1)


def tcp_transforms(system, q):
    x = body_transforms(system, q)
    return x[:, system.reference.tcp_body], x[:, len(system.reference.body_names) + system.tool.tcp_body]


def relative_transform(system, q):
    a, b = tcp_transforms(system, q)
    return np.linalg.inv(a) @ b


def residual(system, q, target_t):
    """Relative residual [e_p, phi] with e_p = p_rel - p_t, phi = log(R_t^T R_rel)."""
    rel = relative_transform(system, q)
    e_p = rel[:, :3, 3] - target_t[:, :3, 3]
    phi = rotation_log(np.swapaxes(target_t[:, :3, :3], 1, 2) @ rel[:, :3, :3])
    return np.concatenate([e_p, phi], axis=1)


def world_residual(t, target_t):
    """One arm's absolute residual [p - p_t, log(R_t^T R)] of (B, 4, 4) TCP transforms against (B, 4, 4) targets."""
    e_p = t[:, :3, 3] - target_t[:, :3, 3]
    phi = rotation_log(np.swapaxes(target_t[:, :3, :3], 1, 2) @ t[:, :3, :3])
    return np.concatenate([e_p, phi], axis=1)


def pseudo_huber(u, w, delta):
    return w * delta * (np.sqrt(1.0 + u / delta**2) - 1.0)


def sphere_centres(system, q):
    x = body_transforms(system, q)
    c = system._sphere_center
    xb = x[:, system._sphere_body]
    return np.einsum("bsij,sj->bsi", xb[..., :3, :3], c) + xb[..., :3, 3]


def pair_distances(system, q):
    """(B, N) signed distances of every checked self pair and world pair."""
    c = sphere_centres(system, q)
    r = system._sphere_radius
    i, j = system._pairs[:, 0], system._pairs[:, 1]
    d_self = np.linalg.norm(c[:, i] - c[:, j], axis=2) - r[i] - r[j]
    outs = [d_self]
    for s, o in system._world_pairs:
        outs.append((system.obstacles[o].signed_distance(c[:, s]) - r[s])[:, None])
    return np.concatenate(outs, axis=1)


def hinge(x, beta):
    return np.where(x <= 0, 0.0, np.where(x < beta, 0.5 * x * x / beta, x - 0.5 * beta))


def collision_cost(system, q, margin, beta):
    return hinge(margin - pair_distances(system, q), beta).sum(axis=1)


def limits_cost(system, q, w, activation):
    lo, hi = system.lower, system.upper
    act = activation * (hi - lo)
    a = np.maximum(q - (hi - act), 0.0)
    b = np.maximum((lo + act) - q, 0.0)
    return w * (a**2 + b**2).sum(axis=1)


def central_difference(f, q, h=1e-6):
    """(B, dof) -> (B, dof) gradient of a row-wise scalar function f((B, dof)) -> (B,)."""
    q = np.asarray(q, dtype=np.float64)
    g = np.zeros_like(q)
    for j in range(q.shape[1]):
        e = np.zeros_like(q)
        e[:, j] = h
        g[:, j] = (f(q + e) - f(q - e)) / (2 * h)
    return g
