"""Files that long jobs write: atomically (a reader or a kill never sees half a file) and as strict JSON."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable

import numpy as np

__all__ = ["atomic_write", "json_safe", "write_json"]


def atomic_write(path: str, write: Callable, *, mode: str = "wb") -> None:
    """Call ``write(f)`` on a temporary file in ``path``'s folder (created if missing), fsync it and rename
    it onto ``path``; on any error or interruption the temporary file is removed and ``path`` is untouched."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600 files; give them the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def json_safe(o):
    """A copy that strict JSON can hold: arrays to lists, numpy scalars to Python, NaN and inf to None."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer, int)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    return o


def write_json(path: str, data, *, sort_keys: bool = False) -> None:
    """``data`` as strict JSON (:func:`json_safe`), written atomically (:func:`atomic_write`)."""
    text = json.dumps(json_safe(data), indent=1, sort_keys=sort_keys, allow_nan=False) + "\n"
    atomic_write(path, lambda f: f.write(text), mode="w")
