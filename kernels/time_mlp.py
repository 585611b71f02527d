"""The Warp ends of the MLP time term: input features before the torch network, value and gradient after.

The network of :class:`warp_etaik.time_model.TimeModel` sees the normalised positional encoding
``x = 2 (enc(q0, q1) - lo) / span - 1`` with ``enc = [q0, cos q0, sin q0, q1, cos q1, sin q1]`` and
predicts a normalised output ``y``. Its time is ``t = t_lo + (y + 1) t_span / 2`` (plus the smoothed
closed form when the model is a residual one, added by :func:`kernels.time.smooth_time`). Doing the
encoding and the chain rule back to ``q1`` here leaves torch only the dense layers, so one call of
the time term is a handful of kernels instead of about a hundred small ones.
"""

import warp as wp


@wp.kernel
def mlp_features_kernel(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows [rad]
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof) problem starts [rad], row r belongs to r // seeds
    seeds: int,  # rows per problem
    lo: wp.array(dtype=wp.float32),  # (6 dof,) feature minima of the training data
    inv_span: wp.array(dtype=wp.float32),  # (6 dof,) 1 / (feature max - min)
    # outputs
    x: wp.array2d(dtype=wp.float32),  # (R, 6 dof) normalised features in [-1, 1]
):
    r, k = wp.tid()
    n = q.shape[1]
    a = q_start[r // seeds, k]
    b = q[r, k]
    feats = wp.vec3(a, wp.cos(a), wp.sin(a))
    featb = wp.vec3(b, wp.cos(b), wp.sin(b))
    for j in range(3):
        c = j * n + k
        x[r, c] = 2.0 * (feats[j] - lo[c]) * inv_span[c] - 1.0
        c2 = (3 + j) * n + k
        x[r, c2] = 2.0 * (featb[j] - lo[c2]) * inv_span[c2] - 1.0


@wp.kernel
def mlp_output_kernel(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows [rad]
    y: wp.array(dtype=wp.float32),  # (R,) normalised network output
    gx: wp.array2d(dtype=wp.float32),  # (R, 6 dof) d y / d x (unused without with_grad)
    inv_span: wp.array(dtype=wp.float32),  # (6 dof,) 1 / (feature max - min)
    t_lo: float,  # time of y = -1 [s]
    t_span: float,  # time span of y in [-1, 1] [s]
    with_grad: int,  # 1: write grad too
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) network time [s]
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) d value / d q [s/rad]
):
    r, k = wp.tid()
    half = 0.5 * t_span
    if k == 0:
        value[r] = t_lo + half * (y[r] + 1.0)
    if with_grad != 0:
        n = q.shape[1]
        b = q[r, k]
        c = 3 * n + k
        # d x_c / d q = 2 inv_span_c d enc_c / d q with d enc / d q = (1, -sin q, cos q)
        g = gx[r, c] * inv_span[c] - gx[r, c + n] * inv_span[c + n] * wp.sin(b) \
            + gx[r, c + 2 * n] * inv_span[c + 2 * n] * wp.cos(b)
        grad[r, k] = 2.0 * half * g
