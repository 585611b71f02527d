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

from ...kernels.time import launch_cost_term

__all__ = ["TimeTerm", "TimeTermClosedForm", "TimeTermDistance", "TimeTermTwoSided"]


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


@wp.kernel
def _add_weighted_kernel(
    value2: wp.array(dtype=wp.float32),  # (R,) the second term's value
    grad2: wp.array2d(dtype=wp.float32),  # (R, dof) its gradient
    weight: wp.array(dtype=wp.float32),  # (P,) weight of the second term per problem
    rows_per_problem: int,
    with_grad: int,
    # outputs
    value: wp.array(dtype=wp.float32),  # (R,) += weight value2
    grad: wp.array2d(dtype=wp.float32),  # (R, dof) += weight grad2
):
    r = wp.tid()
    w = weight[r // rows_per_problem]
    value[r] = value[r] + w * value2[r]
    if with_grad != 0:
        for j in range(grad.shape[1]):
            grad[r, j] = grad[r, j] + w * grad2[r, j]


class TimeTermTwoSided(TimeTerm):
    """The time of both moves at a configuration of a chain: ``base(q_prev -> q) + w base(q_next -> q)``.

    For :func:`warp_etaik.plan.solve_sequence`: a view's configuration ``q`` is optimised for the move in from
    the previous view's configuration ``q_prev`` and the move on to the next view's, ``q_next`` (both (P, dof)
    [rad], set with :meth:`set_anchors` before each solve), the second weighted per problem by ``w`` (0 for the
    last view of a chain). The problem's own start is not an anchor: the solver passes the view's current
    configuration there, its seed 0 and the point its distance tie-breaker pulls towards. The second move is
    timed from ``q_next`` to ``q``: for rest-to-rest straight moves under symmetric limits (the closed form,
    TOPP-RA and the models trained on them) the same time as ``q -> q_next``. The staged solve calls the term as
    written (``Solver(..., fused=False)``, the default for a custom term).
    """

    def __init__(self, base: TimeTerm):
        if not isinstance(base, TimeTerm):
            raise TypeError(f"base must be a TimeTerm, got {type(base).__name__}")
        self.base = base
        self.name = f"two-sided {base.name}"
        self.unit = base.unit
        self.expensive = base.expensive
        self._prev = self._next = self._weight = None
        self._tmp: dict = {}

    def prepare(self, system, device) -> None:
        self.base.prepare(system, device)
        self.device, self.dof = wp.get_device(device), system.dof

    def set_anchors(self, q_prev, q_next, weight) -> None:
        """``q_prev``, ``q_next`` (P, dof) [rad] and ``weight`` (P,) of the next solve's P problems."""
        import numpy as np

        a = np.ascontiguousarray(q_prev, dtype=np.float32).reshape(-1, self.dof)
        b = np.ascontiguousarray(q_next, dtype=np.float32).reshape(-1, self.dof)
        w = np.ascontiguousarray(weight, dtype=np.float32).reshape(-1)
        finite = all(np.all(np.isfinite(x)) for x in (a, b, w))
        if not (a.shape == b.shape and w.shape[0] == a.shape[0]) or not finite:
            raise ValueError(f"set_anchors: q_prev, q_next (P, {self.dof}) and weight (P,) must be finite and agree in "
                             f"P, got {a.shape}, {b.shape} and {w.shape}")
        if self._prev is None or self._prev.shape[0] != a.shape[0]:
            dev = self.device
            self._prev, self._next, self._weight = (wp.array(x, dtype=wp.float32, device=dev) for x in (a, b, w))
        else:
            self._prev.assign(a)
            self._next.assign(b)
            self._weight.assign(w)

    def __call__(self, q, q_start, rows_per_problem, with_grad, value, grad):
        if self._prev is None:
            raise RuntimeError("TimeTermTwoSided: call set_anchors(q_prev, q_next, weight) before solving")
        self.base(q, self._prev, rows_per_problem, with_grad, value, grad)
        R = q.shape[0]
        tmp = self._tmp.get(R)
        if tmp is None:
            tmp = self._tmp[R] = (wp.zeros(R, dtype=wp.float32, device=self.device),
                                  wp.zeros((R, self.dof), dtype=wp.float32, device=self.device))
        self.base(q, self._next, rows_per_problem, with_grad, tmp[0], tmp[1])
        wp.launch(_add_weighted_kernel, dim=R, inputs=[tmp[0], tmp[1], self._weight, rows_per_problem,
                                                       int(bool(with_grad))], outputs=[value, grad],
                  device=self.device)
