"""The host side of ``Solver.solve``: each solve's wall time less the time of its launches, on both paths.

    python tools/bench_host.py --device cpu --system ur5_iiwa --problems 1 --solves 400 [--json FILE]

A solve of a few rows and one iteration of each stage (closed form, so that the launches are short and the host's
part is not lost in their noise), repeated: around every solve the wall time, and inside it the time of the one
call that issues its launches (``FusedSolve.run`` on the fused path, ``StagedSolve._run`` on the staged one; on CUDA
the graph's replay, not synchronised). The difference is what the host adds: input checks, the uploads, the
readback and its synchronisation, the float64 check of the poses, the result. On the CPU device the launches run
inside that call, so the difference is the host's own work; on CUDA it also holds the wait for the GPU to finish.
Prints medians (ms) and, with ``--json``, writes them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def host_side(system, *, fused: bool, problems: int, solves: int, device: str) -> dict:
    """Medians [ms] of a solve's wall time, its launch call and their difference over ``solves`` solves."""
    from warp_etaik import Solver

    solver = Solver(system, objective="closed_form", num_seeds=4, lbfgs_iters=1, refine_iters=1, mppi_iters=1,
                    fused=fused, device=device)
    owner, name = (solver._fused, "run") if fused else (solver, "_run")
    launches = getattr(owner, name)
    spans: list[float] = []

    def timed(*args, **kw):
        t = time.perf_counter()
        launches(*args, **kw)
        spans.append(time.perf_counter() - t)

    setattr(owner, name, timed)
    q_start = system.sample_configurations(problems, seed=11)
    target = system.relative_pose(system.sample_configurations(problems, seed=12))
    for _ in range(5):  # buffers, modules, graphs
        solver.solve(target, q_start, allow_start_in_collision=True)
    spans.clear()
    walls = []
    for _ in range(solves):
        t = time.perf_counter()
        solver.solve(target, q_start, allow_start_in_collision=True)
        walls.append(time.perf_counter() - t)
    wall, run = np.array(walls) * 1e3, np.array(spans) * 1e3
    return dict(path="fused" if fused else "staged", wall_ms=float(np.median(wall)),
                launches_ms=float(np.median(run)), host_ms=float(np.median(wall - run)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--problems", type=int, default=1)
    p.add_argument("--solves", type=int, default=400)
    p.add_argument("--json", default=None, help="write the medians here")
    a = p.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    from warp_etaik import load_system

    system = load_system(a.system)
    rows = [host_side(system, fused=f, problems=a.problems, solves=a.solves, device=a.device) for f in (True, False)]
    print(f"{a.system}, {a.problems} problem(s) x 4 seeds, {a.device}, medians of {a.solves} solves (ms)")
    print("path | solve | its launches | host side")
    for r in rows:
        print(f"{r['path']} | {r['wall_ms']:.3f} | {r['launches_ms']:.3f} | {r['host_ms']:.3f}")
    if a.json:
        tmp = a.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(dict(device=a.device, system=a.system, problems=a.problems, solves=a.solves,
                           warp=wp.config.version, rows=rows), f, indent=1)
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
