"""Device names given by users (CLI flags, config fields), checked once with a clear error."""

from __future__ import annotations

import warp as wp

__all__ = ["warp_device"]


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
