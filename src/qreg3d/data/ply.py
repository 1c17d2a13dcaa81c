"""PLY reader: every element of the body (vertices, faces, lists, anything else) is walked by its declared
layout, and the body must end exactly where the last element ends.

A header whose counts are off by one is therefore refused instead of reading face bytes as vertices (or a face
line ``3 0 1 2`` as the point [3, 0, 1]).  The header may use ``\\n``, ``\\r\\n`` or ``\\r`` line endings, and
``end_header`` counts only as a line of its own (not inside a comment).
"""
from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from .budget import check_points
from .errors import PointCloudIOError
from .text import number_rows, split_lines

__all__ = ["read_ply", "PLY_TYPES"]

# PLY scalar type names -> numpy type codes (byte order added later)
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_ORDERS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_MAX_HEADER = 1 << 20  # bytes; a real header is well under 1 KB
_COUNT = re.compile(r"\d+")


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


def _type(path, name: str) -> str:
    if name not in PLY_TYPES:
        _fail(path, f"unknown PLY property type '{name}'")
    return PLY_TYPES[name]


def _header(path, data: bytes):
    """(format, elements, body offset, header line count); elements: [name, count, [(prop, type)]] where a list
    property's type is a (count type, item type) tuple."""
    eol = re.match(rb"ply(\r\n|\r|\n)", data)
    if eol is None:
        _fail(path, "not a PLY file (missing 'ply' magic line)")
    eol = eol.group(1)
    fmt, elements, pos, nlines = None, [], len(b"ply") + len(eol), 1
    while True:
        nl = data.find(eol, pos, _MAX_HEADER)
        if nl < 0:
            _fail(path, "PLY header has no 'end_header' line")
        line, pos, nlines = data[pos:nl].decode("ascii", "replace"), nl + len(eol), nlines + 1
        tok = line.split()
        if tok == ["end_header"]:
            break
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) == 3 and fmt is None:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and _COUNT.fullmatch(tok[2]):
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property" and elements and len(tok) == 3 and tok[1] != "list":
            elements[-1][2].append((tok[2], _type(path, tok[1])))
        elif tok[0] == "property" and elements and len(tok) == 5 and tok[1] == "list":
            count_type = _type(path, tok[2])
            if count_type[0] == "f":
                _fail(path, f"PLY list count type '{tok[2]}' is not an integer type")
            elements[-1][2].append((tok[4], (count_type, _type(path, tok[3]))))
        else:
            _fail(path, f"bad PLY header line {nlines}: '{line.strip()[:60]}'")
    if fmt not in _ORDERS:
        _fail(path, f"unknown or missing PLY format '{fmt}'")
    for name, count, props in elements:
        if count and not props:
            _fail(path, f"PLY element '{name}' declares {count} entries but no properties")
    return fmt, elements, pos, nlines


def _vertex_columns(path, elements) -> tuple[int, list[int]]:
    names = [e[0] for e in elements]
    if "vertex" not in names:
        _fail(path, "PLY header has no 'vertex' element")
    vi = names.index("vertex")
    props = elements[vi][2]
    pnames = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(pnames):
        _fail(path, f"PLY vertex element has no x/y/z properties (has {pnames})")
    if any(isinstance(t, tuple) for _, t in props):
        _fail(path, "PLY vertex element with list properties is not supported")
    check_points(path, elements[vi][1], "PLY vertices")
    return vi, [pnames.index(c) for c in "xyz"]


# ---------------------------------------------------------------- ascii
def _ascii_entry_width(row: list, props) -> int | None:
    """The token count an ascii entry of ``props`` has, walking its list counts (None: a bad list count)."""
    k = 0
    for _, t in props:
        if isinstance(t, tuple):
            if k >= len(row) or not row[k].isdigit():
                return None
            k += 1 + int(row[k])
        else:
            k += 1
    return k


def _read_ascii(path, data: bytes, body: int, nlines: int, elements, vi: int, cols) -> np.ndarray:
    lines = [(k, ln.split()) for k, ln in enumerate(split_lines(data[body:]), nlines + 1) if ln.strip()]
    declared = sum(e[1] for e in elements)
    if len(lines) != declared:
        _fail(path, f"PLY body holds {len(lines)} data lines, the header declares {declared} "
                    f"({', '.join(f'{c} {n}' for n, c, _ in elements)})")
    start, out = 0, None
    for i, (name, count, props) in enumerate(elements):
        block = lines[start:start + count]
        if i == vi:
            out = number_rows(path, [row for _, row in block], len(props), block[0][0] if block else 0,
                              "PLY vertex")[:, cols]
        else:
            for k, row in block:
                if _ascii_entry_width(row, props) != len(row):
                    _fail(path, f"line {k}: a '{name}' entry of {len(row)} values does not match its declared "
                                "properties")
        start += count
    return np.ascontiguousarray(out)


# ---------------------------------------------------------------- binary
def _face_check(path, name: str, least: int) -> None:
    """A face of fewer than 3 vertices is what a shifted body (a vertex count off by one) reads as."""
    if name == "face" and least < 3:
        _fail(path, f"PLY element 'face' holds a face of {least} vertices (is the vertex count right?)")


_INDEX_LISTS = ("vertex_indices", "vertex_index")


def _index_check(path, name: str, prop: str, values: np.ndarray, nvert: int) -> None:
    """Face lists index the vertices: an index outside [0, nvert) is a corrupt face or vertex bytes read as one."""
    if name == "face" and prop in _INDEX_LISTS and values.size:
        lo, hi = int(values.min()), int(values.max())
        if lo < 0 or hi >= nvert:
            _fail(path, f"PLY element 'face' references vertex {lo if lo < 0 else hi}, the header declares {nvert} "
                        "vertices (is the vertex count right?)")


def _list_element(path, data: bytes, offset: int, count: int, props, order: str, name: str, nvert: int) -> int:
    """Walk ``count`` entries of an element with list properties; returns the offset after them."""
    fixed = [(struct.Struct(order + np.dtype(t).char), None, p) if not isinstance(t, tuple) else
             (struct.Struct(order + np.dtype(t[0]).char), np.dtype(order + t[1]), p) for p, t in props]
    least = sum(s.size for s, _, _ in fixed)  # an entry whose lists are all empty
    if count * least > len(data) - offset:
        _fail(path, f"truncated PLY element '{name}': {count} entries need at least {count * least} bytes, "
                    f"have {len(data) - offset}")
    for _ in range(count):
        for s, item, prop in fixed:
            if offset + s.size > len(data):
                _fail(path, f"truncated PLY element '{name}'")
            if item is None:
                offset += s.size
                continue
            n = s.unpack_from(data, offset)[0]
            if n < 0:
                _fail(path, f"PLY element '{name}': negative list length {n}")
            _face_check(path, name, n)
            offset += s.size
            if offset + n * item.itemsize <= len(data):
                _index_check(path, name, prop, np.frombuffer(data, item, n, offset), nvert)
            offset += n * item.itemsize
    if offset > len(data):
        _fail(path, f"truncated PLY element '{name}'")
    return offset


def _uniform_lists(path, data: bytes, offset: int, count: int, props, order: str, name: str, nvert: int):
    """The offset after ``count`` entries when every list holds as many items as the first entry's (the usual
    triangle mesh), else None (then :func:`_list_element` walks the entries one by one)."""
    if not count:
        return offset
    fields, k = [], offset
    for i, (_, t) in enumerate(props):
        if isinstance(t, tuple):
            ct = np.dtype(order + t[0])
            if k + ct.itemsize > len(data):
                return None
            n = int(np.frombuffer(data, ct, 1, k)[0])
            if n < 0:
                return None
            fields += [(f"n{i}", ct), (f"v{i}", order + t[1], (n,))]
            k += ct.itemsize + n * np.dtype(t[1]).itemsize
        else:
            fields.append((f"f{i}", order + t))
            k += np.dtype(t).itemsize
    dt = np.dtype(fields)
    if count * dt.itemsize > len(data) - offset:
        return None
    rec = np.frombuffer(data, dt, count, offset)
    for field in dt.names:
        if field[0] == "n" and not (rec[field] == rec[field][0]).all():
            return None
    for i, (prop, t) in enumerate(props):
        if isinstance(t, tuple):
            _index_check(path, name, prop, rec[f"v{i}"], nvert)
    return offset + count * dt.itemsize


def _first_list_length(data: bytes, offset: int, props, order: str) -> int:
    """The length of the first list of the entry at ``offset`` (its fixed properties skipped)."""
    for _, t in props:
        if isinstance(t, tuple):
            return int(np.frombuffer(data, np.dtype(order + t[0]), 1, offset)[0])
        offset += np.dtype(t).itemsize
    return 3


def _read_binary(path, data: bytes, body: int, elements, vi: int, cols, order: str) -> np.ndarray:
    offset, out = body, None
    for i, (name, count, props) in enumerate(elements):
        if any(isinstance(t, tuple) for _, t in props):
            nvert = elements[vi][1]
            end = _uniform_lists(path, data, offset, count, props, order, name, nvert)
            if end is not None and count:
                _face_check(path, name, _first_list_length(data, offset, props, order))
            offset = end if end is not None else _list_element(path, data, offset, count, props, order, name,
                                                               nvert)
            continue
        dt = np.dtype([(f"p{k}", order + t) for k, (_, t) in enumerate(props)])
        if count * dt.itemsize > len(data) - offset:
            _fail(path, f"truncated PLY data: element '{name}' needs {count * dt.itemsize} bytes at byte "
                        f"{offset}, the file holds {max(len(data) - offset, 0)} more")
        if i == vi:
            rec = np.frombuffer(data, dt, count, offset)
            out = np.stack([rec[f"p{c}"].astype(np.float64) for c in cols], axis=1)
        offset += count * dt.itemsize
    extra = data[offset:]
    if extra and (len(extra) > 2 or extra.strip()):  # a stray final newline is tolerated
        _fail(path, f"{len(extra)} bytes after the end of the PLY elements the header declares "
                    "(does the header count too few entries?)")
    return out


def read_ply(path: Path) -> np.ndarray:
    """Vertices of a PLY file (ascii, binary little / big endian) -> (N, 3) float64."""
    data = path.read_bytes()
    fmt, elements, body, nlines = _header(path, data)
    vi, cols = _vertex_columns(path, elements)
    if fmt == "ascii":
        return _read_ascii(path, data, body, nlines, elements, vi, cols)
    return _read_binary(path, data, body, elements, vi, cols, _ORDERS[fmt])
