"""Pluggable execution-time terms of the IK objective.

A time term maps candidate goals ``q (R, dof)`` and the problems' starts
``q_start (P, dof)`` (row r belongs to problem ``r // rows_per_problem``) to a value
``(R,)`` and, when asked, its gradient ``(R, dof)`` with respect to ``q``, writing
into device arrays with no host round trip. Three are built in:

- ``TimeTermDistance``: the paper's velocity-normalised joint distance
  ``sum_k (q_k - q0_k)^2 / v_k^2`` [s^2];
- ``TimeTermClosedForm``: the synchronised-trapezoid execution time [s] with a
  smooth maximum, so that its gradient is useful;
- ``TimeTermMLP``: a learned :class:`~warp_etaik.TimeModel` run in torch on the
  same device memory (zero-copy).
"""

from __future__ import annotations

import numbers

import warp as wp

__all__ = ["TimeTerm", "TimeTermDistance", "TimeTermClosedForm"]


class TimeTerm:
    """Interface of a time term (subclass it to plug in your own)."""

    name = "base"
    #: unit of the value, for reports
    unit = ""
    #: costly to evaluate (e.g. a neural network): ``Solver(time_line_search="auto")`` then calls it as
    #: rarely as the solve size allows (``"exact"`` for small CUDA solves, ``"linear"``, its first-order
    #: model, from 200 seeds a problem, else ``"values"``; see :class:`~warp_etaik.Solver`)
    expensive = False

    def prepare(self, system, device) -> None:
        """Called once per solver: upload what the term needs."""

    def __call__(self, q: wp.array, q_start: wp.array, rows_per_problem: int, with_grad: bool,
                 value: wp.array, grad: wp.array) -> None:
        """Write value (R,) and, if ``with_grad``, grad (R, dof) for candidate rows ``q``."""
        raise NotImplementedError


class _KernelTimeTerm(TimeTerm):
    kernel_term = "time"

    def __init__(self, **options):
        """Args: options: ``temperature`` (log-sum-exp temperature [s]) and ``eps`` (displacement smoothing [rad]) of
        :func:`warp_etaik.kernels.time.launch_cost_term`."""
        unknown = set(options) - {"temperature", "eps"}
        if unknown:
            raise TypeError(f"{type(self).__name__}: unknown option(s) {sorted(unknown)}; options are "
                            "temperature and eps")
        for k, v in options.items():
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (0 < v < float("inf")):
                raise ValueError(f"{type(self).__name__}: {k} must be a finite number > 0, got {v!r}")
        self.options = options

    def prepare(self, system, device) -> None:
        import numpy as np

        self._vmax = wp.array(system.velocity_limits.astype(np.float32), dtype=wp.float32, device=device)
        self._amax = wp.array(system.acceleration_limits.astype(np.float32), dtype=wp.float32, device=device)

    def __call__(self, q, q_start, rows_per_problem, with_grad, value, grad):
        from .kernels.time import launch_cost_term

        launch_cost_term(q, q_start, self._vmax, self._amax, value, grad, term=self.kernel_term,
                         seeds_per_problem=rows_per_problem, weight=1.0, accumulate=False, **self.options)


class TimeTermDistance(_KernelTimeTerm):
    """Velocity-normalised squared joint distance to the start [s^2] (the paper's surrogate)."""

    name = "distance"
    unit = "s^2"
    kernel_term = "distance"


class TimeTermClosedForm(_KernelTimeTerm):
    """Smoothed exact straight-line execution time [s] (synchronised trapezoid)."""

    name = "closed_form"
    unit = "s"
    kernel_term = "time"
