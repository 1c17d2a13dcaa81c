"""Command line: ``qreg3d demo``, ``register``, ``bench``, ``train``, ``methods`` and ``qreg3d --version``.

Every numeric option is checked as it is parsed (:class:`qreg3d.checks.Bounds`) and output locations before
any work: an impossible setting exits with status 2 and one line naming the option and what it allows.
``qreg3d register --require-reliable`` exits with status ``NOT_RELIABLE_STATUS`` (3) when the pose is not reliable
(the pose is still written), with one line saying why.
"""
from __future__ import annotations

import signal
import sys

from .. import _start
from .commands import NOT_RELIABLE_STATUS, add_config_options, version
from .parser import EXAMPLES, build_parser

__all__ = ["EXAMPLES", "NOT_RELIABLE_STATUS", "add_config_options", "build_parser", "main", "version"]


_CLI_WORDS = (("voxel_size=", "--voxel-size "), ("max_keypoints", "--max-keypoints"), (" or mutual=False", ""),
              ("inlier_threshold", "--threshold"))


def _cli_words(message: str) -> str:
    for python, option in _CLI_WORDS:
        message = message.replace(python, option)
    return message


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as e:  # --help, --version, or a usage error (already printed in one line)
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    if _start.is_installed():  # run as the qreg3d command: the command sees Ctrl-C as KeyboardInterrupt again
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.run(args)
    except (ValueError, TypeError, OSError, ImportError) as e:  # bad input, files, a missing extra: one line
        print(f"qreg3d {args.command}: error: {_cli_words(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C at any moment of a command: status 130 and one line
        print(f"qreg3d {args.command}: {e.args[0] if e.args else 'interrupted'}", file=sys.stderr)
        return _start.STATUS


