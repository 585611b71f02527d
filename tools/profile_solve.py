"""Where the time of one solve goes: GPU time per kernel, and the gaps between kernels.

    python tools/profile_solve.py --device cuda:0 --seeds 20 2000 --objectives distance mlp --out DIR

For each (objective, seeds) it runs one warm-up solve, then profiles one more solve with
``torch.profiler`` (CUPTI sees every CUDA kernel of the process, Warp's and torch's, also those
replayed from a CUDA graph), and prints per kernel: launches, total and median GPU time, and the
share of the solve's wall time. "busy" is the summed kernel time; wall - busy is what the launches,
the gaps between dependent kernels and the host work cost. On the CPU device it times each (synchronous)
``wp.launch`` / ``wp.launch_tiled`` call instead (torch work is not listed).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_kernels import fixed_threads  # noqa: E402  (tools/ beside this script)


def _short(name: str) -> str:
    name = name.split("(")[0]
    if name.startswith("void "):
        name = name[5:]
    if len(name) > 60:
        name = name[:57] + "..."
    return name


def profile_cuda(solve, dev) -> tuple[dict, float]:
    import torch
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CUDA, ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        solve()
        torch.cuda.synchronize()
        wall = time.perf_counter() - t0
    per = defaultdict(list)
    for ev in prof.events():
        if getattr(ev, "device_type", None) is not None and str(ev.device_type).endswith("CUDA"):
            dur = getattr(ev, "device_time", None) or getattr(ev, "cuda_time", 0.0)
            per[_short(ev.name)].append(float(dur) / 1e3)  # us -> ms
    return per, wall


def profile_cpu(solve) -> tuple[dict, float]:
    """CPU device: every ``wp.launch`` and ``wp.launch_tiled`` runs synchronously, so time the calls themselves."""
    import warp as wp

    per = defaultdict(list)
    originals = {name: getattr(wp, name) for name in ("launch", "launch_tiled")}

    def timed(launch):
        def call(kernel, *args, **kw):
            t = time.perf_counter()
            launch(kernel, *args, **kw)
            per[_short(getattr(kernel, "key", str(kernel)))].append(1e3 * (time.perf_counter() - t))

        return call

    for name, launch in originals.items():
        setattr(wp, name, timed(launch))
    try:
        t0 = time.perf_counter()
        solve()
        wall = time.perf_counter() - t0
    finally:
        for name, launch in originals.items():
            setattr(wp, name, launch)
    return per, wall


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--seeds", nargs="*", type=int, default=[20, 2000])
    p.add_argument("--objectives", nargs="*", default=["distance", "mlp"])
    p.add_argument("--graph", choices=["on", "off", "both"], default="both")
    p.add_argument("--mlp-backend", default=None, help="TimeTermMLP backend (default: torch)")
    p.add_argument("--line-search", default="auto", help="Solver time_line_search")
    p.add_argument("--path", choices=["default", "fused", "staged"], default="default",
                   help="Solver fused=None / True / False (the fused solve is a handful of launches)")
    p.add_argument("--threads", nargs="*", default=["default"],
                   help="threads-per-row policies, one profile each: 'default' (the library's), or "
                        "NAME=N[,NAME=N] with NAME step (L-BFGS step), term (smooth time) or collision")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)

    import warp as wp

    import warp_etaik as we
    from warp_etaik.apps.scan import default_model_path

    wp.init()
    dev = wp.get_device(a.device)
    system = we.load_system(a.system)
    q_start = system.sample_configurations(1, seed=202)
    target = system.relative_pose(system.sample_configurations(1, seed=101))
    results = []
    graphs = {"on": [True], "off": [False], "both": [True, False]}[a.graph] if dev.is_cuda else [False]
    for obj in a.objectives:
        model = None
        if obj == "mlp":
            model = we.TimeModel.load(default_model_path(a.system, labels=("toppra",)), system=system,
                                      device=wp.device_to_torch(dev) if dev.is_cuda else "cpu")
        for seeds, g, st in ((s, g, t) for s in a.seeds for g in graphs for t in a.threads):
            fixed = dict(kv.split("=") for kv in st.split(",")) if st != "default" else {}
            with fixed_threads(**{k: int(v) for k, v in fixed.items()}):  # the others: the library's
                objective = obj
                if obj == "mlp" and a.mlp_backend:
                    objective = we.TimeTermMLP(model, backend=a.mlp_backend)
                solver = we.Solver(system, objective=objective, time_model=model, num_seeds=seeds, device=dev,
                                   use_graph=g, time_line_search=a.line_search,
                                   fused={"default": None, "fused": True, "staged": False}[a.path])
                solver.solve(target, q_start)
                solver.solve(target, q_start)  # (the first call with a graph captures it)
                fn = lambda s=solver: s.solve(target, q_start)  # noqa: E731
                per, wall = profile_cuda(fn, dev) if dev.is_cuda else profile_cpu(fn)
                rows = sorted(((k, len(v), sum(v), statistics.median(v)) for k, v in per.items()),
                              key=lambda r: -r[2])
                busy = sum(r[2] for r in rows)
                launches = sum(r[1] for r in rows)
                wall_ms = wall * 1e3
                head = (f"{obj}, {seeds} seeds, {'graph' if g else 'eager'}, threads {st} on "
                        f"{dev}: wall {wall_ms:.2f} ms, "
                        f"kernels busy {busy:.2f} ms ({100 * busy / wall_ms:.0f}%), {launches} kernels, "
                        f"{1e3 * (wall_ms - busy) / max(launches, 1):.2f} us idle per kernel")
                print("\n" + head)
                print(f"{'kernel':60s} {'n':>6s} {'total ms':>9s} {'median us':>9s} {'% wall':>7s}")
                for k, n, tot, med in rows[:a.top]:
                    print(f"{k:60s} {n:6d} {tot:9.3f} {1e3 * med:9.2f} {100 * tot / wall_ms:7.1f}")
                results.append(dict(objective=obj, seeds=seeds, graph=g, threads=st, device=str(dev),
                                    wall_ms=wall_ms,
                                    busy_ms=busy, kernels=launches,
                                    per_kernel=[dict(name=k, n=n, total_ms=t, median_us=1e3 * m)
                                                for k, n, t, m in rows]))
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        info = dict(warp=wp.config.version, device=str(dev), name=getattr(dev, "name", ""), argv=sys.argv,
                    date=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()))
        with open(os.path.join(a.out, "profile.json"), "w") as f:
            json.dump(dict(info=info, results=results), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
