"""Core: argument checks, the error classes, atomic files, device names, torch's CPU threads, the commands'
console output, time sampling and versions; one place each. Imports nothing of the package."""

from .checks import check_bool, check_int, check_real
from .errors import EtaikError, InputError, InputTypeError
from .versions import __version__

__all__ = ["EtaikError", "InputError", "InputTypeError", "__version__", "check_bool", "check_int", "check_real"]
