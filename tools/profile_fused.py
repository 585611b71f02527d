"""Where the fused solve's time goes inside its one kernel: each block's cycles in each stage.

    python tools/profile_fused.py --device cuda:0 --objectives mlp closed_form --seeds 1 20 2000 --out DIR

For each (objective, seeds) it builds the profiling variant of ``kernels/solve.py`` (``solve_kernel(profile=True)``:
thread 0 of every block reads the SM's cycle counter after every block barrier and adds the cycles since the last
reading to its block's slot of the stage), runs one warm-up solve and one measured solve of ``ur5_iiwa`` (a fixed
reachable problem), and prints per stage the microseconds (cycles converted with the cycles per nanosecond of the GPU's
global timer), per cost evaluation and per L-BFGS iteration, of block 0 and of the block that ran longest (blocks run
the same stages on other seeds, whose sphere pairs differ), and the median block's time. The profiling build adds a
clock read per stage; the production solve is timed in the same run, and so is the GPU time of its launches (its CUDA
graph replayed between timing events: the solve's wall time less it is the host's side). On the CPU the clocks read 0
(the run checks that the profiling build gives the production build's answer). ``--block-dims 64 128`` repeats the
objectives without the network at each number of threads a block (``fused.BLOCK_PLAIN``, set before the solvers are
built), ``--stage-rows 64 128`` at each number of rows a block stages (``fused.PLAIN_STAGE_ROWS``: the largest work
item).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

STAGE_ORDER = ("seeding", "mppi", "lbfgs", "polish", "refine", "final")
EVAL_STAGES = ("fk", "spread", "collision", "subtree", "features", "mlp", "mlp_output", "mlp_base", "time_row",
               "add_time")


def _solver(system, objective: str, seeds: int, device, profile: bool):
    from warp_etaik import Solver
    from warp_etaik._src.ik.fused import FusedSolve, fused_time_kind

    kw = dict(time_model=f"{system.name}-toppra") if objective == "mlp" else {}
    s = Solver(system, objective=objective, num_seeds=seeds, fused=True, device=device, **kw)
    if profile:
        s._fused = FusedSolve(s, fused_time_kind(s.time_term), profile=True)
    return s


def _timed_solve(s, target, q_start, dev) -> tuple[float, object]:
    import warp as wp

    wp.synchronize_device(dev)
    t0 = time.perf_counter()
    res = s.solve(target, q_start)
    wp.synchronize_device(dev)
    return (time.perf_counter() - t0) * 1e3, res


def graph_ms(s, dev, repeats: int) -> float | None:
    """GPU milliseconds of a solve's launches: its captured graph (the last solve's inputs) replayed between two
    timing events, median of ``repeats``; ``None`` off CUDA or without one graph. The solve's wall time less this is
    the host's side (checks, transfers, the float64 check, the result) and the launch latency."""
    import warp as wp

    graphs = list(s._fused.graphs.values()) if dev.is_cuda else []
    if len(graphs) != 1:
        return None
    times = []
    for _ in range(repeats):
        start, end = wp.Event(dev, enable_timing=True), wp.Event(dev, enable_timing=True)
        wp.record_event(start)
        wp.capture_launch(graphs[0])
        wp.record_event(end)
        times.append(wp.get_event_elapsed_time(start, end))
    return sorted(times)[repeats // 2]


def lbfgs_per_iteration(stages: dict, iterations: float) -> float:
    """Microseconds an L-BFGS iteration: the L-BFGS stage and the refinement over the iterations of both (the
    kernel counts both passes' iterations; the refinement's lap also holds its polish, taken as long as the first)."""
    refine = stages["refine"] - stages["polish"] if stages["refine"] > 0.0 else 0.0
    return (stages["lbfgs"] + refine) / max(iterations, 1.0)


def profile_one(system, objective: str, seeds: int, dev, repeats: int) -> dict:
    from warp_etaik.kernels import solve as ksolve

    q_start = system.sample_configurations(1, seed=202)
    target = system.relative_pose(system.sample_configurations(1, seed=101))
    prod = _solver(system, objective, seeds, dev, profile=False)
    _timed_solve(prod, target, q_start, dev)
    runs = [_timed_solve(prod, target, q_start, dev) for _ in range(repeats)]
    prod_ms = sorted(ms for ms, _ in runs)[repeats // 2]
    prod_res = runs[-1][1]
    gpu_ms = graph_ms(prod, dev, repeats)

    s = _solver(system, objective, seeds, dev, profile=True)
    _timed_solve(s, target, q_start, dev)  # builds the buffers and loads the module
    bufs = s._fused.buffers(1)
    bufs.scratch.prof.zero_()
    prof_ms, res = _timed_solve(s, target, q_start, dev)
    names = ksolve.PROFILE_STAGES
    p = bufs.scratch.prof.numpy().reshape(-1, ksolve.PROFILE_SLOTS)  # (blocks, slots)
    kernel = p[:, names.index("kernel")]
    ns0 = float(p[0, names.index("kernel_ns")])  # block 0's clock rate converts every block's cycles
    cyc_per_ns = float(kernel[0]) / ns0 if ns0 > 0 else 0.0
    us = (lambda c: c / cyc_per_ns / 1e3) if cyc_per_ns > 0 else (lambda c: 0.0)
    sch = bufs.schedule
    slow = int(np.argmax(kernel))
    same = bool(np.array_equal(np.asarray(res.q), np.asarray(prod_res.q)))
    return dict(objective=objective, seeds=seeds, blocks=sch.blocks, group=sch.group, block_dim=sch.block_dim,
                scratch_rows=sch.scratch_rows, production_ms=prod_ms, graph_ms=gpu_ms, profile_ms=prof_ms,
                clock_ghz=cyc_per_ns, **block_stages(p[0], us), slowest_block=slow,
                slowest_block_us=us(float(kernel[slow])), median_block_us=us(float(np.median(kernel))),
                slowest=block_stages(p[slow], us), same_answer_as_production=same)


def block_stages(v: np.ndarray, us) -> dict:
    """One block's slots (``kernels.solve.PROFILE_STAGES``) as microseconds a stage, an evaluation and an iteration."""
    from warp_etaik.kernels import solve as ksolve

    v = {n: float(v[i]) for i, n in enumerate(ksolve.PROFILE_STAGES)}
    evals, iters = max(v["evaluations"], 1.0), max(v["iterations"], 1.0)
    stages = {n: us(v[n]) for n in STAGE_ORDER}
    ev = {n: us(v[n]) for n in EVAL_STAGES}
    return dict(kernel_us=us(v["kernel"]), evaluations=v["evaluations"], rows=v["rows"], iterations=v["iterations"],
                stages_us=stages, evaluate_us=ev, evaluate_us_per_call={n: ev[n] / evals for n in EVAL_STAGES},
                step_us_per_iteration=us(v["step"]) / iters, lbfgs_other_us=us(v["lbfgs_other"]),
                lbfgs_us_per_iteration=lbfgs_per_iteration(stages, iters),
                mppi_us={n: us(v[n]) for n in ("mppi_sample", "mppi_cost", "mppi_update")})


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--objectives", nargs="+", default=["mlp", "closed_form"])
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 20, 2000])
    p.add_argument("--repeats", type=int, default=5, help="production solves timed (median)")
    p.add_argument("--block-dims", nargs="+", type=int, default=None,
                   help="threads a block without the network (fused.BLOCK_PLAIN; default: the library's)")
    p.add_argument("--stage-rows", nargs="+", type=int, default=None,
                   help="rows a block stages at once without the network (fused.PLAIN_STAGE_ROWS: a work item's "
                        "seeds times its trials at most; default: the library's)")
    p.add_argument("--out", default=None, help="directory for profile_fused.json")
    a = p.parse_args(argv)
    if any(b <= 0 or b % 32 for b in a.block_dims or []):
        p.error(f"--block-dims must be positive multiples of 32 (whole warps), got {a.block_dims}")
    if any(n <= 0 for n in a.stage_rows or []):
        p.error(f"--stage-rows must be positive, got {a.stage_rows}")

    import warp as wp

    from warp_etaik import load_system
    from warp_etaik._src.ik import fused

    wp.config.quiet = True
    dev = wp.get_device(a.device)
    system = load_system(a.system)
    default_block, default_stage = fused.BLOCK_PLAIN, fused.PLAIN_STAGE_ROWS
    rows = []
    for obj in a.objectives:
        plain = obj != "mlp"
        for block in (a.block_dims or [default_block]) if plain else [default_block]:
            for stage in (a.stage_rows or [default_stage]) if plain else [default_stage]:
                fused.BLOCK_PLAIN, fused.PLAIN_STAGE_ROWS = block, stage
                try:
                    for S in a.seeds:
                        r = dict(profile_one(system, obj, S, dev, a.repeats), stage_rows=stage)
                        rows.append(r)
                        print(json.dumps(r), flush=True)
                finally:
                    fused.BLOCK_PLAIN, fused.PLAIN_STAGE_ROWS = default_block, default_stage
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "profile_fused.json"), "w") as f:
            json.dump(dict(device=dev.name, rows=rows), f, indent=1)
    print(f"\n{dev.name}: microseconds a stage of block 0 and of the slowest block (the profiling build's kernel)")
    cols = ["obj", "seeds", "blocks x dim, seeds an item", "solve ms", "graph ms", "median block us", "block",
            "kernel us", *STAGE_ORDER, "iters", "us/iter", "step/iter", *[f"{n}/eval" for n in EVAL_STAGES]]
    print(" | ".join(cols))
    for r in rows:
        for block, b in ((0, r), (r["slowest_block"], r["slowest"])):
            cells = [r["objective"], str(r["seeds"]), f"{r['blocks']}x{r['block_dim']} g{r['group']}",
                     f"{r['production_ms']:.2f}", "-" if r["graph_ms"] is None else f"{r['graph_ms']:.2f}",
                     f"{r['median_block_us']:.0f}", str(block), f"{b['kernel_us']:.0f}",
                     *[f"{b['stages_us'][n]:.0f}" for n in STAGE_ORDER], f"{b['iterations']:.0f}",
                     f"{b['lbfgs_us_per_iteration']:.1f}", f"{b['step_us_per_iteration']:.1f}",
                     *[f"{b['evaluate_us_per_call'][n]:.1f}" for n in EVAL_STAGES]]
            print(" | ".join(cells))
    bad = [r for r in rows if not r["same_answer_as_production"]]
    if bad:
        print(f"WARNING: the profiling build changed the answer in {len(bad)} runs", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
