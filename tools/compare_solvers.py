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
first one's. ``--out DIR`` writes ``compare_solvers.json`` with the per-problem numbers and configurations.
``--no-toppra`` leaves the TOPPRA times out (a GPU machine's time is then only the solves), and
``--rescore FILE`` computes them afterwards, on any machine, from such a file. ``--enable NAME ...`` switches on
optional obstacles and attachments of the system (``load_system(enable=...)``), for problems among them.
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
    p.add_argument("--enable", nargs="+", default=[], metavar="NAME",
                   help="optional obstacles / attachments of the system to switch on (e.g. viewpoint_sphere)")
    p.add_argument("--objective", default="mlp")
    p.add_argument("--seeds", type=int, default=2000)
    p.add_argument("--problems", type=int, default=8)
    p.add_argument("--device", default=None)
    p.add_argument("--configs", nargs="+", default=["default:"], help="NAME:key=value,... (see above)")
    p.add_argument("--out", default=os.environ.get("OUT"))
    p.add_argument("--no-toppra", action="store_true", help="leave the TOPPRA times out (see --rescore)")
    p.add_argument("--rescore", default=None, metavar="FILE", help="TOPPRA times for a compare_solvers.json")
    a = p.parse_args(argv)
    import numpy as np
    import warp as wp

    from warp_etaik import Solver, TimeTermMLP, load_system
    from warp_etaik._src.time.pool import toppra_times
    from warp_etaik._src.time.time_model import TimeModel
    from warp_etaik.apps.scan import default_model_path

    wp.config.quiet = True
    if a.rescore:
        with open(a.rescore) as f:
            out = json.load(f)
        s = load_system(out["system"], enable=tuple(out.get("enable", ())))
        q_s = s.sample_configurations(out["problems"], seed=202)
        for row in out["rows"].values():
            row["toppra"] = toppra_times(q_s, np.array(row["q"]), s).tolist()
        report(out)
        if a.out:
            save(out, a.out)
        return
    configs = [parse_config(c) for c in a.configs]
    s = load_system(a.system, enable=tuple(a.enable))
    dev = str(wp.get_device(a.device))
    model = None
    if a.objective == "mlp":
        model = TimeModel.load(default_model_path(a.system, labels=("toppra",)), system=s, device=dev)
    q_s = s.sample_configurations(a.problems, seed=202)
    target = s.relative_pose(s.sample_configurations(a.problems, seed=101))
    out = dict(device=dev, system=a.system, enable=list(a.enable), objective=a.objective, seeds=a.seeds,
               problems=a.problems, rows={})
    for name, kw in configs:
        mlp_kw = {k: kw.pop(k) for k in MLP_KEYS if k in kw}
        objective = TimeTermMLP(model, **mlp_kw) if model is not None else a.objective
        solver = Solver(s, objective=objective, device=dev, **{"num_seeds": a.seeds, **kw})
        t0 = time.perf_counter()
        r = solver.solve(target, q_s)
        wall = time.perf_counter() - t0
        out["rows"][name] = dict(config=dict(kw, **mlp_kw), success=r.success.tolist(), q=r.q.tolist(),
                                 time_term=r.terms["time"].tolist(), wall_s=wall)
        if not a.no_toppra:
            out["rows"][name]["toppra"] = toppra_times(q_s, r.q, s).tolist()
        if a.out:  # after every configuration, so a run cut short keeps what it solved
            save(out, a.out)
    report(out)


def report(out: dict) -> None:
    """Per configuration the success rate, TOPPRA mean (when computed), time term and wall time; then every
    configuration's TOPPRA times against the first one's."""
    import numpy as np

    rows = out["rows"]
    for name, row in rows.items():
        tt = row.get("toppra")
        top = f"TOPPRA mean {np.mean(tt):.4f} s  " if tt is not None else ""
        print(f"{name:10s} success {np.mean(row['success']):.1%}  {top}time term {np.mean(row['time_term']):.4f}  "
              f"wall {row['wall_s']:.2f} s  ({out['device']}, {out['problems']} problems x {out['seeds']} seeds, "
              f"{out['objective']})", flush=True)
    names = list(rows)
    if not names or rows[names[0]].get("toppra") is None:
        return
    base = np.array(rows[names[0]]["toppra"])
    for name in names[1:]:
        rel = np.array(rows[name]["toppra"]) / base - 1.0
        print(f"{name} against {names[0]}: mean time ratio {np.mean(rows[name]['toppra']) / base.mean():.4f}, "
              f"per-problem mean {100 * rel.mean():+.2f}%, first problems "
              + " ".join(f"{100 * v:+.1f}%" for v in rel[:20]))


def save(out: dict, folder: str) -> None:
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "compare_solvers.json")
    with open(path + ".tmp", "w") as f:
        json.dump(out, f)
    os.replace(path + ".tmp", path)


if __name__ == "__main__":
    main()
