"""The paper's evaluation as one command: ``warp-etaik evaluate --experiment general|ablation|collision``.

Three experiments, each on seeded random instances that are saved with the results:

- ``general`` (the paper's Table exp_3): ``dual_franka``, no obstacles; a random collision-free
  start ``q0`` and the relative pose of a random collision-free ``q_target`` as target. Rows: the
  reference configuration ``q_target``; conventional single-seed IK from ``q0`` with a
  joint-distance term (the Pick-IK-1 role); Newton's ``newton.ik`` Levenberg-Marquardt on the same
  relative-pose objective with one seed and with many; ETA-IK with the ``distance``,
  ``closed_form`` and ``mlp`` objectives at each requested seed count.
- ``ablation`` (Table exp_1): ``ur5_iiwa`` with the tables, the LiDAR and the viewpoint sphere;
  rows (A)-(F): absolute vs relative target, distance surrogate vs time model, selection of the
  best seed by time / cost / pose.
- ``collision`` (Table exp_2): ``ur5_iiwa`` with object-centric viewpoint targets (views on a
  sphere around the held object, looking at it); (C) the distance surrogate against (G) a
  collision-aware time model, timed after TOPPRA and after collision-free trajectory generation.

Columns: mean execution time after TOPPRA of the straight move ``q0 -> q`` (and of the
collision-free planner's trajectory for ``collision``), joint distance, compute time per query
(median of single-query solves, and per query of the batched solves), success rate and mean
position error. Success = within the position / rotation tolerance of the row's own target,
within the joint limits and collision-free on the sphere model, checked on the host in float64
for every row alike. Means of times, distances and errors are over each row's successful
instances; the headline ratios compare two rows on the instances both solved.

Outputs in ``--out``: ``results.md`` (tables shaped like the paper's, the paper's numbers beside
ours), ``results.json`` (settings, the instances, every per-instance number including the
solutions ``q``; rewritten after every row, ``"complete": false`` until the end),
``exec_time_distribution.png`` and ``paper_comparison.png``. Every file is written atomically.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..utils import atomic_write, json_safe, write_json

__all__ = ["EXPERIMENTS", "EvalConfig", "PAPER", "add_evaluate_arguments", "evaluate", "run_evaluate"]

EXPERIMENTS = ("general", "ablation", "collision")

#: per-experiment defaults (full size)
DEFAULTS = {
    "general": dict(system="dual_franka", enable=(), instances=10_000, seeds=(20, 2000, 200_000), lbfgs_iters=100),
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
        lbfgs_iters, mppi_iters: Solver iterations (default 100 / 120 / 120 L-BFGS, 4 MPPI).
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
        threads: torch CPU threads for the MLP rows (``None``: :func:`~warp_etaik.threads.torch_threads_for` of
            each solve's problems x seeds).
    """

    experiment: str = "general"
    instances: int | None = None
    seeds: tuple[int, ...] | None = None
    lbfgs_iters: int | None = None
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


# ---------------------------------------------------------------------- small helpers
def _mean(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else math.nan


def _fmt(v, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


def _versions() -> dict:
    from importlib import metadata

    out = dict(python=platform.python_version())
    for key, dist in (("warp", "warp-lang"), ("newton", "newton"), ("torch", "torch"), ("toppra", "toppra"),
                      ("numpy", "numpy"), ("warp_etaik", "warp-etaik")):
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


def _device_name(device) -> str:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return f"{d.name} ({d.alias})"
    return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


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
    if new["lbfgs_iters"] < 0 or cfg.mppi_iters < 0 or cfg.newton_iters < 1:
        raise ValueError("--iters and --mppi-iters must be >= 0 and --newton-iters >= 1")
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
             "--seeds " + " ".join(map(str, cfg.seeds)), f"--iters {cfg.lbfgs_iters}", f"--mppi-iters {cfg.mppi_iters}"]
    if cfg.experiment == "general":
        parts += ["--objectives " + " ".join(cfg.objectives),
                  "--newton-seeds " + " ".join(map(str, cfg.newton_seeds)), f"--newton-iters {cfg.newton_iters}"]
    if cfg.experiment == "collision":
        parts += [f"--trajopt-seeds {cfg.trajopt_seeds}", f"--trajopt-iters {cfg.trajopt_iters}"]
    for flag, v in (("--model", cfg.model), ("--collision-model", cfg.collision_model), ("--device", cfg.device),
                    ("--workers", cfg.workers)):
        if v is not None:
            parts.append(f"{flag} {v}")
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
                        lbfgs_iters=max(cfg.lbfgs_iters, 50), device=cfg.device, seed=cfg.seed + 17,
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


def _check_rows(system, spec: RowSpec, q: np.ndarray, inst: dict, cfg: EvalConfig, n: int) -> dict:
    """Host-side float64 success check of a row's solutions against its own target."""
    from ..utils import pose_to_matrix, rotation_log

    def err(x, t):
        a, b = pose_to_matrix(x), pose_to_matrix(t)
        pe = np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)
        re = np.linalg.norm(rotation_log(np.swapaxes(b[:, :3, :3], 1, 2) @ a[:, :3, :3]), axis=1)
        return pe, re

    if spec.absolute:
        ref, tool = system.fk(q, device=cfg.device)
        tgt = inst["target_absolute"][:n]
        (p1, r1), (p2, r2) = err(ref, tgt[:, 0]), err(tool, tgt[:, 1])
        pe, re = np.maximum(p1, p2), np.maximum(r1, r2)
    else:
        pe, re = err(system.relative_pose(q, device=cfg.device), inst["target"][:n])
    md = system.min_distance(q, device=cfg.device)
    lim = system.within_limits(q, tol=1e-5)
    ok = (pe <= cfg.position_tolerance) & (re <= cfg.rotation_tolerance) & lim & (md >= 0.0)
    return dict(success=ok, position_error=pe, rotation_error=re, min_distance=md, within_limits=lim)


def _plan_steps(bar, steps: int) -> None:
    """Add ``steps`` to the total of a row's progress bar (``None`` or disabled: nothing)."""
    if bar is not None and not bar.disable:
        bar.total = (bar.total or 0) + steps
        bar.refresh()


@contextlib.contextmanager
def _step(bar, what: str):
    """One step of a row's progress bar: ``what`` is shown while it runs."""
    if bar is not None:
        bar.set_postfix_str(what)
    yield
    if bar is not None:
        bar.update(1)


def _make_result(system, spec, q, inst, cfg, n, bar=None, **kw) -> RowResult:
    chk = _check_rows(system, spec, q, inst, cfg, n)
    q0 = inst["q0"][:n]
    from ..time import toppra_times

    _plan_steps(bar, 1)
    with _step(bar, f"TOPPRA times of {n} moves"):
        t = toppra_times(q0, q, system, workers=cfg.workers)
    dq = q - q0
    return RowResult(spec=spec, n=n, q=q, exec_time=t, joint_distance=np.sum(dq ** 2, axis=1),
                     weighted_distance=np.sum((dq / system.velocity_limits) ** 2, axis=1), **chk, **kw)


def _n_for(spec: RowSpec, cfg: EvalConfig) -> int:
    n = cfg.instances
    for s, m in zip(cfg.large_seeds, cfg.large_instances, strict=True):
        if spec.seeds > s:
            n = min(n, m)
    return n


def _run_eta(system, spec: RowSpec, inst: dict, cfg: EvalConfig, models: dict, log, bar=None) -> RowResult:
    from .. import Solver, Weights
    from ..utils import torch_threads

    n = _n_for(spec, cfg)
    w = Weights().with_(time=cfg.distance_weight if spec.objective == "distance" else cfg.time_weight)
    model = models.get(spec.model) if spec.model else None
    solver = Solver(system, objective=spec.objective, time_model=model, num_seeds=spec.seeds,
                    mppi_iters=cfg.mppi_iters, lbfgs_iters=cfg.lbfgs_iters, weights=w, device=cfg.device,
                    seed=cfg.seed, include_start=spec.include_start, position_tolerance=cfg.position_tolerance,
                    rotation_tolerance=cfg.rotation_tolerance)
    tgt = inst["target_absolute"] if spec.absolute else inst["target"]
    q0 = inst["q0"]

    def solve(i, j):  # torch's threads: --threads, else the library's choice for the MLP's rows
        with torch_threads(cfg.threads, rows=(j - i) * spec.seeds if spec.objective == "mlp" else None):
            return solver.solve(tgt[i:j], q0[i:j], select=spec.select, absolute=spec.absolute)

    chunk = max(1, min(n, cfg.max_rows // spec.seeds))
    n_lat = min(cfg.latency_queries, n) if chunk > 1 else 0
    _plan_steps(bar, 1 + n_lat + math.ceil(n / chunk))
    with _step(bar, "warm-up solve"):
        solve(0, 1)  # warm-up: kernel compilation and buffers, not timed
    latency = []
    for i in range(n_lat):
        with _step(bar, f"single-query solve {i + 1} of {n_lat}"):
            latency.append(solve(i, i + 1).compute_time)
    qs, solver_ok, time_term, batch = [], [], [], []
    for i in range(0, n, chunk):
        with _step(bar, f"solve of instances {i}-{min(n, i + chunk) - 1}"):
            r = solve(i, min(n, i + chunk))
        qs.append(r.q)
        solver_ok.append(r.success)
        time_term.append(r.terms["time"])
        batch.append((r.compute_time, len(r.q)))
    if chunk == 1:
        latency = [b[0] for b in batch]
    extra = dict(solver_success=np.concatenate(solver_ok), time_term=np.concatenate(time_term))
    return _make_result(system, spec, np.concatenate(qs), inst, cfg, n, bar, latency=latency, batch_times=batch,
                        extra=extra)


def _run_newton(system, spec: RowSpec, inst: dict, cfg: EvalConfig, log, bar=None) -> RowResult:
    from .baselines import NewtonRelativeIK

    n = _n_for(spec, cfg)
    chunk = max(1, min(n, cfg.max_rows // spec.seeds))
    tgt, q0 = inst["target"], inst["q0"]
    n_lat = min(cfg.latency_queries, n) if chunk > 1 else 0
    _plan_steps(bar, 1 + math.ceil(n / chunk) + (1 + n_lat if n_lat else 0))
    ik = NewtonRelativeIK(system, num_seeds=spec.seeds, iterations=cfg.newton_iters, problems=chunk,
                          device=cfg.device)
    with _step(bar, "warm-up solve"):
        ik.solve(np.repeat(tgt[:1], chunk, axis=0), np.repeat(q0[:1], chunk, axis=0))
    qs, batch = [], []
    for i in range(0, n, chunk):
        j = min(n, i + chunk)
        pad = chunk - (j - i)  # Newton preallocates for a fixed problem count: pad the last batch
        t_in = np.concatenate([tgt[i:j], np.repeat(tgt[j - 1:j], pad, axis=0)])
        q_in = np.concatenate([q0[i:j], np.repeat(q0[j - 1:j], pad, axis=0)])
        with _step(bar, f"solve of instances {i}-{j - 1}"):
            r = ik.solve(t_in, q_in)
        qs.append(r["q"][: j - i])
        batch.append((r["compute_time"], j - i))
    latency = [b[0] for b in batch] if chunk == 1 else []
    if n_lat:
        one = NewtonRelativeIK(system, num_seeds=spec.seeds, iterations=cfg.newton_iters, problems=1,
                               device=cfg.device)
        with _step(bar, "single-query warm-up"):
            one.solve(tgt[:1], q0[:1])
        latency = []
        for i in range(n_lat):
            with _step(bar, f"single-query solve {i + 1} of {n_lat}"):
                latency.append(one.solve(tgt[i:i + 1], q0[i:i + 1])["compute_time"])
    return _make_result(system, spec, np.concatenate(qs), inst, cfg, n, bar, latency=latency, batch_times=batch)


def _add_collision_free_times(system, row: RowResult, inst: dict, cfg: EvalConfig, bar=None) -> None:
    """Time every move of the row after collision-free trajectory generation: the straight line's
    TOPPRA time where it is free, the planner's detour where it collides (``inf`` where planning failed)."""
    from ..plan import execution_times_straight_and_collision_free

    _plan_steps(bar, 1)
    with _step(bar, f"collision-free times of {row.n} moves"):
        et = execution_times_straight_and_collision_free(system, inst["q0"][:row.n], row.q, workers=cfg.workers,
                                                         num_seeds=cfg.trajopt_seeds, iterations=cfg.trajopt_iters,
                                                         device=cfg.device, seed=cfg.seed)
    row.cf_success = ~np.asarray(et.failed, dtype=bool)
    row.cf_time = np.where(row.cf_success, et.collision_free, math.inf)
    row.cf_method = [("straight" if not c else p.method) if p.success else f"failed: {p.reason}"
                     for p, c in zip(et.plans, et.straight_collides, strict=True)]


_RESUME_IGNORED = ("out", "progress", "resume", "workers", "log", "threads")


def _row_from_json(rj: dict, spec: RowSpec) -> RowResult:
    """A finished row back from its ``results.json`` entry (``None`` there was NaN, or inf for failed plans)."""
    per = dict(rj["per_instance"])

    def values(vals):  # numpy reads None as NaN in float arrays; booleans stay booleans
        bools = bool(vals) and all(isinstance(v, bool) for v in vals)
        return np.array(vals, dtype=bool if bools else np.float64)

    def arr(key, dtype=np.float64):
        return values(per.pop(key)).astype(dtype)

    q = np.array(per.pop("q"), dtype=np.float64)
    row = RowResult(spec=spec, n=len(q), q=q, success=arr("success", bool), position_error=arr("position_error"),
                    rotation_error=arr("rotation_error"), min_distance=arr("min_distance"),
                    within_limits=arr("within_limits", bool), exec_time=arr("exec_time_toppra"),
                    joint_distance=arr("joint_distance"), weighted_distance=arr("weighted_distance"),
                    latency=list(rj["latency_s"]), batch_times=[(b["seconds"], b["problems"]) for b in rj["batches"]])
    if "exec_time_collision_free" in per:
        row.cf_success = arr("plan_success", bool)
        row.cf_time = np.nan_to_num(arr("exec_time_collision_free"), nan=math.inf)  # failed plans were inf
        row.cf_method = list(per.pop("plan_method"))
    row.extra = {k: values(vals) for k, vals in per.items()}
    return row


def _resumed_rows(json_path: str, report: dict, specs: list) -> dict:
    """The finished rows of an interrupted run at ``json_path``, keyed by row key; ``ValueError`` when
    its settings, system, models or instances differ from this run's."""
    if not os.path.isfile(json_path):
        return {}
    try:
        with open(json_path) as f:
            old = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"--resume: cannot read {json_path}: {e}") from None
    new = json_safe(report)

    def settings(r):
        return {k: v for k, v in r.get("settings", {}).items() if k not in _RESUME_IGNORED}

    for what, a, b in (("settings", settings(old), settings(new)), ("system", old.get("system"), new["system"]),
                       ("models", old.get("models"), new["models"]),
                       ("instances", old.get("instances"), new["instances"])):
        if a == b:
            continue
        diff = sorted(str(k) for k in a.keys() | b.keys() if a.get(k) != b.get(k)) \
            if isinstance(a, dict) and isinstance(b, dict) else []
        command = old.get("command")
        again = f"rerun its command `{command} --resume`" if command else "rerun it with its own options and --resume"
        raise ValueError(f"--resume: {json_path} is from a run with other {what}"
                         + (f" ({', '.join(diff[:6])})" if diff else "")
                         + f". To continue that run, {again}; to start this one, choose another --out (or delete "
                           f"{json_path})")
    by_key = {s.key: s for s in specs}
    return {rj["key"]: rj for rj in old.get("rows", []) if rj.get("key") in by_key
            and rj.get("spec") == json_safe(asdict(by_key[rj["key"]]))}


# ---------------------------------------------------------------------- summaries
def summarize(row: RowResult) -> dict:
    ok = row.success
    lat = row.latency
    tot = sum(b[0] for b in row.batch_times)
    probs = sum(b[1] for b in row.batch_times)
    s = dict(
        instances=row.n,
        success_rate=float(ok.mean()),
        exec_time_mean=_mean(row.exec_time[ok]),
        exec_time_median=float(np.median(row.exec_time[ok])) if ok.any() else math.nan,
        exec_time_mean_all=_mean(row.exec_time),
        joint_distance_mean=_mean(row.joint_distance[ok]),
        weighted_distance_mean=_mean(row.weighted_distance[ok]),
        position_error_mean_mm=1e3 * _mean(row.position_error[ok]),
        rotation_error_mean=_mean(row.rotation_error[ok]),
        compute_ms_median=1e3 * statistics.median(lat) if lat else math.nan,
        compute_ms_batched=1e3 * tot / probs if probs else math.nan,
        latency_queries=len(lat),
    )
    if row.cf_time is not None:
        m = ok & row.cf_success
        s.update(exec_time_cf_mean=_mean(row.cf_time[m]), plan_success_rate=float(row.cf_success[ok].mean())
                 if ok.any() else math.nan, detoured=int(sum(1 for k, meth in zip(m, row.cf_method, strict=True)
                                                              if k and meth != "straight")))
    return s


def add_common_means(report: dict, rows: dict, n_all: int) -> int:
    """Add ``exec_time_mean_common`` (and ``exec_time_cf_mean_common``) to every row's summary: the mean
    over the *common* instances, those every full-size ETA-IK row (and, for ``collision``, its planner)
    solved; the baselines (conventional IK, newton.ik) are not part of that set, their means are over
    the common instances they solved too. Rows run on fewer instances use their prefix.
    Returns the number of common instances."""
    core = [r for r in rows.values() if r.n == n_all and r.spec.kind == "eta" and r.spec.key != "conventional"]
    common = np.ones(n_all, dtype=bool)
    for r in core:
        common &= r.success
        if r.cf_success is not None:
            common &= r.cf_success
    for rj in report["rows"]:
        r = rows[rj["key"]]
        m = common[: r.n] & r.success
        rj["summary"]["exec_time_mean_common"] = _mean(r.exec_time[m])
        if r.cf_time is not None:
            rj["summary"]["exec_time_cf_mean_common"] = _mean(r.cf_time[m & r.cf_success])
        rj["summary"]["common_instances"] = int(m.sum())
    return int(common.sum())


def _paired_ratio(a: RowResult, b: RowResult, cf: bool = False) -> tuple[float, int]:
    n = min(a.n, b.n)
    m = a.success[:n] & b.success[:n]
    ta, tb = (a.cf_time, b.cf_time) if cf else (a.exec_time, b.exec_time)
    if cf:
        m &= a.cf_success[:n] & b.cf_success[:n]
    if not m.any():
        return math.nan, 0
    return float(ta[:n][m].mean() / tb[:n][m].mean()), int(m.sum())


def headline(cfg: EvalConfig, rows: dict) -> dict:
    """The issue's headline ratio, ours (paired instances) beside the paper's."""
    out = dict(PAPER_HEADLINE[cfg.experiment])
    out["paper"] = out.pop("value")
    num = den = None
    cf = False
    if cfg.experiment == "general":
        mlp = sorted((r.spec.seeds, k) for k, r in rows.items() if r.spec.kind == "eta" and r.spec.objective == "mlp")
        if mlp:
            pick = [k for s, k in mlp if s == 2000] or [k for s, k in mlp if s <= 2000][-1:] or [mlp[0][1]]
            num = pick[0]
            seeds = rows[num].spec.seeds
            if seeds != 2000:  # say which row the ratio is of: the paper's is of its 2,000-seed row
                out["what"] = (f"ETA-IK-{_short(seeds)} with the time model / single-seed conventional IK, mean "
                               f"TOPPRA time (the paper's ratio is of ETA-IK-2k; pass --seeds 2000 for that row)")
        den = "conventional"
    elif cfg.experiment == "ablation":
        num, den = "D", "reference"
    else:
        num, den, cf = "G", "C", True
    if cf and num in rows and rows[num].spec.note.startswith("fallback"):
        out["what"] += " (here (G) uses the TOPPRA fallback model)"
    if num in rows and den in rows:
        r, cnt = _paired_ratio(rows[num], rows[den], cf)
        out.update(ours=r, rows=[num, den], paired_instances=cnt,
                   meets_paper=bool(math.isfinite(r) and r <= out["paper"]))
    else:
        out.update(ours=None, rows=[num, den], paired_instances=0, meets_paper=None)
    return out


# ---------------------------------------------------------------------- report: Markdown
def _paper_for(experiment: str, key: str) -> dict:
    return PAPER[experiment].get(key, {})


def markdown(report: dict) -> str:
    exp = report["experiment"]
    s = report["settings"]
    lines = [f"# warp-etaik evaluate: {exp}", "",
             f"- command: `{report['command']}`",
             f"- date: {report['date']}; device: {report['device']}",
             "- versions: " + ", ".join(f"{k} {v}" for k, v in report["versions"].items()),
             f"- system: `{report['system']['name']}`" + (f" with {', '.join(s['enable'])}" if s["enable"] else ""),
             f"- instances: {s['instances']} (seed {s['seed']}); ETA-IK: {s['lbfgs_iters']} L-BFGS + "
             f"{s['mppi_iters']} MPPI iterations; weights: distance {s['distance_weight']}, time "
             f"{s['time_weight']}; success within {1e3 * s['position_tolerance']:g} mm / "
             f"{s['rotation_tolerance']:g} rad of the row's own target, within limits, collision-free",
             ]
    for note in report["notes"]:
        lines.append(f"- note: {note}")
    lines += ["", _table(report), ""]
    h = report["headline"]
    lines += ["## Headline ratio", "",
              f"{h['what']}: ours {_fmt(h.get('ours'))} on {h.get('paired_instances', 0)} instances both rows solved "
              f"(rows {' / '.join(map(str, h['rows']))}); paper {h['paper']:.3f}. "
              + ("Meets or beats the paper's ratio." if h.get("meets_paper") else
                 "Does not reach the paper's ratio." if h.get("meets_paper") is False else "Not measured.")
              + (" Fewer than 30 paired instances: a smoke run, not a measurement."
                 if 0 < h.get("paired_instances", 0) < 30 else ""), ""]
    lines += [f"Means of times, distances and errors are over each row's successful instances; the *common* "
              f"execution times are over the {report.get('common_instances', 0)} instances every ETA-IK row "
              "solved (and planned, for the collision-free time), restricted for the baselines to those they "
              "solved too. Compute time: "
              "median wall time of single-query solves (after a warm-up solve); batched: wall time of the batched "
              "solves divided by their problems. Joint distance: sum of squared joint differences to q0 [rad^2]; "
              "weighted: sum of (dq / v_max)^2 [s^2], the distance surrogate the solver minimises.", ""]
    notes = [f"{r['label']}: {r['spec']['note']}" for r in report["rows"] if r["spec"].get("note")]
    if notes:
        lines += ["Rows: " + "; ".join(notes) + ".", ""]
    if report.get("plots"):
        lines += ["Plots: " + ", ".join(f"`{p}`" for p in report["plots"]), ""]
    return "\n".join(lines)


def _table(report: dict) -> str:
    exp = report["experiment"]
    rows = report["rows"]
    if exp == "general":  # the paper's Table exp_3: metrics as rows, methods as columns
        head = ["", ""] + [r["label"] for r in rows]
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

        def line(name, unit, key, fmt, scale=1.0, skip_ref=False):
            vals = []
            for r in rows:
                v = r["summary"].get(key)
                if (skip_ref and r["key"] == "reference") or v is None:
                    vals.append("-")
                else:
                    vals.append(str(int(v)) if fmt == "d" else _fmt(scale * v, fmt))
            out.append(f"| {name} | {unit} | " + " | ".join(vals) + " |")

        def paper(name, unit, key, fmt):
            vals = [_fmt(_paper_for(exp, r["key"]).get(key), fmt) for r in rows]
            out.append(f"| paper: {name} | {unit} | " + " | ".join(vals) + " |")

        line("Execution Time (TOPPRA)", "[s]", "exec_time_mean", ".3f")
        line("Execution Time, common instances", "[s]", "exec_time_mean_common", ".3f")
        line("Joint Configuration Dist.", "[rad^2]", "joint_distance_mean", ".2f")
        line("Weighted joint dist.", "[s^2]", "weighted_distance_mean", ".3f")
        line("Computation Time (one query, median)", "[ms]", "compute_ms_median", ".1f", skip_ref=True)
        line("Computation Time (batched, per query)", "[ms]", "compute_ms_batched", ".2f", skip_ref=True)
        line("IK Success Rate", "[%]", "success_rate", ".1f", 100.0, skip_ref=True)
        line("Position error (mean)", "[mm]", "position_error_mean_mm", ".3f")
        line("Instances", "", "instances", "d")
        paper("Execution Time", "[s]", "exec_time", ".3f")
        paper("Joint Configuration Dist.", "[rad^2]", "joint_distance", ".2f")
        paper("Computation Time", "[ms]", "compute_ms", ".2f")
        paper("IK Success Rate", "[%]", "success", ".1f")
        p256 = PAPER["general"]["_pick_ik_256"]
        out += ["", f"Paper, no counterpart here: Pick-IK-256 threads, {p256['compute_ms']} ms, 0% success (timeout). "
                "Paper columns are filled where our row has the paper's seed count."]
        return "\n".join(out)
    cf = exp == "collision"
    head = ["method", "Exec. T. (TOPPRA) [s]"] + (["Exec. T. (collision-free) [s]", "plans ok [%]"] if cf else []) + [
        "Exec. T. common [s]"] + (["Exec. T. common (collision-free) [s]"] if cf else []) + [
        "Error [mm]", "SR [%]", "joint dist. [rad^2]", "weighted dist. [s^2]", "compute [ms/query]", "n",
        "paper Exec. T. [s]"] + (["paper Exec. T. (TrajOpt) [s]"] if cf else []) + ["paper Error [mm]", "paper SR [%]"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s, p, ref = r["summary"], _paper_for(exp, r["key"]), r["key"] == "reference"
        vals = [r["label"], _fmt(s["exec_time_mean"])]
        if cf:
            vals += [_fmt(s.get("exec_time_cf_mean")), _fmt(None if s.get("plan_success_rate") is None else
                                                             100 * s["plan_success_rate"], ".0f")]
        vals.append(_fmt(s.get("exec_time_mean_common")))
        if cf:
            vals.append(_fmt(s.get("exec_time_cf_mean_common")))
        vals += [_fmt(s["position_error_mean_mm"], ".2f"), "-" if ref else _fmt(100 * s["success_rate"], ".0f"),
                 _fmt(s["joint_distance_mean"], ".2f"), _fmt(s["weighted_distance_mean"], ".3f"),
                 "-" if ref else _fmt(s["compute_ms_median"], ".1f"), str(s["instances"]), _fmt(p.get("exec_time"))]
        if cf:
            vals.append(_fmt(p.get("exec_time_cf")))
        vals += [_fmt(p.get("error_mm"), ".1f"), _fmt(p.get("success"), ".0f")]
        out.append("| " + " | ".join(vals) + " |")
    return "\n".join(out)


# ---------------------------------------------------------------------- report: plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _savefig(fig, path: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    fig.savefig(tmp, format="png", dpi=90)
    os.replace(tmp, path)


def plot_results(report: dict, rows: dict, out: str) -> list[str]:
    """``exec_time_distribution.png`` and ``paper_comparison.png``; returns the file names."""
    plt = _plt()
    exp = report["experiment"]
    cf = exp == "collision"
    labels = [r.spec.label for r in rows.values()]
    panels = [("TOPPRA", lambda r: r.exec_time[r.success])]
    if cf:
        panels.append(("collision-free trajectory", lambda r: r.cf_time[r.success & r.cf_success]))
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 0.45 * len(rows) + 2), squeeze=False)
    for ax, (name, get) in zip(axes[0], panels, strict=True):
        data = [get(r) for r in rows.values()]
        pos = [i for i, d in enumerate(data) if len(d)]
        if pos:
            try:  # matplotlib >= 3.10
                ax.boxplot([data[i] for i in pos], positions=pos, orientation="horizontal", widths=0.6,
                           showmeans=True)
            except TypeError:
                ax.boxplot([data[i] for i in pos], positions=pos, vert=False, widths=0.6, showmeans=True)
        ax.set_yticks(range(len(labels)))
        ax.set_yticklabels(labels)
        ax.invert_yaxis()
        ax.set_xlabel(f"execution time, {name} [s]")
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle(f"{exp}: execution time per method (successful instances; triangles: means)")
    fig.tight_layout()
    _savefig(fig, os.path.join(out, "exec_time_distribution.png"))
    plt.close(fig)

    items = []  # (label, ours, paper): every row of ours, the paper's value beside it where it has one
    for k, r in rows.items():
        summ, p = report_row(report, k)["summary"], _paper_for(exp, k)
        items.append((r.spec.label + (" (TOPPRA)" if cf else ""), summ["exec_time_mean"], p.get("exec_time")))
        if cf:
            items.append((r.spec.label + " (collision-free)", summ.get("exec_time_cf_mean"), p.get("exec_time_cf")))
    for k, p in PAPER[exp].items():  # the paper's rows we did not run (other seed counts)
        if k not in rows and p.get("exec_time") is not None:
            items.append((f"paper only: {p.get('label', k)}", None, p["exec_time"]))
    h = report["headline"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 0.5 * max(len(items), 3) + 2.5),
                                  gridspec_kw=dict(width_ratios=[3, 1]))
    y = np.arange(len(items))
    ours = [np.nan if v is None else v for _, v, _ in items]
    ax.barh(y - 0.2, ours, 0.4, label="ours")
    ax.barh(y + 0.2, [np.nan if p is None else p for _, _, p in items], 0.4, label="paper (RTX 4090)")
    ax.set_yticks(y)
    ax.set_yticklabels([lab for lab, _, _ in items])
    ax.invert_yaxis()
    ax.set_xlabel("mean execution time [s]")
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False)  # above the axes: over no bar
    ax.grid(axis="x", alpha=0.3)
    ax2.bar([0, 1], [np.nan if h.get("ours") is None else h["ours"], h["paper"]], color=["C0", "C1"])
    ax2.set_xticks([0, 1])
    ax2.set_xticklabels(["ours", "paper"])
    ax2.axhline(1.0, color="0.5", lw=0.8)
    ax2.set_title(f"headline ratio {' / '.join(map(str, h['rows']))}", fontsize=9)
    fig.suptitle(f"{exp}: ours beside the paper's numbers")
    fig.tight_layout()
    _savefig(fig, os.path.join(out, "paper_comparison.png"))
    plt.close(fig)
    return ["exec_time_distribution.png", "paper_comparison.png"]


def report_row(report: dict, key: str) -> dict:
    for r in report["rows"]:
        if r["key"] == key:
            return r
    raise KeyError(key)


# ---------------------------------------------------------------------- entry points
def _row_json(row: RowResult, paper: dict) -> dict:
    per = dict(q=row.q, success=row.success, exec_time_toppra=row.exec_time, joint_distance=row.joint_distance,
               weighted_distance=row.weighted_distance, position_error=row.position_error,
               rotation_error=row.rotation_error, min_distance=row.min_distance, within_limits=row.within_limits,
               **row.extra)
    if row.cf_time is not None:
        per.update(exec_time_collision_free=row.cf_time, plan_success=row.cf_success, plan_method=row.cf_method)
    return dict(key=row.spec.key, label=row.spec.label, spec=asdict(row.spec), summary=summarize(row),
                latency_s=row.latency, batches=[dict(seconds=t, problems=p) for t, p in row.batch_times],
                paper=paper, per_instance=per)


def _load_models(system, cfg: EvalConfig, specs_need: set, notes: list) -> tuple[dict, dict]:
    from ..time import TimeModel, bundled_model_path

    models, info = {}, {}

    def load(path):
        try:
            return TimeModel.load(path, system=system)
        except FileNotFoundError as e:
            raise ValueError(str(e)) from None

    if "time" in specs_need:
        path = _model_path(cfg.model) if cfg.model else bundled_model_path(f"{system.name}-toppra")
        if path is None:
            raise ValueError(f"no time model for {system.name!r} (no --model, none bundled as "
                             f"assets/models/{system.name}-toppra.pt); pass --model")
        models["time"] = load(path)
        info["time"] = dict(path=path, collision_aware=models["time"].collision_aware)
    if "collision" in specs_need:
        path = _model_path(cfg.collision_model, "--collision-model") if cfg.collision_model else None
        if path is None:
            path = bundled_model_path(f"{system.name}-trajopt")
        if path is None:
            path = _model_path(cfg.model) if cfg.model else bundled_model_path(f"{system.name}-toppra")
            if path is None:
                raise ValueError(f"no time model for {system.name!r} (no --collision-model or --model, none "
                                 f"bundled); pass --collision-model")
            notes.append(f"no collision-aware checkpoint given or bundled (assets/models/{system.name}-trajopt.pt): "
                         f"row (G) falls back to the TOPPRA time model {os.path.basename(path)}, so it is the "
                         "straight-line model, not the paper's collision-aware one")
        m = load(path)
        if not m.collision_aware and cfg.collision_model is not None:
            notes.append(f"the given --collision-model {path} was trained on straight-line labels "
                         f"({m.training_info.get('labels', {}).get('method', '?')}), not collision-aware ones")
        models["collision"] = m
        info["collision"] = dict(path=path, collision_aware=m.collision_aware)
    return models, info


def evaluate(cfg: EvalConfig) -> dict:
    """Run one experiment; writes ``results.json``, ``results.md`` and the plots into ``cfg.out``.

    Returns:
        The report (as written to ``results.json``, before JSON cleaning).
    """
    from .. import load_system
    from .scan import check_output_dir

    cfg = resolve_config(cfg)
    out = check_output_dir(cfg.out)
    json_path = os.path.join(out, "results.json")
    if not cfg.resume and os.path.exists(json_path):  # a finished or interrupted run: never overwritten unasked
        raise ValueError(f"{json_path} holds the results of an earlier run; pass --resume to continue it, or choose "
                         "another --out (or delete the file) to start over")
    log = print if cfg.log else (lambda *a, **k: None)
    from ..utils import progress_bar
    d = DEFAULTS[cfg.experiment]
    system = load_system(d["system"], enable=d["enable"])
    notes: list[str] = []
    t_start = time.perf_counter()
    log(f"[evaluate {cfg.experiment}] {system.name}, {cfg.instances} instances, device {_device_name(cfg.device)}")
    # every model any row list of this experiment may use (the collision-aware one adds row D, which needs
    # the TOPPRA model); the row list follows from what the collision checkpoint turns out to be
    probe = row_specs(cfg, collision_aware=True)
    models, model_info = _load_models(system, cfg, {s.model for s in probe if s.model}, notes)
    aware = bool(model_info.get("collision", {}).get("collision_aware", False))
    specs = row_specs(cfg, collision_aware=aware)
    inst = make_instances(system, cfg, log)
    report = dict(
        complete=False, experiment=cfg.experiment, command=_command_line(cfg), date=time.strftime("%Y-%m-%d %H:%M:%S"),
        device=_device_name(cfg.device), versions=_versions(),
        settings=dict(asdict(cfg), enable=list(d["enable"]), system=system.name), system=system.fingerprint(),
        joint_names=system.joint_names, models=model_info, notes=notes, instances=inst, rows=[], headline={})
    md_path = os.path.join(out, "results.md")

    done = _resumed_rows(json_path, report, specs) if cfg.resume else {}
    row_json = dict(done)  # key -> finished row; the file lists them in the order of the specs

    def write():
        report["rows"] = [row_json[s.key] for s in specs if s.key in row_json]
        write_json(json_path, report)

    write()  # the kept rows stay on disk whenever this run is interrupted too
    rows: dict[str, RowResult] = {}
    for spec in specs:
        t0 = time.perf_counter()
        if spec.key in done:
            rows[spec.key] = _row_from_json(done[spec.key], spec)
            log(f"  {spec.label:48s} kept from the interrupted run")
            continue
        bar = progress_bar(0, f"  {spec.label}", cfg.progress, unit="step")
        try:
            if spec.kind == "reference":
                row = _make_result(system, spec, inst["q_target"].copy(), inst, cfg, cfg.instances, bar)
            elif spec.kind == "newton":
                row = _run_newton(system, spec, inst, cfg, log, bar=bar)
            else:
                row = _run_eta(system, spec, inst, cfg, models, log, bar=bar)
            if cfg.experiment == "collision":
                _add_collision_free_times(system, row, inst, cfg, bar)
        finally:
            bar.close()
        rows[spec.key] = row
        rj = row_json[spec.key] = _row_json(row, _paper_for(cfg.experiment, spec.key))
        s = rj["summary"]
        log(f"  {spec.label:48s} exec {_fmt(s['exec_time_mean'])} s  success {100 * s['success_rate']:5.1f}%  "
            f"compute {_fmt(s['compute_ms_median'], '.1f')} ms  ({time.perf_counter() - t0:.1f} s)")
        write()
    report["common_instances"] = add_common_means(report, rows, cfg.instances)
    report["headline"] = headline(cfg, rows)
    report["plots"] = plot_results(report, rows, out)
    report["complete"] = True
    report["wall_time_s"] = time.perf_counter() - t_start
    report["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    atomic_write(md_path, lambda f: f.write(markdown(json_safe(report)) + "\n"), mode="w")
    write()
    return report


# ---------------------------------------------------------------------- CLI
def add_evaluate_arguments(p) -> None:
    """Flags of ``warp-etaik evaluate``."""
    from ..utils import add_output_arguments

    p.description = ("Reproduce the paper's evaluation tables (general: Table exp_3, ablation: exp_1, collision: "
                     "exp_2) on seeded random instances; writes results.md, results.json and plots.")
    p.add_argument("--experiment", required=True, choices=EXPERIMENTS, help="which of the paper's tables to run")
    p.add_argument("--instances", type=int, help="IK instances (default: general 10000, ablation / collision 100)")
    p.add_argument("--seeds", type=int, nargs="+",
                   help="ETA-IK seed counts (default: general 20 2000 200000; ablation / collision one count, 4096)")
    p.add_argument("--iters", type=int, dest="lbfgs_iters",
                   help="L-BFGS iterations (default: general 100, ablation / collision 120)")
    p.add_argument("--mppi-iters", type=int, default=EvalConfig.mppi_iters, help="MPPI iterations of ETA-IK")
    p.add_argument("--objectives", nargs="+", default=list(EvalConfig.objectives),
                   help="ETA-IK objectives of the general experiment")
    p.add_argument("--newton-seeds", type=int, nargs="*", default=list(EvalConfig.newton_seeds),
                   help="seed counts of the newton.ik rows (general; the flag alone: no Newton rows)")
    p.add_argument("--newton-iters", type=int, default=EvalConfig.newton_iters,
                   help="Levenberg-Marquardt iterations of newton.ik")
    p.add_argument("--distance-weight", type=float, default=EvalConfig.distance_weight,
                   help="weight of the distance surrogate [1/s^2]")
    p.add_argument("--time-weight", type=float, default=EvalConfig.time_weight,
                   help="weight of the time terms (closed form, MLP) [1/s]")
    p.add_argument("--position-tolerance", type=float, default=EvalConfig.position_tolerance,
                   help="success threshold of the position error [m]")
    p.add_argument("--rotation-tolerance", type=float, default=EvalConfig.rotation_tolerance,
                   help="success threshold of the rotation error [rad]")
    p.add_argument("--model", help="time model of the MLP rows: a checkpoint file or a bundled model's name, such as "
                                   "ur5_iiwa-toppra (default: the system's bundled TOPPRA model)")
    p.add_argument("--collision-model", help="collision-aware model of row (G), a file or a bundled name (collision; "
                                             "default: the bundled one, else the TOPPRA model, which the report says)")
    p.add_argument("--latency-queries", type=int, default=EvalConfig.latency_queries,
                   help="single-query solves per row for the per-query compute time")
    p.add_argument("--max-rows", type=int, default=EvalConfig.max_rows, help="largest problems x seeds per solve")
    p.add_argument("--large-seeds", type=int, nargs="+", default=list(EvalConfig.large_seeds),
                   help="seed thresholds: rows with more seeds than the k-th use only the k-th --large-instances "
                        "instances")
    p.add_argument("--large-instances", type=int, nargs="+", default=list(EvalConfig.large_instances),
                   help="instance counts of the --large-seeds thresholds")
    p.add_argument("--trajopt-seeds", type=int, default=EvalConfig.trajopt_seeds,
                   help="seeds of the collision-free planner (collision)")
    p.add_argument("--trajopt-iters", type=int, default=EvalConfig.trajopt_iters,
                   help="iterations of the collision-free planner (collision)")
    p.add_argument("--workers", type=int, help="TOPP-RA / planner processes (default: all cores)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads for the MLP rows (default: warp_etaik.threads.torch_threads_for per solve, "
                        "one thread for up to 65536 problems x seeds, else torch's default)")
    p.add_argument("--device", help="Warp device, e.g. cpu or cuda:0 (default: Warp's default device)")
    p.add_argument("--seed", type=int, default=EvalConfig.seed, help="seed of the instances and solvers")
    p.add_argument("--out", help="output folder (default: evaluate_out/<experiment>)")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished rows of an interrupted run in --out (same settings) and run the rest")
    add_output_arguments(p)


def run_evaluate(args) -> int:
    """``warp-etaik evaluate``: build an :class:`EvalConfig` from parsed flags and run it."""
    from ..utils import show_bars, show_lines

    cfg = EvalConfig(experiment=args.experiment, instances=args.instances,
                     seeds=tuple(args.seeds) if args.seeds else None, lbfgs_iters=args.lbfgs_iters,
                     mppi_iters=args.mppi_iters, objectives=tuple(args.objectives),
                     newton_seeds=tuple(args.newton_seeds), newton_iters=args.newton_iters,
                     distance_weight=args.distance_weight, time_weight=args.time_weight,
                     position_tolerance=args.position_tolerance, rotation_tolerance=args.rotation_tolerance,
                     model=args.model, collision_model=args.collision_model, latency_queries=args.latency_queries,
                     max_rows=args.max_rows, large_seeds=tuple(args.large_seeds),
                     large_instances=tuple(args.large_instances),
                     trajopt_seeds=args.trajopt_seeds, trajopt_iters=args.trajopt_iters, workers=args.workers,
                     device=args.device, seed=args.seed, out=args.out, progress=show_bars(args),
                     log=show_lines(args), resume=args.resume, threads=args.threads)
    report = evaluate(cfg)
    out = report["settings"]["out"]
    print(f"\n{report['experiment']}: {len(report['rows'])} rows -> {out}/results.md, results.json")
    with open(os.path.join(out, "results.md")) as f:
        print(f.read())
    return 0
