"""``warp-etaik train``: its arguments and the run (a finished model is left alone; ``--resume`` continues an
interrupted one).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from dataclasses import asdict

import numpy as np

from .time_metrics import evaluate_predictors, format_metrics, ranking_warning
from .train import TrainConfig, _data_identity, run_sweep, signature_from_meta, split_indices, train_model

__all__ = ["add_train_arguments", "run_train", "train_main"]


def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``warp-etaik train`` options to ``parser``."""
    from ..utils import add_output_arguments

    d = TrainConfig()
    parser.add_argument("--data", required=True, help="data-set folder (from `warp-etaik dataset`)")
    parser.add_argument("--out", required=True, help="checkpoint path (best model, written atomically)")
    parser.add_argument("--epochs", type=int, default=d.epochs, help=f"maximum epochs (default {d.epochs})")
    parser.add_argument("--batch-size", type=int, default=d.batch_size, help=f"default {d.batch_size}")
    parser.add_argument("--lr", type=float, default=d.lr, help=f"peak learning rate (default {d.lr})")
    parser.add_argument("--width", type=int, default=d.width, help=f"hidden width (default {d.width})")
    parser.add_argument("--depth", type=int, default=d.depth, help=f"hidden layers (default {d.depth})")
    parser.add_argument("--activation", default=d.activation, help=f"default {d.activation}")
    parser.add_argument("--weight-decay", type=float, default=d.weight_decay, help="AdamW weight decay (default 0)")
    parser.add_argument("--val-fraction", type=float, default=d.val_fraction, help=f"default {d.val_fraction}")
    parser.add_argument("--patience", type=int, default=d.patience, help=f"early stopping (default {d.patience})")
    parser.add_argument("--schedule", choices=("cosine", "plateau"), default=d.schedule, help="LR schedule")
    parser.add_argument("--seed", type=int, default=d.seed, help="split, init and batch-order seed")
    parser.add_argument("--base", choices=("none", "closed_form"), default=d.base,
                        help="predict the time (none) or the residual over the smoothed closed form")
    parser.add_argument("--device", default="auto", help="torch device: auto, cpu, cuda, cuda:1 ...")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted run from OUT.state")
    parser.add_argument("--sweep", type=int, default=0, metavar="N", help="optuna TPE trials before training")
    parser.add_argument("--sweep-epochs", type=int, default=None, help="epochs per sweep trial (default epochs/10)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's choice; 1 is often fastest for small models)")
    add_output_arguments(parser)  # --quiet: no per-epoch lines
    return parser


def _config_from_args(args) -> TrainConfig:
    return TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, width=args.width,
                       depth=args.depth, activation=args.activation, weight_decay=args.weight_decay,
                       val_fraction=args.val_fraction, patience=args.patience, schedule=args.schedule,
                       seed=args.seed, base=args.base)


def _finished_model(path: str, config: TrainConfig, info: dict) -> bool:
    """Whether ``path`` holds a finished model trained with ``config`` on the data set of ``info``.

    Raises:
        ValueError: it holds a finished model of another data set or configuration (``--resume`` would
            otherwise train from scratch over it).
    """
    from ..time import TimeModel

    if not os.path.isfile(path):
        return False
    try:
        done = TimeModel.load(path).training_info
    except ValueError:
        return False  # not a (whole) checkpoint: training writes a new one
    if not done.get("finished"):
        return False
    same = done.get("config") == asdict(config) and all(done.get(k) == info[k] for k in ("data", "labels", "pairs"))
    if not same:
        raise ValueError(f"--resume: {path} is a finished model of another data set or configuration and there is "
                         f"no {path}.state to resume; choose another --out, or drop --resume to overwrite it")
    return True


def run_train(args: argparse.Namespace) -> int:
    """Run ``warp-etaik train`` with parsed arguments; returns the exit code."""
    from ..utils import set_threads
    from .dataset_files import load_dataset, load_rank_set

    set_threads(args.threads)
    q0, q1, t, meta, cols = load_dataset(args.data, columns=True)
    config = _config_from_args(args)
    sig = signature_from_meta(meta)
    log = None if args.quiet else print
    info = {"data": os.path.abspath(args.data), "labels": meta["labels"], "data_seed": meta["seed"],
            "pairs": int(len(t)), "data_identity": {"data": _data_identity(meta)}}
    if args.sweep:
        trial_epochs = args.sweep_epochs or max(3, config.epochs // 10)
        config, records = run_sweep(q0, q1, t, signature=sig, base=config, trials=args.sweep,
                                    trial_epochs=trial_epochs, device=args.device, log=print)
        info["sweep"] = {"trials": records, "trial_epochs": trial_epochs}
        print(f"best sweep config: width {config.width} depth {config.depth} lr {config.lr:.3e}")
    if os.path.exists(args.out + ".state") and not args.resume:
        print(f"note: {args.out}.state is left from an interrupted run; starting over (pass --resume to continue it)")
    if args.resume and not os.path.exists(args.out + ".state") and _finished_model(args.out, config, info):
        print(f"{args.out} is already a finished model of this data set and configuration: nothing to resume "
              f"(drop --resume to train it again)")
        return 0
    model = train_model(q0, q1, t, signature=sig, config=config, device=args.device, out=args.out,
                        state_path=args.out + ".state", resume=args.resume, training_info=info, log=log)
    _, va = split_indices(len(t), config.val_fraction, config.seed)
    free = cols.get("straight_free")  # collision-free planner labels: also split free / colliding
    model.metrics = evaluate_predictors(model, meta, q0[va], q1[va], t[va],
                                        rank_set=load_rank_set(args.data, columns=True), seed=config.seed,
                                        straight_free=None if free is None else np.asarray(free, bool)[va])
    model.save(args.out)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(args.out + ".state")
    info = model.training_info
    print(f"best epoch {info['best_epoch'] + 1} of {info['epochs_run']} (val MSE {info['best_val_loss']:.3e}, "
          f"{info['train_seconds']:.1f} s); saved {args.out}")
    print(format_metrics(model.metrics))
    warning = ranking_warning(model.metrics)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


train_main = run_train
