"""The ``warp-etaik`` command line: scan, view, dataset, train, evaluate.

Every subcommand takes ``--quiet``, ``--no-progress`` and ``--verbose`` (see :mod:`warp_etaik.utils`);
bad input prints one ``error:`` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import sys

from ..utils import HelpFormatter, add_output_arguments, package_version

__all__ = ["build_parser", "main"]


def _add_scan(sub):
    from .scan import METHODS, ScanConfig

    d = ScanConfig()
    p = sub.add_parser("scan", help="simulate a sequence scan of a held object (the main job)",
                       formatter_class=HelpFormatter,
                       description="Solve a sequence of object-centric views with ETA-IK and a comparison method, "
                                   "optimise the chain, time it with TOPPRA and validate it in Newton. Writes "
                                   "report.json, plots and recordings to --out and prints a summary table "
                                   "(its columns are explained in README.md).")
    p.add_argument("--system", default=d.system, help="bundled system name or system TOML file")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--views", type=int, default=d.views, help="number of views on the sphere cap")
    g.add_argument("--views-file", help="JSON or CSV file of relative poses [x y z qx qy qz qw], one per view")
    p.add_argument("--standoff", type=float, default=d.standoff, help="sensor distance from the object centre [m]")
    p.add_argument("--cap-angle", type=float, default=d.cap_angle, help="half-angle of the cap of views [deg]")
    p.add_argument("--method", default=d.method, choices=sorted(METHODS),
                   help="main method (eta-ik: the MLP time model; closed-form: the exact straight-line time; "
                        "distance: the joint-distance surrogate; pose: no time term)")
    p.add_argument("--compare", nargs="*", default=list(d.compare), choices=sorted(METHODS), metavar="METHOD",
                   help="methods to compare with the main one (the flag alone: none)")
    p.add_argument("--num-seeds", type=int, default=d.num_seeds, help="IK seeds per problem")
    p.add_argument("--top-k", type=int, default=d.top_k, help="candidates kept per view and start")
    p.add_argument("--refine-iters", type=int, default=d.refine_iters,
                   help="refinement iterations of the per-view solves (Solver(refine_iters=...); default 0)")
    p.add_argument("--no-reorder", action="store_true", help="keep the given view order (no 2-opt tour)")
    p.add_argument("--no-joint", action="store_true",
                   help="skip the sequence-level solve (all views' configurations optimised together for the "
                        "chain's total time)")
    p.add_argument("--no-simulate", action="store_true", help="skip the Newton validation (and its recordings)")
    p.add_argument("--dwell", type=float, default=d.dwell,
                   help="pause at every view before the next move [s] (in the trajectory, the simulation and the "
                        "profile plots; not in the table's scan time)")
    p.add_argument("--model", help="time model of eta-ik: a checkpoint file or a bundled model's name such as "
                                   "ur5_iiwa-toppra (default: the system's bundled collision-aware model)")
    p.add_argument("--enable", action="extend", nargs="*", default=None, metavar="OPT",
                   help="optional obstacles to switch on (default: viewpoint_sphere where the system has it; "
                        "the flag alone: none)")
    p.add_argument("--device", help="Warp device, e.g. cpu or cuda:0 (default: Warp's default device)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads for the MLP time model (default: warp_etaik.utils.torch_threads_for, one "
                        "thread for batches of up to 65536 problems x seeds, as a scan's)")
    p.add_argument("--seed", type=int, default=d.seed, help="solver seed")
    p.add_argument("--out", default=d.out, help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace a complete report.json in --out (and its plots and recordings)")
    p.add_argument("--export", metavar="DIR",
                   help="also write the main method's moves for a controller: per move and arm, JointTrajectory-"
                        "shaped move_<k>_<arm>.json and .csv (positions, velocities, accelerations at --export-rate, "
                        "checked against the limits), and an index.json")
    p.add_argument("--export-rate", type=float, default=d.export_rate, metavar="HZ",
                   help="control rate of the exported moves [Hz]")
    add_output_arguments(p)
    p.set_defaults(func=_run_scan)


def _run_scan(a):
    from ..utils import show_bars, show_lines
    from .scan import ScanConfig, format_summary, run_scan

    cfg = ScanConfig(system=a.system, views=a.views, views_file=a.views_file, standoff=a.standoff,
                     cap_angle=a.cap_angle, method=a.method, compare=tuple(a.compare), num_seeds=a.num_seeds,
                     top_k=a.top_k, refine_iters=a.refine_iters, reorder=not a.no_reorder, joint=not a.no_joint,
                     simulate=not a.no_simulate,
                     model=a.model,
                     enable=None if a.enable is None else tuple(a.enable), device=a.device, seed=a.seed, out=a.out,
                     dwell=a.dwell, progress=show_bars(a), log=show_lines(a), force=a.force, threads=a.threads,
                     export=a.export, export_rate=a.export_rate)
    report = run_scan(cfg)
    print(f"\nscan of {len(report['views'])} views on {report['system']['name']} -> {a.out}/report.json\n")
    print(format_summary(report["summary"]))
    if report.get("export"):
        print(f"\nmoves of {report['export']['method']} for a controller -> {a.export}/index.json")
    return 0


def _add_view(sub):
    p = sub.add_parser("view", help="replay a finished scan's recording in a browser (viser) or a window (OpenGL)",
                       formatter_class=HelpFormatter,
                       description="Replay the Newton recording (scan_<method>.recording.json) that `warp-etaik scan` "
                                   "wrote to OUT_DIR: in a browser through Newton's viser viewer (its URL is printed) "
                                   "where viser is installed, else in Newton's OpenGL window where a display exists. "
                                   "--check only reads every recording back and checks it.")
    p.add_argument("out_dir", metavar="OUT_DIR", help="a scan's --out folder")
    p.add_argument("--method", help="which method's recording (default: the scan's main method)")
    p.add_argument("--check", action="store_true",
                   help="read every recording back with Newton's reader and check frames, times and model; "
                        "open no viewer (works headless)")
    p.add_argument("--viewer", default="auto", choices=("auto", "viser", "gl"),
                   help="auto: viser where installed, else OpenGL where a display exists")
    p.add_argument("--port", type=int, default=8080, help="port of the viser server")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (1: real time)")
    p.add_argument("--once", action="store_true", help="stop at the last frame instead of starting over")
    add_output_arguments(p)
    p.set_defaults(func=_run_view)


def _run_view(a):
    from ..sim import view

    if not a.speed > 0:
        raise ValueError(f"--speed must be > 0, got {a.speed}")
    view(a.out_dir, method=a.method, check=a.check, viewer=a.viewer, port=a.port, speed=a.speed, loop=not a.once)
    return 0


def _add_optional(sub, module: str, name: str, help_: str):
    """Subcommands whose module may be absent in a partial install are added when importable."""
    import importlib

    try:
        mod = importlib.import_module(f"warp_etaik.apps.{module}")
    except ImportError:
        return
    p = sub.add_parser(name, help=help_, description=help_, formatter_class=HelpFormatter)
    getattr(mod, f"add_{name}_arguments")(p)
    p.set_defaults(func=getattr(mod, f"run_{name}"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="warp-etaik", description="Execution-time-aware dual-arm IK on Warp",
                                     formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_scan(sub)
    _add_view(sub)
    _add_optional(sub, "dataset_cli", "dataset", "generate a start-goal execution-time dataset")
    _add_optional(sub, "train_cli", "train", "train the execution-time MLP")
    _add_optional(sub, "evaluate", "evaluate", "reproduce the paper's evaluation tables (general, ablation, collision)")
    return parser


def main(argv=None) -> int:
    from ..utils import quiet_warp

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        quiet_warp(verbose=getattr(args, "verbose", False))
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("\ninterrupted: partial results were written", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError) as e:  # bad input: one line, no traceback
        print(f"warp-etaik {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
