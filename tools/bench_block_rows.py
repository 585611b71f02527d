"""The fused solve with a block's working rows in shared memory against the same kernel on global memory.

    python tools/bench_block_rows.py --device cuda:0 --objectives closed_form mlp --seeds 20 2000 --out DIR

``kernels/block_rows.py`` keeps the cost's transforms, centres and force sums of a block's rows and each work item's
L-BFGS history in shared tiles (``FusedSolve(shared_rows=True)``; ``warp_etaik._src.ik.fused.local_rows`` sizes
them). For each (objective, seeds) this builds three fused solvers of ``ur5_iiwa`` (or ``--system``) in one process:
``full`` (the rows and the histories in shared memory), ``rows`` (the histories in global memory) and ``global``
(neither: the kernel's views all take the global arrays; the default), and times ``Solver.solve`` of the same
reachable problems, one at a time (wall time around the call, synchronised; medians after two warm-up solves). The
answers should agree: bit for bit on the CPU, and on CUDA the seed chosen and its time to float32 rounding (the
force sums' atomic additions run in another order). Prints a table last and writes ``bench_block_rows.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

VARIANTS = ("full", "rows", "global")


def _rows_only(base):
    """``fused.local_rows`` without the histories."""
    def rows_only(*args, **kw):
        local = base(*args, **kw)
        return None if local is None or local[0] == 0 else local[:3] + (0, local[4])
    return rows_only


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--system", default="ur5_iiwa")
    ap.add_argument("--objectives", nargs="+", default=["closed_form", "mlp"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[20, 2000])
    ap.add_argument("--repeats", type=int, default=8, help="timed solves a row (after two warm-up solves)")
    ap.add_argument("--out", default=None, help="directory for bench_block_rows.json")
    args = ap.parse_args(argv)

    import warp as wp

    from warp_etaik import Solver, load_system
    from warp_etaik._src.ik import fused

    wp.config.quiet = True
    system = load_system(args.system)
    n = args.repeats + 2
    targets = system.relative_pose(system.sample_configurations(n, seed=303))
    starts = system.sample_configurations(n, seed=404)
    base = fused.local_rows
    rows = []
    try:
        for objective in args.objectives:
            kw = dict(time_model=f"{system.name}-toppra") if objective == "mlp" else {}
            for seeds in args.seeds:
                for variant in VARIANTS:
                    fused.local_rows = _rows_only(base) if variant == "rows" else base
                    solver = Solver(system, objective=objective, num_seeds=seeds, fused=True, device=args.device,
                                    **kw)
                    solver._fused = fused.FusedSolve(solver, fused.fused_time_kind(solver.time_term),
                                                     shared_rows=variant != "global")
                    times, answers = [], []
                    for i in range(n):
                        wp.synchronize_device(args.device)
                        t0 = time.perf_counter()
                        r = solver.solve(targets[i:i + 1], starts[i:i + 1])
                        wp.synchronize_device(args.device)
                        if i >= 2:
                            times.append((time.perf_counter() - t0) * 1e3)
                        answers.append(dict(seed=int(r.seed_index[0]), success=bool(r.success[0]),
                                            q=np.asarray(r.q[0], np.float64).tolist()))
                    rows.append(dict(objective=objective, seeds=seeds, variant=variant,
                                     local=solver._fused.local, median_ms=float(np.median(times)),
                                     min_ms=float(np.min(times)), times_ms=times, answers=answers))
                    print(f"{objective:12s} {seeds:7d} {variant:7s} local={solver._fused.local} median "
                          f"{rows[-1]['median_ms']:.2f} ms", flush=True)
    finally:
        fused.local_rows = base
    device = wp.get_device(args.device)
    print(f"\n{device.name} ({args.device}), {args.system}, fused solve of one problem, median of {args.repeats}")
    print("| objective | seeds | rows and histories shared | rows shared | global memory | global / full | "
          "same seeds |")
    print("|---|---|---|---|---|---|---|")
    for i in range(0, len(rows), len(VARIANTS)):
        full, part, glob = rows[i:i + len(VARIANTS)]
        same = all(a["seed"] == b["seed"] == c["seed"]
                   for a, b, c in zip(full["answers"], part["answers"], glob["answers"], strict=True))
        print(f"| {full['objective']} | {full['seeds']} | {full['median_ms']:.2f} ms | {part['median_ms']:.2f} ms | "
              f"{glob['median_ms']:.2f} ms | {glob['median_ms'] / full['median_ms']:.2f}x | {same} |")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "bench_block_rows.json"), "w") as f:
            json.dump(dict(device=device.name, system=args.system, repeats=args.repeats, rows=rows), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
