"""Deprecated alias of qreg3d.core.torch_solver (the differentiable solver), kept for one release: import from ``qreg3d.core.torch_solver``."""
import importlib as _importlib
import warnings as _warnings

from .core.torch_solver import *  # noqa: F401,F403

_new = _importlib.import_module("qreg3d.core.torch_solver")
__all__ = list(_new.__all__)
_warnings.warn("qreg3d.torch_solver moved to qreg3d.core.torch_solver; the old name goes in the next release", DeprecationWarning,
               stacklevel=2)


def __getattr__(name):  # private names too, for scripts that reached into the module
    return getattr(_new, name)
