"""Point cloud, correspondence and transform file I/O (numpy + stdlib only).

Every reader returns plain numpy arrays; every malformed file raises
:class:`PointCloudIOError` with one line naming the file and the problem.
Values (NaN/inf, rigidity of a rotation) are not checked here.  Sizes a header
declares are checked against the file size before anything is allocated, and
no reader runs code from a file: pickles (.pth) go through the restricted
unpickler of :mod:`qreg3d.data.safe_pickle` (docs/file-safety.md).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from .errors import ENTRY_ERRORS, PointCloudIOError, one_line  # noqa: F401 (re-exported)

__all__ = ["PointCloudIOError", "read_points", "write_points",
           "read_correspondences", "read_transform", "write_transform"]

TEXT_EXTS = (".xyz", ".txt", ".csv", ".pts")
POINT_EXTS = (".ply", ".pcd", ".npy", ".npz", ".bin", ".pth") + TEXT_EXTS

# headers written by write_points (float32 x y z, binary little endian)
_PLY_HEAD = ("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
             "property float x\nproperty float y\nproperty float z\nend_header\n")
_PCD_HEAD = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
             "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
             "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n")

# PLY scalar type names -> numpy type codes (byte order added later)
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


# legacy torch.save files start with this pickled number (then the protocol, a sys-info dict, the object)
_TORCH_MAGIC = 0x1950A86A20F9469CFC6C
_LZF_MAX_RATIO = 88  # an LZF back-reference of 3 bytes yields at most 264 bytes
_DEFLATE_MAX_RATIO = 1100  # deflate expands at most ~1032 x


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


def small_array(value, shape: tuple) -> np.ndarray:
    """``value`` (an array, or nested lists / tuples of numbers from safely loaded data) as a float64 array of
    ``shape``. Nested lists are counted before numpy expands them: lists that share references can stand for
    2**30 numbers in 30 objects. ValueError / TypeError otherwise."""
    size = math.prod(shape)
    if not isinstance(value, np.ndarray):
        stack, seen = [value], 0
        while stack:
            v = stack.pop()
            seen += 1
            if seen > 2 * size + 8:
                raise ValueError(f"expected {size} numbers, got a larger nested structure")
            if isinstance(v, (list, tuple)):
                stack.extend(v)
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != size:
        raise ValueError(f"expected {size} numbers, got shape {arr.shape}")
    return arr.reshape(shape)


def read_text(path) -> str:
    """A text file's content; undecodable bytes are replaced (and then fail as malformed values)."""
    try:
        return Path(path).read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise PointCloudIOError(f"{path}: cannot read ({e.strerror or e})") from None


def _check_file(path, exts=None, what="") -> Path:
    """An existing, non-empty regular file with one of ``exts`` (None: any extension)."""
    path = Path(path)
    if not path.exists():
        _fail(path, "file not found")
    if not path.is_file():
        _fail(path, "not a regular file")
    if exts is not None and path.suffix.lower() not in exts:
        _fail(path, f"unknown {what} extension '{path.suffix.lower()}'")
    if path.stat().st_size == 0:
        _fail(path, "empty file")
    return path


def _count(tok: str) -> int | None:
    """A non-negative decimal count from a header token, else None."""
    return int(tok) if tok.isascii() and tok.isdigit() else None


def _as_points(arr, path) -> np.ndarray:
    """Any (N, >=3) array -> contiguous (N, 3) float64 (first 3 columns)."""
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        _fail(path, f"expected an (N, 3) point array, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.number) and not np.iscomplexobj(arr)):
        _fail(path, f"expected a real numeric array, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr[:, :3], dtype=np.float64)


def _data_lines(path, body: bytes, declared: int, what: str) -> list:
    """Non-blank lines of an ascii body; more lines than the header declares is an error."""
    lines = [ln for ln in body.splitlines() if ln.strip()]
    if len(lines) > declared:
        _fail(path, f"{what} holds {len(lines)} data lines, more than the {declared} the header declares")
    return lines


def _check_trailing(path, data: bytes, end: int, record: int, what: str) -> None:
    """Binary data must end where the header says (a stray final newline is tolerated)."""
    extra = len(data) - end
    if extra > 0 and (extra >= max(record, 1) or data[end:].strip()):
        _fail(path, f"{extra} bytes after the end of the {what} the header declares "
                    "(does the header count too few points?)")


def _ascii_rows(path, lines, n: int, ncols: int, what: str) -> np.ndarray:
    """First n non-blank byte lines of ncols numbers -> (n, ncols) float64."""
    lines = [ln for ln in lines if ln.strip()][:n]
    try:
        vals = np.array(b" ".join(lines).split(), dtype=np.float64)
    except ValueError:
        _fail(path, f"non-numeric value in {what} data")
    if len(lines) < n or vals.size != n * ncols:
        _fail(path, f"truncated or malformed {what} data: expected {n} rows of {ncols} values")
    return vals.reshape(n, ncols)


def _records(path, data: bytes, dtype: np.dtype, n: int, offset: int, what: str):
    """n structured records of dtype at offset, or a 'truncated' error."""
    if len(data) - offset < n * dtype.itemsize:
        _fail(path, f"truncated {what}: need {n * dtype.itemsize} data bytes, "
                    f"have {max(len(data) - offset, 0)}")
    return np.frombuffer(data, dtype=dtype, count=n, offset=offset)


# ---------------------------------------------------------------- PLY
def _read_ply(path: Path) -> np.ndarray:
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        _fail(path, "not a PLY file (missing 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        _fail(path, "PLY header has no 'end_header'")
    body = data.find(b"\n", end) + 1 or len(data)  # first byte after the header
    fmt, elements = None, []  # elements: [name, count, [(prop, type | None)]]
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and _count(tok[2]) is not None:
            elements.append([tok[1], _count(tok[2]), []])
        elif tok[0] == "property" and elements and len(tok) in (3, 5):
            ptype = None if tok[1] == "list" else _PLY_TYPES.get(tok[1])
            if tok[1] != "list" and ptype is None:
                _fail(path, f"unknown PLY property type '{tok[1]}'")
            elements[-1][2].append((tok[-1], ptype))
        else:
            _fail(path, f"bad PLY header line '{line.strip()}'")
    orders = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
    if fmt not in orders:
        _fail(path, f"unknown or missing PLY format '{fmt}'")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        _fail(path, "PLY header has no 'vertex' element")
    vi = names.index("vertex")
    _, n, props = elements[vi]
    pnames = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(pnames):
        _fail(path, f"PLY vertex element has no x/y/z properties (has {pnames})")
    if any(t is None for _, t in props):
        _fail(path, "PLY vertex element with list properties is not supported")
    cols = [pnames.index(c) for c in "xyz"]

    if fmt == "ascii":  # one line per element entry
        lines = _data_lines(path, data[body:], sum(e[1] for e in elements), "PLY")
        skip = sum(e[1] for e in elements[:vi])
        return _as_points(_ascii_rows(path, lines[skip:skip + n], n, len(props), "PLY vertex")[:, cols], path)

    # bytes per element, None where list properties make the size unknown before parsing
    sizes = [None if any(t is None for _, t in ep) else c * sum(np.dtype(t).itemsize for _, t in ep)
             for _, c, ep in elements]
    if None in sizes[:vi]:
        name = elements[sizes.index(None)][0]
        _fail(path, f"binary PLY element '{name}' with list properties precedes 'vertex'; cannot skip it")
    offset = body + sum(sizes[:vi])
    dtype = np.dtype([(f"p{i}", orders[fmt] + t) for i, (_, t) in enumerate(props)])
    rec = _records(path, data, dtype, n, offset, "PLY vertex data")
    if None not in sizes[vi + 1:]:  # every element has a known size: the file must end with the last one
        end = offset + sum(sizes[vi:])
        if end > len(data):
            _fail(path, f"truncated PLY data: the header declares {end - body} data bytes, "
                        f"have {len(data) - body}")
        _check_trailing(path, data, end, dtype.itemsize, "PLY elements")
    return np.stack([rec[f"p{c}"].astype(np.float64) for c in cols], axis=1)


# ---------------------------------------------------------------- PCD
def _lzf_decompress(src: bytes, out_len: int) -> bytes:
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


def _read_pcd(path: Path) -> np.ndarray:
    data = path.read_bytes()
    hdr, pos = {}, 0
    while "DATA" not in hdr:
        nl = data.find(b"\n", pos)
        if nl < 0:
            _fail(path, "PCD header has no DATA line")
        tok = data[pos:nl].decode("ascii", "replace").split()
        pos = nl + 1
        if tok and not tok[0].startswith("#"):
            hdr[tok[0].upper()] = tok[1:]
    try:
        fields = hdr["FIELDS"]
        sizes = [_count(s) for s in hdr["SIZE"]]
        types = [t.upper() for t in hdr["TYPE"]]
        counts = [_count(c) for c in hdr.get("COUNT", ["1"] * len(fields))]
        npts = _count(hdr["POINTS"][0]) if "POINTS" in hdr else (
            _count(hdr["WIDTH"][0]) * _count(hdr.get("HEIGHT", ["1"])[0]))
        mode = hdr["DATA"][0].lower()
    except (KeyError, IndexError, TypeError) as e:  # TypeError: a count that is not a number
        _fail(path, f"bad or incomplete PCD header ({type(e).__name__}: {e})")
    if npts is None or None in sizes or None in counts:
        _fail(path, "bad PCD header: POINTS/WIDTH/HEIGHT/SIZE/COUNT must be non-negative integers")
    if not len(fields) == len(sizes) == len(types) == len(counts):
        _fail(path, "PCD FIELDS/SIZE/TYPE/COUNT lengths differ")
    if not {"x", "y", "z"} <= set(fields):
        _fail(path, f"PCD has no x/y/z fields (has {fields})")
    if any(k < 1 for k in counts) or not all(
            (t in ("I", "U") and s in (1, 2, 4, 8)) or (t == "F" and s in (4, 8)) for t, s in zip(types, sizes)):
        _fail(path, f"unsupported PCD TYPE/SIZE/COUNT {types}/{sizes}/{counts}")
    codes = [np.dtype(f"<{t.lower()}{s}") for t, s in zip(types, sizes)]
    cols = [fields.index(c) for c in "xyz"]
    record = sum(c.itemsize * k for c, k in zip(codes, counts))

    if mode == "ascii":
        starts = np.cumsum([0] + counts)  # token column of each field
        lines = _data_lines(path, data[pos:], npts, "PCD ascii data")
        vals = _ascii_rows(path, lines, npts, int(starts[-1]), "PCD ascii")
        return _as_points(vals[:, starts[cols]], path)

    if mode == "binary":
        dtype = np.dtype([(f"f{i}", c, (k,)) for i, (c, k) in enumerate(zip(codes, counts))])
        rec = _records(path, data, dtype, npts, pos, "PCD binary data")
        _check_trailing(path, data, pos + npts * dtype.itemsize, dtype.itemsize, "PCD binary data")
        return np.stack([rec[f"f{c}"][:, 0].astype(np.float64) for c in cols], axis=1)

    if mode == "binary_compressed":
        if len(data) - pos < 8:
            _fail(path, "truncated PCD: missing compressed size words")
        csize, usize = (int(v) for v in np.frombuffer(data, "<u4", count=2, offset=pos))
        if npts * record != usize:
            _fail(path, f"PCD uncompressed size {usize} does not match header ({npts * record})")
        comp = data[pos + 8:pos + 8 + csize]
        if len(comp) < csize:
            _fail(path, f"truncated PCD: {csize} compressed bytes declared, have {len(comp)}")
        if usize > _LZF_MAX_RATIO * csize:  # checked before allocating the output
            _fail(path, f"PCD declares {usize} uncompressed bytes, more than {csize} LZF bytes can hold")
        try:
            raw = _lzf_decompress(comp, usize)
        except ValueError as e:
            _fail(path, str(e))
        widths = [c.itemsize * k * npts for c, k in zip(codes, counts)]
        starts = np.cumsum([0] + widths)  # fields are stored column by column
        out = [np.frombuffer(raw, codes[c], count=npts * counts[c], offset=int(starts[c]))
               .reshape(npts, counts[c])[:, 0] for c in cols]
        return np.stack(out, axis=1).astype(np.float64)

    _fail(path, f"unknown PCD DATA mode '{mode}'")


# ---------------------------------------------------------------- others
def _read_table(path: Path, allow_count_line: bool = False) -> np.ndarray:
    """Whitespace/comma separated numbers -> (rows, cols) float64.

    Skips blank lines and lines starting with '#'; a non-numeric first row is
    taken as a column header; a lone integer first row (.pts point count) is
    skipped when allow_count_line.
    """
    text = read_text(path)
    numbered = [(k, ln.replace(",", " ").split()) for k, ln in enumerate(text.splitlines(), 1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if numbered and allow_count_line and len(numbered[0][1]) == 1 and _count(numbered[0][1][0]) is not None:
        numbered = numbered[1:]  # .pts point count
    if numbered and not all(_is_number(v) for v in numbered[0][1]):
        numbered = numbered[1:]  # header row such as 'x,y,z'
    if not numbered:
        return np.empty((0, 0))
    first, ncols = numbered[0][0], len(numbered[0][1])
    for k, row in numbered:
        if len(row) != ncols:
            _fail(path, f"line {k} has {len(row)} values, line {first} has {ncols} "
                        "(rows have different numbers of columns)")
    try:
        return np.array([row for _, row in numbered], dtype=np.float64)
    except ValueError:  # name the first bad value (numpy may also refuse what float() reads, e.g. '1_0')
        k, bad = next(((k, v) for k, row in numbered for v in row if not _is_number(v)), (None, None))
        _fail(path, f"line {k}: non-numeric value {bad[:40]!r} in text data" if bad is not None
              else "non-numeric value in text data")


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _npy_array(path, open_member, size: int) -> np.ndarray:
    """Read one .npy stream (``open_member()`` opens it, ``size`` bytes long) after checking that its
    header's shape fits in those bytes: numpy allocates the whole array before reading."""
    fmt = np.lib.format
    with open_member() as f:
        version = fmt.read_magic(f)
        if version not in ((1, 0), (2, 0)):
            _fail(path, f"unsupported .npy format version {version}")
        read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _, dtype = read_header(f)
        need = math.prod(shape) * dtype.itemsize
        if any(s < 0 for s in shape):
            _fail(path, f"bad .npy shape {shape}")
        if dtype.hasobject:
            _fail(path, "the .npy data holds Python objects (pickled data is refused)")
        if need > size - f.tell():
            _fail(path, f"truncated .npy data: shape {shape} of {dtype} needs {need} bytes, "
                        f"the file holds {max(size - f.tell(), 0)}")
    with open_member() as f:
        return fmt.read_array(f, allow_pickle=False)


def _load_array(path: Path, keys: tuple[str, ...]) -> np.ndarray:
    """Array from .npy, or from .npz under one of keys (or its only array)."""
    try:
        if path.suffix.lower() == ".npy":
            return _npy_array(path, lambda: open(path, "rb"), path.stat().st_size)
        with zipfile.ZipFile(path) as z:
            names = {n[:-4]: n for n in z.namelist() if n.endswith(".npy")}
            key = next((k for k in keys if k in names), None)
            if key is None and len(names) != 1:
                _fail(path, f"npz has no key {'/'.join(keys)} and {len(names)} arrays")
            info = _zip_member(path, z, names[key] if key is not None else next(iter(names.values())))
            return _npy_array(path, lambda: z.open(info), info.file_size)
    except PointCloudIOError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever numpy / zipfile raise on a malformed file
        _fail(path, f"cannot load numpy file ({one_line(e)})")


def _zip_member(path, z: zipfile.ZipFile, name: str) -> zipfile.ZipInfo:
    """The ZipInfo of member ``name``, refused where its declared size could not come from its data."""
    info = z.getinfo(name)
    if info.file_size > _DEFLATE_MAX_RATIO * info.compress_size + 64:
        _fail(path, f"zip member {name} declares {info.file_size} bytes from {info.compress_size} "
                    "compressed bytes")
    return info


def _read_pth(path: Path) -> np.ndarray:
    """Legacy torch.save pickle of a numpy array, or a zip torch file of an array or a tensor.

    Numpy content goes through the restricted unpickler (no torch needed); tensors through
    ``torch.load(weights_only=True)``; anything else is refused without being run.
    """
    from .safe_pickle import UnsafeFileError, load_pickle

    try:
        if zipfile.is_zipfile(path):  # torch >= 1.6 format: the object pickled in <name>/data.pkl
            with zipfile.ZipFile(path) as z:
                pkls = [n for n in z.namelist() if n == "data.pkl" or n.endswith("/data.pkl")]
                if len(pkls) != 1:
                    _fail(path, f"zip file with {len(pkls)} data.pkl members is not a torch file")
                obj = load_pickle(path, 1, "torch zip file", data=z.read(_zip_member(path, z, pkls[0])))[0]
        else:  # magic number, protocol version, sys info, the array (then torch's storage list)
            magic, _, _, obj = load_pickle(path, 4, "legacy torch pickle of a numpy array")
            if magic != _TORCH_MAGIC:
                _fail(path, "not a legacy torch pickle of a numpy array (no torch magic number)")
    except UnsafeFileError as e:
        if not e.holds_tensors:
            raise
        return _torch_tensor(path)
    except PointCloudIOError:
        raise
    except Exception as e:  # noqa: BLE001 - a corrupt zip
        _fail(path, f"not a torch file ({one_line(e)})")
    if not isinstance(obj, np.ndarray):
        _fail(path, f"holds a {type(obj).__name__}, expected a numpy array or a tensor")
    return obj


def _torch_tensor(path: Path) -> np.ndarray:
    """A .pth holding a tensor: ``torch.load(weights_only=True)`` (tensors and plain data only)."""
    from .safe_pickle import load_torch

    try:
        import torch
    except ImportError:
        _fail(path, "the file holds torch tensors; install torch to read it")
    obj = load_torch(path, "torch file")
    if not isinstance(obj, torch.Tensor) or obj.is_complex() or obj.dtype == torch.bool:
        _fail(path, f"holds a {type(obj).__name__}, expected a numpy array or a real-valued tensor")
    return obj.detach().cpu().to(torch.float64).numpy()


def read_points(path) -> np.ndarray:
    """Read a point cloud file; returns (N, 3) float64 (x, y, z).

    Formats by extension: .ply, .pcd, .npy, .npz, .xyz/.txt/.csv/.pts,
    .bin (KITTI float32 x y z r), .pth (legacy torch pickle of an array).
    """
    path = _check_file(path, POINT_EXTS, "point cloud")
    pts = _read_any_points(path)
    if not len(pts):
        _fail(path, "empty file (no points)")
    return pts


def _read_any_points(path: Path) -> np.ndarray:
    ext = path.suffix.lower()
    if ext == ".ply":
        return _read_ply(path)
    if ext == ".pcd":
        return _read_pcd(path)
    if ext in (".npy", ".npz"):
        return _as_points(_load_array(path, ("points", "xyz")), path)
    if ext in TEXT_EXTS:
        table = _read_table(path, allow_count_line=ext == ".pts")
        return _as_points(table if table.size else np.empty((0, 3)), path)
    if ext == ".bin":
        if path.stat().st_size % 16:
            _fail(path, f"KITTI .bin size {path.stat().st_size} is not a multiple of 16 bytes")
        return _as_points(np.fromfile(path, dtype="<f4").reshape(-1, 4), path)
    return _as_points(_read_pth(path), path)  # .pth


def write_points(path, points) -> None:
    """Write (N, 3) points: .ply/.pcd (binary float32), .npy/.npz (float64),
    .xyz/.txt/.csv (text, %.17g), .bin (KITTI float32, reflectance 0)."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        _fail(path, f"points must have shape (N, 3), got {pts.shape}")
    ext = path.suffix.lower()
    if ext in (".ply", ".pcd"):
        head = (_PLY_HEAD if ext == ".ply" else _PCD_HEAD).format(n=len(pts))
        path.write_bytes(head.encode("ascii") + pts.astype("<f4").tobytes())
    elif ext == ".npy":
        np.save(path, pts)
    elif ext == ".npz":
        np.savez(path, points=pts)
    elif ext in (".xyz", ".txt", ".csv"):
        np.savetxt(path, pts, fmt="%.17g", delimiter="," if ext == ".csv" else " ")
    elif ext == ".bin":
        np.hstack([pts, np.zeros((len(pts), 1))]).astype("<f4").tofile(path)
    else:
        _fail(path, f"cannot write point cloud extension '{ext}'")


def read_correspondences(path) -> np.ndarray:
    """Read correspondences from .npy/.npz/.txt/.csv.

    Returns (K, 2) int64 index pairs (source, target) or (K, 6) float64
    (source xyz, target xyz).
    """
    path = _check_file(path, (".npy", ".npz", ".txt", ".csv"), "correspondence")
    if path.suffix.lower() in (".npy", ".npz"):
        arr = np.asarray(_load_array(path, ("correspondences", "corr")))
    else:
        arr = _read_table(path)
    if not arr.size:
        _fail(path, "empty file (no correspondences)")
    if arr.ndim != 2 or arr.shape[1] not in (2, 6):
        _fail(path, f"correspondences must have 2 (index pairs) or 6 (xyz pairs) "
                    f"columns, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        _fail(path, f"correspondences must be real numbers, got dtype {arr.dtype}")
    if arr.shape[1] == 6:
        return np.ascontiguousarray(arr, dtype=np.float64)
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            _fail(path, "2-column correspondences must be integer indices")
    if arr.size and arr.min() < 0:
        _fail(path, "2-column correspondences contain negative indices")
    return np.ascontiguousarray(arr, dtype=np.int64)


def read_transform(path) -> np.ndarray:
    """Read a rigid transform; returns (4, 4) float64.

    Text: 16 numbers (4x4) or 12 numbers (3x4, [0, 0, 0, 1] appended);
    .npy: a (4, 4) or (3, 4) array. The bottom row must be [0, 0, 0, 1].
    """
    path = _check_file(path)
    if path.suffix.lower() == ".npy":
        arr = np.asarray(_load_array(path, ()))
        if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
            _fail(path, f"transform must be real numbers, got dtype {arr.dtype}")
    else:
        arr = _read_table(path).ravel()
        if arr.size not in (12, 16):
            _fail(path, f"transform file must hold 12 or 16 numbers, got {arr.size}")
        arr = arr.reshape(-1, 4)
    if arr.shape == (3, 4):
        arr = np.vstack([arr, [0.0, 0.0, 0.0, 1.0]])
    if arr.shape != (4, 4):
        _fail(path, f"transform must be 4x4 or 3x4, got shape {arr.shape}")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        _fail(path, f"transform bottom row is {arr[3].tolist()}, expected [0, 0, 0, 1]")
    return np.ascontiguousarray(arr, dtype=np.float64)


def write_transform(path, T) -> None:
    """Write a (4, 4) transform as 4 lines of 4 numbers (%.17g)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        _fail(path, f"transform must have shape (4, 4), got {T.shape}")
    np.savetxt(path, T, fmt="%.17g")
