"""Solver benchmark: compute time per solve, success rate, pose errors and TOPPRA execution time.

Usage:
    python tools/bench_solver.py [--device cuda:0] [--systems dual_franka ur5_iiwa]
        [--seeds 20 2000 200000] [--problems 1000] [--objectives distance closed_form mlp] [--out DIR]

Prints device, versions and sizes beside every median and writes ``bench_solver.json``
under ``--out`` (default: the ``OUT`` environment variable; nothing is written without either).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np


def versions() -> dict:
    import newton
    import torch
    import warp as wp

    import warp_etaik

    return dict(warp=wp.__version__, newton=newton.__version__, torch=torch.__version__,
                warp_etaik=warp_etaik.__version__, python=platform.python_version())


def device_name(device) -> str:
    import warp as wp

    d = wp.get_device(device)
    return f"{d.name} ({d.alias})" if d.is_cuda else f"cpu ({platform.processor() or platform.machine()})"


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def make_solver(system, objective, seeds, device, model, iters):
    from warp_etaik import Solver

    kw = {} if iters is None else dict(lbfgs_iters=iters)
    return Solver(system, objective=objective, time_model=model, num_seeds=seeds, device=device, **kw)


def bench_system(name, args, rows):
    from warp_etaik import load_system
    from warp_etaik._src.time.pool import toppra_times

    system = load_system(name)
    model = None
    if "mlp" in args.objectives:
        from warp_etaik._src.time.time_model import TimeModel
        from warp_etaik.apps.scan import default_model_path

        path = default_model_path(name, labels=("toppra",))  # the system has no obstacles
        model = TimeModel.load(path, system=system, device=args.device) if path else None
    q_t = system.sample_configurations(args.problems, seed=101)
    q_s = system.sample_configurations(args.problems, seed=202)
    target = system.relative_pose(q_t)
    for objective in args.objectives:
        if args.deadline and time.time() > args.deadline:
            print(f"[{name}] time budget spent: skipping the remaining rows")
            return
        if objective == "mlp" and model is None:
            print(f"[{name}] no time model: skipping objective mlp")
            continue
        for seeds in args.seeds:
            if args.deadline and time.time() > args.deadline:
                print(f"[{name}] time budget spent: skipping the remaining rows")
                return
            solver = make_solver(system, objective, seeds, args.device, model, args.iters)
            t_one = median_time(lambda s=solver: s.solve(target[:1], q_s[:1]), args.repeats)
            n = args.problems if seeds <= args.max_seeds_for_accuracy else min(args.problems, 5)
            chunk = max(1, min(n, args.max_rows // seeds))
            res = [solver.solve(target[i:i + chunk], q_s[i:i + chunk]) for i in range(0, n, chunk)]
            t_batch = median_time(lambda s=solver, c=chunk: s.solve(target[:c], q_s[:c]), max(1, args.repeats // 3), 0)
            q = np.concatenate([r.q for r in res])
            ok = np.concatenate([r.success for r in res])
            pe = np.concatenate([r.position_error for r in res])
            re = np.concatenate([r.rotation_error for r in res])
            t_exec = toppra_times(q_s[:n], q, system)
            row = dict(system=name, objective=objective, seeds=seeds, problems=n, median_ms_one_query=1e3 * t_one,
                       success=float(ok.mean()), position_error_mean=float(pe[ok].mean()) if ok.any() else None,
                       position_error_max=float(pe[ok].max()) if ok.any() else None,
                       rotation_error_max=float(re[ok].max()) if ok.any() else None,
                       toppra_time_mean=float(t_exec[ok].mean()) if ok.any() else None,
                       toppra_time_reference=float(toppra_times(q_s[:n], q_t[:n], system).mean()),
                       lbfgs_iters=solver.lbfgs_iters, mppi_iters=solver.mppi_iters, graph=solver.graph_mode,
                       time_line_search=solver.line_search_for(chunk * seeds),  # of the batch
                       time_line_search_one_query=solver.line_search_for(seeds),
                       median_ms_per_problem_batch=1e3 * t_batch / chunk, batch=chunk)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:  # written after every row, so a run cut short keeps what it measured
                os.makedirs(args.out, exist_ok=True)
                with open(os.path.join(args.out, "bench_solver.json"), "w") as f:
                    json.dump(dict(info=args.info, rows=rows), f, indent=1)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None)
    p.add_argument("--systems", nargs="*", default=["dual_franka", "ur5_iiwa"])
    p.add_argument("--seeds", nargs="*", type=int, default=[20, 2000, 200000])
    p.add_argument("--objectives", nargs="*", default=["distance", "closed_form", "mlp"])
    p.add_argument("--problems", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--max-rows", type=int, default=200_000, help="largest problems x seeds per solve call")
    p.add_argument("--max-seeds-for-accuracy", type=int, default=2000)
    p.add_argument("--out", default=os.environ.get("OUT"))
    p.add_argument("--time-budget", type=float, default=0.0, help="seconds; later rows are skipped (0: no limit)")
    args = p.parse_args()
    args.deadline = time.time() + args.time_budget if args.time_budget > 0 else 0.0
    import warp as wp

    wp.config.quiet = True
    info = dict(device=device_name(args.device), versions=versions(), date=time.strftime("%Y-%m-%d"),
                command="python tools/bench_solver.py " + " ".join(os.sys.argv[1:]))
    print(json.dumps(info), flush=True)
    args.info = info
    rows = []
    for name in args.systems:
        bench_system(name, args, rows)
    hdr = ("system", "objective", "seeds", "problems", "median ms/query", "ms/problem in batch", "success",
           "pos err max [m]", "TOPPRA mean [s]", "reference [s]")
    print("\n| " + " | ".join(hdr) + " |\n|" + "---|" * len(hdr))
    for r in rows:
        f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
        print(f"| {r['system']} | {r['objective']} | {r['seeds']} | {r['problems']} | {r['median_ms_one_query']:.2f}"
              f" | {r['median_ms_per_problem_batch']:.3f} (x{r['batch']})"
              f" | {100 * r['success']:.1f}% | {f(r['position_error_max'], '.2e')} | {f(r['toppra_time_mean'], '.3f')}"
              f" | {r['toppra_time_reference']:.3f} |")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bench_solver.json"), "w") as f:
            json.dump(dict(info=info, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
