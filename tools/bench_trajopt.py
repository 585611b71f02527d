"""Benchmark collision-free planning (``warp_etaik.plan_collision_free``).

Plans ``--pairs`` uniform random collision-free start-goal pairs of a bundled system
(the data-set distribution) ``--repeats`` times and prints the device, library versions,
sizes, median wall time per stage, the success rate, the fraction of pairs whose straight
line collides and the mean detour penalty (planned time / straight-line time over the
planned pairs). For ``ur5_iiwa`` it also counts pairs that provably have no path: the UR5
shoulder lift must pass pi/2 (upper arm straight down into its table) when it starts on
one side and ends on the other, as the joint limits are +-pi. Example::

    python tools/bench_trajopt.py --system ur5_iiwa --pairs 1024 --out runs/bench_trajopt.json
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import warp as wp

from warp_etaik import load_system
from warp_etaik._src.plan.options import TrajOptOptions
from warp_etaik._src.plan.trajopt import plan_collision_free


def _version(name: str) -> str:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return "not installed"


def _provably_infeasible(system, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """(E,) pairs of ``ur5_iiwa`` whose UR5 shoulder lift crosses pi/2 (False for other systems)."""
    if system.name != "ur5_iiwa":
        return np.zeros(len(q0), dtype=bool)
    lift = system.reference.dof + 1
    return (q0[:, lift] < np.pi / 2) != (q1[:, lift] < np.pi / 2)


def _summary(system, q0, q1, res, stats_list, wall) -> dict:
    ok = np.array([r.success for r in res])
    free = np.array([r.straight_line_free for r in res])
    planned = ok & ~free
    ratio = np.array([r.duration / r.straight_time for r, p in zip(res, planned, strict=True) if p])
    infeasible = _provably_infeasible(system, q0, q1)
    feasible_coll = ~free & ~infeasible
    reasons: dict[str, int] = {}
    for r in res:
        if not r.success:
            key = r.reason.split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
    stages = sorted({k for s in stats_list for k in s if k.endswith("_s")})
    return {
        "median_s": {k: statistics.median(s[k] for s in stats_list) for k in stages},
        "wall_s": wall,
        "median_wall_s": statistics.median(wall),
        "success_rate": float(ok.mean()),
        "straight_colliding_fraction": float((~free).mean()),
        "planned_success_rate": float(planned.sum() / max(1, (~free).sum())),
        "provably_infeasible_fraction": float(infeasible.mean()),
        "success_among_colliding_not_provably_infeasible": float(
            (planned & feasible_coll).sum() / max(1, feasible_coll.sum())),
        "mean_detour": float(ratio.mean()) if ratio.size else None,
        "median_detour": float(np.median(ratio)) if ratio.size else None,
        "max_detour": float(ratio.max()) if ratio.size else None,
        "methods": {m: int(sum(r.method == m for r in res)) for m in ("straight", "spline", "linear")},
        "failure_reasons": reasons,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--pairs", type=int, default=16)
    p.add_argument("--seed", type=int, default=0, help="seed of the random pairs")
    p.add_argument("--num-seeds", type=int, default=8)
    p.add_argument("--waypoints", type=int, default=24)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--w-smooth", type=float, default=TrajOptOptions.w_smooth)
    p.add_argument("--timing", choices=("warp", "toppra"), default=TrajOptOptions.timing,
                   help="who times the spline candidates: the Warp TOPP-RA kernel or the toppra package")
    p.add_argument("--repeats", type=int, default=1, help="timed runs after one warm-up run")
    p.add_argument("--device", default=None)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    a = p.parse_args(argv)

    wp.config.quiet = True
    wp.init()
    dev = wp.get_device(a.device)
    system = load_system(a.system)
    q = system.sample_configurations(2 * a.pairs, seed=a.seed)
    q0, q1 = q[:a.pairs], q[a.pairs:]
    kw = dict(num_seeds=a.num_seeds, num_waypoints=a.waypoints, iterations=a.iterations, device=dev,
              workers=a.workers, options=TrajOptOptions(w_smooth=a.w_smooth, timing=a.timing))
    t0 = time.perf_counter()
    plan_collision_free(system, q0[:2], q1[:2], **kw)  # compile / load kernels, start the pool once
    warm = time.perf_counter() - t0
    stats_list, wall = [], []
    for _ in range(max(1, a.repeats)):
        st: dict = {}
        t0 = time.perf_counter()
        res = plan_collision_free(system, q0, q1, stats=st, **kw)
        wall.append(time.perf_counter() - t0)
        stats_list.append(st)
    out = {
        "device": str(dev), "device_name": getattr(dev, "name", str(dev)),
        "cpu": platform.processor() or platform.machine(), "cores": len(os.sched_getaffinity(0)),
        "versions": {"python": sys.version.split()[0], "warp": wp.__version__, "numpy": np.__version__,
                     "toppra": _version("toppra"), "warp_etaik": _version("warp-etaik")},
        "system": a.system, "dof": system.dof, "spheres": system.num_spheres,
        "self_pairs": int(len(system._pairs)), "world_pairs": int(len(system._world_pairs)),
        "sizes": {"pairs": a.pairs, "timing": a.timing, "num_seeds": a.num_seeds, "waypoints": a.waypoints,
                  "iterations": a.iterations, "substeps": TrajOptOptions.substeps,
                  "line_search_scales": list(TrajOptOptions.line_search_scales), "w_smooth": a.w_smooth},
        "warmup_s": warm,
        **_summary(system, q0, q1, res, stats_list, wall),
    }
    print(json.dumps(out, indent=2))
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
