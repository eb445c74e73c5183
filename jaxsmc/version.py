"""The version of jaxsmc (its one definition: the wheel's metadata reads it from here) and of
what it runs on, as recorded in every result's manifest."""

from __future__ import annotations

import platform
from importlib.metadata import PackageNotFoundError, version

__version__ = "0.1.0"

#: The packages whose versions determine a result's numbers (jaxlib's compiler above all).
RUNTIME = ("jax", "jaxlib", "numpy", "optax")


def versions() -> dict[str, str]:
    """jaxsmc's version, Python's and those of :data:`RUNTIME` as installed (the lock,
    ``requirements/core.txt``, pins them for ``make``; another install may differ)."""
    out = {"jaxsmc": __version__, "python": platform.python_version()}
    for name in RUNTIME:
        try:
            out[name] = version(name)
        except PackageNotFoundError:  # optax is imported lazily by tuning only
            out[name] = "not installed"
    return out
