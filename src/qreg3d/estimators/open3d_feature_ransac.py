"""Open3D's FPFH feature-matching RANSAC on raw scans (``open3d-feature-ransac``), as its tutorial runs it.

Open3D 0.20's global-registration tutorial (``docs/jupyter/pipelines/global_registration.ipynb``,
``preprocess_point_cloud`` + ``execute_global_registration``), step for step:

* ``pcd.voxel_down_sample(voxel)``; normals from ``KDTreeSearchParamHybrid(radius=2 voxel, max_nn=30)``;
  FPFH from ``KDTreeSearchParamHybrid(radius=5 voxel, max_nn=100)`` (Open3D's normal signs, no orientation);
* ``registration_ransac_based_on_feature_matching(src, tgt, f_src, f_tgt, mutual_filter, 1.5 voxel,
  TransformationEstimationPointToPoint(False), 3, [CorrespondenceCheckerBasedOnEdgeLength(0.9),
  CorrespondenceCheckerBasedOnDistance(1.5 voxel)], RANSACConvergenceCriteria(100000, 0.999))``, with the
  tutorial's ``mutual_filter=True`` (its example script ``registration_ransac.py`` defaults to False, a flag).

The matching is part of the method, so ``qreg3d bench --correspondences raw`` calls
:meth:`Open3DFeatureRANSAC.register_clouds`.  Given correspondences (``qreg3d.register(...,
method="open3d-feature-ransac")``), :meth:`~Open3DFeatureRANSAC.estimate` runs what Open3D runs after its own
matching, ``registration_ransac_based_on_correspondence`` with the same checkers and criteria
(:func:`.open3d_ransac.open3d_ransac_pose`, threshold = qreg3d's inlier threshold): ``open3d-ransac`` with the
tutorial's 100 000-iteration cap.  Why and measurements: docs/peers.md.

All poses map source to target: ``x_target = R x_source + t``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..checks import POSITIVE, Checked, at_least
from .base import Estimate, Problem, RawScanResult, raw_scan_points
from .open3d_ransac import EDGE_LENGTH_RATIO, Open3DRANSACOptions, open3d_ransac_estimate

# The tutorial's multiples of the voxel: normal radius, FPFH radius, RANSAC distance threshold.
NORMAL_RADIUS_VOXELS, FEATURE_RADIUS_VOXELS, THRESHOLD_VOXELS = 2.0, 5.0, 1.5
NORMAL_MAX_NN, FEATURE_MAX_NN = 30, 100  # the tutorial's KDTreeSearchParamHybrid max_nn


@dataclass
class Open3DFeatureRANSACOptions(Checked):
    """Options of ``open3d-feature-ransac`` (defaults: the tutorial's).

    Attributes:
        iterations: ``RANSACConvergenceCriteria`` max_iteration (100 000).  confidence: its confidence (0.999).
        mutual_filter: raw scans: keep only mutual FPFH nearest neighbours (True, the tutorial's call).
        seed: raw scans: ``o3d.utility.random.seed`` before the RANSAC (Open3D runs its iterations in parallel,
            so the pose is reproducible in accuracy, not bit for bit; docs/peers.md).  Given correspondences use
            ``register``'s seed and ignore ``mutual_filter`` (the matches are given).
    """

    iterations: int = 100_000
    confidence: float = 0.999
    mutual_filter: bool = True
    seed: int = 0

    CHECKS = Open3DRANSACOptions.CHECKS


Open3DFeatureRANSACResult = RawScanResult  # register_clouds' result type, shared with kiss-matcher


def _open3d():
    try:
        import open3d as o3d
    except (ImportError, OSError) as e:
        raise ImportError("open3d-feature-ransac needs Open3D: pip install 'qreg3d[open3d]' (open3d-cpu; on Linux "
                          f"it needs the system library libusb-1.0-0) [{e}]") from e
    return o3d


def _preprocess(o3d, points: np.ndarray, voxel: float):
    """The tutorial's ``preprocess_point_cloud``: (downsampled PointCloud with normals, its FPFH Feature)."""
    down = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_VOXELS * voxel,
                                                               max_nn=NORMAL_MAX_NN))
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=FEATURE_RADIUS_VOXELS * voxel, max_nn=FEATURE_MAX_NN))
    return down, feature


def open3d_feature_ransac(source, target, voxel_size: float,
                          options: Open3DFeatureRANSACOptions | None = None) -> RawScanResult:
    """Raw scans source (N, 3) -> target (M, 3) (array-likes, float64) registered by the tutorial's recipe at
    ``voxel_size`` (> 0, units of the clouds): see the module docstring.

    Returns: :class:`~qreg3d.estimators.base.RawScanResult`; timings "features" (downsampling, normals and FPFH of
    both clouds), "ransac", "total"; ``reliable``: Open3D found a pose that passed its checkers (fitness > 0; it
    has no confidence measure); diagnostics: Open3D's fitness, inlier RMSE and inlier count, the downsampled sizes,
    the voxel, the threshold, ``mutual_filter``.
    """
    options = options or Open3DFeatureRANSACOptions()
    POSITIVE.check("voxel_size", voxel_size)
    source, target = raw_scan_points(source, "source"), raw_scan_points(target, "target")
    o3d = _open3d()
    reg = o3d.pipelines.registration
    start = time.perf_counter()
    (src, f_src), (tgt, f_tgt) = _preprocess(o3d, source, voxel_size), _preprocess(o3d, target, voxel_size)
    for cloud, side in ((src, "source"), (tgt, "target")):
        at_least(side, len(cloud.points), 3, f"point(s) after {voxel_size:g} voxel downsampling for "
                 "open3d-feature-ransac (voxel size too large?)")
    t_features = time.perf_counter() - start
    threshold = THRESHOLD_VOXELS * float(voxel_size)
    o3d.utility.random.seed(int(options.seed))
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, f_src, f_tgt, bool(options.mutual_filter), threshold,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(EDGE_LENGTH_RATIO),
         reg.CorrespondenceCheckerBasedOnDistance(threshold)],
        reg.RANSACConvergenceCriteria(int(options.iterations), float(options.confidence)))
    total = time.perf_counter() - start
    reliable = res.fitness > 0
    diagnostics = {"open3d_fitness": float(res.fitness), "open3d_inlier_rmse": float(res.inlier_rmse),
                   "open3d_inliers": len(res.correspondence_set), "num_source_points": len(src.points),
                   "num_target_points": len(tgt.points), "voxel_size": float(voxel_size),
                   "threshold": threshold, "mutual_filter": bool(options.mutual_filter)}
    return RawScanResult(
        np.array(res.transformation, dtype=np.float64),
        {"features": t_features, "ransac": total - t_features, "total": total}, "open3d-feature-ransac",
        reliable=bool(reliable),
        message="" if reliable else "Open3D's RANSAC found no pose that passed its checkers",
        diagnostics=diagnostics)


class Open3DFeatureRANSAC:
    """Open3D 0.20's FPFH feature-matching RANSAC, its tutorial's recipe: raw scans (``register_clouds``,
    ``--correspondences raw``), or its RANSAC alone on given matches (``estimate``)."""

    Options = Open3DFeatureRANSACOptions
    min_correspondences = 3

    def __init__(self, name: str = "open3d-feature-ransac"):
        self.name = name

    def estimate(self, problem: Problem, options: Open3DFeatureRANSACOptions) -> Estimate:
        """Given matches p -> q: the RANSAC that ``registration_ransac_based_on_feature_matching`` runs after its
        matching (the correspondence twin, same checkers and criteria), inlier distance ``problem.threshold``."""
        return open3d_ransac_estimate(problem, options.iterations, options.confidence, self.name,
                                      given_correspondences=True)

    def register_clouds(self, source, target, voxel_size: float,
                        options: Open3DFeatureRANSACOptions) -> RawScanResult:
        """Raw scans -> pose (``qreg3d bench --correspondences raw``): :func:`open3d_feature_ransac`."""
        return open3d_feature_ransac(source, target, voxel_size, options)

__all__ = ["FEATURE_MAX_NN", "FEATURE_RADIUS_VOXELS", "NORMAL_MAX_NN", "NORMAL_RADIUS_VOXELS", "Open3DFeatureRANSAC",
           "Open3DFeatureRANSACOptions", "Open3DFeatureRANSACResult", "THRESHOLD_VOXELS", "open3d_feature_ransac"]
