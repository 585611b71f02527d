"""Do two solver configurations find equally fast motions? TOPPRA times of the moves to their solutions.

    python tools/compare_solvers.py --objective mlp --seeds 2000 --problems 8 \
        --configs "fp32:time_line_search='exact'" "bf16:time_line_search='exact',precision='bf16'"
    python tools/compare_solvers.py --objective closed_form --seeds 200 --problems 30 \
        --configs "200 seeds:" "60 seeds:num_seeds=60" "50 iterations:lbfgs_iters=50"

Solves the same problems (targets and starts from ``sample_configurations`` seeds 101 and 202) with every
configuration ``NAME:key=value,...`` (Python literals; ``precision`` and ``backend`` go to ``TimeTermMLP`` for
``--objective mlp``, the bundled TOPPRA-trained model; every other key, ``num_seeds`` (default ``--seeds``)
included, to ``Solver``), and prints per
configuration the success rate, the mean TOPPRA time of the moves to the returned solutions, the time term's own
value and the wall time of the batched solve, then each configuration's per-problem TOPPRA times against the
first one's. ``--out DIR`` writes ``compare_solvers.json`` with the per-problem numbers.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import time

MLP_KEYS = ("precision", "backend")


def parse_config(text: str) -> tuple[str, dict]:
    """``"NAME:key=value,key=value"`` -> (NAME, {key: literal value})."""
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"--configs entries are NAME:key=value,...; got {text!r}")
    try:
        call = ast.parse(f"f({body})", mode="eval").body
        kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
        if call.args or None in kw:
            raise ValueError
    except (ValueError, SyntaxError):
        raise SystemExit(f"--configs {text!r}: expected NAME:key=value,... with Python literals") from None
    return name, kw


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="ur5_iiwa")
    p.add_argument("--objective", default="mlp")
    p.add_argument("--seeds", type=int, default=2000)
    p.add_argument("--problems", type=int, default=8)
    p.add_argument("--device", default=None)
    p.add_argument("--configs", nargs="+", default=["default:"], help="NAME:key=value,... (see above)")
    p.add_argument("--out", default=os.environ.get("OUT"))
    a = p.parse_args(argv)
    configs = [parse_config(c) for c in a.configs]

    import numpy as np
    import warp as wp

    from warp_etaik import Solver, TimeTermMLP, load_system
    from warp_etaik.scan import default_model_path
    from warp_etaik.time_model import TimeModel
    from warp_etaik.timing import toppra_times

    wp.config.quiet = True
    s = load_system(a.system)
    dev = str(wp.get_device(a.device))
    model = None
    if a.objective == "mlp":
        model = TimeModel.load(default_model_path(a.system, labels=("toppra",)), system=s, device=dev)
    q_s = s.sample_configurations(a.problems, seed=202)
    target = s.relative_pose(s.sample_configurations(a.problems, seed=101))
    out = dict(device=dev, system=a.system, objective=a.objective, seeds=a.seeds, problems=a.problems, rows={})
    for name, kw in configs:
        mlp_kw = {k: kw.pop(k) for k in MLP_KEYS if k in kw}
        objective = TimeTermMLP(model, **mlp_kw) if model is not None else a.objective
        solver = Solver(s, objective=objective, device=dev, **{"num_seeds": a.seeds, **kw})
        t0 = time.perf_counter()
        r = solver.solve(target, q_s)
        wall = time.perf_counter() - t0
        tt = toppra_times(q_s, r.q, s)
        out["rows"][name] = dict(config=dict(kw, **mlp_kw), success=r.success.tolist(), toppra=tt.tolist(),
                                 time_term=r.terms["time"].tolist(), wall_s=wall)
        print(f"{name:10s} success {r.success.mean():.0%}  TOPPRA mean {tt.mean():.4f} s  "
              f"time term {r.terms['time'].mean():.4f}  wall {wall:.1f} s  ({dev}, {a.problems} problems x "
              f"{a.seeds} seeds, {a.objective})", flush=True)
    first = configs[0][0]
    base = np.array(out["rows"][first]["toppra"])
    for name, _ in configs[1:]:
        rel = np.array(out["rows"][name]["toppra"]) / base - 1.0
        print(f"{name} against {first}: mean {100 * rel.mean():+.2f}%, per problem "
              + " ".join(f"{100 * v:+.1f}%" for v in rel))
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "compare_solvers.json"), "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
