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

The oracle column (``--oracle``, :mod:`.oracle` and :mod:`.oracle_gap`): per instance the best TOPPRA time of a
large converged solve, cached in ``--oracle-cache`` (default ``<out>/oracle.json``); every row's mean ratio of its
TOPPRA time to it and the fraction of instances within 1% of it.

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
import time
from dataclasses import asdict

import numpy as np

from ..utils import atomic_write, distribution_versions, json_safe, write_json
from .experiments import (
    DEFAULTS,
    EXPERIMENTS,
    ORACLE_MODES,
    EvalConfig,
    RowResult,
    RowSpec,
    _command_line,
    _model_path,
    _n_for,
    make_instances,
    resolve_config,
    row_specs,
)
from .results import _fmt, _paper_for, add_common_means, headline, markdown, plot_results, summarize

__all__ = [
    "add_evaluate_arguments",
    "evaluate",
    "run_evaluate",
]


#: The libraries whose versions a result records: key -> distribution.
_DISTRIBUTIONS = dict(warp="warp-lang", newton="newton", torch="torch", toppra="toppra", numpy="numpy",
                      warp_etaik="warp-etaik")


def _device_name(device) -> str:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return f"{d.name} ({d.alias})"
    return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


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


def _run_eta(system, spec: RowSpec, inst: dict, cfg: EvalConfig, models: dict, log, bar=None) -> RowResult:
    from .. import Solver, Weights
    from ..utils import torch_threads

    n = _n_for(spec, cfg)
    w = Weights().with_(time=cfg.distance_weight if spec.objective == "distance" else cfg.time_weight)
    model = models.get(spec.model) if spec.model else None
    solver = Solver(system, objective=spec.objective, time_model=model, num_seeds=spec.seeds,
                    mppi_iters=cfg.mppi_iters, lbfgs_iters=cfg.lbfgs_iters,
                    refine_iters=None if spec.objective == "distance" else cfg.refine_iters,  # (no tie-breaker)
                    refine_seeds=cfg.refine_seeds, refine_warmup=cfg.refine_warmup, prune_seeds=cfg.prune_seeds,
                    prune_iters=cfg.prune_iters, prune_spread=cfg.prune_spread,
                    weights=w, device=cfg.device,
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


#: settings that change no row (the oracle's among them)
_RESUME_IGNORED = ("out", "progress", "resume", "workers", "log", "threads", "oracle", "oracle_seeds", "oracle_iters",
                   "oracle_refine_iters", "oracle_top_k", "oracle_cache", "oracle_instances")
#: settings added after reports were written, at the value every earlier run had
_SETTING_DEFAULTS = {"refine_warmup": 0, "prune_seeds": None, "prune_iters": 5, "prune_spread": 0.0}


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

    def settings(r):  # (a report from before a setting existed ran at its default)
        s = {**_SETTING_DEFAULTS, **r.get("settings", {})}
        return {k: v for k, v in s.items() if k not in _RESUME_IGNORED}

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
        device=_device_name(cfg.device), versions=distribution_versions(_DISTRIBUTIONS),
        settings=dict(asdict(cfg), enable=list(d["enable"]), system=system.name), system=system.fingerprint(),
        joint_names=system.joint_names, models=model_info, notes=notes, instances=inst, rows=[], headline={})
    md_path = os.path.join(out, "results.md")

    done = _resumed_rows(json_path, report, specs) if cfg.resume else {}
    row_json = dict(done)  # key -> finished row; the file lists them in the order of the specs

    def write():
        report["rows"] = [row_json[s.key] for s in specs if s.key in row_json]
        write_json(json_path, report)

    write()  # the kept rows stay on disk whenever this run is interrupted too
    oracle = None
    if cfg.oracle != "off":
        from .oracle import oracle_times

        bar = progress_bar(0, "  oracle", cfg.progress, unit="solve")
        try:
            oracle = oracle_times(system, inst, cfg, log, bar)
        finally:
            bar.close()
        report["oracle"] = dict(cache=oracle["cache"], settings=oracle["settings"], instances=oracle["instances"],
                                computed=oracle["computed"],
                                time=oracle["time"], q=oracle["q"], lbfgs_iterations=oracle["lbfgs_iterations"])
        log(f"  oracle: {oracle['instances'] - oracle['computed']} instances from {oracle['cache']}, "
            f"{oracle['computed']} solved; mean {_fmt(float(np.nanmean(oracle['time'])))} s")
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
    if oracle is not None:
        from .oracle_gap import add_oracle_gap

        add_oracle_gap(report, rows, oracle)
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
                   help="L-BFGS iterations (default: general the solver's own, ablation / collision 120)")
    p.add_argument("--refine-iters", type=int, default=None,
                   help="ETA-IK's refinement iterations without the distance tie-breaker (default: the solver's)")
    p.add_argument("--refine-seeds", type=int, default=None,
                   help="rows a problem ETA-IK's refinement runs on, each problem's best distinct ones (default: "
                        "every seed)")
    p.add_argument("--refine-warmup", type=int, default=0,
                   help="with --refine-seeds: the refinement's first iterations on every row, before the pick "
                        "(default 0)")
    p.add_argument("--prune-seeds", type=int, default=None,
                   help="ETA-IK rows of more seeds keep each instance's best this many after --prune-iters L-BFGS "
                        "iterations (default: no pruning)")
    p.add_argument("--prune-iters", type=int, default=EvalConfig.prune_iters,
                   help="with --prune-seeds: the L-BFGS iterations every seed runs before the pruning (default 5)")
    p.add_argument("--prune-spread", type=float, default=EvalConfig.prune_spread,
                   help="with --prune-seeds: the fraction of the kept seeds that are a fixed spread of the seeds, "
                        "kept whatever their cost (default 0.5; 0: the lowest costs alone)")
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
                   help="torch CPU threads for the MLP rows (default: warp_etaik.utils.torch_threads_for per solve, "
                        "one thread for up to 65536 problems x seeds, else torch's default)")
    p.add_argument("--device", help="Warp device, e.g. cpu or cuda:0 (default: Warp's default device)")
    p.add_argument("--seed", type=int, default=EvalConfig.seed, help="seed of the instances and solvers")
    p.add_argument("--oracle", choices=ORACLE_MODES, default=EvalConfig.oracle,
                   help="the oracle column: compute the instances its cache lacks, require all of them cached, or "
                        "off (default: compute)")
    p.add_argument("--no-oracle", dest="oracle", action="store_const", const="off", help="same as --oracle off")
    p.add_argument("--oracle-seeds", type=int, default=EvalConfig.oracle_seeds, help="seeds of the oracle's solve")
    p.add_argument("--oracle-iters", type=int, default=EvalConfig.oracle_iters,
                   help="most L-BFGS iterations of the oracle's solve (it stops earlier once no seed improves)")
    p.add_argument("--oracle-refine-iters", type=int, default=EvalConfig.oracle_refine_iters,
                   help="refinement iterations (without the distance tie-breaker) of the oracle's solve")
    p.add_argument("--oracle-top-k", type=int, default=EvalConfig.oracle_top_k,
                   help="distinct solutions of the oracle's solve re-timed by TOPP-RA")
    p.add_argument("--oracle-cache", help="the oracle's cache file (default: <out>/oracle.json)")
    p.add_argument("--oracle-instances", type=int,
                   help="the oracle on the first N instances only; the rows' gaps are over those (default: all)")
    p.add_argument("--out", help="output folder (default: evaluate_out/<experiment>)")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished rows of an interrupted run in --out (same settings) and run the rest")
    add_output_arguments(p)


def run_evaluate(args) -> int:
    """``warp-etaik evaluate``: build an :class:`EvalConfig` from parsed flags and run it."""
    from ..utils import show_bars, show_lines

    cfg = EvalConfig(experiment=args.experiment, instances=args.instances,
                     seeds=tuple(args.seeds) if args.seeds else None, lbfgs_iters=args.lbfgs_iters,
                     refine_iters=args.refine_iters, refine_seeds=args.refine_seeds, refine_warmup=args.refine_warmup,
                     prune_seeds=args.prune_seeds, prune_iters=args.prune_iters, prune_spread=args.prune_spread,
                     mppi_iters=args.mppi_iters, objectives=tuple(args.objectives),
                     newton_seeds=tuple(args.newton_seeds), newton_iters=args.newton_iters,
                     distance_weight=args.distance_weight, time_weight=args.time_weight,
                     position_tolerance=args.position_tolerance, rotation_tolerance=args.rotation_tolerance,
                     model=args.model, collision_model=args.collision_model, latency_queries=args.latency_queries,
                     max_rows=args.max_rows, large_seeds=tuple(args.large_seeds),
                     large_instances=tuple(args.large_instances),
                     trajopt_seeds=args.trajopt_seeds, trajopt_iters=args.trajopt_iters, workers=args.workers,
                     device=args.device, seed=args.seed, out=args.out, progress=show_bars(args),
                     log=show_lines(args), resume=args.resume, threads=args.threads, oracle=args.oracle,
                     oracle_seeds=args.oracle_seeds, oracle_iters=args.oracle_iters,
                     oracle_refine_iters=args.oracle_refine_iters, oracle_top_k=args.oracle_top_k,
                     oracle_cache=args.oracle_cache, oracle_instances=args.oracle_instances)
    report = evaluate(cfg)
    out = report["settings"]["out"]
    print(f"\n{report['experiment']}: {len(report['rows'])} rows -> {out}/results.md, results.json")
    with open(os.path.join(out, "results.md")) as f:
        print(f.read())
    return 0
