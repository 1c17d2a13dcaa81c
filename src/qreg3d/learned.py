"""Deprecated alias of qreg3d.frontend.learned (the learned matcher), kept for one release: import from ``qreg3d.frontend.learned``."""
import importlib as _importlib
import warnings as _warnings

from .frontend.learned import *  # noqa: F401,F403

_new = _importlib.import_module("qreg3d.frontend.learned")
__all__ = list(_new.__all__)
_warnings.warn("qreg3d.learned moved to qreg3d.frontend.learned; the old name goes in the next release", DeprecationWarning,
               stacklevel=2)


def __getattr__(name):  # private names too, for scripts that reached into the module
    return getattr(_new, name)
