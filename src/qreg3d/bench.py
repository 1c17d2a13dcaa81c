"""Deprecated alias of ``qreg3d.lab.bench`` (the benchmark harness), kept for one release."""
from ._moved import alias

_new = alias(__name__, "qreg3d.lab.bench", globals())
__all__ = list(_new.__all__)


def __getattr__(name):  # private names too, for scripts that reached into the old module
    return getattr(_new, name)
