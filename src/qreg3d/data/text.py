"""Text data: numbers in rows (``.xyz`` / ``.txt`` / ``.csv`` / ``.pts`` tables, ASCII PLY and PCD bodies).

Every row must have the width its format says; a row of another width is refused with its line number instead of
being re-flowed into the next point.  Numbers are decimal literals (``1``, ``-2.5e3``, ``nan``, ``inf``); Python
syntax that ``float()`` also takes (``1_0`` for 10) is refused.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .budget import check_points
from .errors import PointCloudIOError

__all__ = ["read_text", "split_lines", "number_rows", "read_table", "is_number"]

_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)", re.IGNORECASE)
_NUMERIC_CHARS = re.compile(r"[0-9_.+\-eE]+")
_LINE_BREAK = re.compile(rb"\r\n|\r|\n")


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


def read_text(path) -> str:
    """A text file's content; undecodable bytes are replaced (and then fail as malformed values)."""
    try:
        return Path(path).read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise PointCloudIOError(f"{path}: cannot read ({e.strerror or e})") from None


def is_number(tok) -> bool:
    """A decimal number token (str or bytes); no underscores, hex or other Python-only syntax."""
    if isinstance(tok, bytes):
        tok = tok.decode("ascii", "replace")
    return _NUMBER.fullmatch(tok) is not None


def split_lines(body: bytes) -> list[bytes]:
    """Lines of ``body`` split at ``\\n``, ``\\r\\n`` or a lone ``\\r`` (CR-only files)."""
    lines = _LINE_BREAK.split(body)
    if lines and not lines[-1]:
        lines.pop()
    return lines


def _bad_token(path, rows, first_line: int, what: str):
    for k, row in enumerate(rows):
        for tok in row:
            if not is_number(tok):
                shown = tok.decode("ascii", "replace") if isinstance(tok, bytes) else tok
                _fail(path, f"line {first_line + k}: non-numeric value {shown[:40]!r} in {what} data")
    _fail(path, f"non-numeric value in {what} data")


def number_rows(path, rows: list, width: int, first_line: int, what: str) -> np.ndarray:
    """Token rows (lists of str / bytes), each of exactly ``width`` numbers -> (len(rows), width) float64.

    ``first_line``: the file line number of ``rows[0]`` (for the error).  A row of another width or a token
    that is not a decimal number is refused, naming the line.
    """
    for k, row in enumerate(rows):
        if len(row) != width:
            _fail(path, f"line {first_line + k} has {len(row)} values, expected {width} ({what} rows)")
    if not rows:
        return np.empty((0, width))
    flat = [t for row in rows for t in row]
    sep = b" " if isinstance(flat[0], bytes) else " "
    joined = sep.join(flat)
    if (b"_" if isinstance(joined, bytes) else "_") in joined:  # float() reads '1_0' as 10
        _bad_token(path, rows, first_line, what)
    try:
        vals = np.array(flat, dtype=np.float64)
    except ValueError:
        _bad_token(path, rows, first_line, what)
    return vals.reshape(len(rows), width)


def read_table(path, allow_count_line: bool = False) -> np.ndarray:
    """Whitespace/comma separated numbers -> (rows, cols) float64.

    Skips blank lines and lines starting with '#'; a non-numeric first row is taken as a column header; a lone
    integer first row (.pts point count) is skipped when allow_count_line.  Rows of different widths are refused.
    """
    text = read_text(path)
    numbered = [(k, ln.replace(",", " ").split()) for k, ln in enumerate(text.splitlines(), 1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if numbered and allow_count_line and len(numbered[0][1]) == 1 and numbered[0][1][0].isdigit() \
            and numbered[0][1][0].isascii():
        numbered = numbered[1:]  # .pts point count
    if numbered and not any(_NUMERIC_CHARS.fullmatch(v) for v in numbered[0][1]):
        numbered = numbered[1:]  # header row such as 'x,y,z' (not a row holding '1_0')
    if not numbered:
        return np.empty((0, 0))
    check_points(path, len(numbered), "rows")
    first, ncols = numbered[0][0], len(numbered[0][1])
    for k, row in numbered:
        if len(row) != ncols:
            _fail(path, f"line {k} has {len(row)} values, line {first} has {ncols} "
                        "(rows have different numbers of columns)")
    for k, row in numbered:  # line numbers can skip (comments): check one row at a time only on failure
        if any("_" in v for v in row):
            _bad_token(path, [row], k, "text")
    try:
        return np.array([row for _, row in numbered], dtype=np.float64)
    except ValueError:
        for k, row in numbered:
            if not all(is_number(v) for v in row):
                _bad_token(path, [row], k, "text")
        _fail(path, "non-numeric value in text data")
