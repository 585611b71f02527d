"""``warp-etaik dataset``: its arguments, the run, and the summary it prints."""

from __future__ import annotations

import argparse
import os
import time

from ..time import LABELERS
from .dataset import build_dataset

__all__ = ["add_dataset_arguments", "dataset_main", "run_dataset"]


def add_dataset_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``warp-etaik dataset`` options to ``parser``."""
    from ..utils import add_output_arguments

    parser.add_argument("--system", required=True, help="bundled system name (dual_franka, ur5_iiwa) or TOML file")
    parser.add_argument("--pairs", type=int, required=True,
                        help="number of start-goal pairs N; must match the count of a data set already in --out "
                             "(see --grow)")
    parser.add_argument("--labels", default="toppra", help=f"label method: {', '.join(sorted(LABELERS))}")
    parser.add_argument("--out", required=True, help="data-set folder (created, or resumed if it exists)")
    parser.add_argument("--grow", action="store_true",
                        help="extend the data set in --out to a larger --pairs, keeping every pair it holds "
                             "(without it, a --pairs other than the folder's count is refused)")
    parser.add_argument("--seed", type=int, default=0, help="sampler seed")
    parser.add_argument("--workers", type=int, default=None, help="label processes (default: all cores)")
    parser.add_argument("--shard-size", type=int, default=10_000, help="pairs per shard file")
    parser.add_argument("--enable", action="extend", nargs="*", default=None, metavar="OPT",
                        help="optional obstacles/attachments of the system to switch on (default: none)")
    parser.add_argument("--check-pairs", type=int, default=200, help="labels cross-checked against the closed form")
    parser.add_argument("--rank-starts", type=int, default=200,
                        help="held-out starts of the same-start ranking set (0: none)")
    parser.add_argument("--rank-goals", type=int, default=8, help="goals per held-out start")
    parser.add_argument("--local-fraction", type=float, default=0.5,
                        help="fraction of pairs whose goal is near the start (0: uniform pairs only)")
    add_output_arguments(parser)
    return parser


def run_dataset(args: argparse.Namespace) -> int:
    """Run ``warp-etaik dataset`` with parsed arguments; returns the exit code."""
    from .. import load_system
    from ..utils import show_bars, show_lines

    enable = list(args.enable or [])
    system = load_system(args.system, enable=tuple(enable))
    source = os.path.abspath(args.system) if os.path.isfile(args.system) else args.system
    t0 = time.perf_counter()
    meta = build_dataset(system, args.out, pairs=args.pairs, labels=args.labels, seed=args.seed,
                         shard_size=args.shard_size, workers=args.workers, enable=enable, source=source,
                         check_pairs=args.check_pairs, rank_starts=args.rank_starts, rank_goals=args.rank_goals,
                         progress=show_bars(args), local_fraction=args.local_fraction,
                         grow=getattr(args, "grow", False), log=print if show_lines(args) else None)
    _print_summary(meta, time.perf_counter() - t0)
    return 0


dataset_main = run_dataset


def _print_summary(meta: dict, wall: float) -> None:
    sysm = meta["system"]
    print(f"data set: {meta['pairs_done']} pairs, system {sysm['name']} ({sysm['dof']} DoF), labels "
          f"{meta['labels']['method']}, seed {meta['seed']}, {len(meta['shards'])} shards; {wall:.1f} s this run")
    thr = meta.get("throughput")
    if thr:
        print(f"throughput: {thr['pairs_per_s']:.1f} pairs/s (sampling {thr['sample_s']:.1f} s, "
              f"labelling {thr['label_s']:.1f} s over {thr['pairs_timed']} pairs)")
    chk = meta.get("cross_check")
    if chk:
        print(f"labels vs closed form on {chk['pairs']} pairs: mean relative difference {chk['mean_rel']:.2e}, "
              f"max {chk['max_rel']:.2e}")
    sl = meta.get("straight_line")
    if sl:
        dc, da = sl.get("mean_detour_colliding"), sl.get("mean_detour_all")
        print(f"straight line collides for {100.0 * sl['colliding_fraction']:.1f}% of pairs ({sl['colliding']} of "
              f"{sl['pairs']}); planner failed on {sl['failed']} (labelled with the straight-line time, "
              f"plan_success False, left out by load_dataset)")
        print("mean detour penalty (planned / straight-line time): "
              f"{'-' if dc is None else f'{dc:.4f}'} over the {sl['planned_colliding']} planned colliding pairs, "
              f"{'-' if da is None else f'{da:.4f}'} over all planned pairs")
    rk = meta.get("rank_set")
    if rk and meta.get("complete"):
        print(f"ranking set: {rk['starts']} held-out starts x {rk['goals']} goals ({rk['file']})")
    t = [s for s in meta["shards"].values()]
    if not meta.get("complete"):
        print(f"incomplete: {len(t)} of {meta['num_shards']} shards; rerun the same command to resume")
