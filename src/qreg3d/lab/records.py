"""Benchmark records on disk: written atomically, validated when a run resumes, Ctrl-C taken at a record boundary.

* :func:`atomic_write`: temp file in the same folder, ``fsync``, ``os.replace``, ``fsync`` of the folder.  A kill
  or a full disk leaves the old file or none, never a partial one (a full disk used to leave a 0-byte record that
  broke every resume).
* :func:`check_record`: a record read back must be a JSON object of this pair and method with a finite 4x4 pose;
  anything else is named and re-run, the other records are kept.  ``success`` and the protocol's errors are
  recomputed from the pose by :func:`rescore` (an edited ``success`` is not trusted).
* :class:`StopAtBoundary`: SIGINT sets a flag that the run checks between pairs; a second Ctrl-C interrupts at
  once.  No KeyboardInterrupt is raised inside numpy / scipy / worker threads or while tables and plots are
  being written (where the segfaults were seen).

docs/bench.md has the reasons and the tests.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
from pathlib import Path

__all__ = ["atomic_write", "check_record", "rescore", "StopAtBoundary", "REQUIRED_KEYS"]

REQUIRED_KEYS = ("pair", "method", "transformation", "error", "time")


def atomic_write(path, text) -> None:
    """Write ``text`` (str, or bytes) to ``path`` so that readers see the old content or the whole new one.

    OSError (a full disk, a read-only folder) names the file; the temporary file is removed.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with open(tmp, "wb") as f:
            f.write(text.encode("utf-8") if isinstance(text, str) else text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(e.errno, f"cannot write {path} ({e.strerror or e})") from None


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some file systems do not open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_record(path, pair_name: str, label: str):
    """``(record, None)`` for a well-formed record of ``pair_name`` / ``label`` at ``path``, else ``(None, why)``."""
    try:
        rec = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return None, f"unreadable ({type(e).__name__}: {' '.join(str(e).split())[:80]})"
    if not isinstance(rec, dict):
        return None, f"holds a JSON {type(rec).__name__}, not a record"
    missing = [k for k in REQUIRED_KEYS if k not in rec]
    if missing:
        return None, f"lacks {', '.join(missing)}"
    if rec["pair"] != pair_name or rec["method"] != label:
        return None, f"is the record of {rec['pair']!r} / {rec['method']!r}, not {pair_name!r} / {label!r}"
    T = rec["transformation"]
    if not (isinstance(T, list) and len(T) == 4 and all(isinstance(r, list) and len(r) == 4 for r in T)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for r in T for v in r)):
        return None, "has no finite 4x4 transformation"
    if not isinstance(rec["error"], str) or not isinstance(rec["time"], (int, float)):
        return None, "has a malformed error or time field"
    return rec, None


def rescore(rec: dict, protocol_fn, pair) -> dict:
    """``rec`` with the protocol's fields (``success``, errors) recomputed from its pose: never trusted from disk."""
    import numpy as np

    fresh = protocol_fn(np.asarray(rec["transformation"], dtype=np.float64), pair)
    rec.update({k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in fresh.items()})
    return rec


class StopAtBoundary:
    """``with StopAtBoundary() as stop:`` ... ``if stop.requested: break`` between records.

    The first SIGINT only sets ``requested`` (and says so on stderr); a second one raises KeyboardInterrupt as
    usual.  Outside the main thread (where signals cannot be handled) it does nothing.
    """

    def __init__(self):
        self.requested, self._old = False, None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        sys.stderr.write("\ninterrupt: stopping after the pair in progress (Ctrl-C again to stop at once)\n")
        sys.stderr.flush()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False
