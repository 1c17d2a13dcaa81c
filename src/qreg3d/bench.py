"""Deprecated alias of qreg3d.lab.bench (the benchmark harness), kept for one release: import from ``qreg3d.lab.bench``."""
import importlib as _importlib
import warnings as _warnings

from .lab.bench import *  # noqa: F401,F403

_new = _importlib.import_module("qreg3d.lab.bench")
__all__ = list(_new.__all__)
_warnings.warn("qreg3d.bench moved to qreg3d.lab.bench; the old name goes in the next release", DeprecationWarning,
               stacklevel=2)


def __getattr__(name):  # private names too, for scripts that reached into the module
    return getattr(_new, name)
