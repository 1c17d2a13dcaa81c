"""PCD reader (ascii, binary, binary_compressed): the body must hold exactly the declared points, ascii rows
exactly the declared number of values (a ragged row is refused with its line number)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .budget import check_bytes, check_points
from .errors import PointCloudIOError
from .text import number_rows, split_lines

__all__ = ["read_pcd", "lzf_decompress"]

_LZF_MAX_RATIO = 88  # an LZF back-reference of 3 bytes yields at most 264 bytes
_MAX_HEADER = 1 << 16


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


def _count(tok: str) -> int | None:
    return int(tok) if tok.isascii() and tok.isdigit() else None


def lzf_decompress(src: bytes, out_len: int) -> bytes:
    """Decompress an LZF stream (liblzf format) into exactly out_len bytes."""
    out = bytearray(out_len)
    i = o = 0
    try:
        while i < len(src):
            ctrl = src[i]
            i += 1
            if ctrl < 32:  # literal run of ctrl + 1 bytes
                n = ctrl + 1
                if i + n > len(src) or o + n > out_len:
                    raise IndexError
                out[o:o + n] = src[i:i + n]
                i += n
            else:  # back reference: length (3 bits, maybe extended), offset
                n = ctrl >> 5
                if n == 7:
                    n += src[i]
                    i += 1
                n += 2
                ref = o - ((ctrl & 0x1F) << 8) - src[i] - 1
                i += 1
                if ref < 0 or o + n > out_len:
                    raise IndexError
                dist = o - ref
                chunk = out[ref:o] * (n // dist + 1) if dist < n else out[ref:ref + n]
                out[o:o + n] = chunk[:n]
            o += n
    except IndexError:
        raise ValueError("corrupt LZF data") from None
    if o != out_len:
        raise ValueError(f"LZF data decompressed to {o} bytes, expected {out_len}")
    return bytes(out)


def _header(path, data: bytes):
    """({KEY: tokens}, body offset, header line count)."""
    hdr, pos, nlines = {}, 0, 0
    while "DATA" not in hdr:
        nl = data.find(b"\n", pos, _MAX_HEADER)
        if nl < 0:
            _fail(path, "PCD header has no DATA line")
        tok = data[pos:nl].decode("ascii", "replace").split()
        pos, nlines = nl + 1, nlines + 1
        if tok and not tok[0].startswith("#"):
            if tok[0].upper() in hdr:
                _fail(path, f"PCD header line {nlines}: {tok[0]} given twice")
            hdr[tok[0].upper()] = tok[1:]
    return hdr, pos, nlines


def _layout(path, hdr):
    """(fields, numpy codes, counts, points, mode) from a parsed header, checked."""
    try:
        fields = hdr["FIELDS"]
        sizes = [_count(s) for s in hdr["SIZE"]]
        types = [t.upper() for t in hdr["TYPE"]]
        counts = [_count(c) for c in hdr.get("COUNT", ["1"] * len(fields))]
        width, height = _count(hdr.get("WIDTH", ["x"])[0]), _count(hdr.get("HEIGHT", ["1"])[0])
        npts = _count(hdr["POINTS"][0]) if "POINTS" in hdr else (
            None if None in (width, height) else width * height)
        mode = hdr["DATA"][0].lower()
    except (KeyError, IndexError) as e:
        _fail(path, f"bad or incomplete PCD header ({type(e).__name__}: {e})")
    if npts is None or None in sizes or None in counts:
        _fail(path, "bad PCD header: POINTS/WIDTH/HEIGHT/SIZE/COUNT must be non-negative integers")
    if "WIDTH" in hdr and None not in (width, height) and width * height != npts:
        _fail(path, f"PCD header: WIDTH x HEIGHT = {width} x {height} differs from POINTS {npts}")
    if not len(fields) == len(sizes) == len(types) == len(counts):
        _fail(path, "PCD FIELDS/SIZE/TYPE/COUNT lengths differ")
    if not {"x", "y", "z"} <= set(fields) or len(set(fields)) != len(fields):
        _fail(path, f"PCD needs distinct x/y/z fields (has {fields})")
    if any(k < 1 for k in counts) or not all(
            (t in ("I", "U") and s in (1, 2, 4, 8)) or (t == "F" and s in (4, 8)) for t, s in zip(types, sizes)):
        _fail(path, f"unsupported PCD TYPE/SIZE/COUNT {types}/{sizes}/{counts}")
    check_points(path, npts, "PCD points")
    return fields, [np.dtype(f"<{t.lower()}{s}") for t, s in zip(types, sizes)], counts, npts, mode


def _compressed(path, data: bytes, pos: int, codes, counts, npts: int, cols) -> np.ndarray:
    record = sum(c.itemsize * k for c, k in zip(codes, counts))
    if len(data) - pos < 8:
        _fail(path, "truncated PCD: missing compressed size words")
    csize, usize = (int(v) for v in np.frombuffer(data, "<u4", count=2, offset=pos))
    if npts * record != usize:
        _fail(path, f"PCD uncompressed size {usize} does not match header ({npts * record})")
    comp = data[pos + 8:pos + 8 + csize]
    if len(comp) < csize:
        _fail(path, f"truncated PCD: {csize} compressed bytes declared, have {len(comp)}")
    if len(data) - pos - 8 - csize > 2 or data[pos + 8 + csize:].strip():
        _fail(path, f"{len(data) - pos - 8 - csize} bytes after the compressed PCD data")
    if usize > _LZF_MAX_RATIO * csize:  # checked before allocating the output
        _fail(path, f"PCD declares {usize} uncompressed bytes, more than {csize} LZF bytes can hold")
    check_bytes(path, usize, "compressed PCD data")
    try:
        raw = lzf_decompress(comp, usize)
    except ValueError as e:
        _fail(path, str(e))
    widths = [c.itemsize * k * npts for c, k in zip(codes, counts)]
    starts = np.cumsum([0] + widths)  # fields are stored column by column
    out = [np.frombuffer(raw, codes[c], count=npts * counts[c], offset=int(starts[c]))
           .reshape(npts, counts[c])[:, 0] for c in cols]
    return np.stack(out, axis=1).astype(np.float64)


def read_pcd(path: Path) -> np.ndarray:
    """Points of a PCD file -> (N, 3) float64 (the x, y, z fields)."""
    data = path.read_bytes()
    hdr, pos, nlines = _header(path, data)
    fields, codes, counts, npts, mode = _layout(path, hdr)
    cols = [fields.index(c) for c in "xyz"]
    if mode == "ascii":
        starts = np.cumsum([0] + counts)  # token column of each field
        lines = [(k, ln.split()) for k, ln in enumerate(split_lines(data[pos:]), nlines + 1) if ln.strip()]
        if len(lines) != npts:
            _fail(path, f"PCD ascii data holds {len(lines)} data lines, the header declares {npts} points")
        vals = number_rows(path, [row for _, row in lines], int(starts[-1]), lines[0][0] if lines else 0,
                           "PCD ascii")
        return np.ascontiguousarray(vals[:, starts[cols]])
    if mode == "binary":
        dtype = np.dtype([(f"f{i}", c, (k,)) for i, (c, k) in enumerate(zip(codes, counts))])
        if len(data) - pos < npts * dtype.itemsize:
            _fail(path, f"truncated PCD binary data: need {npts * dtype.itemsize} data bytes, "
                        f"have {max(len(data) - pos, 0)}")
        extra = data[pos + npts * dtype.itemsize:]
        if extra and (len(extra) > 2 or extra.strip()):
            _fail(path, f"{len(extra)} bytes after the end of the PCD binary data the header declares "
                        "(does the header count too few points?)")
        rec = np.frombuffer(data, dtype=dtype, count=npts, offset=pos)
        return np.stack([rec[f"f{c}"][:, 0].astype(np.float64) for c in cols], axis=1)
    if mode == "binary_compressed":
        return _compressed(path, data, pos, codes, counts, npts, cols)
    _fail(path, f"unknown PCD DATA mode '{mode}'")
