"""Start-goal pairs of a data set: uniform over the joint limits and collision-free, from a seed stream per shard (so
that a shard does not depend on the others), a fraction with the goal near the start.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sample_pairs"]


def _stream_seed(seed: int, stream: int) -> int:
    """A 64-bit seed for sample stream ``stream`` of ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(stream)]).generate_state(1, dtype=np.uint64)[0])


def sample_pairs(system, n: int, *, seed: int, shard: int, shard_size: int,
                 local_fraction: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Collision-free start-goal pairs of shard ``shard`` (deterministic in ``seed, shard, shard_size``).

    The shard's ``2 * shard_size`` configurations are drawn whatever ``n`` is, and the first
    ``n`` pairs are kept, so a shorter last shard is a prefix of the full one.

    Args:
        system: A :class:`~warp_etaik.DualArmSystem`.
        n: Pairs to return, ``0 <= n <= shard_size``.
        seed: Data-set seed.
        shard: Shard index (>= 0).
        shard_size: Pairs of a full shard.
        local_fraction: Fraction of the pairs whose goal lies near the start (see :func:`_localise_goals`).

    Returns:
        ``(q0, q1)``, each (n, dof) float64 [rad], exactly representable in float32.
    """
    if not 0 <= n <= shard_size:
        raise ValueError(f"n must be in [0, shard_size={shard_size}], got {n}")
    q = system.sample_configurations(2 * shard_size, seed=_stream_seed(seed, shard), collision_free=True)
    q0, q1 = q[:shard_size], q[shard_size:].copy()
    if local_fraction > 0:
        _localise_goals(system, q0, q1, local_fraction, np.random.default_rng(np.random.SeedSequence([seed, shard, 2])))
    q0 = q0.astype(np.float32).astype(np.float64)  # stored as float32: label exactly what is stored
    q1 = q1.astype(np.float32).astype(np.float64)
    return q0[:n], q1[:n]


#: Range of the per-pair perturbation scale of local goals [rad] (log-uniform).
LOCAL_SCALE = (0.02, 1.0)


def _localise_goals(system, q0, q1, fraction: float, rng) -> None:
    """Replace the goals of a ``fraction`` of the rows by collision-free goals near their start (in place).

    An IK solver spends its time near the start configuration, where uniform random pairs (mean move
    several radians) give a learned model almost no data; a local goal is ``q0 + sigma * N(0, 1)`` per
    joint with ``sigma`` log-uniform in :data:`LOCAL_SCALE`, clipped to the limits, redrawn with half
    the scale (up to 8 times) while in collision. Row ``i`` is local when ``frac(i * golden) < fraction``,
    so the choice is the same for every prefix of the shard.
    """
    m = len(q0)
    local = np.nonzero(np.mod(np.arange(m) * 0.6180339887498949, 1.0) < fraction)[0]
    lo, hi = np.log(LOCAL_SCALE[0]), np.log(LOCAL_SCALE[1])
    sigma = np.exp(rng.uniform(lo, hi, size=m))[local]
    noise = rng.normal(size=(m, q0.shape[1]))[local]
    todo = np.arange(len(local))
    for _ in range(8):
        cand = np.clip(q0[local[todo]] + sigma[todo, None] * noise[todo], system.lower, system.upper)
        ok = system.min_distance(cand) >= 0.0
        q1[local[todo[ok]]] = cand[ok]
        todo = todo[~ok]
        if len(todo) == 0:
            break
        sigma[todo] *= 0.5
