"""How many CPU threads torch gets for the MLP time model's passes.

On the CPU the MLP time model of a solve is evaluated by torch between Warp's (single-threaded) CPU
kernels. A small batch (a single query, a scan's few problems) is too small to split: torch's default
of one thread per core then costs more in thread wake-ups and, on a loaded machine, in lost time
slices than it gains, and one thread is several times faster (docs/time_model.md). Large batches
keep torch's default. The thread count changes no answer (tests/test_threads.py).
"""

from __future__ import annotations

import contextlib

__all__ = ["SMALL_BATCH_ROWS", "check_threads", "torch_threads", "torch_threads_for"]

#: Largest MLP batch (problems x seeds) that runs on one torch thread.
SMALL_BATCH_ROWS = 65_536

_default: int | None = None  # torch's thread count before this module first changed it


def _torch_default() -> int:
    global _default
    if _default is None:
        import torch

        _default = int(torch.get_num_threads())
    return _default


def check_threads(threads: int | None, flag: str = "--threads") -> None:
    """Raise ``ValueError`` (naming ``flag``) unless ``threads`` is ``None`` or an integer >= 1."""
    if threads is not None and (isinstance(threads, bool) or int(threads) != threads or threads < 1):
        raise ValueError(f"{flag} must be an integer >= 1, got {threads}")


def torch_threads_for(rows: int) -> int:
    """torch's CPU thread count for MLP batches of ``rows`` rows (problems x seeds): 1 up to
    :data:`SMALL_BATCH_ROWS`, else torch's default (one per core)."""
    return 1 if int(rows) <= SMALL_BATCH_ROWS else _torch_default()


@contextlib.contextmanager
def torch_threads(threads: int | None = None, *, rows: int | None = None):
    """Run the block with torch on ``threads`` CPU threads, or, for ``threads=None``, on
    :func:`torch_threads_for` ``(rows)`` (``rows=None`` too: as it is); the count is restored after it.

    Raises:
        ValueError: ``threads`` is not ``None`` or an integer >= 1.
    """
    check_threads(threads, "threads")
    if threads is None and rows is None:
        yield
        return
    import torch

    _torch_default()
    n = int(threads) if threads is not None else torch_threads_for(rows)
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
