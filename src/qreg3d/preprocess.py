"""Cloud preprocessing shared by loaders, the synthetic generator and the front end."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["median_spacing", "voxel_downsample"]


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Centroid of the points in each occupied voxel (grid anchored at the frame origin).

    Args:
        points: (N, 3) float array.  voxel_size: edge length, > 0, same units.
    Returns:
        (V, 3) float64 centroids, ordered by voxel key (deterministic).
    """
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size!r}")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"voxel_downsample: expected points of shape (N, 3), got {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("voxel_downsample: points contain NaN or inf")
    if len(points) == 0:
        return points.reshape(0, 3)
    # (3, N) keys: min / max along the contiguous axis are ~10x faster than over axis 0 of (N, 3)
    key = np.floor(np.ascontiguousarray(points.T) / voxel_size).astype(np.int64)
    key -= key.min(axis=1)[:, None]
    dims = key.max(axis=1) + 1
    if np.prod(dims.astype(np.float64)) < 2**62:  # one int64 per voxel: 1-D unique is ~10x faster
        key = np.ravel_multi_index(key, dims)
    else:
        key = key.T
    _, inverse, counts = np.unique(key, axis=0 if key.ndim == 2 else None, return_inverse=True,
                                   return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack([np.bincount(inverse, weights=x, minlength=len(counts)) for x in np.ascontiguousarray(points.T)],
                    axis=1)
    return sums / counts[:, None]


def median_spacing(cloud: np.ndarray, tree: cKDTree | None = None, sample: int = 2000) -> float:
    """Median distance from a point to its nearest *distinct* point, on an evenly strided sample.

    Duplicated points (a cloud saved twice, repeated returns) are skipped: up to 15 copies of a point are
    looked past.  0.0 when no sampled point has a distinct neighbour."""
    idx = np.linspace(0, len(cloud) - 1, min(sample, len(cloud))).astype(np.int64)
    d, _ = (cKDTree(cloud) if tree is None else tree).query(cloud[idx], k=min(16, len(cloud)), workers=-1)
    d = d.reshape(len(idx), -1)
    distinct = d > 0
    has = distinct.any(axis=1)
    d = d[has, np.argmax(distinct[has], axis=1)]
    return float(np.median(d)) if len(d) else 0.0
