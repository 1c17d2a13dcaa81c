"""Deprecated alias of ``qreg3d.core.torch_solver`` (the differentiable solver), kept for one release."""
from ._moved import alias

_new = alias(__name__, "qreg3d.core.torch_solver", globals())
__all__ = list(_new.__all__)


def __getattr__(name):  # private names too, for scripts that reached into the old module
    return getattr(_new, name)
