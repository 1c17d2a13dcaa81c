"""The fixed (not learned) inputs of the learned matcher, numpy only: keypoint neighbourhoods, point-pair features
and multi-scale FPFH histograms of one cloud (:class:`Geometry`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ...checks import point_indices
from ..descriptors import fpfh
from ...core.surface import neighbourhoods, pca_frames

NUM_PPF = 5
FPFH_BINS = 33
DEFAULT_FPFH_SCALES = (3.0, 5.0, 8.0)
ORIENT_RADIUS = 6.0  # voxels: normals oriented by curvature within 30 cm at the 5 cm keypoint voxel

__all__ = ["DEFAULT_FPFH_SCALES", "FPFH_BINS", "Geometry", "NUM_PPF", "ORIENT_RADIUS", "fpfh_histograms",
           "geometry", "pca_normals", "point_pair_features"]


def pca_normals(points: np.ndarray, k: int = 16, tree: cKDTree | None = None) -> np.ndarray:
    """(N, 3) unit normals of ``points`` (N, 3): the smallest-eigenvalue axis of each point's k-NN covariance
    (:func:`qreg3d.core.surface.pca_frames`; sign arbitrary)."""
    idx, _ = neighbourhoods(points, points, min(k, len(points)), tree)
    patches = points[idx]
    return np.asarray(pca_frames(patches, points).normals)


def point_pair_features(points, normals, idx, unit: float) -> np.ndarray:
    """(N, k, 5) rotation- and normal-sign-invariant features of each point's neighbours idx (N, k).

    Per neighbour j of keypoint i, with d = p_j - p_i, u = d / |d|:
    |d| / unit, |n_i . d| / unit, |n_i . u|, |n_j . u|, |n_i . n_j|.
    """
    d = points[idx] - points[:, None, :]
    dist = np.sqrt(_dot(d, d))
    u = d / np.maximum(dist, 1e-12)[..., None]
    ni, nj = normals[:, None, :], normals[idx]
    return np.stack([dist / unit, np.abs(_dot(ni, d)) / unit, np.abs(_dot(ni, u)), np.abs(_dot(nj, u)),
                     np.abs(_dot(ni, nj))], axis=-1)


def _dot(a, b):
    """Row-wise dot product of (..., 3) arrays in ``sum(-1)``'s order ((x + y) + z: the same bits, tested on the
    shared clouds) without its per-row reduction overhead (half the time of the point-pair features)."""
    p = a * b
    return (p[..., 0] + p[..., 1]) + p[..., 2]


def fpfh_histograms(points: np.ndarray, unit: float, scales=DEFAULT_FPFH_SCALES, indices=None) -> np.ndarray:
    """(N, 33 * len(scales)) Hellinger-embedded FPFH of ``points`` at radii ``scales`` x ``unit`` (Open3D);
    ``indices`` (n,) int: only at those points, (n, 33 * len(scales)), the same rows as the full call's (their
    neighbourhoods still reach into every point).

    Each of FPFH's three 11-bin blocks sums to 100 in Open3D: scaled to 1 and square-rooted, so Euclidean
    distances between descriptors are Hellinger distances between the histograms.
    """
    if not len(scales):
        return np.zeros((len(points) if indices is None else len(indices), 0))
    h = fpfh(points, unit, feature_radius=[s * unit for s in scales], orient_radius=ORIENT_RADIUS * unit,
             indices=indices)
    return np.sqrt(np.clip(h, 0, None) / 100.0)


@dataclass
class Geometry:
    """Fixed (non-learned) inputs of one cloud: keypoints (N, 3), neighbour indices (N, k), point-pair
    features (N, k, 5), FPFH histograms (N, 33 * scales), or (n, 33 * scales) at the rows ``described`` (n,)
    int64 only (None: every row has its histogram)."""

    points: np.ndarray
    idx: np.ndarray
    ppf: np.ndarray
    hist: np.ndarray
    described: np.ndarray | None = None


def geometry(points: np.ndarray, unit: float, k: int = 32, normal_k: int = 16,
             fpfh_scales=DEFAULT_FPFH_SCALES, described=None) -> Geometry:
    """Neighbourhoods (k nearest other keypoints), point-pair features and FPFH of keypoints ``points``.

    ``described`` (n,) int: the keypoints that will be described (a keypoint cap): their histograms only (the
    costliest input); every keypoint keeps its neighbourhood and point-pair features, which the described ones'
    second ring reads."""
    points = np.asarray(points, dtype=np.float64)
    described = None if described is None else point_indices(described, len(points), "described")
    tree = cKDTree(points)
    kk = min(k + 1, len(points))
    _, idx = tree.query(points, k=kk, workers=-1)
    idx = idx[:, 1:]  # drop the point itself
    normals = pca_normals(points, normal_k, tree)
    return Geometry(points, idx.astype(np.int64), point_pair_features(points, normals, idx, unit),
                    fpfh_histograms(points, unit, fpfh_scales, described), described)
