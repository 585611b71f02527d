"""Device names given by users (CLI flags, config fields), checked once with a clear error."""

from __future__ import annotations

import warp as wp

__all__ = ["torch_device", "warp_device"]


def warp_device(name, *, what: str = "device"):
    """The Warp device called ``name`` (``None``: Warp's default).

    Raises:
        ValueError: naming ``what`` and the devices there are, if this machine has no such device
            (Warp raises ``ValueError`` or ``RuntimeError`` for unknown names and absent CUDA).
    """
    try:
        return wp.get_device(name)
    except (ValueError, RuntimeError) as e:
        devices = [d.alias for d in wp.get_devices()]
        raise ValueError(f"{what} {name!r} is not available here ({e}); devices: {devices}") from None


def torch_device(name):
    """The torch device called ``name`` (``None`` or ``"auto"``: CUDA if available, else the CPU).

    Raises:
        ValueError: an unknown device name, or a CUDA device this machine does not have.
    """
    import torch

    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"unknown torch device {name!r} ({e})") from None
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if dev.type == "cuda" and (dev.index or 0) >= count:
        raise ValueError(f"torch device {name!r} is not available here (CUDA devices: {count})")
    return dev
