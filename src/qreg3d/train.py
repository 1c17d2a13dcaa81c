"""Deprecated alias of ``qreg3d.lab.train`` (training the learned matcher), kept for one release."""
from ._moved import alias

_new = alias(__name__, "qreg3d.lab.train", globals())
__all__ = list(_new.__all__)


def __getattr__(name):  # private names too, for scripts that reached into the old module
    return getattr(_new, name)
