"""FPFH descriptors of two clouds matched in feature space (mutual / ratio / top-k nearest neighbours)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..checks import POSITIVE_INT, RATIO, only_with
from .descriptors import feature_points, fpfh, keypoint_subset
from .knn import nearest_neighbours

MIN_FEATURE_POINTS = 10  # below this a 100-neighbour FPFH is meaningless
# FPFH keypoints described and matched per cloud: above this many voxel centroids an evenly strided subset is
# used.  Chosen with benchmarks/keypoint_cap.py (results_keypoint_cap.md): on the shared LiDAR scans (3 KITTI pairs
# and the fast_gicp pair, ~20k centroids at 0.3 m, each under 6 rigid motions) 5000 registers 24 of 24 like
# 10 000 and 20 000 (all), in 596 ms against 788 and 1338 (median); at 5 cm 3DMatch fragments have 3.8k-6.2k
# centroids and the capped ones register as before (89.5 %); 6 synthetic rooms (~11k centroids): qreg 6 of 6 (5 at
# 10 000 and 20 000), q 5 of 6 (6).  3500 loses a 3DMatch pair and two rooms.
MAX_KEYPOINTS = 5000

__all__ = ["MAX_KEYPOINTS", "MIN_FEATURE_POINTS", "check_ratio", "check_top_k", "describe_fpfh",
           "fpfh_correspondences", "match_described", "match_features"]


def check_ratio(ratio):
    """Lowe's ratio: a number in (0, 1] or None (no ratio test)."""
    RATIO.check("ratio", ratio, optional=True)


def check_top_k(top_k, mutual, ratio=None):
    """Matches per point: an integer >= 1, and 1 with mutual matching or a ratio test."""
    POSITIVE_INT.check("top_k", top_k)
    only_with("top_k > 1", top_k > 1, not mutual, "one-way matching (mutual matching keeps one match per point): "
              "pass mutual=False")
    only_with("top_k > 1", top_k > 1, ratio is None, "matching without a ratio test (the ratio test keeps one "
              "match: the two do not combine)")


def match_features(fa: np.ndarray, fb: np.ndarray, *, mutual: bool = True, ratio: float | None = None,
                   top_k: int = 1):
    """Nearest neighbours in feature space (:func:`nearest_neighbours`: exact, as ``cKDTree``).

    Args: fa (N, D), fb (M, D) descriptors.  mutual: only pairs that are each other's nearest neighbour.
        ratio: also Lowe's ratio test, keep a's nearest neighbour in b only where its distance is below
        ``ratio`` x the second nearest's (exact 2-NN by ``cKDTree``); None (default): no ratio test.
        top_k: each point of a matched to its ``top_k`` nearest in b (exact k-NN by ``cKDTree``; needs
            ``mutual=False``, no ratio test); 1 (default): the nearest only.
    Returns: (corr (K, 2) int64 rows (index in a, index in b), scores (K,) in (0, 1], higher = closer:
        ``1 / (1 + d / median d)`` of the feature distance d of the kept pairs).
    """
    check_ratio(ratio)
    check_top_k(top_k, mutual, ratio)
    fa, fb = np.asarray(fa), np.asarray(fb)
    if fa.ndim != 2 or fb.ndim != 2 or fa.shape[1] != fb.shape[1] or not len(fb):
        raise ValueError(f"descriptors must be (N, D) and (M, D), M >= 1, with the same D, got {fa.shape} and "
                         f"{fb.shape}")
    if top_k > 1:
        k = min(int(top_k), len(fb))
        d, j = cKDTree(np.asarray(fb, dtype=np.float64)).query(np.asarray(fa, dtype=np.float64), k=k, workers=-1)
        d, j = d.reshape(len(fa), k).ravel(), j.reshape(len(fa), k).ravel()
        med = np.median(d) if len(d) else 1.0
        return (np.c_[np.repeat(np.arange(len(fa)), k), j].astype(np.int64), 1.0 / (1.0 + d / (med + 1e-12)))
    d_ab, j = nearest_neighbours(fa, fb)
    rows = np.arange(len(fa))
    keep = np.ones(len(fa), dtype=bool)
    if mutual:  # the way back only from the b's that are some a's nearest (often ~half of b: half the queries)
        hit, where = np.unique(j, return_inverse=True)
        keep &= nearest_neighbours(fb[hit], fa)[1][where.reshape(-1)] == rows
    if ratio is not None and len(fb) >= 2:
        d2 = cKDTree(np.asarray(fb, dtype=np.float64)).query(np.asarray(fa, dtype=np.float64), k=2, workers=-1)[0]
        keep &= d2[:, 0] < ratio * d2[:, 1]
    rows, j, d_ab = rows[keep], j[keep], d_ab[keep]
    med = np.median(d_ab) if len(d_ab) else 1.0
    return np.c_[rows, j].astype(np.int64), 1.0 / (1.0 + d_ab / (med + 1e-12))


def fpfh_correspondences(source, target, voxel_size: float, *, mutual: bool = True,
                         max_keypoints: int | None = MAX_KEYPOINTS, orient_radius: float | None = None,
                         ratio: float | None = None, top_k: int = 1):
    """Voxel-downsample both clouds, compute FPFH and match.

    ``max_keypoints``: a cloud with more voxel centroids is described and matched at an evenly strided subset of
    that many (:func:`keypoint_subset`; the histograms still see every centroid as a neighbour).
    ``orient_radius``: orient the normals by curvature within this radius first (rotation-invariant FPFH,
    :func:`~qreg3d.frontend.descriptors.fpfh`); None: Open3D's signs (PointDSC / SC2-PCR settings).
    ``mutual``, ``ratio``, ``top_k``: the matching rule (:func:`match_features`).
    Returns:
        (src_down (N', 3), tgt_down (M', 3), corr (K, 2) int64 indices into the downsampled clouds,
        scores (K,)).
    """
    src, tgt = feature_points(source, target, voxel_size, MIN_FEATURE_POINTS, "FPFH")
    described = [describe_fpfh(c, voxel_size, max_keypoints, orient_radius) for c in (src, tgt)]
    corr, scores = match_described(*described, mutual=mutual, ratio=ratio, top_k=top_k)
    return src, tgt, corr, scores


def describe_fpfh(down: np.ndarray, voxel_size: float, max_keypoints: int | None = MAX_KEYPOINTS,
                  orient_radius: float | None = None):
    """One downsampled cloud's side of :func:`fpfh_correspondences`: (keypoints (n,) int64 indices into ``down``
    or None for all, FPFH (n, 33) float64 of those keypoints)."""
    keep = keypoint_subset(len(down), max_keypoints)
    return keep, fpfh(down, voxel_size, orient_radius=orient_radius, indices=keep)


def match_described(source, target, *, mutual: bool = True, ratio: float | None = None, top_k: int = 1):
    """Match two :func:`describe_fpfh` outputs ``(keypoints, descriptors)`` (:func:`match_features`): (corr (K, 2)
    int64 indices into the two downsampled clouds, scores (K,))."""
    corr, scores = match_features(source[1], target[1], mutual=mutual, ratio=ratio, top_k=top_k)
    for col, k in enumerate((source[0], target[0])):  # back to indices into the downsampled clouds
        if k is not None:
            corr[:, col] = k[corr[:, col]]
    return corr, scores
