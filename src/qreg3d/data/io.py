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
from pathlib import Path

import numpy as np

from .arrays import load_array, read_kitti_bin, read_pth, real_numeric
from .budget import check_points
from .errors import ENTRY_ERRORS, PointCloudIOError, one_line  # noqa: F401 (re-exported)
from .pcd import lzf_decompress as _lzf_decompress  # noqa: F401 (tests use it under this name)
from .ply import read_ply
from .pcd import read_pcd
from .text import read_table, read_text  # noqa: F401 (read_text is re-exported)

__all__ = ["PointCloudIOError", "read_points", "write_points", "read_correspondences", "read_scores",
           "read_transform", "write_transform"]

TEXT_EXTS = (".xyz", ".txt", ".csv", ".pts")
POINT_EXTS = (".ply", ".pcd", ".npy", ".npz", ".bin", ".pth") + TEXT_EXTS

# headers written by write_points (float32 x y z, binary little endian)
_PLY_HEAD = ("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
             "property float x\nproperty float y\nproperty float z\nend_header\n")
_PCD_HEAD = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
             "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
             "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n")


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


def _fail(path, msg: str):
    raise PointCloudIOError(f"{path}: {msg}")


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


def _as_points(arr, path) -> np.ndarray:
    """Any (N, >=3) array of real numbers -> contiguous (N, 3) float64 (first 3 columns)."""
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        _fail(path, f"expected an (N, 3) point array, got shape {arr.shape}")
    if not real_numeric(arr.dtype):
        _fail(path, f"expected a real numeric array (integers or floats), got dtype {arr.dtype}")
    check_points(path, len(arr))
    return np.ascontiguousarray(arr[:, :3], dtype=np.float64)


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
        return read_ply(path)
    if ext == ".pcd":
        return read_pcd(path)
    if ext in (".npy", ".npz"):
        return _as_points(load_array(path, ("points", "xyz")), path)
    if ext in TEXT_EXTS:
        table = read_table(path, allow_count_line=ext == ".pts")
        return _as_points(table if table.size else np.empty((0, 3)), path)
    if ext == ".bin":
        return _as_points(read_kitti_bin(path), path)
    return _as_points(read_pth(path), path)  # .pth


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
        arr = np.asarray(load_array(path, ("correspondences", "corr")))
    else:
        arr = read_table(path)
    if not arr.size:
        _fail(path, "empty file (no correspondences)")
    if arr.ndim != 2 or arr.shape[1] not in (2, 6):
        _fail(path, f"correspondences must have 2 (index pairs) or 6 (xyz pairs) "
                    f"columns, got shape {arr.shape}")
    if not real_numeric(arr.dtype):
        _fail(path, f"correspondences must be real numbers (integers or floats), got dtype {arr.dtype}")
    if arr.shape[1] == 6:
        return np.ascontiguousarray(arr, dtype=np.float64)
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            _fail(path, "2-column correspondences must be integer indices")
    if arr.size and arr.min() < 0:
        _fail(path, "2-column correspondences contain negative indices")
    return np.ascontiguousarray(arr, dtype=np.int64)


def read_scores(path) -> np.ndarray:
    """Read per-match scores (``register --scores``) from .npy / .npz / .txt / .csv; returns (K,) float64.

    The file goes through the same checked readers as the clouds (a ``.npy`` declaring 10**12 entries is
    refused before anything is allocated); values are checked by :func:`qreg3d.checks.check_scores`.
    """
    path = _check_file(path, (".npy", ".npz", ".txt", ".csv"), "scores")
    if path.suffix.lower() in (".npy", ".npz"):
        arr = np.asarray(load_array(path, ("scores",)))
        if not real_numeric(arr.dtype):
            _fail(path, f"scores must be real numbers (integers or floats), got dtype {arr.dtype}")
    else:
        arr = read_table(path)
    if arr.ndim > 2 or (arr.ndim == 2 and 1 not in arr.shape):
        _fail(path, f"scores must be one number per match (a column or a row), got shape {arr.shape}")
    if not arr.size:
        _fail(path, "empty file (no scores)")
    return np.ascontiguousarray(arr.reshape(-1), dtype=np.float64)


def read_transform(path) -> np.ndarray:
    """Read a rigid transform; returns (4, 4) float64.

    Text: 16 numbers (4x4) or 12 numbers (3x4, [0, 0, 0, 1] appended);
    .npy: a (4, 4) or (3, 4) array. The bottom row must be [0, 0, 0, 1].
    """
    path = _check_file(path)
    if path.suffix.lower() == ".npy":
        arr = np.asarray(load_array(path, ()))
        if not real_numeric(arr.dtype):
            _fail(path, f"transform must be real numbers (integers or floats), got dtype {arr.dtype}")
    else:
        arr = read_table(path).ravel()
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
