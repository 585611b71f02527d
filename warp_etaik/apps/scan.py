"""The sequence-scan simulation: views around the held object, chained ETA-IK solves, sequence
optimisation, TOPPRA timing, Newton validation, report, plots and a recording.

Per method (``eta-ik``, ``distance``, ``closed-form``, ``pose``):

1. *greedy*: each view is solved from the configuration reached at the previous view
   (the paper's chaining), keeping the best ``top_k`` distinct solutions;
2. *candidates*: each view is also solved from every candidate of the previous view;
3. *sequence*: dynamic programming picks one candidate per view minimising the total
   execution time (closed-form edge times; a straight move that collides is penalised);
4. *reordered*: the same over a 2-opt shortest tour of the views;
5. the best chain is timed exactly with TOPPRA, every move checked densely for
   collisions, and the whole scan simulated in Newton with joint PD control;
6. with ``export``, the main method's moves are written for a controller (per move and
   arm, ``trajectory_msgs/JointTrajectory``-shaped JSON and CSV; see :mod:`warp_etaik.time`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..utils import write_json

__all__ = ["ScanConfig", "METHODS", "run_scan"]

#: method name -> (Solver objective, selection)
METHODS = {
    "eta-ik": ("mlp", "time"),
    "closed-form": ("closed_form", "time"),
    "distance": ("distance", "time"),
    "pose": ("none", "pose"),
}


@dataclass(frozen=True)
class ScanConfig:
    """Options of a scan run (the CLI's flags).

    Attributes:
        system: Bundled system name or system file.
        views: Number of views on the sphere cap (ignored with ``views_file``).
        views_file: JSON/CSV file of relative poses (see :mod:`warp_etaik.apps.viewpoints`).
        standoff: Sensor distance from the object centre [m].
        cap_angle: Half-angle of the cap of views [deg].
        method: Main method; ``compare``: methods to compare against.
        num_seeds: Seeds per IK problem; ``top_k``: candidates kept per view and start.
        refine_iters: ``Solver(refine_iters=...)`` of the per-view solves. Default 0: the distance tie-breaker
            stays on to the end. Measured on the default scan (CPU): with the solver's default refinement (35)
            ETA-IK's greedy chain had 3 moves whose straight line collides instead of 1, the scan took 6.558 s
            (one detour) instead of 6.269 s, and its solves 2.5 times as long.
        reorder: Also optimise the order of the views.
        joint: Also optimise the configurations of all views together for the chain's total time (sequence-level
            ETA-IK, :func:`~warp_etaik.plan.solve_sequence`, from the best of the other plans); not for
            methods without a time term.
        simulate: Validate the executed scan in Newton.
        model: Time-model checkpoint for ``eta-ik`` (default: the bundled one).
        enable: Optional obstacles to switch on (``None``, the default: the viewpoint sphere where the
            system has one, as the bundled ``ur5_iiwa``).
        device: Warp device; seed: solver seed; out: output folder.
        dwell: Pause at every view [s]: the sensor holds still there before the next move. The scan's
            duration is the sum of the move times plus ``dwell`` per view; the table's scan time is the
            moves only.
        progress: Progress bars (on stderr); log: progress lines (such as the note that the first run
            compiles the simulation kernels).
        force: Replace a complete ``report.json`` in ``out`` (refused otherwise).
        threads: torch CPU threads for the MLP time model (``None``: :func:`~warp_etaik.utils.torch_threads_for`
            of a solve's starts x seeds, one thread for a scan's batches).
        export: Folder for the main method's moves as a controller takes them (``None``: none):
            ``move_<k>_<arm>.json`` and ``.csv`` per move ``k`` and arm, and ``index.json``
            (:func:`~warp_etaik.time.export_moves`).
        export_rate: Control rate of the exported moves [Hz].
    """

    system: str = "ur5_iiwa"
    views: int = 8
    views_file: str | None = None
    standoff: float = 0.45
    cap_angle: float = 70.0
    method: str = "eta-ik"
    compare: tuple[str, ...] = ("distance",)
    num_seeds: int = 64
    top_k: int = 4
    refine_iters: int = 0
    reorder: bool = True
    joint: bool = True
    simulate: bool = True
    model: str | None = None
    enable: tuple[str, ...] | None = None
    device: str | None = None
    seed: int = 0
    out: str = "scan_out"
    dwell: float = 0.2
    progress: bool = True
    log: bool = True
    force: bool = False
    threads: int | None = None
    export: str | None = None
    export_rate: float = 250.0


@dataclass
class MethodResult:
    name: str
    greedy_total: float = math.nan
    sequence_total: float = math.nan
    reordered_total: float = math.nan
    joint_total: float = math.nan
    executed: str = "sequence"
    order: list = field(default_factory=list)
    views: list = field(default_factory=list)
    success: bool = True
    straight_line_collisions: int = 0
    unplanned_collisions: int = 0
    toppra_total: float = math.nan
    solve_time: float = 0.0
    simulation: dict | None = None


# ---------------------------------------------------------------------- helpers
def check_output_dir(out: str) -> str:
    """Create ``out`` and check it is writable (clear error otherwise)."""
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, f".write-test-{os.getpid()}")
        with open(probe, "w") as f:
            f.write("ok")
        os.remove(probe)
    except OSError as e:
        raise ValueError(f"output folder {out!r} is not writable: {e.strerror or e}") from None
    return os.path.abspath(out)


def home_configuration(system) -> np.ndarray:
    """The system file's ``home`` configuration, else the collision-free sample nearest the range middle."""
    home = getattr(system, "home", None)
    if home is not None:
        return np.asarray(home, dtype=np.float64)
    mid = 0.5 * (system.lower + system.upper)
    cand = system.sample_configurations(256, seed=0)
    return cand[np.argmin(np.abs(cand - mid).sum(axis=1))]


def default_model_path(system_name: str, labels: tuple[str, ...] = ("trajopt", "toppra")) -> str | None:
    """The bundled time model of a system: ``assets/models/<system>-<labels>.pt`` for the first of
    ``labels`` that is shipped (by default the collision-aware one, trained with the system's
    obstacles as ``warp-etaik scan`` loads them, else the TOPPRA one); ``None`` if none exists.

    The TOPPRA models fit the system without obstacles (``load_system(name)``); a collision-aware
    model fits the system with the obstacles it was trained with, so pass ``labels=("toppra",)``
    for an obstacle-free system."""
    from ..time import bundled_model_path

    for label in labels:
        p = bundled_model_path(f"{system_name}-{label}")
        if p is not None:
            return p
    return None


def _load_time_model(system, cfg: ScanConfig):
    """The time model of ``eta-ik``: ``cfg.model`` (a path or a bundled model's name), else the bundled one."""
    from ..time import TimeModel

    path = cfg.model if cfg.model is not None else default_model_path(system.name)
    if path is None:
        raise ValueError(f"method 'eta-ik' needs a time model: no bundled model for system {system.name!r}; "
                         "train one (warp-etaik dataset ... && warp-etaik train ...) and pass --model")
    return TimeModel.load(path, system=system, device=cfg.device)


def _make_solver(system, method: str, cfg: ScanConfig, model=None):
    from .. import Solver

    objective, _ = METHODS[method]
    return Solver(system, objective=objective, time_model=model if objective == "mlp" else None,
                  num_seeds=cfg.num_seeds, refine_iters=cfg.refine_iters, device=cfg.device, seed=cfg.seed)


# ---------------------------------------------------------------------- the per-method pipeline
def _candidates(system, solver, select, views, q0, top_k, bar):
    """Greedy chain and candidate layers (K_v, dof) per view."""
    greedy, layers, per_view, t_solve = [], [], [], 0.0
    prev_layer = q0[None]
    q_prev = q0
    for v, view in enumerate(views):
        starts = np.concatenate([q_prev[None], prev_layer])
        res = solver.solve(np.repeat(view[None], len(starts), axis=0), starts, select=select, top_k=top_k)
        t_solve += res.compute_time
        greedy.append(res.q[0])
        pool = [res.q[0][None]] if res.success[0] else []
        if res.solutions is not None:
            pool += [res.solutions[p][res.solutions_success[p]] for p in range(len(starts))]
        else:  # top_k == 1: each start's best solution is the only one returned
            pool += [res.q[p][None] for p in range(len(starts)) if res.success[p]]
        pool = np.concatenate(pool)
        # a view no seed reached keeps the greedy chain's best attempt as its only candidate (reported as failed)
        layer = _dedupe(pool if len(pool) else res.q[:1], 0.05)[: 3 * top_k]
        layers.append(layer)
        per_view.append(dict(view=v, success=bool(res.success[0]), position_error=float(res.position_error[0]),
                             rotation_error=float(res.rotation_error[0]), candidates=len(layer),
                             solve_time=res.compute_time))
        q_prev = res.q[0] if res.success[0] else q_prev
        prev_layer = layer
        bar.update(1)
    return np.array(greedy), layers, per_view, t_solve


def _dedupe(q: np.ndarray, thresh: float) -> np.ndarray:
    keep = []
    for row in q:
        if all(np.abs(row - k).max() > thresh for k in keep):
            keep.append(row)
    return np.array(keep).reshape(len(keep), q.shape[1])


def _greedy_as_plan(table, greedy):
    from ..plan import ChainPlan, chain_cost

    layers = table.candidates
    idx = [int(np.argmin(np.abs(layers[v] - greedy[v]).max(axis=1))) for v in range(len(layers))]
    order = np.arange(len(layers))
    return ChainPlan(order=order, choice=np.array(idx), total=chain_cost(*table.layers(order), idx))


def _execute(system, q0, plan, layers, views, dwell, device=None):
    """TOPPRA-timed trajectory of a plan: straight moves where they are collision-free (checked every
    0.01 rad), the collision-free planner's trajectory where they are not.

    Returns ``(trajectory of the whole scan with the dwells, per-move facts, total move time [s], the
    per-move trajectories)``."""
    from ..plan import straight_line_clear
    from ..time import TimedTrajectory, execution_time

    qs = [q0] + [layers[v][c] for v, c in zip(plan.order, plan.choice, strict=True)]
    times, trajs = execution_time(system, np.array(qs[:-1]), np.array(qs[1:]), method="toppra",
                                  return_trajectory=True, dt=0.01)
    clear = straight_line_clear(system, np.array(qs[:-1]), np.array(qs[1:]), step=0.01)
    straight_times = np.array(times, dtype=np.float64)
    planned = np.zeros(len(trajs), dtype=bool)
    blocked = np.nonzero(~clear)[0]
    if len(blocked):  # moves whose straight line collides get a collision-free trajectory
        from ..plan import plan_collision_free

        plans = plan_collision_free(system, np.array(qs[:-1])[blocked], np.array(qs[1:])[blocked], device=device)
        for k, pr in zip(blocked, plans, strict=True):
            if pr.success:
                trajs[k], times[k], planned[k] = pr.trajectory, pr.duration, True
    t_all, q_all, qd_all, marks = [], [], [], []
    t0 = 0.0
    for tr in trajs:
        first = 1 if t_all else 0  # each segment starts where the previous one ended
        t_all.append(tr.t[first:] + t0)
        q_all.append(tr.q[first:])
        qd_all.append(tr.qd[first:])
        t0 += tr.duration
        marks.append(t0)
        if dwell > 0:
            n = max(2, int(round(dwell / 0.01)))
            t_all.append(t0 + np.linspace(0.01, dwell, n))
            q_all.append(np.repeat(tr.q[-1:], n, axis=0))
            qd_all.append(np.zeros((n, system.dof)))
            t0 += dwell
    traj = TimedTrajectory(t=np.concatenate(t_all), q=np.concatenate(q_all), qd=np.concatenate(qd_all),
                           qdd=np.zeros((sum(len(x) for x in q_all), system.dof)))
    moves = [dict(view=int(v), q=qs[k + 1], time=float(times[k]), straight_line_clear=bool(clear[k]),
                  planned=bool(planned[k]), straight_time=float(straight_times[k]),
                  collision_free=bool(clear[k] or planned[k]), target=views[v], arrive=float(marks[k]))
             for k, v in enumerate(plan.order)]
    return traj, moves, float(np.sum(times)), trajs


def _run_method(system, name, solver, cfg, views, q0, report, out):
    from ..plan import EdgeCostTable, plan_sequence, reorder_views
    from ..utils import progress_bar

    objective, select = METHODS[name]
    mr = MethodResult(name=name)
    bar = progress_bar(len(views), f"{name}: solve", cfg.progress)
    if cfg.log and not _kernels_cached("warp_etaik.kernels.lbfgs"):
        bar.write("compiling the solver kernels (first run only; about half a minute on a CPU, then cached)...")
    greedy, layers, per_view, mr.solve_time = _candidates(system, solver, select, views, q0, cfg.top_k, bar)
    bar.close()
    phases = progress_bar(4 if cfg.simulate else 2, f"{name}: sequence", cfg.progress)
    table = EdgeCostTable(system, q0, layers)
    plans = {"greedy": _greedy_as_plan(table, greedy), "sequence": plan_sequence(table)}
    if cfg.reorder:
        plans["reordered"] = reorder_views(table)
    if cfg.joint and solver.time_term is not None:
        plans["joint"], table = _joint_plan(solver, table, views, q0, min(plans.values(), key=_total), cfg.top_k)
        layers = table.candidates
    phases.update(1)
    phases.set_description(f"{name}: time + plan")
    mr.greedy_total = plans["greedy"].total
    mr.sequence_total = plans["sequence"].total
    mr.reordered_total = plans["reordered"].total if "reordered" in plans else math.nan
    mr.joint_total = plans["joint"].total if "joint" in plans else math.nan
    mr.executed = min(plans, key=lambda k: plans[k].total)
    plan = plans[mr.executed]
    traj, moves, mr.toppra_total, move_trajs = _execute(system, q0, plan, layers, views, cfg.dwell, cfg.device)
    mr.order = plan.order.tolist()
    mr.straight_line_collisions = int(sum(not m["straight_line_clear"] for m in moves))
    mr.unplanned_collisions = int(sum(not m["collision_free"] for m in moves))
    for m in moves:
        m.update(per_view[m["view"]])
    mr.views = moves
    mr.success = all(pv["success"] for pv in per_view)
    if cfg.export and name == cfg.method:
        from ..time import export_moves

        export_moves(cfg.export, system, move_trajs, rate_hz=cfg.export_rate,
                     moves=[dict(view=m["view"], planned=m["planned"]) for m in moves])
        report["export"] = dict(folder=os.path.abspath(cfg.export), index="index.json", rate_hz=cfg.export_rate,
                                method=name)
    report["methods"][name] = _method_json(mr, traj)
    write_json(os.path.join(out, "report.json"), report)
    phases.update(1)
    if cfg.simulate:
        from ..sim import simulate, write_recording

        if cfg.log and not _kernels_cached("newton._src.solvers.featherstone"):
            phases.write("compiling the simulation kernels (first run only; a few minutes on a CPU, then cached)...")
        phases.set_description(f"{name}: simulate")
        sim = simulate(system, traj, device=cfg.device or "cpu")
        mr.simulation = _sim_summary(system, sim, moves)
        phases.update(1)
        phases.set_description(f"{name}: record")
        rec = write_recording(system, sim, os.path.join(out, f"scan_{name}"))
        phases.update(1)
        mr.simulation["recording"] = [os.path.basename(p) for p in (rec if isinstance(rec, (list, tuple)) else [rec])]
    phases.close()
    report["methods"][name] = _method_json(mr, traj)
    write_json(os.path.join(out, "report.json"), report)
    return mr, traj


def _total(plan) -> float:
    return plan.total


def _joint_plan(solver, table, views, q0, best, top_k):
    """Sequence-level ETA-IK (:func:`~warp_etaik.plan.solve_sequence`) from the best plan's chain: every view
    re-solved for both its moves; the new configurations join the candidate layers (appended, so the other plans'
    choices stay valid) and the chain is planned again over them in the best plan's order (so it is never worse).
    Returns ``(plan, table)``; ``table.candidates`` are the new layers."""
    from ..plan import plan_sequence, solve_sequence

    order = np.asarray(best.order)
    layers = table.candidates
    chain = np.array([layers[v][c] for v, c in zip(order, best.choice, strict=True)])
    res = solve_sequence(solver, np.asarray(views)[order], q0, q_init=chain, top_k=top_k)
    extra = {int(v): res.q[k][None] for k, v in enumerate(order)
             if res.success[k] and np.abs(layers[v] - res.q[k]).max(axis=1).min() > 1e-9}
    table = table.with_candidates(extra)
    return plan_sequence(table, order), table


def _kernels_cached(module: str) -> bool:
    """Whether Warp's kernel cache holds a build of the Warp module ``module`` (by an earlier run), so that
    what needs it starts without compiling first (the solver: half a minute on a CPU, the simulation: minutes).
    A guess for the progress lines: a module whose code changed since compiles again."""
    import warp as wp

    wp.init()  # sets the cache folder (nothing to do when already initialised)
    folder = getattr(wp.config, "kernel_cache_dir", None)
    try:
        return bool(folder) and any(name.startswith(f"wp_{module}") for name in os.listdir(folder))
    except OSError:
        return False


def _sim_summary(system, sim, moves):
    out = dict(max_tracking_error=float(sim.max_tracking_error), collided=bool(sim.collided),
               first_collision_time=None if sim.first_collision_time is None else float(sim.first_collision_time))
    md = sim.min_distance_spheres
    out["min_distance_spheres"] = float(np.min(md))
    if getattr(sim, "min_distance_newton", None) is not None:
        out["min_distance_newton"] = float(np.min(sim.min_distance_newton))
    per = []
    t = np.asarray(sim.t)
    for m in moves:
        k = int(np.argmin(np.abs(t - m["arrive"])))
        reached = system.relative_pose(np.asarray(sim.q)[k][None])[0]
        tgt = np.asarray(m["target"])
        dq = min(np.linalg.norm(reached[3:] - tgt[3:]), np.linalg.norm(reached[3:] + tgt[3:]))
        per.append(dict(view=m["view"], tracking_error=float(np.asarray(sim.tracking_error)[k]),
                        reached_position_error=float(np.linalg.norm(reached[:3] - tgt[:3])),
                        reached_rotation_error=float(4 * math.asin(min(1.0, dq / 2))),
                        reached_relative_pose=reached.tolist()))
    out["per_view"] = per
    return out


def _method_json(mr: MethodResult, traj) -> dict:
    d = asdict(mr)
    d["trajectory"] = dict(t=traj.t[::5], q=traj.q[::5])
    return d


# ---------------------------------------------------------------------- entry point
def _previous_report(out: str, force: bool) -> dict | None:
    """The ``report.json`` already in ``out`` (``None``: none). A complete one is refused without ``force``,
    and so is a file that is not a scan report."""
    path = os.path.join(out, "report.json")
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            old = json.load(f)
        complete = bool(old.get("complete"))
    except (OSError, ValueError, AttributeError):
        old, complete = None, None
    if force:
        return old
    if complete is None:
        raise ValueError(f"{path} exists and is not a scan report; pass --force to replace it, or choose another "
                         "--out")
    if complete:
        raise ValueError(f"{path} holds a complete scan (finished {old.get('finished', '?')}); pass --force to "
                         "replace it and its plots and recordings, or choose another --out")
    return old


def _remove_outputs(out: str, old: dict | None) -> None:
    """Delete the plots and recordings an earlier scan in ``out`` listed, so that none is left beside the new
    report (files this run writes again are replaced anyway)."""
    if not isinstance(old, dict):
        return
    names = list(old.get("plots") or [])
    for m in (old.get("methods") or {}).values():
        names += list(((m or {}).get("simulation") or {}).get("recording") or [])
    for name in names:
        if isinstance(name, str) and os.path.basename(name) == name:
            with contextlib.suppress(OSError):
                os.remove(os.path.join(out, name))


def run_scan(cfg: ScanConfig) -> dict:
    """Run a scan simulation; writes ``report.json``, plots and recordings into ``cfg.out``.

    Every input (methods, device, system and its options, views, the time model, solver options) is
    checked before the output folder is touched. A complete ``report.json`` already in ``cfg.out`` is
    refused unless ``cfg.force``; then, as after an interrupted scan, the earlier report's plots and
    recordings are deleted before the new scan writes its own.

    Returns:
        The report (also in ``report.json``); ``report["complete"]`` is False when interrupted.

    Raises:
        ValueError: a bad input, naming it, or an output folder that holds a complete scan.
    """
    from .. import load_system, system_options
    from ..utils import check_int, check_real, check_threads, torch_threads, warp_device
    from .viewpoints import load_views, sphere_views

    for m in (cfg.method, *cfg.compare):
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; methods are {sorted(METHODS)}")
    warp_device(cfg.device, what="--device")
    if not cfg.views_file:
        check_real("cap_angle (--cap-angle)", cfg.cap_angle, positive=True, upper=180.0,
                   what="a half-angle in (0, 180] degrees")
    check_real("dwell (--dwell)", cfg.dwell, what="a pause >= 0 [s]")
    for name in ("top_k", "num_seeds"):
        check_int(f"{name} (--{name.replace('_', '-')})", getattr(cfg, name), 1)
    check_int("refine_iters (--refine-iters)", cfg.refine_iters, 0)
    check_threads(cfg.threads)
    if cfg.export:
        check_real("export_rate (--export-rate)", cfg.export_rate, positive=True, what="a control rate > 0 [Hz]")
    if cfg.enable is None:
        cfg = replace(cfg, enable=tuple(n for n in ("viewpoint_sphere",) if n in system_options(cfg.system)))
    system = load_system(cfg.system, enable=cfg.enable)
    views = load_views(cfg.views_file) if cfg.views_file else sphere_views(
        cfg.views, standoff=cfg.standoff, cap_angle=math.radians(cfg.cap_angle))
    cfg = replace(cfg, views=len(views))  # the report records the views scanned, also those of a file
    q0 = home_configuration(system)
    if system.min_distance(q0[None])[0] < 0:
        raise ValueError(f"the home configuration of {system.name!r} is in collision")
    methods = list(dict.fromkeys((cfg.method, *cfg.compare)))
    model = _load_time_model(system, cfg) if any(METHODS[m][0] == "mlp" for m in methods) else None
    solvers = {name: _make_solver(system, name, cfg, model) for name in methods}
    # every input is good: now the output folder, which may hold a scan that is not to be lost
    old = _previous_report(os.path.abspath(cfg.out), cfg.force) if os.path.isdir(cfg.out) else None
    out = check_output_dir(cfg.out)
    if cfg.export:
        check_output_dir(cfg.export)
    _remove_outputs(out, old)
    report = dict(complete=False, config=asdict(cfg), system=system.fingerprint(), views=views, q_start=q0,
                  joint_names=system.joint_names, methods={}, started=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_json(os.path.join(out, "report.json"), report)
    results, trajs = {}, {}
    from .plots import plot_scan

    # torch's threads for the MLP: --threads, else the library's choice for a solve's rows (starts x seeds)
    rows = cfg.num_seeds * (1 + 3 * cfg.top_k) if model is not None else None
    try:
        for name in methods:
            with torch_threads(cfg.threads, rows=rows):
                results[name], trajs[name] = _run_method(system, name, solvers.pop(name), cfg, views, q0, report,
                                                         out)
        report["summary"] = summary_rows(results, cfg.method)
        report["plots"] = plot_scan(system, results, trajs, out, dwell=cfg.dwell)
        report["complete"] = True
    except KeyboardInterrupt:
        report["interrupted"] = True
        report["summary"] = summary_rows(results, cfg.method) if results else []
        write_json(os.path.join(out, "report.json"), report)
        raise
    report["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    write_json(os.path.join(out, "report.json"), report)
    return report


def _max_reached(sim: dict, key: str) -> float:
    per = sim.get("per_view") or []
    return max((float(v[key]) for v in per), default=math.nan)


def summary_rows(results: dict, main: str) -> list[dict]:
    """One row per method: totals, this method's scan time over the main method's, success, validation.

    Keys: ``method``; ``main`` (this is the main method); ``solve_time`` [s] (the IK solves' compute time
    over all views); ``greedy``, ``sequence``, ``reordered``, ``joint`` [s] (closed-form chain times of the
    four plans), ``executed`` (the plan run); ``toppra_total`` [s] (the scan time: TOPPRA times of the executed
    moves, dwells not included); ``time_over_main`` (``toppra_total`` / the main method's: above 1, the
    main method's scan is that many times faster); ``success``; ``straight_line_collisions`` (moves
    detoured by the planner), ``unplanned_collisions`` (moves left colliding); and from the Newton
    simulation (NaN / ``None`` without it) ``max_tracking_error`` [rad], ``max_reached_position_error``
    [m] and ``max_reached_rotation_error`` [rad] (the relative pose reached at each view's arrival against
    its target, largest over the views), ``collided``.
    """
    rows = []
    base = {k: r.toppra_total for k, r in results.items()}
    for k, r in results.items():
        sim = r.simulation or {}
        rows.append(dict(method=k, main=k == main, solve_time=r.solve_time, greedy=r.greedy_total,
                         sequence=r.sequence_total, reordered=r.reordered_total, joint=r.joint_total,
                         executed=r.executed,
                         toppra_total=r.toppra_total,
                         time_over_main=(base[k] / base[main]) if main in base and base[main] > 0 else math.nan,
                         success=r.success, straight_line_collisions=r.straight_line_collisions,
                         unplanned_collisions=r.unplanned_collisions,
                         max_tracking_error=sim.get("max_tracking_error", math.nan),
                         max_reached_position_error=_max_reached(sim, "reached_position_error"),
                         max_reached_rotation_error=_max_reached(sim, "reached_rotation_error"),
                         collided=sim.get("collided")))
    return rows


def _num(v, fmt: str, scale: float = 1.0, suffix: str = "") -> str:
    """A table number, or a dash where there is none (NaN, ``None``)."""
    if v is None or not math.isfinite(float(v)):
        return "-"
    return format(scale * float(v), fmt) + suffix


def _plan_num(total) -> str:
    """A plan's total [s]: the chain's time, with its moves whose straight line collides counted apart (each adds
    the edge-cost penalty :data:`warp_etaik.plan.COLLISION_PENALTY` to ``total``)."""
    from ..plan import COLLISION_PENALTY

    if total is None or not math.isfinite(float(total)) or float(total) < COLLISION_PENALTY:
        return _num(total, ".3f")
    k = int(float(total) // COLLISION_PENALTY)
    return f"{float(total) - k * COLLISION_PENALTY:.3f} + {k} colliding"


def format_summary(rows: list[dict]) -> str:
    """The summary table printed at the end of a scan (the columns: :func:`summary_rows`, README.md)."""
    main = next((r["method"] for r in rows if r.get("main")), None)
    head = ("method", "IK solve [s]", "greedy [s]", "sequence [s]", "reordered [s]", "joint [s]", "executed",
            "scan time [s]",
            f"scan time / {main}'s" if main else "scan time / main's", "IK success", "detoured moves",
            "colliding moves", "max track err [rad]", "max reached err [mm]", "max reached err [rad]",
            "sim collision")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        vals = (r["method"], _num(r["solve_time"], ".2f"), _plan_num(r["greedy"]), _plan_num(r["sequence"]),
                _plan_num(r["reordered"]), _plan_num(r.get("joint")), r["executed"], _num(r["toppra_total"], ".3f"),
                _num(r["time_over_main"], ".3f", suffix="x"), "yes" if r["success"] else "NO",
                str(r["straight_line_collisions"]), str(r["unplanned_collisions"]),
                _num(r["max_tracking_error"], ".4f"), _num(r["max_reached_position_error"], ".2f", 1e3),
                _num(r["max_reached_rotation_error"], ".4f"),
                {True: "YES", False: "none", None: "not simulated"}[r["collided"]])
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)
