"""The old module paths still work for one release, warn, and are the new modules' objects."""
from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

MOVED = {"qreg3d.features": "qreg3d.frontend", "qreg3d.bench": "qreg3d.lab.bench", "qreg3d.train": "qreg3d.lab.train",
         "qreg3d.torch_solver": "qreg3d.core.torch_solver", "qreg3d.learned": "qreg3d.frontend.learned"}
NEEDS_TORCH = {"qreg3d.train", "qreg3d.torch_solver", "qreg3d.learned"}


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_warns_and_re_exports(old):
    if old in NEEDS_TORCH:
        pytest.importorskip("torch")
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=f"{old} moved to {MOVED[old]}"):
        shim = importlib.import_module(old)
    new = importlib.import_module(MOVED[old])
    assert shim.__all__ == list(new.__all__)
    for name in new.__all__:
        assert getattr(shim, name) is getattr(new, name), name


def test_old_scripts_keep_working():
    """``import qreg3d; qreg3d.features.match_clouds`` and a private helper through the old bench module."""
    code = ("import warnings; warnings.simplefilter('ignore')\n"
            "import qreg3d, qreg3d.bench as b\n"
            "from qreg3d.frontend import match_clouds\n"
            "assert qreg3d.features.match_clouds is match_clouds\n"
            "assert b._record_path is not None and b.BenchConfig is qreg3d.lab.bench.BenchConfig\n")
    subprocess.run([sys.executable, "-c", code], check=True)
