"""Versions: the package's own and those of the libraries that a data set or an evaluation records with its
results."""

from __future__ import annotations

import contextlib
import platform
from importlib import metadata

__all__ = ["__version__", "distribution_versions", "module_versions", "package_version"]

__version__ = "0.1.0"
"""The package's version (``pyproject.toml``'s)."""


def package_version() -> str:
    """The installed distribution's version of ``warp-etaik``, or :data:`__version__` in a source tree that is not
    installed."""
    try:
        return metadata.version("warp-etaik")
    except metadata.PackageNotFoundError:
        return __version__


def module_versions(modules) -> dict:
    """``{"python": ..., module: module.__version__, ..., "warp_etaik": ...}`` for the importable ``modules`` (the
    others are left out)."""
    out = {"python": platform.python_version()}
    for mod in modules:
        with contextlib.suppress(Exception):
            out[mod] = __import__(mod).__version__
    out["warp_etaik"] = __version__
    return out


def distribution_versions(dists: dict) -> dict:
    """``{"python": ..., key: version of distribution dists[key] or None, ...}`` (installed metadata)."""
    out = dict(python=platform.python_version())
    for key, dist in dists.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out
