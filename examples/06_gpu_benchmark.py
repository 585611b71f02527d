"""Time ``Solver.solve`` on one problem, end to end, at a few seed counts: on a GPU when there is one.

The full benchmark (kernels, peers, floor fractions) is ``python tools/bench_kernels.py --device cuda:0``;
BENCHMARKS.md holds its current table.

    python examples/06_gpu_benchmark.py [--device cuda:0] [--seeds 20 2000]
"""

import argparse
import statistics
import time

import warp as wp

import warp_etaik as we

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--device", default="cuda:0" if wp.is_cuda_available() else "cpu")
p.add_argument("--seeds", nargs="*", type=int, default=None)
a = p.parse_args()
seeds = a.seeds or ([20, 2000] if a.device.startswith("cuda") else [8])
system = we.load_system("ur5_iiwa")
q_start = system.sample_configurations(4, seed=0)
target = system.relative_pose(system.sample_configurations(4, seed=1))
print("| objective | seeds | median ms | success |\n|---|---|---|---|")
for objective in ("mlp", "closed_form"):
    for n in seeds:
        solver = we.Solver(system, objective=objective, time_model="ur5_iiwa-toppra", num_seeds=n, device=a.device)
        solver.solve(target[:1], q_start[:1])  # compile, buffers, graph capture
        times, ok = [], []
        for i in range(len(target)):
            t0 = time.perf_counter()
            r = solver.solve(target[i:i + 1], q_start[i:i + 1])
            times.append(time.perf_counter() - t0)
            ok.append(bool(r.success[0]))
        print(f"| {objective} | {n} | {1e3 * statistics.median(times):.2f} | {sum(ok)}/{len(ok)} |")
