"""The ``qreg3d`` command's start and end (used by ``qreg3d/__main__.py``: the console script and ``python -m qreg3d``): Ctrl-C while it starts (imports, loading) or while the interpreter shuts
down exits at once with status 130 and one line, never a traceback.

Between the two, :func:`qreg3d.cli.main` puts Python's usual handler back, so each command sees KeyboardInterrupt
(``bench`` turns its first Ctrl-C into a stop at a record boundary).  Nothing here imports numpy: the handler must
be in place before the seconds of imports that ``qreg3d.cli`` needs.  The interpreter's own start-up (``site``,
``runpy``: the first ~50 ms) is before any code of ours and keeps Python's behaviour (docs/bench.md).
"""
from __future__ import annotations

import _signal  # the C module: ``signal`` imports enum, 20 ms more before the handler is in place
import os
import sys

__all__ = ["is_installed", "quit_on_interrupt", "run", "STATUS"]

STATUS = 130  # 128 + SIGINT, what a shell reports for a command stopped by Ctrl-C


def _quit(signum, frame):
    for stream in (sys.stdout, sys.stderr):  # what a finished command printed must not be lost
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed or half-written stream: exit regardless
            pass
    os.write(2, b"\nqreg3d: interrupted\n")
    os._exit(STATUS)


def quit_on_interrupt() -> None:
    """From now on SIGINT exits the process with status 130 and one line (main thread only)."""
    _signal.signal(_signal.SIGINT, _quit)


def is_installed() -> bool:
    """Whether :func:`quit_on_interrupt`'s handler is the one in force (the CLI then restores Python's own)."""
    return _signal.getsignal(_signal.SIGINT) is _quit


def _ignore_interrupt() -> None:
    # the last part of shut-down: Python's finalization resets its handlers to SIG_DFL, where a Ctrl-C would kill
    # the process by the signal (status -2 to the parent) although everything is written; the exit completes instead
    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)


def run(cli_main) -> int:
    """``cli_main()``'s status, with the quick exit in force again once it returns (threads joined at shut-down),
    then Ctrl-C ignored from the atexit stage on (the rest of the interpreter's finalization)."""
    import atexit

    atexit.register(_ignore_interrupt)  # last in, first out: it runs after those the command registers
    try:
        return cli_main()
    finally:
        quit_on_interrupt()
