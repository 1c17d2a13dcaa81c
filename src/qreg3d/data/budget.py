"""One resource budget for every untrusted file qreg3d reads, checked before anything is allocated.

A reader asks :func:`limits` for the current :class:`Budget` and checks what a file *declares* (a point count, the
bytes a zip member or an LZF block expands to, the opcodes of a pickle) against it before it allocates.  Zip
members are sized from their local headers and from the bytes actually present, never from the central directory
alone (a 446-byte npz can claim a 3.7 GiB member there).  docs/file-safety.md has the numbers and why.

Example:
    >>> from qreg3d.data.budget import limits, overrides
    >>> limits().max_points >= 10**6
    True
    >>> with overrides(max_points=10):
    ...     limits().max_points
    10
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import pickletools
import struct
import zipfile

from .errors import PointCloudIOError, one_line

__all__ = ["Budget", "limits", "overrides", "check_points", "check_bytes", "zip_member", "read_member",
           "check_pickle_ops", "check_torch_file", "read_json"]

_DEFLATE_MAX_RATIO = 1100  # deflate expands at most ~1032 x
_LOCAL = struct.Struct("<4s5H3I2H")  # zip local file header (signature ... name length, extra length)


@dataclasses.dataclass(frozen=True)
class Budget:
    """What one untrusted file may make a reader allocate or do.

    max_points: points (rows) one file may hold (the (N, 3) float64 result is 24 bytes a point).
    max_bytes: bytes of array data after decompression (npz / zip members, LZF PCD, pickled arrays).
    max_pickle_opcodes: opcodes one pickle may execute; max_pickle_marks: its MARK nesting depth.
    The defaults come from the environment (``QREG3D_MAX_POINTS``, ``QREG3D_MAX_BYTES``) when set.
    """

    max_points: int = 50_000_000
    max_bytes: int = 1 << 30
    max_pickle_opcodes: int = 1_000_000  # the largest shared metadata pickle: 130 k; decoding 1 M: ~1.5 s
    max_pickle_marks: int = 10_000
    max_json_bytes: int = 1 << 20


def _from_env() -> Budget:
    vals = {}
    for key, name in (("max_points", "QREG3D_MAX_POINTS"), ("max_bytes", "QREG3D_MAX_BYTES")):
        if os.environ.get(name):
            try:
                vals[key] = int(float(os.environ[name]))
            except ValueError:
                raise ValueError(f"{name}={os.environ[name]!r}: expected a number") from None
    return Budget(**vals)


_CURRENT = [None]


def limits() -> Budget:
    """The budget in force (the defaults, the environment, or an :func:`overrides` block)."""
    if _CURRENT[0] is None:
        _CURRENT[0] = _from_env()
    return _CURRENT[0]


@contextlib.contextmanager
def overrides(**changes):
    """``with overrides(max_points=...):`` a different budget inside the block (tests, big trusted maps)."""
    old = limits()
    _CURRENT[0] = dataclasses.replace(old, **changes)
    try:
        yield _CURRENT[0]
    finally:
        _CURRENT[0] = old


def check_points(path, n: int, what: str = "points") -> None:
    """PointCloudIOError when a file declares more than ``max_points`` rows."""
    if n > limits().max_points:
        raise PointCloudIOError(f"{path}: declares {n} {what}, more than the {limits().max_points} one file may "
                                "hold (QREG3D_MAX_POINTS raises the limit)")


def check_bytes(path, n: int, what: str = "data") -> None:
    """PointCloudIOError when a file's data would expand to more than ``max_bytes``."""
    if n > limits().max_bytes:
        raise PointCloudIOError(f"{path}: {what} would take {n} bytes, more than the {limits().max_bytes} one "
                                "file may expand to (QREG3D_MAX_BYTES raises the limit)")


def zip_member(path, z: zipfile.ZipFile, name: str, file_size: int) -> zipfile.ZipInfo:
    """The ZipInfo of member ``name`` after checking it against its local header and the bytes present.

    ``file_size``: the zip file's size on disk.  The member's compressed bytes must lie inside the file, the
    local header must agree with the directory (name, method, sizes unless a data descriptor follows), and the
    uncompressed size must be one deflate can produce from those bytes and fit the budget.
    """
    info = z.getinfo(name)
    z.fp.seek(info.header_offset)
    head = z.fp.read(_LOCAL.size)
    if len(head) < _LOCAL.size or head[:4] != b"PK\x03\x04":
        raise PointCloudIOError(f"{path}: zip member {name}: no local header where the directory points")
    _, _, flags, method, _, _, _, csize, usize, nlen, elen = _LOCAL.unpack(head)
    lname = z.fp.read(nlen)
    start = info.header_offset + _LOCAL.size + nlen + elen
    if lname.decode("utf-8" if flags & 0x800 else "cp437", "replace") != name or method != info.compress_type:
        raise PointCloudIOError(f"{path}: zip member {name}: local header disagrees with the directory")
    if not flags & 0x8 and 0xFFFFFFFF not in (csize, usize) and (csize, usize) != (info.compress_size,
                                                                                   info.file_size):
        raise PointCloudIOError(f"{path}: zip member {name}: local header sizes ({csize}, {usize}) differ from "
                                f"the directory's ({info.compress_size}, {info.file_size})")
    if start + info.compress_size > file_size:
        raise PointCloudIOError(f"{path}: zip member {name} declares {info.compress_size} compressed bytes, "
                                f"the file holds {max(file_size - start, 0)} after its header")
    stored = info.compress_type == zipfile.ZIP_STORED
    if info.file_size > (info.compress_size if stored else _DEFLATE_MAX_RATIO * info.compress_size + 64):
        raise PointCloudIOError(f"{path}: zip member {name} declares {info.file_size} bytes from "
                                f"{info.compress_size} compressed bytes")
    check_bytes(path, info.file_size, f"zip member {name}")
    return info


def read_member(path, z: zipfile.ZipFile, info: zipfile.ZipInfo) -> bytes:
    """The bytes of a checked member, exactly ``info.file_size`` of them (else PointCloudIOError)."""
    with z.open(info) as f:
        data = f.read(info.file_size + 1)
    if len(data) != info.file_size:
        raise PointCloudIOError(f"{path}: zip member {info.filename} holds {len(data)} bytes, its header says "
                                f"{info.file_size}")
    return data


# +1 for MARK, -1 for the opcodes that pop the stack down to a mark (TUPLE, LIST, DICT, APPENDS, ...)
_MARK_DEPTH = {op.name: 1 if op.name == "MARK" else -1 for op in pickletools.opcodes
               if op.name == "MARK" or pickletools.markobject in op.stack_before}


def check_pickle_ops(path, data: bytes, count: int = 1, what: str = "pickle") -> None:
    """Count the opcodes and MARK depth of the first ``count`` pickles in ``data`` without running any
    (``pickletools.genops`` only decodes them); PointCloudIOError over the budget or for a malformed stream."""
    budget, f, ops = limits(), io.BytesIO(data), 0
    try:
        for _ in range(count):
            depth = 0
            for op, _, _ in pickletools.genops(f):
                ops += 1
                depth += _MARK_DEPTH.get(op.name, 0)
                if ops > budget.max_pickle_opcodes or depth > budget.max_pickle_marks:
                    raise PointCloudIOError(f"{path}: {what} is over the budget for one file (more than "
                                            f"{budget.max_pickle_opcodes} opcodes or {budget.max_pickle_marks} "
                                            "nested MARKs)")
    except PointCloudIOError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever a malformed stream raises
        raise PointCloudIOError(f"{path}: not a {what} (malformed pickle: {one_line(e, 120)})") from None


def check_torch_file(path, what: str = "torch file") -> None:
    """What ``torch.load`` would read of ``path``, checked before it does: every member of a zip torch file against
    its local header and the budget, and the pickle's opcodes (zip ``data.pkl``; the first 4 pickles of a legacy
    file: magic number, protocol, sys info, the object)."""
    size = os.path.getsize(path)
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            infos = [zip_member(path, z, name, size) for name in z.namelist()]
            pkls = [i for i in infos if i.filename == "data.pkl" or i.filename.endswith("/data.pkl")]
            if len(pkls) != 1:
                raise PointCloudIOError(f"{path}: not a {what} (a zip file with {len(pkls)} data.pkl members)")
            check_pickle_ops(path, read_member(path, z, pkls[0]), 1, what)
        return
    check_bytes(path, size, "torch file")
    with open(path, "rb") as f:
        check_pickle_ops(path, f.read(), 4, what)


def read_json(path, what: str = "JSON file"):
    """The JSON value of a small untrusted file: at most ``max_json_bytes``, UTF-8, no NaN / Infinity, nesting
    Python can parse; PointCloudIOError (one line naming the file) otherwise."""
    size = os.path.getsize(path)
    if size > limits().max_json_bytes:
        raise PointCloudIOError(f"{path}: {what} of {size} bytes, more than the {limits().max_json_bytes} allowed")

    def constant(name):
        raise ValueError(f"{name} is not a number a {what} may hold")

    try:
        with open(path, encoding="utf-8") as f:
            return json.loads(f.read(), parse_constant=constant)
    except RecursionError:
        raise PointCloudIOError(f"{path}: {what} nested too deeply") from None
    except (UnicodeDecodeError, ValueError) as e:  # JSONDecodeError is a ValueError
        raise PointCloudIOError(f"{path}: not a valid {what} ({' '.join(str(e).split())[:160]})") from None
