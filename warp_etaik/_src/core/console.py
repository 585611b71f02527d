"""What the ``warp-etaik`` commands share on the console: output flags, help format, Warp's messages, threads.

Every subcommand takes the same three output flags, each with one meaning:

- ``--no-progress``: no progress bars (tqdm, on stderr); the lines that report finished steps still print,
  which suits a log file;
- ``--quiet``: no progress bars and no progress lines; only the final summary, warnings and errors;
- ``--verbose``: also Warp's start-up banner and its per-module "Module ... load" lines, which are
  silenced otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys

from .threads import check_threads

__all__ = ["HelpFormatter", "add_output_arguments", "progress_bar", "quiet_warp", "set_threads",
           "show_bars", "show_lines"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` that shows each flag's default, except where there is none to show (``None``, a switch) or
    the help text already says it; a list default shows as its items (``none`` when empty)."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "default" in text or d is None or d is False or d is argparse.SUPPRESS or action.nargs == 0:
            return text
        if isinstance(d, (list, tuple)):
            shown = " ".join(map(str, d)) if d else "none"
            return f"{text} (default: {shown.replace('%', '%%')})"
        return super()._get_help_string(action)


def add_output_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--quiet``, ``--no-progress`` and ``--verbose`` (see the module docstring) to ``parser``."""
    parser.add_argument("--quiet", action="store_true",
                        help="print only the final summary, warnings and errors (no progress bars or lines)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bars; the lines that report finished steps still print")
    parser.add_argument("--verbose", action="store_true",
                        help="also print Warp's start-up banner and its per-module load lines")
    return parser


def show_bars(args) -> bool:
    """Whether progress bars are wanted (neither ``--quiet`` nor ``--no-progress``)."""
    return not (getattr(args, "quiet", False) or getattr(args, "no_progress", False))


def show_lines(args) -> bool:
    """Whether progress lines are wanted (no ``--quiet``)."""
    return not getattr(args, "quiet", False)


def progress_bar(total: int, desc: str, enabled: bool, **kw):
    """A tqdm bar on stderr (disabled: a bar that draws nothing), removed when closed unless ``leave=True``."""
    from tqdm import tqdm

    kw.setdefault("leave", False)
    return tqdm(total=total, desc=desc, disable=not enabled, dynamic_ncols=True, **kw)


def set_threads(threads: int | None, flag: str = "--threads") -> None:
    """Set torch's CPU thread count (``None``: leave it as it is).

    Raises:
        ValueError: ``threads`` is not an integer >= 1.
    """
    check_threads(threads, flag)
    if threads is None:
        return
    import torch

    torch.set_num_threads(int(threads))


def quiet_warp(verbose: bool = False) -> None:
    """Initialise Warp; unless ``verbose``, without its banner, its native start-up notes (such as the missing
    CUDA driver on a CPU-only machine) and its per-module load lines. Warnings and errors still print."""
    import warp as wp

    if verbose:
        wp.init()
        return
    wp.config.quiet = True  # Warp < 1.20
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = max(int(getattr(wp.config, "log_level", 0) or 0), wp.LOG_WARNING)
    with _native_stderr_silenced():
        wp.init()


@contextlib.contextmanager
def _native_stderr_silenced():
    """File descriptor 2 to ``/dev/null`` for the block: Warp's native library writes its start-up notes there."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded interpreter): nothing to silence
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
