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

    A file of another layout (xyz-only float32, float64) has the right size often enough that its values are
    checked too: finite, within ``KITTI_MAX_RANGE`` metres, intensities in [0, ``KITTI_MAX_INTENSITY``].
    """
    size = path.stat().st_size
    hint = "(a KITTI .bin holds float32 x y z intensity, 16 bytes a point; write other layouts as .npy)"
    if size % 16:
        _fail(path, f"KITTI .bin size {size} is not a multiple of 16 bytes {hint}")
    check_points(path, size // 16, "KITTI points")
    arr = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    xyz, inten = arr[:, :3], arr[:, 3]
    with np.errstate(invalid="ignore"):
        tiny = (xyz != 0) & (np.abs(xyz) < 1e-30)  # subnormals: bytes of another type read as float32
        if not np.isfinite(arr).all():
            _fail(path, f"KITTI .bin holds NaN or infinite values {hint}")
        if (np.abs(xyz) > KITTI_MAX_RANGE).any() or tiny.any():
            _fail(path, f"KITTI .bin coordinates are not plausible metres (|v| > {KITTI_MAX_RANGE:g} or "
                        f"denormal) {hint}")
        if (inten < 0).any() or (inten > KITTI_MAX_INTENSITY).any():
            _fail(path, f"KITTI .bin intensities outside [0, {KITTI_MAX_INTENSITY:g}] {hint}")
    return arr.astype(np.float64)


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
    if not real_numeric(obj.dtype):
        _fail(path, f"expected a real numeric array (integers or floats), got dtype {obj.dtype}")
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
