"""TOPP-RA times of many straight moves in a process pool (the data sets' labeller), and the pool itself."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys

import numpy as np

from .limits import Limits
from .timing import _pairs
from .toppra_path import DEFAULT_GRIDPOINTS, _check_gridpoints, _Toppra

__all__ = ["toppra_times"]


def _toppra_chunk(args) -> np.ndarray:
    q0, q1, vel, acc, gridpoints = args
    solver = _Toppra(vel, acc, gridpoints)
    out = np.empty(q0.shape[0], dtype=np.float64)
    for i in range(q0.shape[0]):
        out[i] = solver.line_time(q0[i], q1[i])
    return out


def _pool_worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent (which stops the pool) and, on Linux, die with it even when it
    is killed (``PR_SET_PDEATHSIG``), instead of finishing their chunk and printing broken-pipe tracebacks."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass


def worker_pool(n: int, context: str | None = None):
    """A ``multiprocessing`` pool of ``n`` label workers (fork on Linux) that stop with their parent."""
    return mp.get_context(context or _default_context()).Pool(n, initializer=_pool_worker_init)


def _default_context() -> str:
    if sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods():
        return "fork"
    return "spawn"


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def toppra_times(
    q0,
    q1,
    limits,
    *,
    workers: int | None = None,
    chunk: int = 256,
    gridpoints: int = DEFAULT_GRIDPOINTS,
    context: str | None = None,
) -> np.ndarray:
    """TOPP-RA times of many straight moves on a process pool (data-set labelling).

    Args:
        q0: (B, dof) or (dof,) start configurations [rad].
        q1: (B, dof) or (dof,) goal configurations [rad] (a single row broadcasts).
        limits: a :class:`Limits` or any system-like object.
        workers: number of processes; ``None`` uses every core available to this
            process, ``1`` runs inline without a pool.
        chunk: moves per task.
        gridpoints: uniform TOPP-RA grid points per move.
        context: multiprocessing start method (``"fork"``, ``"spawn"``, ``"forkserver"``);
            default ``"fork"`` on Linux (safe from a CLI without a ``__main__`` guard),
            ``"spawn"`` elsewhere.

    Returns:
        (B,) float64 execution times [s]; moves below :data:`TOPPRA_MIN_MOVE` and
        moves TOPP-RA fails on get the closed-form time (the latter with a warning).

    Raises:
        ValueError: on bad shapes, NaN, bad limits or options.
    """
    lim = Limits.of(limits)
    a, b = _pairs(q0, q1, lim.dof)
    gridpoints = _check_gridpoints(gridpoints)
    if int(chunk) < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    chunk = int(chunk)
    n_workers = _cpu_count() if workers is None else int(workers)
    if n_workers < 1:
        raise ValueError(f"workers must be >= 1 or None, got {workers}")
    batch = a.shape[0]
    if batch == 0:
        return np.zeros(0)
    tasks = [
        (a[i : i + chunk], b[i : i + chunk], lim.velocity, lim.acceleration, gridpoints) for i in range(0, batch, chunk)
    ]
    n_workers = min(n_workers, len(tasks))
    if n_workers == 1:
        return np.concatenate([_toppra_chunk(task) for task in tasks])
    with worker_pool(n_workers, context) as pool:
        results = pool.map(_toppra_chunk, tasks, chunksize=1)
    return np.concatenate(results)
