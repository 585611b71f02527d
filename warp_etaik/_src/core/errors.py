"""The library's error classes: every refusal of bad input is an :class:`EtaikError`, and also the built-in class a
caller may already catch (``ValueError``, ``TypeError``)."""

from __future__ import annotations

__all__ = ["EtaikError", "InputError", "InputTypeError"]


class EtaikError(Exception):
    """Base class of the errors warp_etaik raises on purpose (catch it to catch them all)."""


class InputError(EtaikError, ValueError):
    """An argument with a bad value, shape or size; the message names the argument and what it must be."""


class InputTypeError(EtaikError, TypeError):
    """An argument of the wrong type; the message names the argument and the type it must be."""
