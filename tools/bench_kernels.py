"""Kernel microbenchmarks and the floor (issue #8): one script, one table.

Measures, per system and batch size (rows; seeds of one problem for the solves):

1. FK of all links (``kernels.fk.fk_kernel``), 2. relative-pose residual + Jacobian
(``kernels.pose.residual_jacobian_kernel``, what ``DualArmSystem.residual`` launches),
3. sphere collision cost + gradient and 4. the fused cost value + gradient (both through
``Solver._evaluate``), 5. the MLP time term value + gradient (``TimeTermMLP`` on Warp arrays),
6. one L-BFGS iteration ((solve at ``--lbfgs-iters`` minus solve at ``--iters-lo``) / difference)
and 7. a full ``Solver.solve``; beside them the peers on the same robot and batch:
``newton.eval_fk`` (B worlds), Newton's batched FK (the one ``newton.ik`` uses), ``newton.ik``
(LM, analytic Jacobian, via ``NewtonRelativeIK``) and ``pytorch-kinematics`` FK and Jacobian
(one arm: the tool robot's URDF; a dual-arm system has two URDFs). The card's ceilings
(device copy bandwidth, fp32 matmul rate) are measured in the same run and the achieved fraction
of both is printed for every row whose bytes and FLOPs are counted (``tools/bench_kernels_counts.py``); an
L-BFGS iteration with the time network also gets the fraction of the matrix-product rate at the network's
precision (fp16 for the fused solve on CUDA, tf32 for the staged torch network; ``PRECISION_RATES``).

Usage:
    python tools/bench_kernels.py [--device cpu|cuda:0] [--systems ur5_iiwa dual_franka]
        [--sizes 1 20 2000 20000 200000] [--solve-sizes ...] [--items fk jacobian collision cost mlp solve]
        [--objectives distance mlp pose-only] [--repeats 30] [--solve-repeats 5] [--time-budget 480]
        [--no-peers] [--no-graph] [--cpu-graph] [--pk-graph] [--torch-threads N] [--out DIR]
        [--solve-configs "3 trials:line_search_scales=(0.1, 0.4, 1.0)" ...]

Sizes run in the order given, every item at one size before the next size. On a GPU machine:
    python tools/bench_kernels.py --device cuda:0 --time-budget 480 --out DIR

Timing: every operation is a zero-argument callable on preallocated device arrays, built by one
factory of the items' modules (re-point them there when the solver changes).
After ``--warmup`` calls, ``latency`` is the median of ``--repeats`` single calls, each bracketed by
``wp.synchronize_device``; ``median`` is the per-call median with calls issued back to back
(enough calls per sample to last ``--min-sample-ms``; equal to the latency on the CPU device or
for calls longer than that). On CUDA the Warp launches are also captured in a CUDA graph
(``wp.ScopedCapture``), and operations that run torch are captured with ``torch.cuda.graph``
with Warp on the capturing stream; both modes are reported. Prints device, driver, versions and
sizes beside each number and writes ``bench_kernels.json`` under ``--out`` (default: the ``OUT`` variable)
after every row; a Markdown table is printed last.

This file holds the runner (rows, floor fractions, the JSON file), the table and the command line; its
siblings in ``tools/`` hold the rest, one concept a module:

- ``bench_kernels_measure.py``: versions and device, the timer, the card's ceilings, CUDA-graph capture;
- ``bench_kernels_counts.py``: the FLOP and byte counts of the floor fractions;
- ``bench_kernels_context.py``: the per-system context, the ``Op`` record, threads-per-row overrides;
- ``bench_kernels_items.py``: the kernel items (FK, Jacobian, collision, cost, MLP);
- ``bench_kernels_solve.py``: the solve and batch items, ``--solve-configs``;
- ``bench_kernels_peers.py``: ``newton.eval_fk``, Newton's batched FK, ``newton.ik``, pytorch-kinematics;
- ``bench_kernels_registry.py``: the list of what is measured, built from the command line.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

from bench_kernels_context import POLICIES, Ctx, Op, Skip, fixed_threads
from bench_kernels_measure import capture_torch, capture_warp, device_info, measure, measure_ceilings, sync, versions
from bench_kernels_registry import is_variant, registry
from bench_kernels_solve import _solve_config, make_solve

__all__ = ["ALL_SIZES", "ITEMS", "POLICIES", "Ctx", "Op", "Runner", "Skip", "capture_torch", "capture_warp",
           "device_info", "fixed_threads", "is_variant", "main", "measure", "measure_ceilings", "registry", "sync",
           "table", "versions"]
"""The CLI's names, and those other tools import from it (``fixed_threads``, ``versions``, ``device_info``)."""

ALL_SIZES = [1, 20, 32, 2000, 20000, 200000]
ITEMS = ("fk", "jacobian", "collision", "cost", "mlp", "solve", "batch")


# ----------------------------------------------------------------------------- runner
#: The ceiling a solve's FLOP fraction is also given of, by the time network's matrix-product precision (its FLOPs
#: are nearly all of a solve's; bf16 runs at the fp16 tensor rate).
PRECISION_RATES = {"fp32": "fp32_flops", "tf32": "tf32_flops", "fp16": "fp16_flops", "bf16": "fp16_flops"}


class Runner:
    def __init__(self, args, info: dict, ceilings: dict):
        self.args, self.info, self.ceilings = args, info, ceilings
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()
        self.stopped = None
        dev = info["device"]
        short = dev.get("nvidia_smi", dev["name"]).split(",")[0]
        v = info["versions"]
        self.tag = f"{short} | warp {v['warp']} newton {v['newton']} torch {v['torch']}"

    def over_budget(self) -> bool:
        if self.args.time_budget and time.perf_counter() - self.t0 > self.args.time_budget:
            if not self.stopped:
                self.stopped = f"time budget {self.args.time_budget:.0f} s exceeded"
                print(f"# {self.stopped}: no more rows", flush=True)
            return True
        return False

    def save(self):
        if not self.args.out:
            return
        os.makedirs(self.args.out, exist_ok=True)
        path = os.path.join(self.args.out, "bench_kernels.json")
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(dict(info=self.info, ceilings=self.ceilings, stopped=self.stopped, rows=self.rows), f, indent=1,
                      default=str)
        os.replace(tmp, path)

    def add(self, row: dict):
        c = self.ceilings
        if row.get("median_ms") is not None and row.get("bytes_per_row") is not None:
            t = row["median_ms"] * 1e-3
            by = row["bytes_per_row"] * row["rows"] + row.get("fixed_bytes", 0.0)
            row["gbytes_per_s"] = by / t * 1e-9
            row["frac_bandwidth"] = by / t / c["copy_bytes_per_s"]
        if row.get("median_ms") is not None and row.get("flops_per_row") is not None:
            t = row["median_ms"] * 1e-3
            fl = row["flops_per_row"] * row["rows"]
            row["gflops"] = fl / t * 1e-9
            row["frac_fp32"] = fl / t / c["fp32_flops"]
            rate = c.get(PRECISION_RATES.get(row.get("mlp_precision"), ""))
            if rate:
                row["frac_precision"] = fl / t / rate
        if row.get("median_ms") is not None:
            row["mrows_per_s"] = row["rows"] / (row["median_ms"] * 1e-3) * 1e-6
        self.rows.append(row)
        msg = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items() if k not in ("note",)}
        print(f"[{self.tag}] " + json.dumps(msg, default=str), flush=True)
        self.save()

    def run_op(self, ctx: Ctx, item: str, impl: str, factory, kw: dict, rows: int):
        """Build one operation, time it eagerly and (CUDA, or --cpu-graph) as a captured graph; add its rows."""
        a, dev = self.args, ctx.device
        base = dict(item=item, impl=impl, system=ctx.name, rows=rows, device=self.info["device"]["name"])
        t = time.perf_counter()
        try:
            op = factory(ctx, rows, **kw)
        except Skip as e:
            self.add(dict(base, mode="-", skipped=str(e)))
            return None
        except Exception as e:  # noqa: BLE001 - one failing operation must not end the run
            self.add(dict(base, mode="-", error=f"{type(e).__name__}: {e}"))
            return None
        setup_s = time.perf_counter() - t
        common = dict(base, bytes_per_row=op.bytes_per_row, flops_per_row=op.flops_per_row,
                      fixed_bytes=op.fixed_bytes, note=op.note, setup_s=setup_s, **op.extra)
        reps = a.solve_repeats if op.heavy else a.repeats
        warm = 1 if op.heavy else a.warmup
        min_s = 0.0 if (op.heavy or not dev.is_cuda) else a.min_sample_ms * 1e-3
        out = {}
        try:
            m = measure(op.fn, dev, reps, warm, min_s)
            extra = op.after() if op.after else {}
            mode = extra.pop("mode", "eager")
            out["eager"] = dict(common, mode=mode, **m, **extra)
            self.add(out["eager"])
        except Exception as e:  # noqa: BLE001
            self.add(dict(common, mode="eager", error=f"{type(e).__name__}: {e}"))
            return None
        graph_ok = op.graph == "warp" or (op.graph == "torch" and dev.is_cuda)
        if (dev.is_cuda or a.cpu_graph) and graph_ok and not a.no_graph and not self.over_budget():
            try:
                g = capture_warp(op.fn, dev) if op.graph == "warp" else capture_torch(op.fn, dev)
                m = measure(g, dev, reps, a.warmup, min_s)
                out["graph"] = dict(common, mode=f"graph ({'wp.ScopedCapture' if op.graph == 'warp' else 'torch'})",
                                    **m)
                self.add(out["graph"])
            except Exception as e:  # noqa: BLE001
                self.add(dict(common, mode="graph", error=f"{type(e).__name__}: {e}"))
        del op
        return out

    def iteration_row(self, ctx: Ctx, obj: str, rows: int, hi: dict, lo: dict):
        """One L-BFGS iteration = (solve at L_hi - solve at L_lo) / (L_hi - L_lo)."""
        L_hi, L_lo = hi["lbfgs_iters"], lo["lbfgs_iters"]
        if L_hi == L_lo:
            return
        ms = (hi["median_ms"] - lo["median_ms"]) / (L_hi - L_lo)
        c = hi["iteration_counts"]
        self.add(dict(item="iteration", impl=f"L-BFGS iteration, objective={obj}", system=ctx.name, rows=rows,
                      device=self.info["device"]["name"], mode=f"{hi['mode']}, difference of solves", median_ms=ms,
                      latency_ms=None, bytes_per_row=c["bytes_per_row"], flops_per_row=c["flops_per_row"],
                      fixed_bytes=c["fixed_bytes"],
                      **({"mlp_precision": hi["mlp_precision"]} if hi.get("mlp_precision") else {}),
                      note=f"(solve at {L_hi} - solve at {L_lo} iterations) / {L_hi - L_lo}; "
                           f"{hi['line_search_trials']} line-search trials per row; floor: state that must move"))

    def run(self):
        a = self.args
        for name in a.systems:
            if self.over_budget():
                break
            ctx = Ctx(name, a)
            reg = registry(a)
            # every size's headline rows (kernels, default solves, peers) before any solve variant, so that a
            # run cut short by its time budget still has the whole table of defaults
            for variants in (False, True):
                for rows in a.sizes:
                    self.run_size(ctx, [r for r in reg if is_variant(r) == variants], rows)
        self.save()

    def run_size(self, ctx, reg, rows: int) -> None:
        import warp as wp

        a = self.args
        solves: dict = {}
        for item, impl, factory, kw, _ in reg:
            if self.over_budget():
                break
            if rows not in {"solve": a.solve_sizes, "batch": a.batch_seeds}.get(item, a.kernel_sizes):
                continue
            out = self.run_op(ctx, item, impl, factory, kw, rows)
            if (factory is make_solve and set(kw) == {"objective", "iters"} and out and "eager" in out
                    and "median_ms" in out["eager"]):  # the plain solves, not their variants
                solves[(kw["objective"], kw["iters"])] = out["eager"]
            gc.collect()
            if ctx.device.is_cuda:
                import torch

                torch.cuda.empty_cache()
        for obj in a.objectives:
            hi, lo = solves.get((obj, a.lbfgs_iters)), solves.get((obj, a.iters_lo))
            if hi and lo:
                self.iteration_row(ctx, obj, rows, hi, lo)
        gc.collect()
        wp.synchronize_device(ctx.device)


# ----------------------------------------------------------------------------- table
def _fmt(v, f):
    return "-" if v is None else format(v, f)


def table(rows: list[dict], info: dict, ceilings: dict) -> str:
    v = info["versions"]
    dev = info["device"]
    head = (f"Device: {dev.get('nvidia_smi', dev['name'])}; driver {dev.get('driver', '-')}; warp {v['warp']}, "
            f"newton {v['newton']}, torch {v['torch']} (CUDA {v['torch_cuda']}), pytorch_kinematics "
            f"{v['pytorch_kinematics']}; {info['date']}.\n"
            f"Ceilings: copy {ceilings['copy_bytes_per_s'] * 1e-9:.0f} GB/s, fp32 "
            f"{ceilings['fp32_flops'] * 1e-12:.2f} TFLOP/s"
            + (f", tf32 {ceilings['tf32_flops'] * 1e-12:.0f} TFLOP/s" if ceilings.get("tf32_flops") else "")
            + f" ({ceilings['how']}).\n")
    hdr = ("item", "implementation", "system", "rows", "mode", "median ms", "latency ms", "M rows/s",
           "GB/s (% BW)", "GFLOP/s (% fp32)", "notes")
    out = [head, "| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in rows:
        if "median_ms" not in r:
            why = r.get("skipped") or r.get("error", "")
            out.append(f"| {r['item']} | {r['impl']} | {r['system']} | {r['rows']} | {r.get('mode', '-')} | - | - | - "
                       f"| - | - | {'skipped' if r.get('skipped') else 'error'}: {why[:160]} |")
            continue
        bw = "-" if r.get("gbytes_per_s") is None else f"{r['gbytes_per_s']:.1f} ({100 * r['frac_bandwidth']:.2g}%)"
        fl = "-" if r.get("gflops") is None else f"{r['gflops']:.1f} ({100 * r['frac_fp32']:.2g}%" + (
            f", {100 * r['frac_precision']:.2g}% {r['mlp_precision']})"
            if r.get("frac_precision") and r.get("mlp_precision") != "fp32" else ")")
        notes = []
        if r["item"] == "batch" and r.get("problems"):
            notes.append(f"{1e3 * r['problems'] / r['median_ms']:.0f} problems/s")
        if "success" in r:
            notes.append(f"success {100 * r['success']:.0f}% (pose {100 * r['pose_success']:.0f}%)")
        if r.get("solver_graph"):
            notes.append(f"solver graph: {r['solver_graph']}, time line search {r.get('time_line_search')}")
        if r.get("tcp_check_m") is not None:
            notes.append(f"TCP vs ours {r['tcp_check_m']:.1e} m")
        notes.append(r.get("note", ""))
        out.append(f"| {r['item']} | {r['impl']} | {r['system']} | {r['rows']} | {r['mode']} | {r['median_ms']:.4g} | "
                   f"{_fmt(r.get('latency_ms'), '.4g')} | {_fmt(r.get('mrows_per_s'), '.3g')} | {bw} | {fl} | "
                   f"{'; '.join(n for n in notes if n)} |")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="Warp device: cpu or cuda:0 (default: Warp's default)")
    p.add_argument("--systems", nargs="*", default=["ur5_iiwa"])
    p.add_argument("--sizes", nargs="*", type=int, default=ALL_SIZES, help="rows (seeds of one problem for solves)")
    p.add_argument("--solve-sizes", nargs="*", type=int, default=None, help="sizes for the solves (default: --sizes)")
    p.add_argument("--items", nargs="*", default=list(ITEMS), choices=ITEMS)
    p.add_argument("--no-peers", dest="peers", action="store_false", help="skip newton and pytorch_kinematics")
    p.add_argument("--objectives", nargs="*", default=["distance", "mlp", "pose-only"],
                   help="solve objectives: distance, closed_form, mlp, pose-only (no time term, no collision cost)")
    p.add_argument("--lbfgs-iters", type=int, default=None,
                   help="L-BFGS iterations of the full solve (default: the Solver's, 35 for time objectives, else 100)")
    p.add_argument("--iters-lo", type=int, default=20,
                   help="second solve's iterations, for the per-iteration time (0: no second solve)")
    p.add_argument("--batch-problems", type=int, default=1000, help="problems of the batch item's solves")
    p.add_argument("--batch-seeds", nargs="*", type=int, default=[32], help="seeds a problem in the batch item")
    p.add_argument("--newton-ik-iters", type=int, default=16)
    p.add_argument("--no-variants", action="store_true",
                   help="solves: only the default solver at --lbfgs-iters and --iters-lo (no option variants)")
    p.add_argument("--collision-threads", nargs="*", type=int, default=[],
                   help="also time the collision cost and the distance solve with these threads per row")
    p.add_argument("--step-threads", nargs="*", type=int, default=[],
                   help="also time every solve with the L-BFGS step at these threads per row (1: one thread, 32: "
                        "a block a row; also with --no-variants)")
    p.add_argument("--term-threads", nargs="*", type=int, default=[],
                   help="also time the MLP and closed-form solves with the smooth time at these threads per row "
                        "(with --step-threads, also both at once; also with --no-variants)")
    p.add_argument("--cost-block-threads", nargs="*", type=int, default=[],
                   help="also time the collision cost and every solve with the cost evaluation as one launch, a "
                        "block of this many threads a row (with --step-threads > 1, also both; also with "
                        "--no-variants)")
    p.add_argument("--mlp-backends", nargs="*", default=[], choices=["warp", "tile"],
                   help="also time the MLP call and the MLP solve with these TimeTermMLP backends (also with "
                        "--no-variants)")
    p.add_argument("--solve-configs", nargs="*", default=[], type=_solve_config, metavar="NAME:key=value,...",
                   help="also time every solve with these Solver options (Python literals, as in "
                        "tools/compare_solvers.py; also with --no-variants)")
    p.add_argument("--newton-worlds-max", type=int, default=20000,
                   help="largest B for newton.eval_fk on a B-world model (its host build takes ~0.2 ms a world)")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--solve-repeats", type=int, default=5)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--min-sample-ms", type=float, default=2.0, help="CUDA: back-to-back calls per sample")
    p.add_argument("--no-graph", action="store_true")
    p.add_argument("--cpu-graph", action="store_true", help="CPU device: also replay the Warp launches as a graph")
    p.add_argument("--pk-graph", action="store_true", help="CUDA: also try torch.cuda.graph on pytorch_kinematics")
    p.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads (CPU MLP and peers)")
    p.add_argument("--time-budget", type=float, default=None, help="seconds; stop adding rows after this")
    p.add_argument("--out", default=os.environ.get("OUT"))
    args = p.parse_args(argv)
    args.kernel_sizes = args.sizes
    args.solve_sizes = args.sizes if args.solve_sizes is None else args.solve_sizes
    # in the order given (a --time-budget cuts the last ones), each once
    args.sizes = list(dict.fromkeys([*args.sizes, *(args.solve_sizes if "solve" in args.items else ()),
                                     *(args.batch_seeds if "batch" in args.items else ())]))

    import torch
    import warp as wp

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(args.device)
    info = dict(device=device_info(dev), versions=versions(), date=time.strftime("%Y-%m-%d %H:%M"),
                command="python tools/bench_kernels.py " + " ".join(sys.argv[1:] if argv is None else argv),
                sizes=args.kernel_sizes, solve_sizes=args.solve_sizes, systems=args.systems, repeats=args.repeats,
                solve_repeats=args.solve_repeats, warmup=args.warmup, torch_threads=torch.get_num_threads(),
                lbfgs_iters=args.lbfgs_iters, iters_lo=args.iters_lo, newton_ik_iters=args.newton_ik_iters)
    print(json.dumps(info), flush=True)
    ceilings = measure_ceilings(dev, wp.device_to_torch(dev))
    print(json.dumps(dict(ceilings=ceilings)), flush=True)
    runner = Runner(args, info, ceilings)
    runner.save()
    runner.run()
    print("\n" + table(runner.rows, info, ceilings), flush=True)
    return runner.rows


if __name__ == "__main__":
    main()
