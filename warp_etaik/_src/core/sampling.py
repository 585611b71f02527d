"""Sampling rules shared by the timing layer and the exporters above it (no dependency on either)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["POSITION_LIMIT_TOLERANCE", "sample_times"]

#: how far [rad or m] a start or goal may lie outside a system's position limits (float32 solver output)
POSITION_LIMIT_TOLERANCE = 1e-6


def sample_times(total: float, dt: float) -> np.ndarray:
    """Sample times ``0, dt, 2 dt, ...`` [s] of a motion of ``total`` seconds, the last exactly at ``total``
    (a single 0 for a motion of no duration)."""
    if total <= 0.0:
        return np.zeros(1)
    n = int(math.floor(total / dt))
    t = np.arange(n + 1, dtype=np.float64) * dt
    t = t[t < total - 1e-12 * max(total, 1.0)]
    return np.append(t, total)
