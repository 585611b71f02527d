"""Solver: parallel multi-seed, multi-objective relative-pose IK (the ETA-IK method) on Warp.

Every problem gets ``num_seeds`` seeds (collision-free Halton samples over the joint
limits, plus the start configuration); all rows (problems x seeds) are optimised at
once: a few MPPI iterations, then L-BFGS with a parallel line search, then a short
minimum-weighted-norm Levenberg-Marquardt polish of the pose. The best seed of each problem
is selected by pose error, total cost or time term. Each iteration is a fixed
sequence of kernel launches on preallocated buffers with no host synchronisation.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import warp as wp

from ...kernels import select as ksel
from ...kernels.lbfgs import LANES
from ..core.checks import check_bool, check_int, check_real
from ..core.errors import InputError, InputTypeError
from ..model.system import DualArmSystem, as_numpy
from .buffers import HostIO, _Buffers
from .config import Objective, SolverConfig, make_time_term
from .costs import Weights
from .fused import FusedSolve, fused_time_kind
from .result import MAX_ROWS, SolveResult, _pose_errors64
from .staged import StagedSolve

__all__ = [
    "Solver",
]

_SELECT = {"pose": 0, "cost": 1, "time": 2}
#: ``overlap_time_term=None`` on CUDA: the second stream is used for evaluations of at most this many rows. On an
#: H100 it made the 20-seed MLP solve (80 trial rows) 1.45x faster and the 2,000-seed one (8,000) 10% slower.
OVERLAP_MAX_ROWS = 1024
#: ``time_line_search="auto"`` with an expensive term on CUDA: ``"exact"`` up to this many trial rows
#: (problems x seeds x line-search trials), where one torch call costs its launch latency; above, as on the CPU:
AUTO_EXACT_TRIAL_ROWS = 16_384
#: ... ``"linear"`` from this many seeds a problem, ``"values"`` below. With the Gauss-Newton initial matrix the
#: first-order model finds motions as fast as exact values from 200 seeds on (MLP, 30 random ``ur5_iiwa``
#: problems, TOPPRA times: +0.4% at 200 seeds, -0.7% at 500, -0.3% at 2,000 on 10 problems) for one network call
#: an iteration instead of two (the trials' forward passes are 4 of every 5 rows the network sees with four
#: line-search scales, 2 of 3 with the two of :data:`LINE_SEARCH_SCALES_MANY_SEEDS`), but not at fewer (+1.3% at
#: 32 seeds, +3.0% at 64).
AUTO_LINEAR_MIN_SEEDS = 200
#: ``line_search_scales=None``: the step scales the line search tries in parallel: cuRobo's four ...
LINE_SEARCH_SCALES = (0.05, 0.2, 0.5, 1.0)
#: ... but for time objectives with the Gauss-Newton initial matrix, from :data:`MANY_SEEDS` seeds a problem, these
#: two: half the trial rows of every iteration. There the best seed is as good (MLP, random ``ur5_iiwa`` problems,
#: TOPPRA times against the four: -0.0% at 200 seeds, +0.9% at 500, -0.8% at 2,000 with the linear model; -1.0% at
#: 200 and -2.0% at 2,000 with values); with fewer seeds it is not (+1.1% at 20),
#: nor with plain L-BFGS (the distance surrogate: +8.0% at 200 seeds).
LINE_SEARCH_SCALES_MANY_SEEDS = (0.25, 1.0)
#: Seeds a problem from which ``line_search_scales=None`` may take :data:`LINE_SEARCH_SCALES_MANY_SEEDS`.
MANY_SEEDS = 200
#: ``lbfgs_iters=None``: L-BFGS iterations of the distance objective, pose-only solves and plain L-BFGS ...
LBFGS_ITERS = 100
#: ... and of time objectives (closed form, MLP, custom terms) with the Gauss-Newton initial matrix, whose 35
#: iterations find motions as short as 100 plain ones (30 random ``ur5_iiwa`` problems, closed form and MLP:
#: -1.6% and -2.3% TOPPRA time, 20 seeds).
LBFGS_ITERS_TIME = 35
#: ``local_seeds=None`` with a time term: the fraction of the seeds (after the start) drawn near the start.
LOCAL_SEEDS = 0.5
#: ``refine_iters=None`` with a time objective and the distance tie-breaker: L-BFGS iterations of the refinement.
REFINE_ITERS = 35


class Solver(StagedSolve):
    """Execution-time-aware multi-seed IK for a :class:`DualArmSystem`.

    ``Solver(system, config, time_model=..., device=...)`` with a :class:`~warp_etaik.SolverConfig`, or
    ``Solver(system, objective=..., num_seeds=..., ...)`` with its fields as keywords (keywords beside a config
    replace its fields); ``solver.config`` is the config in use. Bad values raise an
    :class:`~warp_etaik.InputError` (a ``ValueError``) naming the option.

    Args:
        system: The dual-arm system.
        config: A :class:`~warp_etaik.SolverConfig` (default: ``SolverConfig()``, the defaults below).
        objective: Time term (an :class:`~warp_etaik.Objective` or its string): ``"distance"``
            (velocity-normalised joint distance to the start), ``"closed_form"`` (smoothed exact straight-line
            time), ``"mlp"`` (learned model, needs ``time_model``), ``"none"``, or a :class:`TimeTerm`.
        time_model: A :class:`~warp_etaik.TimeModel` for ``objective="mlp"``, or a checkpoint path or bundled
            model name (``"ur5_iiwa-toppra"``) that :meth:`TimeModel.load` reads; unused with the other
            objectives (so one call can pass it for every objective).
        num_seeds: Seeds per problem.
        mppi_iters: MPPI iterations (0 disables the stage).
        lbfgs_iters: L-BFGS iterations (fixed count). ``None`` (default): :data:`LBFGS_ITERS_TIME` (35) for time
            objectives with ``pose_gauss_newton``, :data:`LBFGS_ITERS` (100) otherwise (by default the distance
            surrogate and pose only, which run plain L-BFGS).
        weights: :class:`~warp_etaik.Weights`; ``weights.time`` scales the time term.
        position_tolerance: Success threshold [m].
        rotation_tolerance: Success threshold [rad].
        device: Warp device (``"cpu"``, ``"cuda:0"``); default: Warp's default device.
        seed: Seed of the Halton sequence and the MPPI noise (same seed, same answer).
        include_start: Use the start configuration as seed 0 of every problem.
        local_seeds: The fraction of the other seeds drawn near each problem's start (the seeds after the start,
            ``round(local_seeds * (num_seeds - include_start))`` of them): the start plus a scrambled-Halton offset
            in a box of ``local_radius`` of each joint's range on either side, clamped to the limits; the rest
            are Halton samples of the whole joint box. The motions that execute fastest end near the start, and
            the global samples keep the other branches of the solution set in reach. ``None`` (default):
            :data:`LOCAL_SEEDS` (0.5) with a time term (distance, closed form, MLP, custom), 0 for pose-only
            solves. Measured (40 random ``ur5_iiwa`` problems, 20 seeds, TOPPRA times of the answers): 0.5 with
            radius 0.15 executes in 0.874 of the all-Halton seeds' time with the MLP objective, 0.861 with the
            closed form, 0.959 with the distance surrogate; in a sweep radius 0.05 / 0.10 / 0.20 / 0.30 gave
            0.902 / 0.896 / 0.884 / 0.905 and 0.8 of the seeds 0.862 (BENCHMARKS.md, "Motion quality").
        local_radius: Half-width of the local seeds' box as a fraction of each joint's range (0, 1].
        mppi_particles: Particles per seed and MPPI iteration (particle 0 is the mean).
        mppi_sigma: Initial MPPI standard deviation as a fraction of each joint range.
        line_search_scales: Step scales tried in parallel by the line search (each a fraction of the L-BFGS step).
            ``None`` (default): cuRobo's four, :data:`LINE_SEARCH_SCALES`; for time objectives with
            ``pose_gauss_newton`` from :data:`MANY_SEEDS` seeds a problem two,
            :data:`LINE_SEARCH_SCALES_MANY_SEEDS`, which find equally fast best solutions there on half the
            trial rows. With fewer seeds fewer scales lose: three, ``(0.1, 0.4, 1.0)``, made the bundled scan
            1-5% slower.
        history: L-BFGS memory.
        max_step: Largest joint step of one L-BFGS iteration [rad].
        polish_iters: Levenberg-Marquardt pose-polish iterations at the end (0 disables; alone, with
            ``mppi_iters=0, lbfgs_iters=0``, a bare multi-seed IK solver).
        time_line_search: How the line search sees the time term. ``"exact"``: value and
            gradient at every trial. ``"values"``: the value at every trial (no gradient), the
            gradient once per iteration at the accepted point. ``"linear"``: its first-order
            model around the current point (one evaluation per iteration; a step whose exact
            cost rose is undone). ``"auto"`` (default): ``"exact"`` for cheap terms; for
            expensive ones (the MLP) on CUDA ``"exact"`` for solves of at most
            :data:`AUTO_EXACT_TRIAL_ROWS` trial rows, where a call costs its launch latency, not
            its rows, and ``"exact"`` needs one call per iteration instead of two; otherwise
            ``"linear"`` from :data:`AUTO_LINEAR_MIN_SEEDS` seeds a problem (as good there, on a
            third of the network's rows with that size's two line-search scales, a fifth with four),
            ``"values"`` below.
        distance_regularization: For time objectives (closed form, MLP, custom terms), add
            ``weights.time * distance_regularization * sum_k ((q_k - q0_k) / v_k)^2`` to the cost
            [1/s]: the velocity-normalised joint distance as a tie-breaker that pulls the joints
            the time does not depend on towards the start (the time of a straight move depends
            only on its slowest joints). 0 disables it; not used with ``objective="distance"``.
            Selection by ``"time"`` still uses the time term alone.
        refine_iters: After the L-BFGS stage and the polish, run this many more L-BFGS iterations (a fixed count,
            from a fresh history, then a second polish) with the distance tie-breaker weighted
            ``refine_regularization`` times as much. The tie-breaker steers the first stage towards the start, but
            it also pulls every answer away from the fastest motion of its branch (20 seeds started at the best
            motion that a 200,000-seed solve found walked to one 8.4% slower with it on); the refinement releases
            it once the branch is chosen. ``None`` (default): :data:`REFINE_ITERS` (35) for time objectives
            (closed form, MLP, custom terms) with ``distance_regularization > 0``, ``refine_regularization < 1``
            and ``lbfgs_iters > 0``, else 0.
            Measured against the oracle of ``general`` (H200, 24 instances, MLP): at the defaults 1.042 of the
            oracle's time at 20 seeds and 1.006 at 2,000, against 1.092 and 1.056 without the refinement (after 100
            L-BFGS iterations), for 1.4-1.7x the solve time; on the CPU (the same instances,
            20 seeds) 35 iterations execute in 0.939 of the time without them, 70 in 0.927, and the tie-breaker off
            from the start instead gives motions 0.6% longer (BENCHMARKS.md, "Motion quality").
        refine_regularization: The tie-breaker's weight in the refinement, a fraction of
            ``distance_regularization`` in [0, 1] (default 0: the time term alone).
        refine_seeds: Run the refinement on each problem's ``refine_seeds`` best distinct solutions of the first
            stage only (lowest cost with the refinement's weights, at least ``REFINE_DISTINCT`` = 0.05 rad apart in
            max norm, the best others where fewer are), gathered into a smaller solve; the other seeds keep their
            first-stage solutions, and the selection sees all of them. ``None`` (default): every seed. Fewer rows
            trade motion quality for speed at large seed counts. Measured on an H200 (``ur5_iiwa``, MLP, one
            problem): 32 rows take the solve from 30.2 to 22.7 ms at 2,000 seeds and from 1,124 to 719 ms at
            200,000; on ``general`` (``dual_franka``, 2,000 seeds, 24 instances) the motions are 1.013 of the
            oracle's time with 32 rows, 1.011 with 128, 1.009 with 512 and 1.006 with all (BENCHMARKS.md, "The
            refinement").
        refine_warmup: With ``refine_seeds``, run the refinement's first ``refine_warmup`` iterations (and a polish)
            on every row, then pick the rows by their cost there and run the other ``refine_iters - refine_warmup``
            on them (from a fresh history). The first stage's cost ranks rows by where they stand, not where their
            refinement ends; a few refining iterations on all rows make the ranking closer to the final one.
            Default 0 (the pick right after the first stage); ignored without ``refine_seeds``, and less than
            ``refine_iters``. Measured on an H200 (``general``, 2,000 seeds, 32 rows, 60 instances, oracle on 24;
            MLP / closed form): 1.013 / 1.012 of the oracle's time without warm-up, 1.012 / 1.009 with 5
            iterations, 1.008 / 1.008 with 10, 1.006 / 1.006 refining every row; ``ur5_iiwa`` with the MLP, one
            problem: 23.9 / 26.2 / 26.4 ms against 31.0 ms at 2,000 seeds and 715 / 782 / 840 ms against 1,110 ms
            at 200,000 (BENCHMARKS.md, "The refinement").
        prune_seeds: Keep only each problem's ``prune_seeds`` best seeds after the first ``prune_iters`` L-BFGS
            iterations: every seed runs the seeding, MPPI and those iterations; then a fixed spread of the seeds
            (``prune_spread``) and the other rows of lowest cost (ties to the lower seed) run the rest of the solve (the
            other ``lbfgs_iters - prune_iters`` iterations from a fresh history, the polish, the refinement, the
            selection) as a solve of ``prune_seeds`` seeds, with that size's line-search mode (``time_line_search``;
            ``info["time_line_search"]`` is the kept rows') and the whole solve's step scales (``line_search_scales``);
            ``refine_seeds`` is at most ``prune_seeds``. ``SolveResult.seed_index`` is the seed of the whole solve.
            ``None`` (default), or not below ``num_seeds``: no pruning. A trade of motion quality for speed: measured on
            an H200 (``ur5_iiwa``, MLP, one problem), 200,000 seeds take 346 ms kept to 2,000 after 5 iterations (94 ms
            with ``mppi_iters=0``) against 1,125 ms, 20,000 seeds 61.5 against 148 ms; on ``general`` (24 instances) the
            motions are 1.008 of the oracle's time at 200,000 seeds kept to 2,000 (H100) against 1.001 unpruned (H200),
            and 1.008 at 20,000 against 1.004, no faster than 2,000 seeds alone (1.007, H200): the cost after a few
            iterations ranks seeds by how near the pose they are, not by how fast they end (BENCHMARKS.md, "The
            pruning").
        prune_iters: With ``prune_seeds``, the L-BFGS iterations every seed runs before the pruning (default
            :data:`~warp_etaik.PRUNE_ITERS`, 5; 0: right after MPPI, by the cost there); less than
            ``lbfgs_iters``.
        prune_spread: With ``prune_seeds``, the fraction of the kept rows that are kept whatever their cost
            (:meth:`prune_forced`): ``prune_spread * prune_seeds`` of them, rounded half up (at most ``prune_seeds - 1``
            below 1), are the start and this solve's first local and first Halton seeds, as many of each as a solve of
            that many seeds has (``local_seeds``), so that the kept rows still cover the joint space where the cost
            after a few iterations only ranks by how near the pose a seed is. Default :data:`~warp_etaik.PRUNE_SPREAD`,
            0.5; 0: the rows of lowest cost alone. Measured on ``general`` (MLP, 24 instances): 1.008 of the oracle's
            time at 200,000 seeds kept to 2,000 and at 20,000 kept to 2,000 (H100), against 1.012 and 1.011 by the cost
            alone (H200); on the CPU (``dual_franka``, closed form, 16 problems) 20,000 seeds kept to 2,000: 1.0036 of
            the unpruned solve's TOPPRA time against 1.0063 by the cost alone and 1.0067 for 2,000 seeds without the
            pruning, but 2,000 kept to 200: 1.0065 against 1.0049 and 1.0042, within the spread of 16 problems
            (BENCHMARKS.md, "The pruning").
        early_exit: Stop L-BFGS early: the iterations run in windows of ``early_exit_every``, and
            the solve stops after a window in which no problem's best seed lowered its cost by more
            than ``early_exit * (1 + |cost|)`` (relative; ``lbfgs_iters`` stays the maximum). The check
            runs on the device: inside a Warp CUDA graph it is a conditional node
            (``wp.capture_while``), with no host synchronisation; eagerly (``use_graph=False``, the
            CPU) the host reads one flag back per window. ``None`` (default): always
            ``lbfgs_iters``. The full count also runs with a torch time term in a CUDA graph
            (torch's capture has no conditional nodes; its eager warm-up, the first solve of a
            shape, runs the full count too) and when ``lbfgs_iters < 2 * early_exit_every`` (with ``prune_seeds``:
            the kept rows' iterations, ``lbfgs_iters - prune_iters``; the iterations before the pruning always run).
            ``SolveResult.info["lbfgs_iterations"]`` says how many ran (the most any seed ran, fused). In the fused
            solve (``fused``) each seed stops on its own: after a window in which its cost fell by no more than
            ``early_exit * (1 + |cost|)``, so its answer does not depend on the batch; in the staged solve the
            windows are the batch's, so with ``early_exit`` a problem may run more iterations in a batch than
            alone (``None``, the default, runs the same count everywhere).
        early_exit_every: Iterations per window of ``early_exit``.
        overlap_time_term: Run an expensive time term (the MLP) on a second CUDA stream, concurrently with
            the kinematic cost kernels of the same rows (FK, pose, collision), and join before the two are
            added; inside a CUDA graph the two become parallel branches. ``True``: for every evaluation;
            ``None`` (default): for expensive terms on CUDA, in evaluations of at most
            :data:`OVERLAP_MAX_ROWS` rows (small batches, where both are latency bound; larger ones compete
            for the SMs); ``False``: never. The CPU device always runs them one after the other; neither
            runs inside the windows of ``early_exit`` (a device-side loop). A custom :class:`TimeTerm`
            must queue all its work on Warp's current stream (``wp.get_stream()``; torch work through
            ``wp.stream_to_torch``) for ``True``. ``SolveResult.info["overlap_time_term"]`` says whether
            the last solve used the second stream.
        pose_gauss_newton: L-BFGS's initial inverse Hessian ``(J^T J + sigma I)^-1`` instead of ``gamma I``:
            ``J^T J`` the Gauss-Newton matrix of the pose terms at the current point (every cost evaluation with
            a gradient also writes their weighted Jacobian), ``sigma`` the curvature along the last step that it
            does not explain. The stiff relative-pose directions get Gauss-Newton steps and the curvature pairs
            model the rest, so the time objective converges in about a third of the iterations (35 against 100
            plain ones for equally short motions, see :data:`LBFGS_ITERS_TIME`). ``None`` (default): on for time
            objectives (closed form, MLP, custom terms) on systems of at most 16 joints (every dual-arm system),
            off for the distance surrogate and pose-only solves, where it gave no shorter motions; ``False``:
            plain L-BFGS.
        use_graph: Capture the whole solve (Warp launches and, for the MLP, the torch
            calls, on one stream or forked onto the second and joined) in a CUDA graph per problem count
            and replay it;
            ``None`` (default) captures on CUDA devices only (Warp can also replay graphs
            on the CPU device, except for torch time terms).
        fused: Run every per-seed stage (seeding, MPPI, L-BFGS with its line search, polish, the final evaluation)
            in one kernel launch (``kernels/solve.py``): a block of threads owns a few seeds and iterates on them
            without returning to the host, the time network's layers done as tile products inside the same kernel
            from the checkpoint's weights (half-precision inputs with float32 accumulation on CUDA, float32 on
            the CPU). A solve is then eight launches (the starts' check, the solve, the selection) instead of
            over a thousand. ``None`` (default): fused on the CPU device for the built-in objectives (``"none"``,
            ``"distance"``, ``"closed_form"``, ``"mlp"``) on systems of at most 16 joints (there it is 3-8 times
            faster than the staged path), staged on CUDA. There the fused solve of one problem is 28-41% faster
            from 1 to 2,000 seeds without the network and 7-13% faster at 20-32 seeds with it (H100), 1.1x
            slower at 2,000 seeds with the network, and 1.3-2.3x slower from 20,000 seeds or in batches (a
            block an item against the staged launches' thread a row); the default does not switch by size, since
            a problem's answer must not depend on its batch (BENCHMARKS.md, "Fused solve"). ``fused=True`` is
            the faster choice for single problems up to 2,000 seeds without the network, 20-32 with it. A custom
            :class:`TimeTerm` (or a subclass of a built-in one) always
            runs the staged path, one launch per stage, which calls the term as written. ``True``: fused, or a
            ``ValueError`` where it cannot be; ``False``: staged.
            At equal settings both run the same per-seed arithmetic (on the CPU without the network the answers
            are bit-identical); two things differ: with ``early_exit`` the fused solve stops each seed when its
            own cost stops falling (the staged one stops all seeds when no problem's best seed improves), and
            ``overlap_time_term`` does not apply. ``SolveResult.info["fused"]`` says which path ran.
    """

    def __init__(self, system: DualArmSystem, config: SolverConfig | None = None, *, time_model=None, device=None,
                 **options):
        if not isinstance(system, DualArmSystem):
            raise InputTypeError(f"system must be a DualArmSystem, got {type(system).__name__}")
        if config is None:
            config = SolverConfig()
        elif not isinstance(config, SolverConfig):
            raise InputTypeError(f"config must be a SolverConfig, got {type(config).__name__}")
        if options:
            config = config.replace(**options)
        self.config = config
        c = config
        objective = c.objective.value if isinstance(c.objective, Objective) else c.objective
        num_seeds, mppi_iters, lbfgs_iters, weights = c.num_seeds, c.mppi_iters, c.lbfgs_iters, c.weights
        position_tolerance, rotation_tolerance, seed = c.position_tolerance, c.rotation_tolerance, c.seed
        include_start, mppi_particles, mppi_sigma = c.include_start, c.mppi_particles, c.mppi_sigma
        local_seeds, local_radius = c.local_seeds, c.local_radius
        line_search_scales, history, max_step, polish_iters = c.line_search_scales, c.history, c.max_step, \
            c.polish_iters
        time_line_search, distance_regularization = c.time_line_search.value, c.distance_regularization
        refine_iters, refine_regularization = c.refine_iters, float(c.refine_regularization)
        use_graph, overlap_time_term, early_exit = c.use_graph, c.overlap_time_term, c.early_exit
        early_exit_every, pose_gauss_newton, fused = c.early_exit_every, c.pose_gauss_newton, c.fused
        self.system = system
        self.device = wp.get_device(device)
        self.objective = objective if isinstance(objective, str) else getattr(objective, "name", "custom")
        self.time_term = make_time_term(objective, time_model)
        if self.time_term is not None:
            self.time_term.prepare(system, self.device)
        self.num_seeds = int(num_seeds)
        self.mppi_iters = int(mppi_iters)
        self.weights = weights or Weights()
        self.position_tolerance, self.rotation_tolerance = float(position_tolerance), float(rotation_tolerance)
        self.seed = int(seed)
        self.include_start = bool(include_start)
        if local_seeds is None:
            local_seeds = LOCAL_SEEDS if self.time_term is not None else 0.0
        first = int(self.include_start)
        self.local_seeds, self.local_radius = float(local_seeds), float(local_radius)
        #: seeds ``include_start .. local_end - 1`` of every problem start near it (``kernels.seeds``)
        self.local_end = first + int(math.floor(self.local_seeds * (self.num_seeds - first) + 0.5))
        self.mppi_particles, self.mppi_sigma = int(mppi_particles), float(mppi_sigma)
        self.history, self.max_step, self.polish_iters = int(history), float(max_step), int(polish_iters)
        self._auto_line_search = time_line_search == "auto"
        if time_line_search == "auto":
            time_line_search = "values" if getattr(self.time_term, "expensive", False) else "exact"
        self.time_line_search = time_line_search
        # a time objective: a term other than the distance surrogate (which is the regulariser itself)
        time_objective = self.time_term is not None and getattr(self.time_term, "name", "") != "distance"
        reg = float(distance_regularization)
        if not time_objective:
            reg = 0.0
        self.distance_regularization = reg
        self._vlim = wp.array(system.velocity_limits.astype(np.float32), dtype=wp.float32, device=self.device)
        self.early_exit = None if early_exit is None else float(early_exit)
        self.early_exit_every = int(early_exit_every)
        if pose_gauss_newton and system.dof > LANES:
            raise InputError(f"pose_gauss_newton needs at most {LANES} joints; {system.name!r} has {system.dof}")
        if pose_gauss_newton is None:
            pose_gauss_newton = time_objective and system.dof <= LANES
        self.pose_gauss_newton = bool(pose_gauss_newton)
        if lbfgs_iters is None:
            lbfgs_iters = LBFGS_ITERS_TIME if self.pose_gauss_newton and time_objective else LBFGS_ITERS
        self.lbfgs_iters = int(lbfgs_iters)
        if refine_iters is None:
            refine_iters = REFINE_ITERS if reg > 0.0 and refine_regularization < 1.0 and self.lbfgs_iters > 0 else 0
        self.refine_iters, self.refine_regularization = int(refine_iters), refine_regularization
        #: the seeds each problem keeps after the first prune_iters L-BFGS iterations (num_seeds: no pruning)
        self.prune_seeds = self.num_seeds if c.prune_seeds is None else min(self.num_seeds, int(c.prune_seeds))
        self.prune = self.prune_seeds < self.num_seeds
        self.prune_iters = int(c.prune_iters) if self.prune else 0
        if self.prune and self.prune_iters >= self.lbfgs_iters:
            raise InputError(f"prune_iters ({self.prune_iters}) must be less than lbfgs_iters ({self.lbfgs_iters}): "
                             "the kept seeds need iterations of their own")
        self.prune_spread = float(c.prune_spread) if self.prune else 0.0
        #: (num_seeds,) int32 on the device: 1 for the seeds the pruning keeps whatever their cost (prune_forced);
        #: None without the pruning
        self.prune_mask = wp.array(self.prune_forced().astype(np.int32), dtype=wp.int32,
                                   device=self.device) if self.prune else None
        finish = self.prune_seeds  # the rows a problem of the solve's end (the refinement, the selection)
        self.refine_seeds = finish if c.refine_seeds is None else min(finish, int(c.refine_seeds))
        #: the refinement runs on each problem's refine_seeds best rows, not on all of them
        self.refine_subset = self.refine_iters > 0 and self.refine_seeds < finish
        #: the refinement's first iterations on every row, before the pick (0 unless refine_subset)
        self.refine_warmup = int(c.refine_warmup) if self.refine_subset else 0
        if self.refine_warmup and self.refine_warmup >= self.refine_iters:
            raise InputError(f"refine_warmup ({self.refine_warmup}) must be less than refine_iters "
                             f"({self.refine_iters}): the picked rows need iterations of their own")
        self._refining = False  # building the refinement's launches (the staged path)
        if line_search_scales is None:
            many = self.pose_gauss_newton and time_objective and self.num_seeds >= MANY_SEEDS
            line_search_scales = LINE_SEARCH_SCALES_MANY_SEEDS if many else LINE_SEARCH_SCALES
        self.line_search_scales = tuple(float(s) for s in line_search_scales)
        self._full_count = False
        self.use_graph = self.device.is_cuda if use_graph is None else bool(use_graph)
        self._overlap_max_rows = OVERLAP_MAX_ROWS if overlap_time_term is None else 1 << 62
        if overlap_time_term is None:
            overlap_time_term = getattr(self.time_term, "expensive", False)
        self.overlap_time_term = bool(overlap_time_term) and self.time_term is not None and self.device.is_cuda
        self._side_stream = wp.Stream(self.device) if self.overlap_time_term else None
        self._in_window = False  # building an early-exit loop body: no second stream there
        self._forked = False  # whether the last _core forked the time term onto the second stream
        self._graphs: dict = {}
        self.graph_mode = "eager"
        self._scales = wp.array(np.array(self.line_search_scales, dtype=np.float32), dtype=wp.float32,
                                device=self.device)
        self._metric = wp.array((system.velocity_limits ** 2).astype(np.float32), dtype=wp.float32,
                                device=self.device)
        self._buffers: dict[int, _Buffers] = {}
        self._seeds: np.ndarray | None = None
        self._check_size(1)
        self._fused = None
        if fused or (fused is None and not self.device.is_cuda):
            kind = fused_time_kind(self.time_term)
            if kind is not None and system.dof <= LANES:
                try:
                    self._fused = FusedSolve(self, kind)
                except InputError:
                    if fused:
                        raise
                    self._fused = None  # the default takes the staged path where the fused one cannot run
            elif fused:
                raise InputError("fused=True needs a built-in objective ('none', 'distance', 'closed_form', 'mlp') "
                                 f"and at most {LANES} joints; got {self.objective!r} with {system.dof} joints")

    # ------------------------------------------------------------------ seeds
    def seeds(self) -> np.ndarray:
        """(num_seeds, dof) collision-free scrambled-Halton samples within the limits (deterministic)."""
        if self._seeds is None:
            from scipy.stats import qmc

            sysm, n = self.system, self.num_seeds
            sampler = qmc.Halton(d=sysm.dof, scramble=True, seed=self.seed)
            got = []
            total = 0
            for _ in range(50):
                cand = qmc.scale(sampler.random(max(2 * n, 64)), sysm.lower, sysm.upper)
                free = cand[sysm.min_distance(cand, device=self.device) >= 0.0]
                got.append(free)
                total += len(free)
                if total >= n:
                    break
            if total < n:
                raise RuntimeError(f"only {total} of {n} Halton seeds are collision-free for {sysm.name!r}")
            self._seeds = np.concatenate(got)[:n]
        return self._seeds

    def prune_forced(self) -> np.ndarray:
        """(num_seeds,) bool: the seeds the pruning keeps whatever their cost (``prune_spread``): ``n`` rows,
        ``prune_spread * prune_seeds`` rounded half up and, below a spread of 1, at most ``prune_seeds - 1`` (so
        that the cost picks at least one row): the start (``include_start``), then this solve's first local seeds
        and its first Halton seeds, as many of each as a solve of ``n`` seeds has (``local_seeds``; the local
        ones are that solve's own, the Halton ones a contiguous run of the same sequence). All False without the
        pruning."""
        S = self.num_seeds
        out = np.zeros(S, dtype=bool)
        if not self.prune:
            return out
        N = self.prune_seeds
        n = min(int(math.floor(self.prune_spread * N + 0.5)), N if self.prune_spread >= 1.0 else N - 1)
        first = int(self.include_start) if n > 0 else 0
        out[:first] = True
        rest = n - first
        n_local = int(math.floor(self.local_seeds * rest + 0.5))  # (local_end - first rounds the same way, S > n)
        n_global = rest - n_local
        assert n_local <= self.local_end - first and n_global <= S - self.local_end
        out[first:first + n_local] = True
        out[self.local_end:self.local_end + n_global] = True
        return out

    def seed_table(self) -> np.ndarray:
        """(num_seeds, dof) float32, the table the kernels start the seeds from (``kernels.seeds``): the Halton
        samples of :meth:`seeds`, with the local rows ``include_start .. local_end - 1`` replaced by their offsets
        from the start [rad] (a second scrambled-Halton sequence of the same seed, mapped to
        ``local_radius * (upper - lower) * (2 u - 1)``)."""
        table = self.seeds().astype(np.float32)
        first, end = int(self.include_start), self.local_end
        if end > first:
            from scipy.stats import qmc

            sysm = self.system
            u = qmc.Halton(d=sysm.dof, scramble=True, seed=self.seed + 1).random(end - first)
            table[first:end] = (self.local_radius * (sysm.upper - sysm.lower) * (2.0 * u - 1.0)).astype(np.float32)
        return table

    def initial_points(self, q_start) -> np.ndarray:
        """(P num_seeds, dof) float32: every seed's first point for the starts ``q_start`` (P, dof), computed on the
        host as the kernels do (``kernels.seeds.seed_value``; before MPPI)."""
        qs = np.asarray(q_start, dtype=np.float32).reshape(-1, self.system.dof)
        table = self.seed_table()
        out = np.tile(table, (qs.shape[0], 1, 1))
        first, end = int(self.include_start), self.local_end
        lo, hi = self.system.lower.astype(np.float32), self.system.upper.astype(np.float32)
        out[:, first:end] = np.clip(qs[:, None] + table[first:end][None], lo, hi)
        if first:
            out[:, 0] = qs
        return out.reshape(-1, self.system.dof)

    def line_search_for(self, seeds: int) -> str:
        """The line-search mode (see ``time_line_search``) of problems with ``seeds`` seeds each (it depends on the
        problem's seeds, not on the batch, so that a problem's answer does not depend on the others)."""
        if self.time_term is None:
            return "exact"
        if not (self._auto_line_search and self.time_line_search == "values"):
            return self.time_line_search
        if self.device.is_cuda and seeds * len(self.line_search_scales) <= AUTO_EXACT_TRIAL_ROWS:
            return "exact"
        return "linear" if seeds >= AUTO_LINEAR_MIN_SEEDS else "values"

    # ------------------------------------------------------------------ public
    def solve(self, target, q_start, *, select: str = "time", absolute: bool = False, top_k: int = 1,
              allow_start_in_collision: bool = False, distinct_threshold: float = 0.1) -> SolveResult:
        """Solve P problems at once.

        Args:
            target: (P, 7) relative poses [x, y, z, qx, qy, qz, qw] of the tool TCP in the
                reference TCP frame; with ``absolute=True``, (P, 2, 7) world TCP poses of
                (reference, tool).
            q_start: (P, dof) current configurations (reference joints first) [rad].
            select: ``"time"`` (smallest time term among successful seeds; ``"pose"`` when the
                objective has no time term), ``"cost"`` (smallest total cost) or ``"pose"``
                (smallest pose error).
            absolute: Absolute mode (the paper's ablation rows A and B).
            top_k: Also return the best ``top_k`` distinct solutions per problem.
            allow_start_in_collision: Warn instead of raising when a start collides.
            distinct_threshold: Two solutions are distinct when their joint vectors differ
                by more than this [rad, max norm].

        Raises:
            ValueError: bad shapes, NaN, non-unit quaternions, a start outside the limits
                or (unless allowed) in collision, an unknown ``select``.
        """
        t0 = time.perf_counter()
        sysm = self.system
        if select not in _SELECT:
            raise InputError(f"select must be one of {sorted(_SELECT)}, got {select!r}")
        if select == "time" and self.time_term is None:
            select = "pose"
        qs = sysm.check_q(q_start, name="q_start")
        tgt = sysm.check_target(target, None, absolute=absolute)
        P = qs.shape[0]
        ndim = len(target.shape) if hasattr(target, "shape") else np.ndim(target)
        if absolute and P > 1 and ndim == 2:
            raise InputError(f"absolute targets for {P} problems must be shaped (P, 2, 7); a (2, 7) target is one "
                             f"(reference, tool) pair: pass it as (1, 2, 7) to use it for every problem")
        if tgt.shape[0] == 1 and P > 1:
            tgt = np.repeat(tgt, P, axis=0)
        t64 = as_numpy(target, name="target").reshape((-1, 2, 7) if absolute else (-1, 7))  # (checked above)
        t64 = np.repeat(t64, P, axis=0) if t64.shape[0] == 1 and P > 1 else t64
        if tgt.shape[0] != P:
            raise InputError(f"target has {tgt.shape[0]} problems but q_start has {P}")
        out = np.any((qs < sysm.lower - 1e-5) | (qs > sysm.upper + 1e-5), axis=1)
        if np.any(out):
            i = int(np.nonzero(out)[0][0])
            bad = np.nonzero((qs[i] < sysm.lower - 1e-5) | (qs[i] > sysm.upper + 1e-5))[0]
            raise InputError(f"q_start row {i} is outside the joint limits at joints "
                             f"{[sysm.joint_names[j] for j in bad]}")
        check_int("top_k", top_k, 1)
        top_k = int(top_k)
        check_bool("allow_start_in_collision", allow_start_in_collision)
        check_real("distinct_threshold", distinct_threshold, what="a finite number >= 0 [rad]")
        fused = self._fused
        cache = fused._buffers if fused is not None else self._buffers
        bufs = cache.get(P)
        if bufs is None:
            self._check_size(P)
            bufs = fused.buffers(P) if fused is not None else cache.setdefault(P, _Buffers(self, P))
        io = getattr(bufs, "io", None)
        if io is None:  # (made with the buffers' first solve)
            io = bufs.io = HostIO(bufs.target, bufs.q_start, self._end(bufs).gathered)
        io.upload(tgt, qs)  # the starts are checked with the results (one readback after the launches)
        if fused is not None:
            fused.run(bufs, int(absolute), _SELECT[select])
        else:  # the seeds are written on the device (seed_rows_kernel)
            self._run(bufs, int(absolute), _SELECT[select])
        g = io.download()
        G = ksel.Gathered
        self._check_starts(g[:, sysm.dof + G.START_MIN_DISTANCE], allow_start_in_collision)
        fin = self._end(bufs)
        res = self._collect(bufs, g, P, top_k, distinct_threshold)
        self._certify(res, t64, absolute)
        counted = g[0, sysm.dof + G.ITERATIONS]
        if fused is not None:
            res.compute_time = time.perf_counter() - t0
            res.info = dict(num_seeds=self.num_seeds, problems=P, objective=self.objective, select=select,
                            absolute=absolute, device=str(self.device), graph="warp" if self.use_graph else "eager",
                            time_line_search=self.line_search_for(fin.seeds), overlap_time_term=False,
                            lbfgs_iterations=self.prune_iters + int(round(counted)),
                            refine_iterations=self.refine_iters, refine_seeds=self._refined_rows(),
                            refine_warmup=self.refine_warmup, prune_seeds=self.prune_seeds,
                            prune_iters=self.prune_iters, prune_spread=self.prune_spread, fused=True,
                            schedule=dict(bufs.schedule_info))
            return res
        wp.synchronize_device(self.device)
        res.compute_time = time.perf_counter() - t0
        res.info = dict(num_seeds=self.num_seeds, problems=P, objective=self.objective, select=select,
                        absolute=absolute, device=str(self.device), graph=self.graph_mode,
                        time_line_search=fin.line_search, overlap_time_term=bufs.overlapped,
                        lbfgs_iterations=self.prune_iters + self._iterations_run(fin, counted),
                        refine_iterations=self.refine_iters, refine_seeds=self._refined_rows(),
                        refine_warmup=self.refine_warmup, prune_seeds=self.prune_seeds, prune_iters=self.prune_iters,
                        prune_spread=self.prune_spread,
                        fused=False)
        return res

    def _refined_rows(self) -> int:
        """Rows a problem the refinement ran on (``info["refine_seeds"]``; 0 without the refinement)."""
        return self.refine_seeds if self.refine_iters > 0 else 0

    def _certify(self, res: SolveResult, target: np.ndarray, absolute: bool) -> None:
        """Success, position and rotation errors of the returned configurations (and of the top-k solutions) from
        float64 FK: a solution the float32 kernels count as within tolerance but float64 does not is not a
        success."""
        pe, re = _pose_errors64(self.system, res.q, target, absolute)
        res.position_error, res.rotation_error = pe, re
        res.success = res.success & (pe <= self.position_tolerance) & (re <= self.rotation_tolerance)
        if res.solutions is not None and res.solutions.shape[1] == 1:  # (top_k=1: the solution is res.q)
            res.solutions_success = res.solutions_success & res.success[:, None]
        elif res.solutions is not None:
            P, k, dof = res.solutions.shape
            pk, rk = _pose_errors64(self.system, res.solutions.reshape(P * k, dof), np.repeat(target, k, axis=0),
                                    absolute)
            ok = (pk <= self.position_tolerance) & (rk <= self.rotation_tolerance)
            res.solutions_success = res.solutions_success & ok.reshape(P, k)

    def _check_size(self, problems: int) -> None:
        """ValueError naming the limit before anything is allocated: more than :data:`MAX_ROWS` rows, or device
        buffers (estimated from the rows, joints, history, particles and line-search trials) larger than the
        device's free memory."""
        S, dof = self.num_seeds, self.system.dof
        R = problems * S
        if R > MAX_ROWS:
            raise InputError(f"{problems} problems x {S} seeds = {R} rows: a solve takes at most {MAX_ROWS} rows "
                             "(fewer seeds, or the problems in several calls)")
        K, N, m = len(self.line_search_scales), self.mppi_particles, self.history
        floats = dof * (12 + 2 * m + 6 + N + K * 9) + 6 * dof * K + 4 * K + 32  # per row, both paths' largest
        need = 4 * R * floats + (64 << 20)
        if self.prune:  # the kept rows' solve of its own (no MPPI buffers)
            need += 4 * problems * self.prune_seeds * (floats - dof * N)
        dev = self.device
        if dev.is_cuda:
            free = int(dev.free_memory)
        else:
            import os

            try:
                free = int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
            except (ValueError, OSError, AttributeError):
                free = 0
        if free and need > free:
            raise InputError(f"{problems} problems x {S} seeds need about {need / 2**30:.1f} GiB of buffers on "
                             f"{dev}, which has {free / 2**30:.1f} GiB free: use fewer seeds or fewer problems a call")

    @staticmethod
    def _check_starts(md0: np.ndarray, allowed: bool) -> None:
        """Raise (or warn, if ``allowed``) when a start's exact minimum distance ``md0`` (P,) [m] is negative."""
        if np.any(md0 < 0):
            msg = (f"q_start rows {np.nonzero(md0 < 0)[0][:10].tolist()} are in collision "
                   f"(min distance {md0.min():.4f} m)")
            if not allowed:
                raise InputError(msg + "; pass allow_start_in_collision=True to solve anyway")
            warnings.warn(msg + "; solving anyway", stacklevel=3)

    @staticmethod
    def _end(bufs):
        """The buffers of a solve's end (the refinement, the selection): the kept rows' with the pruning."""
        return bufs if bufs.pruned is None else bufs.pruned

    def _collect(self, top, g: np.ndarray, P: int, top_k: int, thresh: float) -> SolveResult:
        """The result of the solve on the buffers ``top`` (either path) from ``g``, the gathered results of those
        of its end (S rows a problem; ``kernels.select.gather_best_kernel``); with the pruning ``seed_index`` maps
        back to the seed of the whole solve (``top.kept_rows``)."""
        bufs = self._end(top)
        S, dof = bufs.rows_per_problem, self.system.dof
        G = ksel.Gathered
        col = lambda k: g[:, dof + k]  # noqa: E731
        best = np.rint(col(G.ROW)).astype(np.int64)
        names = ("position", "orientation", "limits", "collision")
        terms = {n: col(G.TERMS + i) for i, n in enumerate(names)}
        terms["time"] = col(G.TIME) if self.time_term is not None else np.zeros(P)
        res = SolveResult(q=g[:, :dof].copy(), success=col(G.SUCCESS) > 0.5, position_error=col(G.POSITION_ERROR),
                          rotation_error=col(G.ROTATION_ERROR), min_distance=col(G.MIN_DISTANCE), cost=col(G.COST),
                          terms=terms, seed_index=best - np.arange(P) * S)
        if bufs is not top:
            res.seed_index = top.kept_rows.numpy()[best].astype(np.int64) - np.arange(P) * self.num_seeds
        if top_k > 1:
            q_all = bufs.q.numpy()
            metric = bufs.metric.numpy().reshape(P, S)
            succ = bufs.success.numpy().reshape(P, S).astype(bool)
            qq = q_all.reshape(P, S, -1)
            sols = np.empty((P, top_k, qq.shape[2]))
            ssucc = np.zeros((P, top_k), dtype=bool)
            smet = np.full((P, top_k), np.inf)
            for p in range(P):
                chosen = []
                for i in np.argsort(metric[p], kind="stable"):
                    if all(np.max(np.abs(qq[p, i] - qq[p, c])) > thresh for c in chosen):
                        chosen.append(i)
                        if len(chosen) == top_k:
                            break
                for k in range(top_k):
                    i = chosen[k] if k < len(chosen) else chosen[0]
                    sols[p, k] = qq[p, i]
                    ssucc[p, k] = succ[p, i] and k < len(chosen)
                    smet[p, k] = metric[p, i]
            res.solutions, res.solutions_success, res.solutions_metric = sols, ssucc, smet
        else:  # the selected solution is the one best solution
            res.solutions, res.solutions_success = res.q[:, None].copy(), res.success[:, None].copy()
            res.solutions_metric = col(G.METRIC)[:, None]
        return res
