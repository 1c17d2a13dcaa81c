"""qreg3d: robust 3D point cloud registration from single quadric correspondences (Q-REG).

The public face: :func:`register` (correspondences -> pose), :func:`register_clouds` (raw scans -> pose),
:func:`register_many` (many scans -> one frame), :func:`read_points` (a point cloud file -> (N, 3) float64),
:class:`RegistrationResult`, :func:`methods`.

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

from .api import RegistrationResult, register, register_clouds
from .data.io import read_points
from .estimators import methods
from .multiway import register_many

from ._version import __version__
__all__ = ["RegistrationResult", "read_points", "register", "register_clouds", "register_many", "methods",
           "__version__"]

# Old module paths kept importable for one release (the package moved into core/, frontend/ and lab/).
_MOVED = {"features": "qreg3d.features", "bench": "qreg3d.bench", "train": "qreg3d.train"}


def __getattr__(name: str):
    if name in _MOVED:  # ``qreg3d.features.match_clouds`` after ``import qreg3d``, as before the move
        return importlib.import_module(_MOVED[name])
    raise AttributeError(f"module 'qreg3d' has no attribute {name!r}")
