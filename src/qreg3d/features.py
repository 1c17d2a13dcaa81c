"""Deprecated alias of qreg3d.frontend (the raw-scan front end), kept for one release: import from ``qreg3d.frontend``."""
import importlib as _importlib
import warnings as _warnings

from .frontend import *  # noqa: F401,F403

_new = _importlib.import_module("qreg3d.frontend")
__all__ = list(_new.__all__)
_warnings.warn("qreg3d.features moved to qreg3d.frontend; the old name goes in the next release", DeprecationWarning,
               stacklevel=2)


def __getattr__(name):  # private names too, for scripts that reached into the module
    return getattr(_new, name)
