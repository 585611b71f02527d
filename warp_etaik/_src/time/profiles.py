"""The analytic time-optimal profiles of a straight rest-to-rest move: the synchronised trapezoid (velocity and
acceleration limits) and the double-S (with a jerk limit), as segments of constant jerk.
"""

from __future__ import annotations

import math

import numpy as np

from .limits import Limits


def _taus(delta: np.ndarray, lim: Limits, with_jerk: bool) -> tuple[float, float, float]:
    d = np.abs(delta)
    tau_v = float(np.max(d / lim.velocity))
    tau_a = float(np.max(d / lim.acceleration))
    tau_j = float(np.max(d / lim.jerk)) if with_jerk else 0.0
    return tau_v, tau_a, tau_j


def _trapezoid_segments(tau_v: float, tau_a: float) -> list[tuple[float, float, float]]:
    """Segments ``(duration, start acceleration, jerk)`` of the unit-path trapezoid."""
    if tau_a <= 0.0:
        return []
    u = max(tau_v, math.sqrt(tau_a))
    t_acc = tau_a / u
    a = 1.0 / tau_a
    return [(t_acc, a, 0.0), (u - t_acc, 0.0, 0.0), (t_acc, -a, 0.0)]


def _double_s_segments(tau_v: float, tau_a: float, tau_j: float) -> list[tuple[float, float, float]]:
    """Segments ``(duration, start acceleration, jerk)`` of the unit-path double-S (see ``ktime.double_s_time``)."""
    if tau_a <= 0.0:
        return []
    if 2.0 * tau_j * tau_j <= tau_a**3:
        r = tau_j / tau_a
        tau_p = 0.5 * (r + math.sqrt(r * r + 4.0 * tau_a))
    else:
        tau_p = (4.0 * tau_j) ** (1.0 / 3.0)
    u = max(tau_v, tau_p)
    if u * tau_j <= tau_a * tau_a:
        tj = tau_j / tau_a
        ta = tau_a / u + tj
    else:
        tj = math.sqrt(tau_j / u)
        ta = 2.0 * tj
    jm = 1.0 / tau_j
    tc = max(ta - 2.0 * tj, 0.0)
    tv = max(u - ta, 0.0)
    jerks = [jm, 0.0, -jm, 0.0, -jm, 0.0, jm]
    durs = [tj, tc, tj, tv, tj, tc, tj]
    segs = []
    acc = 0.0
    for dur, jk in zip(durs, jerks, strict=True):
        segs.append((dur, acc, jk))
        acc += jk * dur
    return segs


def _closed_form_np(delta: np.ndarray, lim: Limits) -> float:
    tau_v, tau_a, _ = _taus(delta, lim, False)
    if tau_a <= 0.0:
        return 0.0
    u = max(tau_v, math.sqrt(tau_a))
    return u + tau_a / u
