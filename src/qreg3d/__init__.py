"""qreg3d: robust 3D point cloud registration from single quadric correspondences (Q-REG).

The public face: :func:`register` (correspondences -> pose), :func:`register_clouds` (raw scans -> pose),
:func:`read_points` (a point cloud file -> (N, 3) float64), :class:`RegistrationResult`, :func:`methods`.

Example::

    >>> import numpy as np, qreg3d
    >>> rng = np.random.default_rng(0)
    >>> source = rng.uniform(-1, 1, (2000, 3))
    >>> T = np.eye(4); T[:3, 3] = [0.1, -0.2, 0.05]
    >>> target = source + T[:3, 3]
    >>> corr = np.c_[np.arange(200), np.arange(200)]          # (K, 2) indices: source row, target row
    >>> res = qreg3d.register(source, target, corr)
    >>> bool(np.allclose(res.transformation, T, atol=1e-6))   # (4, 4) float64, source -> target
    True
"""
from __future__ import annotations

import importlib

from ._version import __version__
__all__ = ["RegistrationResult", "read_points", "register", "register_clouds", "methods", "__version__"]

# The public names are imported on first use: ``import qreg3d`` itself stays cheap, so that the ``qreg3d`` command
# can take Ctrl-C cleanly before the seconds of numpy / scipy imports (qreg3d/_start.py).
_PUBLIC = {"RegistrationResult": "qreg3d.api", "register": "qreg3d.api", "register_clouds": "qreg3d.api",
           "read_points": "qreg3d.data.io", "methods": "qreg3d.estimators"}
# Old module paths kept importable for one release (the package moved into core/, frontend/ and lab/).
_MOVED = {"features": "qreg3d.features", "bench": "qreg3d.bench", "train": "qreg3d.train"}


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    if name in _MOVED:  # ``qreg3d.features.match_clouds`` after ``import qreg3d``, as before the move
        return importlib.import_module(_MOVED[name])
    raise AttributeError(f"module 'qreg3d' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
