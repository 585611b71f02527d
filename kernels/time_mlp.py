"""The Warp parts of the MLP time term: input features, output scaling and chain rule around the torch
network, and the dense layers themselves for ``TimeTermMLP(backend="warp")``.

The network of :class:`warp_etaik.TimeModel` sees the normalised positional encoding
``x = 2 (enc(q0, q1) - lo) / span - 1`` with ``enc = [q0, cos q0, sin q0, q1, cos q1, sin q1]`` and
predicts a normalised output ``y``. Its time is ``t = t_lo + (y + 1) t_span / 2`` (plus the smoothed
closed form when the model is a residual one, added by :func:`kernels.time.smooth_time`). Doing the
encoding and the chain rule back to ``q1`` here leaves torch only the dense layers, so one call of
the time term is a handful of kernels instead of about a hundred small ones.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.func
def feature_item(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows [rad]
    r: int,
    q_start: wp.array2d(dtype=wp.float32),  # (P, dof) problem starts [rad]
    p: int,  # the row's problem
    k: int,  # joint
    lo: wp.array(dtype=wp.float32),  # (6 dof,) feature minima of the training data
    inv_span: wp.array(dtype=wp.float32),  # (6 dof,) 1 / (feature max - min)
    # outputs
    x: wp.array2d(dtype=wp.float32),  # (R, >= 6 dof) normalised features in [-1, 1]
):
    """The six features of joint k of row r: ``q0, cos q0, sin q0`` at columns ``k, n + k, 2 n + k`` and ``q1, cos q1,
    sin q1`` at ``3 n + k ..``, normalised."""
    n = q.shape[1]
    a = q_start[p, k]
    b = q[r, k]
    feats = wp.vec3(a, wp.cos(a), wp.sin(a))
    featb = wp.vec3(b, wp.cos(b), wp.sin(b))
    for j in range(3):
        c = j * n + k
        x[r, c] = 2.0 * (feats[j] - lo[c]) * inv_span[c] - 1.0
        c2 = (3 + j) * n + k
        x[r, c2] = 2.0 * (featb[j] - lo[c2]) * inv_span[c2] - 1.0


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
    feature_item(q, r, q_start, r // seeds, k, lo, inv_span, x)


@wp.func
def output_item(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows [rad]
    r: int,
    k: int,  # joint
    y: wp.array(dtype=wp.float32),  # (R,) normalised network output
    gx: wp.array2d(dtype=wp.float32),  # (R, >= 6 dof) d y / d x (unused without with_grad)
    inv_span: wp.array(dtype=wp.float32),  # (6 dof,) 1 / (feature max - min)
    t_lo: float,  # time of y = -1 [s]
    t_span: float,  # time span of y in [-1, 1] [s]
    with_grad: int,  # 1: write grad too
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) network time [s]
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) d value / d q [s/rad]
):
    """Joint k's part of the output scaling (k = 0 writes the value) and of the chain rule back to ``q``."""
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
    output_item(q, r, k, y, gx, inv_span, t_lo, t_span, with_grad, value, grad)


# ---------------------------------------------------------------------------
# the dense layers in Warp (TimeTermMLP(backend="warp"))
# ---------------------------------------------------------------------------
#
# The network is ``h_0 = act(W_0 x + b_0)``, ``h_l = h_{l-1} + act(W_l h_{l-1} + b_l)`` for
# l = 1..L-1, ``y = w_out . h_{L-1} + b_out``. The forward pass keeps every pre-activation
# ``z_l``; the backward pass carries ``g_l = dy/dh_l`` and ``u_l = act'(z_l) * g_l`` down the
# layers. Each thread computes ROWS rows of one output so that a weight read from memory
# serves ROWS multiply-adds (threads of a warp read consecutive weights).

ROWS = wp.constant(4)
ACT_SILU = wp.constant(0)
ACT_SOFTPLUS = wp.constant(1)
ACT_TANH = wp.constant(2)
ACT_GELU = wp.constant(3)
ACT_MISH = wp.constant(4)


@wp.func
def _softplus(z: float):
    # torch.nn.Softplus (beta 1, threshold 20)
    if z > 20.0:
        return z
    return wp.log(1.0 + wp.exp(z))


@wp.func
def activation(z: float, act: int):
    """act(z) and act'(z) of the activation ``act`` (ACT_*), matching torch.nn's definitions."""
    if act == ACT_SILU:
        s = 1.0 / (1.0 + wp.exp(-z))
        return z * s, s * (1.0 + z * (1.0 - s))
    if act == ACT_SOFTPLUS:
        if z > 20.0:
            return z, 1.0
        return _softplus(z), 1.0 / (1.0 + wp.exp(-z))
    if act == ACT_TANH:
        t = wp.tanh(z)
        return t, 1.0 - t * t
    if act == ACT_GELU:  # exact (erf) form, torch's default
        c = 0.5 * (1.0 + wp.erf(z * 0.70710678118654752))
        return z * c, c + z * 0.39894228040143268 * wp.exp(-0.5 * z * z)
    t = wp.tanh(_softplus(z))  # mish
    s = 1.0 / (1.0 + wp.exp(-z))
    return z * t, t + z * (1.0 - t * t) * s


@wp.func
def rows_times_matrix(
    x: wp.array2d(dtype=wp.float32),  # (R, n) rows
    m: wp.array2d(dtype=wp.float32),  # (n, W) matrix, column t wanted
    r0: int,
    t: int,
):
    """``sum_l m[l, t] x[r, l]`` for the ROWS rows ``r0 ..`` (rows past the end repeat the last one)."""
    R = x.shape[0]
    r1 = wp.min(r0 + 1, R - 1)
    r2 = wp.min(r0 + 2, R - 1)
    r3 = wp.min(r0 + 3, R - 1)
    a0 = float(0.0)
    a1 = float(0.0)
    a2 = float(0.0)
    a3 = float(0.0)
    for k in range(x.shape[1]):
        w = m[k, t]
        a0 += w * x[r0, k]
        a1 += w * x[r1, k]
        a2 += w * x[r2, k]
        a3 += w * x[r3, k]
    return wp.vec4(a0, a1, a2, a3)


@wp.kernel
def dense_forward_kernel(
    h: wp.array2d(dtype=wp.float32),  # (R, n_in) layer input
    wt: wp.array2d(dtype=wp.float32),  # (n_in, n_out) weights, transposed
    b: wp.array(dtype=wp.float32),  # (n_out,) bias
    act: int,  # ACT_*
    residual: int,  # 1: h_out = h + act(z) (n_in == n_out), 0: h_out = act(z)
    # outputs
    z: wp.array2d(dtype=wp.float32),  # (R, n_out) pre-activation
    h_out: wp.array2d(dtype=wp.float32),  # (R, n_out)
):
    """One hidden layer; thread (row block, output j) computes rows ROWS*block .. +ROWS-1."""
    blk, j = wp.tid()
    R = h.shape[0]
    r0 = blk * ROWS
    acc = rows_times_matrix(h, wt, r0, j)
    for i in range(ROWS):
        r = r0 + i
        if r < R:
            zi = acc[i] + b[j]
            f, _d = activation(zi, act)
            z[r, j] = zi
            if residual != 0:
                h_out[r, j] = h[r, j] + f
            else:
                h_out[r, j] = f


@wp.kernel
def dense_head_kernel(
    h: wp.array2d(dtype=wp.float32),  # (R, W) last hidden layer
    w_out: wp.array(dtype=wp.float32),  # (W,) output weights
    b_out: float,
    z_last: wp.array2d(dtype=wp.float32),  # (R, W) pre-activation of the last hidden layer
    t_lo: float,  # time of y = -1 [s]
    t_span: float,  # time span of y in [-1, 1] [s]
    act: int,
    with_grad: int,
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) network time [s]
    u_last: wp.array2d(dtype=wp.float32),  # (R, W) act'(z_last) * w_out (with_grad)
):
    """Output layer and output scaling (thread (row, 0) sums), and the top of the backward pass."""
    r, j = wp.tid()
    if j == 0:
        y = b_out
        for k in range(h.shape[1]):
            y += w_out[k] * h[r, k]
        value[r] = t_lo + 0.5 * t_span * (y + 1.0)
    if with_grad != 0:
        _f, d = activation(z_last[r, j], act)
        u_last[r, j] = d * w_out[j]


@wp.kernel
def dense_backward_kernel(
    u: wp.array2d(dtype=wp.float32),  # (R, W) act'(z_l) * g_l of layer l
    g: wp.array2d(dtype=wp.float32),  # (R, W) g_l = dy/dh_l (unused when top != 0)
    w: wp.array2d(dtype=wp.float32),  # (W, W) weights of layer l (row-major, out x in)
    w_out: wp.array(dtype=wp.float32),  # (W,) output weights: g_l of the top layer
    z_below: wp.array2d(dtype=wp.float32),  # (R, W) pre-activation of layer l - 1
    act: int,
    top: int,  # 1: layer l is the last hidden layer (g_l = w_out)
    # outputs
    g_below: wp.array2d(dtype=wp.float32),  # (R, W) g_{l-1} = g_l + W_l^T u_l (residual layer)
    u_below: wp.array2d(dtype=wp.float32),  # (R, W) act'(z_{l-1}) * g_{l-1}
):
    """Backward through residual layer l; thread (row block, input k)."""
    blk, k = wp.tid()
    R = u.shape[0]
    r0 = blk * ROWS
    acc = rows_times_matrix(u, w, r0, k)
    for i in range(ROWS):
        r = r0 + i
        if r < R:
            gk = acc[i]
            if top != 0:
                gk += w_out[k]
            else:
                gk += g[r, k]
            _f, d = activation(z_below[r, k], act)
            g_below[r, k] = gk
            u_below[r, k] = d * gk


@wp.kernel
def dense_input_grad_kernel(
    q: wp.array2d(dtype=wp.float32),  # (R, dof) goal rows [rad]
    u0: wp.array2d(dtype=wp.float32),  # (R, W) act'(z_0) * g_0 of the input layer
    w0: wp.array2d(dtype=wp.float32),  # (W, 6 dof) input-layer weights
    inv_span: wp.array(dtype=wp.float32),  # (6 dof,) 1 / (feature max - min)
    t_span: float,  # time span of y in [-1, 1] [s]
    # outputs
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) d value / d q [s/rad]
):
    """d value / d q of goal joint k: the three goal features of joint k, chained through the encoding."""
    r, k = wp.tid()
    n = q.shape[1]
    c = 3 * n + k
    g1 = float(0.0)
    g2 = float(0.0)
    g3 = float(0.0)
    for j in range(u0.shape[1]):
        uj = u0[r, j]
        g1 += w0[j, c] * uj
        g2 += w0[j, c + n] * uj
        g3 += w0[j, c + 2 * n] * uj
    b = q[r, k]
    # value = t_lo + t_span (y + 1) / 2, x_c = 2 inv_span_c (enc_c - lo_c) - 1, d enc / d q = (1, -sin q, cos q)
    grad[r, k] = t_span * (g1 * inv_span[c] - g2 * inv_span[c + n] * wp.sin(b) + g3 * inv_span[c + 2 * n] * wp.cos(b))
