"""The deprecated module paths of the layering step (qreg3d.features, .bench, .train, .torch_solver, .learned):
each old module is a thin alias of its new home for one release (tests/test_shims.py)."""
from __future__ import annotations

import importlib
import warnings

__all__ = ["alias"]


def alias(old: str, new: str, namespace: dict):
    """Copy ``new``'s public names into ``namespace`` (the old module's globals), warn once, return ``new``."""
    module = importlib.import_module(new)
    namespace.update({name: getattr(module, name) for name in module.__all__})
    warnings.warn(f"{old} moved to {new}; the old name goes in the next release", DeprecationWarning, stacklevel=3)
    return module
