"""MPPI stage: Gaussian particles around each seed's mean, exponentially weighted update.

Particle 0 of every seed is the mean itself. The weights are
``exp(-(c - c_min) / (temperature * (c_mean - c_min)))``, a scale-free temperature.
Each seed remembers its best particle; the stage ends on it.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # hand-written gradients; no adjoint code to compile


@wp.func
def particle_value(
    mean: wp.array2d(dtype=wp.float32),  # (R, dof)
    sigma: wp.array2d(dtype=wp.float32),  # (R, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    row: int,
    n: int,  # particle of the row (0: the mean itself)
    j: int,  # joint
    seed_index: int,  # the row's seed within its problem
    num_particles: int,
    key: int,  # the iteration's random key
):
    """Joint j of particle n of a row: the mean plus Gaussian noise of the row's spread, clamped to the limits.

    The noise is keyed by (key, seed index within the problem, particle, joint), not by the row: a problem's
    particles are the same whatever other problems share the batch."""
    v = mean[row, j]
    if n > 0:
        state = wp.rand_init(key, (seed_index * num_particles + n) * mean.shape[1] + j)
        v = v + sigma[row, j] * wp.randn(state)
    return wp.clamp(v, lower[j], upper[j])


@wp.kernel
def mppi_sample_kernel(
    mean: wp.array2d(dtype=wp.float32),  # (R, dof)
    sigma: wp.array2d(dtype=wp.float32),  # (R, dof)
    lower: wp.array(dtype=wp.float32),  # (dof,)
    upper: wp.array(dtype=wp.float32),  # (dof,)
    num_particles: int,
    seeds: int,  # rows per problem
    key: int,
    # outputs
    particles: wp.array2d(dtype=wp.float32),  # (R * N, dof), particle t = row * N + n
):
    t, j = wp.tid()
    row = t // num_particles
    n = t - row * num_particles
    particles[t, j] = particle_value(mean, sigma, lower, upper, row, n, j, row % seeds, num_particles, key)


@wp.func
def update_joint(
    particles: wp.array2d(dtype=wp.float32),  # (R * N, dof)
    cost_p: wp.array(dtype=wp.float32),  # (R * N,)
    row: int,
    j: int,
    num_particles: int,
    temperature: float,
    sigma_min: float,
    sigma_max: float,
    # outputs
    mean: wp.array2d(dtype=wp.float32),  # (R, dof)
    sigma: wp.array2d(dtype=wp.float32),  # (R, dof)
    best_q: wp.array2d(dtype=wp.float32),  # (R, dof)
    best_cost: wp.array2d(dtype=wp.float32),  # (R, dof): the row's best cost, one copy per joint's thread
):
    """Joint j of a row's update: its best particle so far, the weighted mean and spread (the cost statistics are
    computed again for every joint, so that each joint's thread needs no other)."""
    base = row * num_particles
    cmin = float(1.0e30)
    csum = float(0.0)
    imin = int(0)
    for n in range(num_particles):
        c = cost_p[base + n]
        csum += c
        if c < cmin:
            cmin = c
            imin = n
    if cmin < best_cost[row, j]:
        best_cost[row, j] = cmin
        best_q[row, j] = particles[base + imin, j]
    scale = temperature * wp.max(csum / float(num_particles) - cmin, 1.0e-12)
    wsum = float(0.0)
    mu = float(0.0)
    for n in range(num_particles):
        w = wp.exp(-(cost_p[base + n] - cmin) / scale)
        wsum += w
        mu += w * particles[base + n, j]
    mu /= wsum
    var = float(0.0)
    for n in range(num_particles):
        dv = particles[base + n, j] - mu
        var += wp.exp(-(cost_p[base + n] - cmin) / scale) * dv * dv
    s = wp.sqrt(var / wsum)
    mean[row, j] = mu
    sigma[row, j] = wp.clamp(0.5 * sigma[row, j] + 0.5 * s, sigma_min, sigma_max)


@wp.kernel
def mppi_update_kernel(
    particles: wp.array2d(dtype=wp.float32),  # (R * N, dof)
    cost_p: wp.array(dtype=wp.float32),  # (R * N,)
    num_particles: int,
    temperature: float,
    sigma_min: float,
    sigma_max: float,
    # outputs
    mean: wp.array2d(dtype=wp.float32),  # (R, dof)
    sigma: wp.array2d(dtype=wp.float32),  # (R, dof)
    best_q: wp.array2d(dtype=wp.float32),  # (R, dof)
    best_cost: wp.array2d(dtype=wp.float32),  # (R, dof): the row's best cost, one copy per joint's thread
):
    """Launch dim (R, dof): :func:`update_joint` of joint j of seed row."""
    row, j = wp.tid()
    update_joint(particles, cost_p, row, j, num_particles, temperature, sigma_min, sigma_max, mean, sigma, best_q,
                 best_cost)
