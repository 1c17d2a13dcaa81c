"""Synthetic putative matches with a known inlier ratio, drawn from the ground truth of a pair."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..checks import NON_NEGATIVE_INT, Bounds, at_least
from ..geometry import transform_points

__all__ = ["correspondences_from_ground_truth"]


def correspondences_from_ground_truth(source, target, transformation, num, inlier_ratio, *, seed=0,
                                      match_radius=None):
    """Synthetic putative matches with a known inlier ratio.

    source (N, 3), target (M, 3), transformation (4, 4) source -> target frame.
    Returns corr (num, 2) int64 rows [source index, target index] and is_inlier (num,) bool.
    round(num * inlier_ratio) true matches: distinct source points whose GT-transformed position
    has a target point within match_radius (default 1.5 x the median nearest-neighbour spacing of
    target), paired with that nearest target point. The rest are random pairs whose GT-transformed
    distance exceeds 3 * match_radius. Rows are shuffled deterministically by seed.
    """
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    NON_NEGATIVE_INT.check("num", num)
    Bounds(float, 0, high=1).check("inlier_ratio", inlier_ratio)
    rng = np.random.default_rng(seed)
    tree = cKDTree(target)
    if match_radius is None:
        match_radius = 1.5 * float(np.median(tree.query(target, k=2, workers=-1)[0][:, 1]))
    moved = transform_points(transformation, source)
    dist, nn = tree.query(moved, workers=-1)
    n_true = int(round(num * inlier_ratio))
    cand = np.flatnonzero(dist <= match_radius)
    at_least(f"match_radius={match_radius:.4g}", len(cand), n_true, "source points with a target point within it "
             "under the ground truth, the true matches requested")
    src_in = rng.choice(cand, size=n_true, replace=False)
    inliers = np.stack([src_in, nn[src_in]], axis=1)
    # Outliers: random pairs, keeping (in draw order) only those far apart under the GT.
    n_out, outliers = num - n_true, np.empty((0, 2), dtype=np.int64)
    for _ in range(100):
        if len(outliers) >= n_out:
            break
        pairs = np.stack([rng.integers(len(source), size=2 * n_out),
                          rng.integers(len(target), size=2 * n_out)], axis=1)
        far = np.linalg.norm(moved[pairs[:, 0]] - target[pairs[:, 1]], axis=1) > 3 * match_radius
        outliers = np.concatenate([outliers, pairs[far]])
    if len(outliers) < n_out:
        raise ValueError("could not draw outliers farther than 3 * match_radius; clouds too small")
    corr = np.concatenate([inliers, outliers[:n_out]]).astype(np.int64)
    is_inlier = np.arange(num) < n_true
    perm = rng.permutation(num)
    return corr[perm], is_inlier[perm]
