"""Plumbing shared by every dataset loader: finding files, the voxel-size default, loading (and downsampling) each
cloud once, the one warning for skipped pairs, the text block format of ``gt.log`` / ``gt.info`` / ``poses_4x4.txt``
and the unpickling of benchmark metadata.  The dataset modules only describe their formats.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..checks import one_of
from ..preprocess import voxel_downsample
from .errors import ENTRY_ERRORS, PointCloudIOError, one_line
from .io import read_points, read_text

__all__ = ["first_file", "first_dir", "resolve_voxel", "load_cloud", "CloudCache", "warn_skipped",
           "read_matrix_blocks", "read_metadata", "layout_loader"]


def first_file(*paths) -> Path | None:
    """The first of ``paths`` (None entries are skipped) that is an existing regular file, else None."""
    for p in paths:
        if p is not None and Path(p).is_file():
            return Path(p)
    return None


def first_dir(*paths) -> Path | None:
    """The first of ``paths`` (None entries are skipped) that is an existing folder, else None."""
    for p in paths:
        if p is not None and Path(p).is_dir():
            return Path(p)
    return None


def resolve_voxel(voxel_size, default: float | None) -> float | None:
    """The loaders' ``voxel_size`` convention: None -> the dataset's ``default``; 0 / False -> None (keep every
    point); otherwise the value as a float (metres, or the units of the points)."""
    if voxel_size is None:
        return default
    return float(voxel_size) if voxel_size else None


def load_cloud(path, voxel: float | None) -> np.ndarray:
    """(N, 3) float64 points of the file ``path`` (:func:`~qreg3d.data.io.read_points`), voxel-downsampled with
    edge ``voxel`` unless it is None."""
    pts = read_points(path)
    return pts if voxel is None else voxel_downsample(pts, voxel)


class CloudCache:
    """Loads (and voxel-downsamples) each cloud file once: ``cache(path) -> (N, 3) float64`` (shared array)."""

    def __init__(self, voxel: float | None):
        self.voxel, self.clouds = voxel, {}

    def __call__(self, path) -> np.ndarray:
        key = str(path)
        if key not in self.clouds:
            self.clouds[key] = load_cloud(path, self.voxel)
        return self.clouds[key]


def warn_skipped(n_missing: int, n_total: int, where, what: str = "pairs whose fragment files are missing", *,
                 stacklevel: int = 3) -> None:
    """One RuntimeWarning ``<where>: skipped <n_missing> of <n_total> <what>`` (nothing when none was skipped),
    attributed to the caller of the loader (``stacklevel`` 3 when a loader calls this directly)."""
    if n_missing:
        warnings.warn(f"{where}: skipped {n_missing} of {n_total} {what}", RuntimeWarning, stacklevel=stacklevel)


def read_matrix_blocks(path, dim: int, header, *, comments: bool = False) -> dict:
    """A text file of blocks: one header line, then ``dim`` rows of ``dim`` numbers (Redwood / 3DMatch ``gt.log``
    dim 4 and ``gt.info`` dim 6, header ``i j n``; the bunny's ``poses_4x4.txt``, header = a scan name).

    ``header(tokens) -> key`` parses a header line (ValueError / IndexError: malformed).  Blank lines (and, with
    ``comments``, lines starting with ``#``) are ignored.  Returns {key: (dim, dim) float64} in file order.
    PointCloudIOError for a wrong line count, a malformed header, a non-numeric value or a ragged matrix.
    """
    rows = [ln.split() for ln in read_text(path).splitlines()
            if ln.strip() and not (comments and ln.startswith("#"))]
    if len(rows) % (dim + 1):
        raise PointCloudIOError(f"{path}: expected blocks of {dim + 1} lines (header + {dim}x{dim}), "
                                f"got {len(rows)} lines")
    out = {}
    for b in range(0, len(rows), dim + 1):
        try:
            key = header(rows[b])
            M = np.array(rows[b + 1:b + dim + 1], dtype=np.float64)
        except (ValueError, IndexError):
            raise PointCloudIOError(f"{path}: malformed block at line {b + 1}") from None
        if M.shape != (dim, dim):
            raise PointCloudIOError(f"{path}: block at line {b + 1} is not a {dim}x{dim} matrix")
        out[key] = M
    return out


def read_metadata(path, parse) -> list[dict]:
    """Benchmark metadata pickle (Predator / GeoTransformer ``*.pkl``) -> the rows ``parse(obj, rows)`` appends.

    The pickle goes through the restricted unpickler (numpy arrays and plain data only,
    :mod:`qreg3d.data.safe_pickle`).  ``parse`` reads the object, appending one dict per entry; whatever a
    malformed entry raises becomes one PointCloudIOError naming the file and the entry's index."""
    from .safe_pickle import load_pickle

    (meta,) = load_pickle(path, 1, "metadata pickle")
    rows: list[dict] = []
    try:
        parse(meta, rows)
    except ENTRY_ERRORS as e:
        raise PointCloudIOError(f"{path}: malformed metadata entry {len(rows)} ({one_line(e, 120)})") from None
    return rows


def layout_loader(root, layout: str, layouts: dict, detect, aliases: dict | None = None):
    """The loader for ``layout`` among ``layouts`` ({name: loader}); "auto" asks ``detect(root)``; ``aliases`` maps
    former layout names to current ones.  ValueError naming the choices for an unknown layout."""
    if layout == "auto":
        return layouts[detect(root)]
    return layouts[one_of("layout", (aliases or {}).get(layout, layout), ["auto", *sorted(layouts)])]
