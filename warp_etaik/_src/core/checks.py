"""Argument checks shared by the public classes: each raises an error that names the argument."""

from __future__ import annotations

import math
import numbers

from .errors import InputError, InputTypeError


def check_real(name: str, v, *, positive: bool = False, upper: float = math.inf, what: str | None = None) -> None:
    """:class:`InputError` (a ValueError) naming ``name`` unless ``v`` is a finite real number (not a bool),
    ``> 0`` with ``positive``
    else ``>= 0``, and at most ``upper``; ``what`` replaces the description in the message."""
    ok = (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
          and (v > 0 if positive else v >= 0) and v <= upper)
    if not ok:
        what = what or f"a finite number {'> 0' if positive else '>= 0'}"
        raise InputError(f"{name} must be {what}, got {v!r}")


def check_int(name: str, v, lo: int) -> None:
    """:class:`InputError` (a ValueError) naming ``name`` unless ``v`` is an integral number (not a bool)
    ``>= lo``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
        kind = f" (a {type(v).__name__})" if isinstance(v, numbers.Real) and not isinstance(v, bool) else ""
        raise InputError(f"{name} must be an integer >= {lo}, got {v!r}{kind}")


def check_bool(name: str, v, *, optional: bool = False) -> None:
    """:class:`InputTypeError` (a TypeError) naming ``name`` unless ``v`` is True or False (or None with
    ``optional``)."""
    import numpy as np

    if not (isinstance(v, (bool, np.bool_)) or (optional and v is None)):
        raise InputTypeError(f"{name} must be True or False{' or None' if optional else ''}, got {v!r}")
