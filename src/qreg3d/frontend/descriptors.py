"""Keypoints and FPFH descriptors of raw clouds (Open3D, optional): the building blocks both front ends share, the
FPFH one (:mod:`qreg3d.frontend.clouds`) and the learned matcher (:mod:`qreg3d.frontend.learned`), kept below both so that neither
imports the other back."""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from ..checks import POSITIVE, POSITIVE_INT, as_points, at_least, point_indices
from ..preprocess import median_spacing, voxel_downsample

__all__ = ["feature_cloud", "feature_points", "fpfh", "keypoint_subset", "orient_normals_by_curvature"]


def _open3d():
    try:
        import open3d as o3d
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("FPFH features need Open3D: pip install 'qreg3d[open3d]' (the open3d-cpu wheel; "
                          f"on Debian it needs libusb-1.0-0) ({e})") from None
    return o3d


def orient_normals_by_curvature(points: np.ndarray, normals: np.ndarray, radius: float,
                                max_neighbours: int = 128) -> np.ndarray:
    """(N, 3) normals flipped to point to the side the surface bends toward within ``radius``.

    sign of sum_j (p_j - p_i) . n_i over the (at most ``max_neighbours`` nearest) neighbours j of p_i within
    ``radius``: a local, rotation-invariant sign.  Open3D's estimated normals carry the eigen-solver's
    coordinate-dependent sign, which makes FPFH change under rotation (docs/design.md).
    """
    points, normals = np.asarray(points, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or not len(points):
        raise ValueError(f"points and normals must both be (N, 3) with N >= 1, got {points.shape} and {normals.shape}")
    POSITIVE.check("radius", radius)
    n = len(points)
    tree = cKDTree(points)
    # sum_j (p_j - p_i) = S_i - c_i p_i, S_i the sum of p_i's c_i neighbours (itself included), without the
    # (N, k, 3) offsets array (the same signs on every shared cloud, 5-10x faster at 3 voxels:
    # benchmarks/orientation_speed.py).  Where most rows stay below ``max_neighbours`` (judged on 512 strided
    # points, which also keeps the pair list from growing with a large radius: it is never built where the rows
    # are dense), S_i comes from the pairs closer than the radius (strictly, as the query's distance_upper_bound);
    # rows beyond the cap, or all rows of a dense cloud, from the k-NN query as one sparse product.
    sample = points[np.linspace(0, n - 1, min(n, 512)).astype(np.int64)]
    if tree.query_ball_point(sample, radius, return_length=True).mean() - 1 < max_neighbours / 2:
        pairs = tree.query_pairs(np.nextafter(radius, 0), output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        count = 1 + np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
        sums = points + np.stack([np.bincount(i, weights=points[j, c], minlength=n)
                                  + np.bincount(j, weights=points[i, c], minlength=n) for c in range(3)], axis=1)
        capped = np.flatnonzero(count > max_neighbours)
    else:  # dense (e.g. the learned inputs' 6 voxels): most rows reach the cap, query them all
        count, sums, capped = np.zeros(n, np.int64), np.zeros((n, 3)), np.arange(n)
    if len(capped):
        _, idx = tree.query(points[capped], k=min(max_neighbours, n), distance_upper_bound=radius, workers=-1)
        found = idx.reshape(len(capped), -1) < n
        count[capped] = found.sum(1)
        rows = sparse.csr_matrix((np.ones(int(count[capped].sum())), idx.reshape(len(capped), -1)[found],
                                  np.r_[0, np.cumsum(count[capped])]), shape=(len(capped), n))
        sums[capped] = rows @ points
    side = np.einsum("ij,ij->i", sums - count[:, None] * points, normals)
    return normals * np.where(side < 0, -1.0, 1.0)[:, None]


def fpfh(points: np.ndarray, voxel_size: float, *, normal_radius: float | None = None,
         feature_radius=None, orient_radius: float | None = None, indices=None) -> np.ndarray:
    """FPFH descriptors (N, 33) float64 of ``points`` (N, 3), with Open3D.

    Normals from 30 neighbours within ``normal_radius`` (default 2 voxels), FPFH from 100 neighbours
    within ``feature_radius`` (default 5 voxels), the settings of PointDSC / SC2-PCR.  A sequence of radii
    gives (N, 33 * len) (the histograms side by side, one set of normals).  ``orient_radius``: orient the
    normals by :func:`orient_normals_by_curvature` within it first (rotation-invariant FPFH); None keeps
    Open3D's signs (the settings above).  ``indices``: (n,) int, describe only those points (their
    neighbourhoods still reach into every point): (n, 33 * len).
    """
    POSITIVE.check("orient_radius", orient_radius, optional=True)
    o3d = _open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius or 2 * voxel_size, max_nn=30))
    if orient_radius is not None:
        pcd.normals = o3d.utility.Vector3dVector(
            orient_normals_by_curvature(np.asarray(pcd.points), np.asarray(pcd.normals), orient_radius))
    radii = np.atleast_1d(feature_radius if feature_radius is not None else 5 * voxel_size)
    at_least("feature_radius", len(radii), 1, "radii")
    for r in radii:
        POSITIVE.check("feature_radius", float(r))
    extra = () if indices is None else (point_indices(indices, len(points), "indices").tolist(),)
    return np.concatenate([np.asarray(o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=float(r), max_nn=100), *extra).data).T for r in radii],
        axis=1)


def feature_points(source, target, voxel_size: float, min_points: int, what: str):
    """Both clouds checked and voxel-downsampled at ``voxel_size`` for a feature front end (:func:`feature_cloud`):
    (src (N', 3), tgt (M', 3))."""
    return (feature_cloud(source, voxel_size, min_points, what, "source"),
            feature_cloud(target, voxel_size, min_points, what, "target"))


def feature_cloud(cloud, voxel_size: float, min_points: int, what: str, name: str = "cloud") -> np.ndarray:
    """(N', 3) ``cloud`` checked (:func:`qreg3d.checks.as_points`) and voxel-downsampled at ``voxel_size`` for a
    feature front end ``what``.  ValueError naming the cloud ``name`` when fewer than ``min_points`` remain or
    when the voxel is far below the point spacing (the feature neighbourhoods, a few voxels wide, would be empty)."""
    down = voxel_downsample(as_points(cloud, name), voxel_size)
    at_least(name, len(down), min_points, f"point(s) after {voxel_size:g} voxel downsampling for {what} "
             "(empty cloud, or voxel size too large)")
    # Centroids of a sensible grid lie ~0.6-1 voxel apart; far more means the grid merged nothing.
    spacing = median_spacing(down)
    if voxel_size < spacing / 4:
        raise ValueError(f"voxel_size={voxel_size:g} is far below the {name} cloud's point spacing "
                         f"({spacing:.3g}): the feature neighbourhoods would be empty; use a voxel size of "
                         f"at least the spacing (e.g. 0.05 for indoor scans in metres, 0.3 for LiDAR)")
    return down


def keypoint_subset(n: int, max_keypoints: int | None) -> np.ndarray | None:
    """Indices of an evenly strided subset of ``max_keypoints`` of ``n`` voxel centroids (voxel-key order, so
    spread over the cloud), or None when ``n`` is within the cap (or there is none).  ValueError unless
    ``max_keypoints`` is None or an integer >= 1."""
    if max_keypoints is not None:
        POSITIVE_INT.check("max_keypoints", max_keypoints)
    if max_keypoints is None or n <= max_keypoints:
        return None
    return np.unique(np.linspace(0, n - 1, int(max_keypoints)).round().astype(np.int64))
