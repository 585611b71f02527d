"""What a :class:`warp_etaik.Solver` is asked to do: :class:`SolverConfig` and the enums of its closed sets.

A config is a frozen dataclass, checked when it is made (every bad value raises an
:class:`~warp_etaik.InputError` naming the field), so it can be built once, shared, compared and replaced
field by field (``dataclasses.replace``). ``Solver(system, config, time_model=..., device=...)`` takes one;
``Solver(system, num_seeds=..., ...)`` builds one from its keywords, and keywords given beside a config replace
its fields.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ..core.checks import check_bool, check_int, check_real
from ..core.errors import InputError, InputTypeError
from ..time.mlp_term import TimeTermMLP
from ..time.time_model import TimeModel
from ..time.time_terms import TimeTerm, TimeTermClosedForm, TimeTermDistance
from .costs import Weights

__all__ = ["PRUNE_ITERS", "PRUNE_SPREAD", "REFINE_DISTINCT", "LineSearch", "Objective", "Select", "SolverConfig",
           "make_time_term"]


class Objective(StrEnum):
    """The built-in time terms (``SolverConfig.objective`` also takes a :class:`~warp_etaik.TimeTerm`)."""

    NONE = "none"  #: pose, limits and collisions only
    DISTANCE = "distance"  #: the velocity-normalised joint distance to the start
    CLOSED_FORM = "closed_form"  #: the smoothed exact time of a straight, acceleration-limited move [s]
    MLP = "mlp"  #: a learned :class:`~warp_etaik.TimeModel` (needs ``time_model``) [s]


class Select(StrEnum):
    """How :meth:`warp_etaik.Solver.solve` picks each problem's answer among its successful seeds."""

    TIME = "time"  #: the smallest time term ("pose" without one)
    COST = "cost"  #: the smallest total cost
    POSE = "pose"  #: the smallest pose error


class LineSearch(StrEnum):
    """How the line search sees the time term (``SolverConfig.time_line_search``)."""

    AUTO = "auto"  #: chosen from the term's cost and the solve's size
    EXACT = "exact"  #: value and gradient at every trial
    VALUES = "values"  #: the value at every trial, the gradient at the accepted point
    LINEAR = "linear"  #: its first-order model around the current point


#: [rad, max norm] the rows the refinement runs on (``Solver(refine_seeds=...)``) are at least this far apart
REFINE_DISTINCT = 0.05
#: L-BFGS iterations every seed runs before the pruning keeps each problem's best ``prune_seeds`` (the default of
#: ``SolverConfig.prune_iters``)
PRUNE_ITERS = 5
#: The fraction of the rows the pruning keeps that are a fixed spread of each problem's seeds (the start and the
#: solve's first local and first Halton seeds, as many of each as a solve of that many seeds has) whatever their
#: cost (the default of ``SolverConfig.prune_spread``; the rest are the lowest-cost rows)
PRUNE_SPREAD = 0.5

def _enum(cls, name: str, v):
    try:
        return cls(v)
    except ValueError:
        raise InputError(f"{name} must be one of {[m.value for m in cls]}, got {v!r}") from None


@dataclass(frozen=True)
class SolverConfig:
    """The options of a :class:`warp_etaik.Solver` (see its docstring for what each one does).

    Attributes:
        objective: an :class:`Objective` (or its string) or a :class:`~warp_etaik.TimeTerm`.
        num_seeds, mppi_iters, lbfgs_iters (``None``: the solver's default for the objective), weights
            (:class:`~warp_etaik.Weights` or ``None``), position_tolerance [m], rotation_tolerance [rad], seed,
            include_start, local_seeds (fraction of the seeds near the start; ``None``: the solver's default),
            local_radius (fraction of each joint range), mppi_particles, mppi_sigma (fraction of each joint range),
            line_search_scales (``None`` or step scales > 0), history, max_step [rad], polish_iters,
            time_line_search (a :class:`LineSearch`), distance_regularization, refine_iters (``None``: the solver's
            default), refine_regularization (a fraction in [0, 1]), refine_seeds (``None``: every seed; else >= 1),
            refine_warmup (>= 0), prune_seeds (``None``: no pruning; else >= 1), prune_iters (>= 0), prune_spread
            (a fraction in [0, 1]), use_graph, overlap_time_term, early_exit, early_exit_every, pose_gauss_newton,
            fused.
    """

    objective: object = Objective.DISTANCE
    num_seeds: int = 64
    mppi_iters: int = 4
    lbfgs_iters: int | None = None
    weights: object = None
    position_tolerance: float = 1e-3
    rotation_tolerance: float = 1e-2
    seed: int = 0
    include_start: bool = True
    local_seeds: float | None = None
    local_radius: float = 0.15
    mppi_particles: int = 16
    mppi_sigma: float = 0.05
    line_search_scales: tuple[float, ...] | None = None
    history: int = 6
    max_step: float = 0.3
    polish_iters: int = 4
    time_line_search: LineSearch = LineSearch.AUTO
    distance_regularization: float = 1.0
    refine_iters: int | None = None
    refine_regularization: float = 0.0
    refine_seeds: int | None = None
    refine_warmup: int = 0
    prune_seeds: int | None = None
    prune_iters: int = PRUNE_ITERS
    prune_spread: float = PRUNE_SPREAD
    use_graph: bool | None = None
    overlap_time_term: bool | None = None
    early_exit: float | None = None
    early_exit_every: int = 10
    pose_gauss_newton: bool | None = None
    fused: bool | None = None

    def __post_init__(self):
        obj = self.objective
        if isinstance(obj, str) and obj == "pose":  # (the name of the pose-only objective in older code)
            obj = Objective.NONE
        if isinstance(obj, str):
            object.__setattr__(self, "objective", _enum(Objective, "objective", obj))
        elif not isinstance(obj, TimeTerm):
            raise InputTypeError(f"objective must be one of {[m.value for m in Objective]} or a TimeTerm, "
                                 f"got {type(obj).__name__}")
        for name, lo in (("num_seeds", 1), ("mppi_iters", 0), ("mppi_particles", 2), ("history", 1),
                         ("polish_iters", 0), ("seed", 0), ("early_exit_every", 1), ("refine_warmup", 0),
                         ("prune_iters", 0)):
            check_int(name, getattr(self, name), lo)
        for name, lo in (("lbfgs_iters", 0), ("refine_iters", 0), ("refine_seeds", 1), ("prune_seeds", 1)):
            if getattr(self, name) is not None:
                check_int(name, getattr(self, name), lo)
        for name in ("position_tolerance", "rotation_tolerance", "mppi_sigma", "max_step"):
            check_real(name, getattr(self, name), positive=True)
        check_real("local_radius", self.local_radius, positive=True, upper=1.0,
                   what="a fraction of each joint range in (0, 1]")
        if self.local_seeds is not None:
            check_real("local_seeds", self.local_seeds, upper=1.0, what="None or a fraction in [0, 1]")
        check_real("distance_regularization", self.distance_regularization)
        check_real("refine_regularization", self.refine_regularization, upper=1.0, what="a fraction in [0, 1]")
        check_real("prune_spread", self.prune_spread, upper=1.0, what="a fraction in [0, 1]")
        if self.early_exit is not None:
            check_real("early_exit", self.early_exit, what="None or a finite number >= 0")
        check_bool("include_start", self.include_start)
        for name in ("use_graph", "overlap_time_term", "pose_gauss_newton", "fused"):
            check_bool(name, getattr(self, name), optional=True)
        object.__setattr__(self, "time_line_search", _enum(LineSearch, "time_line_search", self.time_line_search))
        if self.line_search_scales is not None:
            try:
                scales = np.asarray(self.line_search_scales, dtype=np.float64)
            except (TypeError, ValueError):
                scales = None
            scales = scales if scales is not None and scales.ndim == 1 else None
            if scales is None or scales.size == 0 or not np.all(np.isfinite(scales) & (scales > 0)):
                raise InputError(f"line_search_scales must be a non-empty sequence of finite step scales > 0, "
                                 f"got {self.line_search_scales!r}")
            object.__setattr__(self, "line_search_scales", tuple(float(s) for s in scales))
        if self.weights is not None and not isinstance(self.weights, Weights):
            raise InputTypeError(f"weights must be a warp_etaik.Weights, got {type(self.weights).__name__}")

    def replace(self, **changes) -> SolverConfig:
        """A copy with ``changes`` applied (checked like a new config); an unknown name raises a TypeError
        listing the fields."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise InputTypeError(f"unknown Solver option(s) {unknown}; the options are {sorted(names)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes) -> SolverConfig:
        """The ETA-IK paper's problem size and success test: 2,048 seeds a problem, the learned time term, success
        within 5 mm and 0.05 rad (this library's costs, weights and iteration counts otherwise)."""
        return cls(objective=Objective.MLP, num_seeds=2048, position_tolerance=5e-3, rotation_tolerance=5e-2
                   ).replace(**changes)

    @classmethod
    def curobo(cls, **changes) -> SolverConfig:
        """cuRobo's IK defaults: 100 seeds, MPPI 4 iterations of 25 particles, 100 L-BFGS iterations of history 6
        over the step scales (0.1, 0.3, 0.7, 1.0), no time term, success within 5 mm and 0.05 rad."""
        return cls(objective=Objective.NONE, num_seeds=100, mppi_iters=4, mppi_particles=25, lbfgs_iters=100,
                   history=6, line_search_scales=(0.1, 0.3, 0.7, 1.0), position_tolerance=5e-3,
                   rotation_tolerance=5e-2, pose_gauss_newton=False).replace(**changes)


def make_time_term(objective, time_model=None) -> TimeTerm | None:
    """The time term an ``objective`` names (an :class:`Objective` or its string) or the given
    :class:`~warp_etaik.TimeTerm`; ``time_model`` (a :class:`~warp_etaik.TimeModel`, a checkpoint path or a bundled
    model name) is read for ``"mlp"`` only."""
    if isinstance(objective, TimeTerm):
        return objective
    if objective in (None, "none", "pose"):
        return None
    if objective == "distance":
        return TimeTermDistance()
    if objective == "closed_form":
        return TimeTermClosedForm()
    if objective == "mlp":
        if time_model is None:
            raise InputError("objective='mlp' needs time_model=TimeModel.load(...) (or a checkpoint path or "
                             "bundled model name such as 'ur5_iiwa-toppra')")
        if isinstance(time_model, (str, os.PathLike)):
            time_model = TimeModel.load(time_model)
        return TimeTermMLP(time_model)
    raise InputError(f"unknown objective {objective!r}: use 'distance', 'closed_form', 'mlp' or a TimeTerm")
