"""Array files: ``.npy``, ``.npz``, KITTI ``.bin`` and ``.pth`` (legacy torch pickle or zip torch file).

An array's declared shape must account for exactly the bytes present; npz / zip members are checked against
their local headers and the budget (:mod:`qreg3d.data.budget`) before they are decompressed; pickles go through
the restricted unpickler (:mod:`qreg3d.data.safe_pickle`).  Only real numeric dtypes (integers, floats) are
accepted as numbers: no bool, complex, datetime or timedelta.
"""
from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path

import numpy as np

from .budget import check_bytes, check_points, read_member, zip_member
from .errors import PointCloudIOError, one_line

__all__ = ["load_array", "read_kitti_bin", "read_pth", "real_numeric"]

# legacy torch.save files start with this pickled number (then the protocol, a sys-info dict, the object)
_TORCH_MAGIC = 0x1950A86A20F9469CFC6C
KITTI_MAX_RANGE = 1e4  # metres: no LiDAR return is 10 km away
KITTI_MIN_COORD = 1e-15  # metres: bytes of another type read as float32 (real scans: >= 1e-6 or 0)
KITTI_MAX_INTENSITY = 65535.0  # KITTI stores [0, 1]; other exporters 0-255 or 16-bit counts


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


def real_numeric(dtype: np.dtype) -> bool:
    """Integers or floats (numpy kinds i, u, f); timedelta64 is an integer subclass in numpy and is refused."""
    return dtype.kind in "iuf"


def _npy(path, f, size: int) -> np.ndarray:
    """One .npy stream ``f`` of ``size`` bytes: the header's shape must account for exactly the data present."""
    fmt, start = np.lib.format, f.tell()
    version = fmt.read_magic(f)
    if version not in ((1, 0), (2, 0)):
        _fail(path, f"unsupported .npy format version {version}")
    read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
    shape, fortran, dtype = read_header(f)
    if any(s < 0 for s in shape):
        _fail(path, f"bad .npy shape {shape}")
    if dtype.hasobject:
        _fail(path, "the .npy data holds Python objects (pickled data is refused)")
    if not real_numeric(dtype) or dtype.fields is not None or dtype.subdtype is not None:
        _fail(path, f"expected a real numeric array (integers or floats), got dtype {dtype}")
    need, have = math.prod(shape) * dtype.itemsize, size - (f.tell() - start)
    if need != have:
        _fail(path, f".npy shape {shape} of {dtype} needs {need} data bytes, the file holds {max(have, 0)} "
                    f"({'truncated' if need > have else 'does the shape count too few entries?'})")
    if len(shape) == 2:
        check_points(path, shape[0], "rows")
    check_bytes(path, need, ".npy data")
    f.seek(start)
    return fmt.read_array(f, allow_pickle=False)


def load_array(path: Path, keys: tuple[str, ...]) -> np.ndarray:
    """Array from .npy, or from .npz under one of keys (or its only array)."""
    try:
        if path.suffix.lower() == ".npy":
            with open(path, "rb") as f:
                return _npy(path, f, path.stat().st_size)
        with zipfile.ZipFile(path) as z:
            names = {n[:-4]: n for n in z.namelist() if n.endswith(".npy")}
            key = next((k for k in keys if k in names), None)
            if key is None and len(names) != 1:
                _fail(path, f"npz has no key {'/'.join(keys)} and {len(names)} arrays")
            info = zip_member(path, z, names[key] if key is not None else next(iter(names.values())),
                              path.stat().st_size)
            return _npy(path, io.BytesIO(read_member(path, z, info)), info.file_size)
    except PointCloudIOError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever numpy / zipfile raise on a malformed file
        _fail(path, f"cannot load numpy file ({one_line(e)})")


def read_kitti_bin(path: Path) -> np.ndarray:
    """A KITTI velodyne scan: float32 little endian x y z intensity per point -> (N, 4) float64.

    A .bin has no header, so the layout is decided from evidence (docs/file-safety.md): the values must be
    plausible x y z intensity (finite, within ``KITTI_MAX_RANGE`` metres, none in (0, ``KITTI_MIN_COORD``),
    intensities in [0, 1] as KITTI stores them or whole counts up to ``KITTI_MAX_INTENSITY``), and no other
    layout the size allows (float32 x y z, float64 x y z [intensity]) may read as plausibly: such a file is
    refused as ambiguous (a hint names the layout it reads as).
    """
    size = path.stat().st_size
    check_points(path, size // 16, "KITTI points")
    raw = np.fromfile(path, dtype="<f4") if size % 4 == 0 else None
    if size % 16:
        _fail(path, f"KITTI .bin size {size} is not a multiple of 16 bytes{_layout_hint(raw)}")
    arr = raw.reshape(-1, 4)
    why = _implausible(arr, True)
    if why:
        _fail(path, f"KITTI .bin {why}{_layout_hint(raw)}")
    rival = _rival_layout(raw)
    if rival:
        _fail(path, f"KITTI .bin is ambiguous: it reads as plausible x y z intensity and as plausible {rival} "
                    f"{_HINT}")
    return arr.astype(np.float64)


_HINT = "(a KITTI .bin holds float32 x y z intensity, 16 bytes a point; write other layouts as .npy)"
_LAYOUTS = (("float32 x y z (12 bytes a point)", "<f4", 3), ("float64 x y z (24 bytes a point)", "<f8", 3),
            ("float64 x y z intensity (32 bytes a point)", "<f8", 4))
_CHUNK = 1 << 20  # rows checked at a time: temporaries stay small for a 50 M point file


def _implausible(rows: np.ndarray, intensity: bool):
    """Why ``rows`` ((N, 3) x y z or (N, 4) x y z intensity) are not a plausible LiDAR scan, or None."""
    unit = counts = True
    for s in range(0, len(rows), _CHUNK):
        part = rows[s:s + _CHUNK]
        xyz = np.abs(part[:, :3])
        with np.errstate(invalid="ignore", over="ignore"):
            if not np.isfinite(part).all():
                return "holds NaN or infinite values"
            if (xyz > KITTI_MAX_RANGE).any() or ((xyz != 0) & (xyz < KITTI_MIN_COORD)).any():
                return (f"coordinates are not plausible metres (|v| > {KITTI_MAX_RANGE:g} or "
                        f"0 < |v| < {KITTI_MIN_COORD:g})")
        if intensity:
            unit, counts = unit and _unit(part[:, 3]), counts and _counts(part[:, 3])
    if intensity and not (unit or counts):
        return (f"intensities are neither in [0, 1] (KITTI) nor whole counts in [0, {KITTI_MAX_INTENSITY:g}] "
                f"(range {rows[:, 3].min():.3g} to {rows[:, 3].max():.3g})")
    return None


def _unit(v: np.ndarray) -> bool:
    return bool(((v >= 0) & (v <= 1)).all())


def _counts(v: np.ndarray) -> bool:
    return bool(((v >= 0) & (v <= KITTI_MAX_INTENSITY) & (v == np.round(v))).all())


def _views(raw: np.ndarray):
    """(name, rows) of each other layout the file's size allows, as views of its float32 values ``raw``."""
    for name, dtype, cols in _LAYOUTS:
        if raw.size and (raw.size * 4) % (np.dtype(dtype).itemsize * cols) == 0:
            yield name, raw.view(dtype).reshape(-1, cols)


def _rival_layout(raw: np.ndarray):
    """The name of another layout that reads ``raw`` (the file's float32 values) as plausibly, or None.

    float32 x y z is a rival only when the 4th column does not stand out from the coordinates: were it made of
    coordinates, the chance that all N of its values fall where they do (the fraction ``p`` of the coordinates
    that also pass the intensity rule, to the power N) must be under 1e-6.  A real scan: p ~ 0.06, N ~ 124 000.
    """
    for name, rows in _views(raw):
        if _implausible(rows, rows.shape[1] == 4) is None and not (rows.dtype == np.float32
                                                                    and _intensity_stands_out(raw)):
            return name
    return None


def _intensity_stands_out(raw: np.ndarray) -> bool:
    arr = raw.reshape(-1, 4)
    inten, xyz = arr[:, 3], arr[:: max(1, len(arr) // _CHUNK), :3].ravel()  # p from up to ~1 M rows
    like = (xyz >= inten.min()) & (xyz <= inten.max())
    if not _unit(inten):  # whole counts: coordinates would have to be whole numbers too
        like &= xyz == np.round(xyz)
    p = float(like.mean())
    return p == 0 or len(inten) * math.log(p) < math.log(1e-6)


def _layout_hint(raw) -> str:
    """`` (it reads as plausible <layout>) <the KITTI layout>``: a layout the size and values fit, if one does."""
    for name, rows in _views(raw) if raw is not None else ():
        if _implausible(rows, rows.shape[1] == 4) is None:
            return f" (it reads as plausible {name}) {_HINT}"
    return " " + _HINT


def read_pth(path: Path) -> np.ndarray:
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
                size = path.stat().st_size
                for other in z.namelist():  # torch reads the other members itself: none may lie either
                    zip_member(path, z, other, size)
                info = zip_member(path, z, pkls[0], size)
                obj = load_pickle(path, 1, "torch zip file", data=read_member(path, z, info))[0]
        else:  # magic number, protocol version, sys info, the array (then torch's storage list)
            _legacy_magic(path)
            _, _, _, obj = load_pickle(path, 4, "legacy torch pickle of a numpy array")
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
    if not real_numeric(obj.dtype):
        _fail(path, f"expected a real numeric array (integers or floats), got dtype {obj.dtype}")
    return obj


def _legacy_magic(path: Path) -> None:
    """The first pickle of a legacy torch file must be torch's magic number, before anything may send the file to
    torch: bytes that merely parse as a pickle with a persistent id (a truncated zip did) would import torch."""
    from .safe_pickle import UnsafeFileError, load_pickle

    try:
        magic = load_pickle(path, 1, "legacy torch pickle of a numpy array")[0]
    except UnsafeFileError as e:
        if not e.holds_tensors:  # a refused global (os.system, ...) is named as such
            raise
        magic = None
    if not (isinstance(magic, int) and magic == _TORCH_MAGIC):
        _fail(path, "not a legacy torch pickle of a numpy array (no torch magic number)")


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
