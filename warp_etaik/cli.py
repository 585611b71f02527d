"""The ``warp-etaik`` command line: scan, dataset, train, evaluate."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _add_scan(sub):
    from .scan import METHODS, ScanConfig

    d = ScanConfig()
    p = sub.add_parser("scan", help="simulate a sequence scan of a held object (the main job)",
                       description="Solve a sequence of object-centric views with ETA-IK and a comparison method, "
                                   "optimise the chain, time it with TOPPRA and validate it in Newton.")
    p.add_argument("--system", default=d.system, help="bundled system name or system TOML (default %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--views", type=int, default=d.views, help="number of views on the sphere cap (%(default)s)")
    g.add_argument("--views-file", help="JSON or CSV file of relative poses [x y z qx qy qz qw]")
    p.add_argument("--standoff", type=float, default=d.standoff, help="sensor distance [m] (%(default)s)")
    p.add_argument("--cap-angle", type=float, default=d.cap_angle, help="half-angle of the view cap [deg]")
    p.add_argument("--method", default=d.method, choices=sorted(METHODS))
    p.add_argument("--compare", nargs="*", default=list(d.compare), choices=sorted(METHODS))
    p.add_argument("--num-seeds", type=int, default=d.num_seeds)
    p.add_argument("--top-k", type=int, default=d.top_k, help="candidates kept per view and start")
    p.add_argument("--no-reorder", action="store_true", help="keep the given view order")
    p.add_argument("--no-simulate", action="store_true", help="skip the Newton validation")
    p.add_argument("--model", help="time-model checkpoint for eta-ik (default: the bundled one)")
    p.add_argument("--enable", nargs="*", default=None,
                   help="optional obstacles to switch on (default: viewpoint_sphere where the system has it)")
    p.add_argument("--device", help="Warp device, e.g. cpu or cuda:0")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=d.out, help="output folder (%(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run_scan)


def _run_scan(a):
    from .scan import ScanConfig, format_summary, run_scan

    cfg = ScanConfig(system=a.system, views=a.views, views_file=a.views_file, standoff=a.standoff,
                     cap_angle=a.cap_angle, method=a.method, compare=tuple(a.compare), num_seeds=a.num_seeds,
                     top_k=a.top_k, reorder=not a.no_reorder, simulate=not a.no_simulate, model=a.model,
                     enable=None if a.enable is None else tuple(a.enable), device=a.device, seed=a.seed, out=a.out,
                     progress=not a.quiet)
    report = run_scan(cfg)
    print(f"\nscan of {len(report['views'])} views on {report['system']['name']} -> {a.out}/report.json\n")
    print(format_summary(report["summary"]))
    return 0


def _add_optional(sub, module: str, name: str, help_: str):
    """Subcommands whose module may be absent in a partial install are added when importable."""
    import importlib

    try:
        mod = importlib.import_module(f"warp_etaik.{module}")
    except ImportError:
        return
    p = sub.add_parser(name, help=help_)
    getattr(mod, f"add_{name}_arguments")(p)
    p.set_defaults(func=getattr(mod, f"run_{name}"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="warp-etaik", description="Execution-time-aware dual-arm IK on Warp")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_scan(sub)
    _add_optional(sub, "dataset", "dataset", "generate a start-goal execution-time dataset")
    _add_optional(sub, "train", "train", "train the execution-time MLP")
    _add_optional(sub, "evaluate", "evaluate", "reproduce the paper's evaluation tables (general, ablation, collision)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("\ninterrupted: partial results were written", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError) as e:  # bad input: one line, no traceback
        print(f"warp-etaik {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
