"""``qreg3d`` (the console script) and ``python -m qreg3d``: the command line of :mod:`qreg3d.cli`, with Ctrl-C
taken cleanly from the first moment (the handler of :mod:`qreg3d._start` is in place before the imports)."""
from __future__ import annotations

import sys

__all__ = ["main"]


def main() -> int:
    """Run the command line on ``sys.argv``; returns its exit status."""
    from ._start import quit_on_interrupt, run

    quit_on_interrupt()
    from .cli import main as cli_main

    return run(cli_main)


if __name__ == "__main__":
    sys.exit(main())
