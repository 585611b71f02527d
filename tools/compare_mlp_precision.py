"""Does a lower matrix-product precision of the MLP time term change the solutions? TOPPRA times of the moves.

    python tools/compare_mlp_precision.py --seeds 2000 --problems 8 [--device cpu] [--precisions fp32 bf16]

Solves the same ``ur5_iiwa`` problems (targets and starts from ``sample_configurations`` seeds 101 and 202) with
the bundled TOPPRA-trained MLP at each precision (``time_line_search="exact"``), and prints per precision the
success rate, the mean TOPPRA time of the moves to the returned solutions, the model's own time and the wall time;
``--out DIR`` also writes ``compare_mlp_precision.json`` with the per-problem times.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--seeds", type=int, default=2000)
    p.add_argument("--problems", type=int, default=8)
    p.add_argument("--device", default=None)
    p.add_argument("--precisions", nargs="*", default=["fp32", "bf16"])
    p.add_argument("--out", default=os.environ.get("OUT"))
    a = p.parse_args(argv)

    import numpy as np
    import warp as wp

    from warp_etaik import Solver, TimeTermMLP, load_system
    from warp_etaik.scan import default_model_path
    from warp_etaik.time_model import TimeModel
    from warp_etaik.timing import toppra_times

    wp.config.quiet = True
    s = load_system(a.system)
    dev = str(wp.get_device(a.device))
    model = TimeModel.load(default_model_path(a.system, labels=("toppra",)), system=s, device=dev)
    q_s = s.sample_configurations(a.problems, seed=202)
    target = s.relative_pose(s.sample_configurations(a.problems, seed=101))
    out = dict(device=dev, system=a.system, seeds=a.seeds, problems=a.problems, rows={})
    for prec in a.precisions:
        solver = Solver(s, objective=TimeTermMLP(model, precision=prec), num_seeds=a.seeds, device=dev,
                        time_line_search="exact")
        t0 = time.perf_counter()
        r = solver.solve(target, q_s)
        wall = time.perf_counter() - t0
        tt = toppra_times(q_s, r.q, s)
        out["rows"][prec] = dict(success=r.success.tolist(), toppra=tt.tolist(), model_time=r.terms["time"].tolist(),
                                 wall_s=wall)
        print(f"{prec:5s} success {r.success.mean():.0%}  TOPPRA mean {tt.mean():.4f} s  "
              f"model {r.terms['time'].mean():.4f} s  wall {wall:.1f} s  ({dev}, {a.problems} problems x {a.seeds} "
              "seeds)", flush=True)
    base = np.array(out["rows"][a.precisions[0]]["toppra"])
    for prec in a.precisions[1:]:
        rel = np.array(out["rows"][prec]["toppra"]) / base - 1.0
        print(f"{prec} against {a.precisions[0]}: mean {100 * rel.mean():+.2f}%, per problem "
              + " ".join(f"{100 * v:+.1f}%" for v in rel))
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "compare_mlp_precision.json"), "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
