"""``python -m qreg3d.cli``: the same as the ``qreg3d`` command."""
import sys

from . import main

__all__ = []  # nothing to export: it runs the command

if __name__ == "__main__":
    sys.exit(main())
