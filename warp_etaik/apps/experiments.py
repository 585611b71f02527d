"""The paper's three experiments as configurations: their defaults and the paper's numbers, the options of a run
(:class:`EvalConfig`), the instances each solves and the rows of its table (:class:`RowSpec`, :class:`RowResult`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

__all__ = ["EXPERIMENTS", "EvalConfig", "PAPER"]


EXPERIMENTS = ("general", "ablation", "collision")
#: ``--oracle``: compute the instances the oracle cache lacks / require every instance in it / no oracle column.
ORACLE_MODES = ("compute", "cached", "off")


#: per-experiment defaults (full size)
DEFAULTS = {
    # general: each row's solver at its defaults (lbfgs_iters None: 35 L-BFGS + 35 refining iterations with a time
    # term, 100 for the distance rows)
    "general": dict(system="dual_franka", enable=(), instances=10_000, seeds=(20, 2000, 200_000), lbfgs_iters=None),
    "ablation": dict(system="ur5_iiwa", enable=("viewpoint_sphere",), instances=100, seeds=(4096,), lbfgs_iters=120),
    "collision": dict(system="ur5_iiwa", enable=("viewpoint_sphere",), instances=100, seeds=(4096,),
                      lbfgs_iters=120),
}


#: the paper's numbers (RTX 4090; /work/shared/reference/FACTS.md section 1)
PAPER = {
    "general": {
        # row key -> exec time [s], joint distance [rad^2], compute [ms], success [%]
        "conventional": dict(label="Pick-IK-1", exec_time=2.347, joint_distance=5.50, compute_ms=15.78, success=99.5),
        "eta-distance-20": dict(label="ETA-IK-20 surrogate dist.", exec_time=2.073, joint_distance=4.71,
                                compute_ms=59.40, success=100.0),
        "eta-mlp-20": dict(label="ETA-IK-20 est. time", exec_time=2.055, joint_distance=4.73, compute_ms=95.77,
                           success=100.0),
        "eta-distance-2000": dict(label="ETA-IK-2k surrogate dist.", exec_time=1.963, joint_distance=4.33,
                                  compute_ms=62.48, success=100.0),
        "eta-mlp-2000": dict(label="ETA-IK-2k est. time", exec_time=1.926, joint_distance=4.33, compute_ms=99.70,
                             success=100.0),
        "eta-mlp-200000": dict(label="ETA-IK-200k est. time", exec_time=1.892, joint_distance=4.28,
                               compute_ms=980.23, success=100.0),
        "_pick_ik_256": dict(label="Pick-IK-256 threads", exec_time=None, joint_distance=None, compute_ms=833.46,
                             success=0.0),
    },
    "ablation": {  # exec time [s], position error [mm], success [%]
        "reference": dict(exec_time=2.71, error_mm=0.0, success=None),
        "A": dict(exec_time=2.618, error_mm=0.4, success=100.0),
        "B": dict(exec_time=2.363, error_mm=0.2, success=100.0),
        "C": dict(exec_time=2.477, error_mm=2.2, success=98.0),
        "D": dict(exec_time=2.053, error_mm=1.6, success=100.0),
        "E": dict(exec_time=2.450, error_mm=0.3, success=100.0),
        "F": dict(exec_time=2.807, error_mm=0.3, success=100.0),
    },
    "collision": {  # TOPPRA time [s], TrajOpt time [s], position error [mm], success [%]
        "reference": dict(exec_time=2.483, exec_time_cf=3.522, error_mm=0.0, success=None),
        "C": dict(exec_time=2.4529, exec_time_cf=3.513, error_mm=1.6, success=100.0),
        "G": dict(exec_time=2.394, exec_time_cf=3.40, error_mm=2.0, success=100.0),
    },
}


#: the paper's headline ratios (issue #6)
PAPER_HEADLINE = {
    "general": dict(value=1.926 / 2.347, what="ETA-IK-2k with the time model / single-seed conventional IK, "
                                               "mean TOPPRA time"),
    "ablation": dict(value=2.053 / 2.71, what="(D) relative + time model + best time / reference q_target, "
                                               "mean TOPPRA time"),
    "collision": dict(value=3.40 / 3.513, what="(G) collision-aware model / (C) distance surrogate, "
                                                "mean collision-free trajectory time"),
}


_PREFIX_STABLE_BLOCK = 64  # instances are sampled in blocks, so instance i does not depend on --instances


@dataclass(frozen=True)
class EvalConfig:
    """Options of one evaluation run (the CLI's flags); ``None`` means the experiment's default.

    Attributes:
        experiment: ``general``, ``ablation`` or ``collision``.
        instances: IK instances (default 10,000 / 100 / 100).
        seeds: ETA-IK seed counts (general: several; ablation and collision: one).
        lbfgs_iters, mppi_iters: Solver iterations (default: general the solver's own, 35 L-BFGS for time objectives
            and 100 for the distance surrogate; ablation / collision 120, the paper's; 4 MPPI).
        refine_iters: The refinement iterations of the ETA-IK rows with a time objective (``Solver(refine_iters=...)``;
            ``None``: the solver's default; the distance rows have no tie-breaker to release and keep theirs, none).
        refine_seeds: Rows a problem the refinement runs on (``Solver(refine_seeds=...)``; ``None``: the solver's).
        refine_warmup: With ``refine_seeds``, the refinement's iterations on every row before the pick
            (``Solver(refine_warmup=...)``; default 0).
        prune_seeds, prune_iters, prune_spread: ETA-IK rows of more seeds keep each instance's best
            ``prune_seeds`` after ``prune_iters`` L-BFGS iterations, a fraction ``prune_spread`` of them a fixed
            spread of the seeds (``Solver(prune_seeds=..., prune_iters=..., prune_spread=...)``; ``None``: no
            pruning).
        objectives: ETA-IK objectives of the ``general`` experiment.
        newton_seeds: Seed counts of the ``newton.ik`` rows (``general``; empty: no Newton rows).
        newton_iters: LM iterations of ``newton.ik``.
        distance_weight, time_weight: Weight of the distance surrogate [1/s^2] and of the time
            terms [1/s] (the paper's 250 and 500).
        position_tolerance, rotation_tolerance: Success thresholds [m], [rad].
        model: Time-model checkpoint of the ``mlp`` rows (default: the bundled TOPPRA model).
        collision_model: Checkpoint of row (G) (default: the bundled collision-aware model, else
            the bundled TOPPRA model, which the report then says).
        latency_queries: Single-query solves per row for the per-query compute time (0: use the
            batched solves only).
        max_rows: Largest problems x seeds of one solve call.
        large_seeds, large_instances: Seed thresholds and instance counts, pairwise: rows with more
            than ``large_seeds[k]`` seeds are evaluated on the first ``large_instances[k]`` instances
            only (the smallest that applies; the table's ``n`` says so).
        trajopt_seeds, trajopt_iters: Settings of the collision-free planner (``collision``).
        workers: TOPP-RA / planner processes (``None``: all cores).
        device: Warp device; seed: seed of the instances and of the solvers; out: output folder.
        resume: Keep the finished rows of an interrupted run in ``out`` (its ``results.json`` must
            have the same settings) and run only the rest.
        progress: Progress bars (one per row, on stderr); log: progress lines (one per finished row).
        threads: torch CPU threads for the MLP rows (``None``: :func:`~warp_etaik.utils.torch_threads_for` of
            each solve's problems x seeds).
        oracle: The oracle column (:mod:`warp_etaik.apps.oracle`): ``"compute"`` (solve the instances the cache
            lacks and add them), ``"cached"`` (every instance must be in the cache, else an error) or ``"off"``.
        oracle_seeds, oracle_iters, oracle_refine_iters, oracle_top_k: Seeds, most L-BFGS iterations (with early
            exit), refinement iterations (without the distance tie-breaker) and distinct solutions re-timed by
            TOPP-RA of the oracle's solve.
        oracle_cache: The oracle's cache file (default ``<out>/oracle.json``).
        oracle_instances: The oracle on the first this many instances only (``None``: all); the gap of a row is then
            over those.
    """

    experiment: str = "general"
    instances: int | None = None
    seeds: tuple[int, ...] | None = None
    lbfgs_iters: int | None = None
    refine_iters: int | None = None
    refine_seeds: int | None = None
    refine_warmup: int = 0
    prune_seeds: int | None = None
    prune_iters: int = 5  # warp_etaik.PRUNE_ITERS
    prune_spread: float = 0.5  # warp_etaik.PRUNE_SPREAD
    mppi_iters: int = 4
    objectives: tuple[str, ...] = ("distance", "closed_form", "mlp")
    newton_seeds: tuple[int, ...] = (1, 2000)
    newton_iters: int = 32
    distance_weight: float = 250.0
    time_weight: float = 500.0
    position_tolerance: float = 1e-3
    rotation_tolerance: float = 1e-2
    model: str | None = None
    collision_model: str | None = None
    latency_queries: int = 10
    max_rows: int = 200_000
    large_seeds: tuple[int, ...] = (20_000,)
    large_instances: tuple[int, ...] = (100,)
    trajopt_seeds: int = 8
    trajopt_iters: int = 100
    workers: int | None = None
    device: str | None = None
    seed: int = 0
    out: str | None = None
    progress: bool = True
    resume: bool = False
    log: bool = True
    threads: int | None = None
    oracle: str = "compute"
    oracle_seeds: int = 200_000
    oracle_iters: int = 1000
    oracle_refine_iters: int = 100
    oracle_top_k: int = 32
    oracle_cache: str | None = None
    oracle_instances: int | None = None


@dataclass
class RowSpec:
    key: str
    label: str
    kind: str  # "reference" | "eta" | "newton"
    objective: str = "none"
    seeds: int = 1
    select: str = "time"
    absolute: bool = False
    model: str | None = None  # "time" | "collision" for mlp rows
    include_start: bool = True
    note: str = ""


@dataclass
class RowResult:
    spec: RowSpec
    n: int
    q: np.ndarray
    success: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    min_distance: np.ndarray
    within_limits: np.ndarray
    exec_time: np.ndarray
    joint_distance: np.ndarray
    weighted_distance: np.ndarray
    latency: list = field(default_factory=list)
    batch_times: list = field(default_factory=list)  # (seconds, problems) per solve call
    extra: dict = field(default_factory=dict)
    cf_time: np.ndarray | None = None
    cf_success: np.ndarray | None = None
    cf_method: list | None = None


# ---------------------------------------------------------------------- configuration
def _model_path(name_or_path: str, flag: str = "--model") -> str:
    """The checkpoint file of ``--model`` / ``--collision-model``: a file, or a bundled model's name (as
    ``warp-etaik scan --model`` takes, e.g. ``ur5_iiwa-toppra``); ``ValueError`` naming the flag otherwise."""
    from ..time import bundled_model_names, bundled_model_path

    if os.path.isfile(name_or_path):
        return name_or_path
    bundled = bundled_model_path(name_or_path) if os.sep not in name_or_path else None
    if bundled is None:
        raise ValueError(f"{flag}: no such file {name_or_path!r}, nor a bundled model of that name "
                         f"({', '.join(bundled_model_names())})")
    return bundled


def resolve_config(cfg: EvalConfig) -> EvalConfig:
    """Fill experiment defaults and validate; raises ``ValueError`` with a clear message."""
    from ..utils import warp_device

    if cfg.experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {cfg.experiment!r}; choose one of {', '.join(EXPERIMENTS)}")
    d = DEFAULTS[cfg.experiment]
    seeds = tuple(int(s) for s in (cfg.seeds if cfg.seeds else d["seeds"]))
    new = dict(
        instances=d["instances"] if cfg.instances is None else int(cfg.instances),
        seeds=seeds,
        lbfgs_iters=d["lbfgs_iters"] if cfg.lbfgs_iters is None else int(cfg.lbfgs_iters),
        out=cfg.out or os.path.join("evaluate_out", cfg.experiment),
    )
    if new["instances"] < 1:
        raise ValueError(f"--instances must be >= 1, got {new['instances']}")
    if not seeds or any(s < 1 for s in seeds):
        raise ValueError(f"--seeds must be positive integers, got {list(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds has repeated counts: {list(seeds)}")
    if cfg.experiment != "general" and len(seeds) != 1:
        raise ValueError(f"--seeds takes one seed count for --experiment {cfg.experiment}, got {list(seeds)}")
    if (new["lbfgs_iters"] is not None and new["lbfgs_iters"] < 0) or cfg.mppi_iters < 0 or cfg.newton_iters < 1 or (
            cfg.refine_iters is not None and int(cfg.refine_iters) < 0) or (
            cfg.refine_seeds is not None and int(cfg.refine_seeds) < 1) or int(cfg.refine_warmup) < 0:
        raise ValueError("--iters, --refine-iters, --refine-warmup and --mppi-iters must be >= 0, --newton-iters and "
                         "--refine-seeds >= 1")
    if cfg.refine_warmup:
        from .. import REFINE_ITERS

        refine = REFINE_ITERS if cfg.refine_iters is None else int(cfg.refine_iters)
        if cfg.refine_seeds is None:
            raise ValueError("--refine-warmup applies with --refine-seeds only (without it every row is refined)")
        if int(cfg.refine_warmup) >= refine:
            raise ValueError(f"--refine-warmup ({cfg.refine_warmup}) must be less than the refinement's iterations "
                             f"({refine}, --refine-iters)")
    if (cfg.prune_seeds is not None and int(cfg.prune_seeds) < 1) or int(cfg.prune_iters) < 0:
        raise ValueError("--prune-seeds must be >= 1 and --prune-iters >= 0")
    spread = float(cfg.prune_spread)
    if not (0.0 <= spread <= 1.0):  # (NaN too)
        raise ValueError(f"--prune-spread must be a fraction in [0, 1], got {cfg.prune_spread}")
    if cfg.prune_seeds is None:
        # (change no row: kept at the values reports written before these settings have, as resumes compare them)
        new["prune_iters"] = EvalConfig.prune_iters
        new["prune_spread"] = 0.0
    else:
        # the L-BFGS iterations of the rows: --iters, else the solver's fewest default (35, for time objectives)
        first = 35 if new["lbfgs_iters"] is None else int(new["lbfgs_iters"])
        if int(cfg.prune_iters) >= first:
            raise ValueError(f"--prune-iters ({cfg.prune_iters}) must be less than the L-BFGS iterations ({first}, "
                             "--iters): the kept seeds need iterations of their own")
    if any(int(s) < 1 for s in cfg.newton_seeds):
        raise ValueError(f"--newton-seeds must be positive integers, got {list(cfg.newton_seeds)}")
    bad = [o for o in cfg.objectives if o not in ("distance", "closed_form", "mlp")]
    if bad or not cfg.objectives:
        raise ValueError(f"--objectives must be among distance, closed_form, mlp, got {list(cfg.objectives)}")
    for name in ("latency_queries", "trajopt_seeds", "trajopt_iters"):
        if int(getattr(cfg, name)) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0")
    if int(cfg.max_rows) < 1:
        raise ValueError("--max-rows must be >= 1")
    large_s, large_n = (tuple(int(v) for v in np.atleast_1d(x)) for x in (cfg.large_seeds, cfg.large_instances))
    if len(large_s) != len(large_n) or any(v < 1 for v in large_s + large_n):
        raise ValueError(f"--large-seeds and --large-instances take the same number of positive integers, "
                         f"got {list(large_s)} and {list(large_n)}")
    new["large_seeds"], new["large_instances"] = large_s, large_n
    if cfg.oracle not in ORACLE_MODES:
        raise ValueError(f"--oracle must be one of {', '.join(ORACLE_MODES)}, got {cfg.oracle!r}")
    if int(cfg.oracle_seeds) < 1 or int(cfg.oracle_iters) < 0 or int(cfg.oracle_refine_iters) < 0 or int(
            cfg.oracle_top_k) < 1 or (cfg.oracle_instances is not None and int(cfg.oracle_instances) < 1):
        raise ValueError("--oracle-seeds, --oracle-top-k and --oracle-instances must be >= 1 and --oracle-iters, "
                         "--oracle-refine-iters >= 0")
    new["oracle_cache"] = cfg.oracle_cache or os.path.join(new["out"], "oracle.json")
    if cfg.trajopt_seeds < 1 and cfg.experiment == "collision":
        raise ValueError("--trajopt-seeds must be >= 1")
    if cfg.workers is not None and int(cfg.workers) < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    if not (cfg.position_tolerance > 0 and cfg.rotation_tolerance > 0):
        raise ValueError("tolerances must be positive")
    if not (cfg.distance_weight >= 0 and cfg.time_weight >= 0):
        raise ValueError("weights must be >= 0")
    if cfg.collision_model and cfg.experiment != "collision":
        raise ValueError("--collision-model applies to --experiment collision only")
    for name, p in (("--model", cfg.model), ("--collision-model", cfg.collision_model)):
        if p is not None:
            _model_path(p, name)
    from ..utils import check_threads

    check_threads(cfg.threads)
    warp_device(cfg.device, what="--device")
    from dataclasses import replace

    return replace(cfg, **new)


def _command_line(cfg: EvalConfig) -> str:
    parts = ["warp-etaik evaluate", f"--experiment {cfg.experiment}", f"--instances {cfg.instances}",
             "--seeds " + " ".join(map(str, cfg.seeds)), f"--mppi-iters {cfg.mppi_iters}"]
    if cfg.lbfgs_iters is not None:
        parts.insert(4, f"--iters {cfg.lbfgs_iters}")
    if cfg.refine_iters is not None:
        parts.append(f"--refine-iters {cfg.refine_iters}")
    if cfg.refine_seeds is not None:
        parts.append(f"--refine-seeds {cfg.refine_seeds}")
    if cfg.refine_warmup:
        parts.append(f"--refine-warmup {cfg.refine_warmup}")
    if cfg.prune_seeds is not None:
        parts.append(f"--prune-seeds {cfg.prune_seeds} --prune-iters {cfg.prune_iters} "
                     f"--prune-spread {cfg.prune_spread:g}")
    if cfg.experiment == "general":
        parts += ["--objectives " + " ".join(cfg.objectives),
                  "--newton-seeds " + " ".join(map(str, cfg.newton_seeds)), f"--newton-iters {cfg.newton_iters}"]
    if cfg.experiment == "collision":
        parts += [f"--trajopt-seeds {cfg.trajopt_seeds}", f"--trajopt-iters {cfg.trajopt_iters}"]
    for flag, v in (("--model", cfg.model), ("--collision-model", cfg.collision_model), ("--device", cfg.device),
                    ("--workers", cfg.workers)):
        if v is not None:
            parts.append(f"{flag} {v}")
    if cfg.oracle == "off":
        parts.append("--no-oracle")
    else:
        parts += [f"--oracle {cfg.oracle}", f"--oracle-seeds {cfg.oracle_seeds}", f"--oracle-iters {cfg.oracle_iters}",
                  f"--oracle-refine-iters {cfg.oracle_refine_iters}",
                  f"--oracle-top-k {cfg.oracle_top_k}", f"--oracle-cache {cfg.oracle_cache}"]
        if cfg.oracle_instances is not None:
            parts.append(f"--oracle-instances {cfg.oracle_instances}")
    parts += [f"--latency-queries {cfg.latency_queries}", f"--seed {cfg.seed}", f"--out {cfg.out}"]
    return " ".join(parts)


# ---------------------------------------------------------------------- instances
def _block_samples(system, n: int, seed: int, stream: int) -> np.ndarray:
    """(n, dof) collision-free samples; instance i depends only on (seed, stream, i)."""
    out, got, b = [], 0, 0
    while got < n:
        s = int(np.random.SeedSequence([int(seed), int(stream), b]).generate_state(1)[0])
        blk = system.sample_configurations(_PREFIX_STABLE_BLOCK, seed=s)
        out.append(blk)
        got += len(blk)
        b += 1
    return np.concatenate(out)[:n]


def make_instances(system, cfg: EvalConfig, log) -> dict:
    """Seeded instances of an experiment: ``q0``, ``q_target``, relative ``target`` (and
    ``target_absolute`` (n, 2, 7) world TCP poses of (reference, tool); ``views`` for ``collision``)."""
    n = cfg.instances
    q0 = _block_samples(system, n, cfg.seed, 1)
    inst = dict(seed=cfg.seed, q0=q0)
    if cfg.experiment != "collision":
        qt = _block_samples(system, n, cfg.seed, 2)
        inst.update(q_target=qt, target=system.relative_pose(qt))
    else:
        inst.update(_viewpoint_instances(system, cfg, q0, log))
    ref, tool = system.fk(inst["q_target"])
    inst["target_absolute"] = np.stack([ref, tool], axis=1)
    return inst


def _viewpoint_instances(system, cfg: EvalConfig, q0: np.ndarray, log) -> dict:
    """Object-centric views (on a 70-degree cap around the held object, 0.45 m standoff, looking at
    its centre, each with a random roll about the viewing axis) as relative targets; the reference
    configuration of a view is a pose-only IK solution from random seeds (independent of ``q0``).
    Views the pose-only solve cannot reach are dropped and more views drawn."""
    from .. import Solver
    from ..utils import matrix_to_pose, pose_to_matrix
    from .viewpoints import sphere_views

    n = cfg.instances
    rng = np.random.default_rng([int(cfg.seed), 3])
    ref_solver = Solver(system, objective="none", num_seeds=64, mppi_iters=cfg.mppi_iters,
                        lbfgs_iters=max(cfg.lbfgs_iters or 0, 50), device=cfg.device, seed=cfg.seed + 17,
                        include_start=False, position_tolerance=cfg.position_tolerance,
                        rotation_tolerance=cfg.rotation_tolerance)
    for k in (2, 4, 8):
        m = k * n + 8
        views = sphere_views(m, standoff=0.45, cap_angle=math.radians(70.0))
        roll = rng.uniform(-math.pi, math.pi, size=m)
        rz = np.tile(np.eye(4), (m, 1, 1))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = np.cos(roll), -np.sin(roll), np.sin(roll), np.cos(roll)
        views = matrix_to_pose(pose_to_matrix(views) @ rz)
        # a random start per view: the reference solve ignores it (include_start=False) but needs one
        starts = _block_samples(system, m, cfg.seed, 4)
        qt, ok = [], []
        chunk = max(1, cfg.max_rows // ref_solver.num_seeds)
        for i in range(0, m, chunk):
            res = ref_solver.solve(views[i:i + chunk], starts[i:i + chunk], select="pose")
            qt.append(res.q)
            ok.append(res.success)
        qt, ok = np.concatenate(qt), np.concatenate(ok)
        keep = np.nonzero(ok)[0]
        if len(keep) >= n:
            keep = keep[:n]
            log(f"  views: {len(keep)} reachable of the first {keep[-1] + 1} drawn")
            return dict(views=views[keep], target=views[keep], q_target=qt[keep], view_index=keep)
    raise RuntimeError(f"only {len(keep)} of {m} object-centric views were reachable; cannot build {n} instances")


# ---------------------------------------------------------------------- rows
def row_specs(cfg: EvalConfig, collision_aware: bool) -> list[RowSpec]:
    """The rows of an experiment, in table order."""
    ref = RowSpec("reference", "reference q_target", "reference")
    conv = RowSpec("conventional", "conventional IK, 1 seed (dist.)", "eta", "distance", 1, "cost",
                   note="single seed = q0, joint-distance term (the paper's Pick-IK-1 role)")
    if cfg.experiment == "general":
        rows = [ref, conv]
        for s in cfg.newton_seeds:
            seeds = "one seed, the start q0" if s == 1 else f"{s} seeds from Newton's Roberts low-discrepancy sampler"
            rows.append(RowSpec(f"newton-{s}", f"newton.ik LM, {s} seed{'s' if s > 1 else ''}", "newton", seeds=s,
                                note=f"Newton's Levenberg-Marquardt IK from {seeds}, relative-pose objective, "
                                     "no collision cost"))
        names = {"distance": "dist.", "closed_form": "closed form", "mlp": "MLP"}
        for s in cfg.seeds:
            for obj in cfg.objectives:
                rows.append(RowSpec(f"eta-{obj}-{s}", f"ETA-IK-{_short(s)} {names[obj]}", "eta", obj, s, "time",
                                    model="time" if obj == "mlp" else None))
        return rows
    s = cfg.seeds[0]
    if cfg.experiment == "ablation":
        return [
            ref,
            RowSpec("A", "(A) Abs. TCP + surrogate dist.", "eta", "distance", s, "cost", absolute=True),
            RowSpec("B", "(B) Abs. TCP + est. time + best time", "eta", "mlp", s, "time", absolute=True,
                    model="time"),
            RowSpec("C", "(C) Relative + surrogate dist.", "eta", "distance", s, "cost"),
            RowSpec("D", "(D) Relative + est. time + best time", "eta", "mlp", s, "time", model="time"),
            RowSpec("E", "(E) Relative + est. time + best cost", "eta", "mlp", s, "cost", model="time"),
            RowSpec("F", "(F) Relative + est. time + best pose", "eta", "mlp", s, "pose", model="time"),
            RowSpec("D-cf", "(D') Relative + closed-form time + best time", "eta", "closed_form", s, "time",
                    note="not in the paper: the exact straight-line time instead of the MLP"),
            conv,
        ]
    rows = [
        ref,
        RowSpec("C", "(C) Rel. + sur. dist.", "eta", "distance", s, "cost"),
        RowSpec("G", "(G) Rel. + est. T. (col. free)" if collision_aware else "(G) Rel. + est. T. (TOPPRA model)",
                "eta", "mlp", s, "time", model="collision",
                note="" if collision_aware else "fallback: no collision-aware checkpoint, the TOPPRA model is used"),
    ]
    if collision_aware:
        rows.append(RowSpec("D", "(D) Rel. + est. T. (TOPPRA model)", "eta", "mlp", s, "time", model="time",
                            note="not in the paper: the straight-line model, to separate the collision awareness"))
    rows.append(conv)
    return rows


def _short(s: int) -> str:
    if s >= 1000 and s % 1000 == 0:
        return f"{s // 1000}k"
    return str(s)


def _n_for(spec: RowSpec, cfg: EvalConfig) -> int:
    n = cfg.instances
    for s, m in zip(cfg.large_seeds, cfg.large_instances, strict=True):
        if spec.seeds > s:
            n = min(n, m)
    return n
