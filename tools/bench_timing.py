"""Benchmark the execution-time kernels and the TOPP-RA labeller.

Prints the device, library versions, sizes and median wall times of

* the closed-form, jerk-limited, smooth-time and distance kernels at each ``--rows``,
* TOPP-RA per straight move (inline, one core) and the process-pool labeller
  (``toppra_times`` on every core), with the agreement of TOPP-RA and the
  closed form on the same pairs.

Moves are uniform random pairs within the Franka Panda joint limits (one arm,
``--dof 7``, or two, ``--dof 14``). Example::

    python tools/bench_timing.py --rows 1000 100000 --pairs 2000 --out runs/bench_timing.json
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata as md
import json
import os
import platform
import resource
import statistics
import sys
import time

import numpy as np
import warp as wp

from warp_etaik._src.time import limits, pool, timing, toppra_path

# imported by name: ruff's isort sees the package-dir mapped ``warp_etaik.kernels`` as third party
ktime = importlib.import_module("warp_etaik.kernels.time")

PANDA_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
PANDA_VEL = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACC = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
PANDA_JERK = 500.0  # the paper's data-set jerk limit [rad/s^3]


def _version(name: str) -> str:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return "not installed"


def _pairs(n: int, dof: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    reps = dof // 7
    lo, hi = np.tile(PANDA_LOWER, reps), np.tile(PANDA_UPPER, reps)
    rng = np.random.default_rng(seed)
    return rng.uniform(lo, hi, (n, dof)), rng.uniform(lo, hi, (n, dof))


def _median_ms(fn, device, reps: int) -> float:
    fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def bench_kernels(rows_list, dof: int, device, reps: int) -> dict:
    """Median launch-to-sync time [ms] of each kernel at each row count."""
    lim = limits.Limits(np.tile(PANDA_VEL, dof // 7), np.tile(PANDA_ACC, dof // 7), np.full(dof, PANDA_JERK))
    f32 = lambda x: wp.array(np.ascontiguousarray(x), dtype=wp.float32, device=device)  # noqa: E731
    vel, acc, jerk = f32(lim.velocity), f32(lim.acceleration), f32(lim.jerk)

    # cold compile / load of the module (all kernels and overloads at once)
    q0, q1 = _pairs(4, dof, 0)
    out = wp.zeros(4, dtype=wp.float32, device=device)
    t0 = time.perf_counter()
    wp.launch(ktime.closed_form_time, dim=4, inputs=[f32(q0), f32(q1), vel, acc], outputs=[out], device=device)
    wp.synchronize_device(device)
    load_ms = (time.perf_counter() - t0) * 1e3

    results = {"module_load_ms": load_ms, "rows": {}}
    for rows in rows_list:
        q0, q1 = _pairs(rows, dof, 1)
        a0, a1 = f32(q0), f32(q1)
        t = wp.zeros(rows, dtype=wp.float32, device=device)
        value = wp.zeros(rows, dtype=wp.float32, device=device)
        grad = wp.zeros((rows, dof), dtype=wp.float32, device=device)
        entry = {
            "closed_form_ms": _median_ms(
                lambda a0=a0, a1=a1, t=t, rows=rows: wp.launch(
                    ktime.closed_form_time, dim=rows, inputs=[a0, a1, vel, acc], outputs=[t], device=device
                ),
                device,
                reps,
            ),
            "jerk_ms": _median_ms(
                lambda a0=a0, a1=a1, t=t, rows=rows: wp.launch(
                    ktime.jerk_time, dim=rows, inputs=[a0, a1, vel, acc, jerk], outputs=[t], device=device
                ),
                device,
                reps,
            ),
        }
        for term in ("time", "distance"):
            entry[f"smooth_{term}_ms" if term == "time" else "distance_ms"] = _median_ms(
                lambda a0=a0, a1=a1, value=value, grad=grad, term=term: ktime.launch_cost_term(
                    a1, a0, vel, acc, value, grad, term=term, device=device
                ),
                device,
                reps,
            )
        results["rows"][str(rows)] = entry
    return results


def bench_toppra(pairs: int, single_pairs: int, dof: int, gridpoints: int, workers: int | None) -> dict:
    """TOPP-RA inline per move, pool throughput and agreement with the closed form."""
    lim = limits.Limits(np.tile(PANDA_VEL, dof // 7), np.tile(PANDA_ACC, dof // 7))
    pool.toppra_times(*_pairs(2, dof, 2), lim, workers=1, gridpoints=gridpoints)  # import toppra once
    q0, q1 = _pairs(single_pairs, dof, 3)
    t0, c0 = time.perf_counter(), time.process_time()
    single = pool.toppra_times(q0, q1, lim, workers=1, gridpoints=gridpoints)
    single_ms = (time.perf_counter() - t0) * 1e3 / single_pairs
    single_cpu_ms = (time.process_time() - c0) * 1e3 / single_pairs
    closed = timing.execution_time(lim, q0, q1, method="closed_form")
    rel = (single - closed) / closed

    q0, q1 = _pairs(pairs, dof, 4)
    n_workers = workers or pool._cpu_count()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    pooled = pool.toppra_times(q0, q1, lim, workers=n_workers, gridpoints=gridpoints)
    pool_s = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker_cpu_s = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)  # 0 when workers == 1 (inline)
    assert pooled.shape == (pairs,)
    return {
        "gridpoints": gridpoints,
        "single_pairs": single_pairs,
        "single_ms_per_pair": single_ms,
        "single_cpu_ms_per_pair": single_cpu_ms,
        "pool_pairs": pairs,
        "pool_workers": n_workers,
        "pool_s": pool_s,
        "pool_ms_per_pair": pool_s * 1e3 / pairs,
        "pool_pairs_per_s": pairs / pool_s,
        "projected_250k_min": 250_000 * pool_s / pairs / 60.0,
        "pool_worker_cpu_ms_per_pair": worker_cpu_s * 1e3 / pairs,
        "projected_250k_min_idle_cores": 250_000 * worker_cpu_s / pairs / n_workers / 60.0,
        "rel_diff_vs_closed_form_mean": float(np.mean(np.abs(rel))),
        "rel_diff_vs_closed_form_max": float(np.max(np.abs(rel))),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Warp device (default: Warp's default device)")
    parser.add_argument("--dof", type=int, default=14, choices=(7, 14), help="one Panda (7) or two (14)")
    parser.add_argument("--rows", type=int, nargs="+", default=[1000, 100_000], help="kernel batch sizes")
    parser.add_argument("--reps", type=int, default=20, help="timed repetitions per kernel")
    parser.add_argument("--pairs", type=int, default=2000, help="moves for the pool labeller")
    parser.add_argument("--single-pairs", type=int, default=300, help="moves timed inline on one core")
    parser.add_argument("--gridpoints", type=int, nargs="+", default=[toppra_path.DEFAULT_GRIDPOINTS])
    parser.add_argument("--workers", type=int, default=None, help="pool size (default: every core)")
    parser.add_argument("--skip-toppra", action="store_true")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)

    device = wp.get_device(args.device)
    info = {
        "device": str(device),
        "device_name": device.name,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "versions": {name: _version(name) for name in ("warp-lang", "toppra", "numpy", "scipy", "torch")},
        "dof": args.dof,
    }
    print(f"device {info['device']} ({info['device_name']}), {info['platform']}, {info['cpu_count']} CPUs")
    if hasattr(os, "getloadavg"):
        info["load_average_1min"] = os.getloadavg()[0]
        print(f"load average (1 min) before the run: {info['load_average_1min']:.2f} (other processes skew timings)")
    print("versions " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()) + f", python {info['python']}")

    kernels = bench_kernels(args.rows, args.dof, device, args.reps)
    print(f"kernel module load {kernels['module_load_ms']:.0f} ms (compile if the cache is cold)")
    print(f"{'rows':>8} {'closed_form':>12} {'jerk':>10} {'smooth_time':>12} {'distance':>10}   [median ms]")
    for rows, e in kernels["rows"].items():
        print(
            f"{rows:>8} {e['closed_form_ms']:12.3f} {e['jerk_ms']:10.3f} {e['smooth_time_ms']:12.3f} "
            f"{e['distance_ms']:10.3f}"
        )
    result = {"info": info, "kernels": kernels, "toppra": []}

    if not args.skip_toppra:
        for gp in args.gridpoints:
            r = bench_toppra(args.pairs, args.single_pairs, args.dof, gp, args.workers)
            result["toppra"].append(r)
            print(
                f"toppra gridpoints {gp}: {r['single_ms_per_pair']:.2f} ms/pair on one core "
                f"({r['single_cpu_ms_per_pair']:.2f} ms CPU); pool of "
                f"{r['pool_workers']}: {r['pool_pairs']} pairs in {r['pool_s']:.2f} s ({r['pool_pairs_per_s']:.0f}/s, "
                f"250k in {r['projected_250k_min']:.1f} min; worker CPU "
                f"{r['pool_worker_cpu_ms_per_pair']:.2f} ms/pair, "
                f"{r['projected_250k_min_idle_cores']:.1f} min on idle cores); vs closed form mean "
                f"{r['rel_diff_vs_closed_form_mean'] * 100:.4f}% max {r['rel_diff_vs_closed_form_max'] * 100:.4f}%"
            )
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=2)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
