"""``python -m qreg3d.cli``: the same as the ``qreg3d`` command (:mod:`qreg3d.__main__`)."""
import sys

from .. import _start
from . import main

__all__ = []  # nothing to export: it runs the command

if __name__ == "__main__":
    sys.exit(_start.run(main))
