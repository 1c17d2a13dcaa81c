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
from dataclasses import dataclass, field

import numpy as np

from .base import Estimate, Problem
from .open3d_ransac import EDGE_LENGTH_RATIO, open3d_ransac_pose

# The tutorial's multiples of the voxel: normal radius, FPFH radius, RANSAC distance threshold.
NORMAL_RADIUS_VOXELS, FEATURE_RADIUS_VOXELS, THRESHOLD_VOXELS = 2.0, 5.0, 1.5
NORMAL_MAX_NN, FEATURE_MAX_NN = 30, 100  # the tutorial's KDTreeSearchParamHybrid max_nn


@dataclass
class Open3DFeatureRANSACOptions:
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


@dataclass
class Open3DFeatureRANSACResult:
    """What :meth:`Open3DFeatureRANSAC.register_clouds` returns: the fields of
    :class:`~qreg3d.api.RegistrationResult` a scan-to-scan peer has (same names and meanings).

    Attributes:
        transformation: (4, 4) float64 source -> target.  timings: stage -> seconds ("features": downsampling,
            normals and FPFH of both clouds; "ransac"; "total").  reliable: Open3D found a pose that passed its
            checkers (fitness > 0; Open3D has no confidence measure); ``message`` says why when False.
        diagnostics: Open3D's fitness and inlier RMSE, its inlier count, the downsampled sizes, the voxel.
    """

    transformation: np.ndarray
    timings: dict
    method: str = "open3d-feature-ransac"
    reliable: bool = True
    message: str = ""
    diagnostics: dict = field(default_factory=dict)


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


def _points(x, side: str) -> np.ndarray:
    """(N, 3) float64 finite points (qreg3d.checks imports the estimators, so its as_points cannot be used here)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
        raise ValueError(f"{side}: expected a non-empty (N, 3) array of points, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{side}: contains NaN or infinite coordinates")
    return x


def open3d_feature_ransac(source, target, voxel_size: float,
                          options: Open3DFeatureRANSACOptions | None = None) -> Open3DFeatureRANSACResult:
    """Raw scans source (N, 3) -> target (M, 3) (array-likes, float64) registered by the tutorial's recipe at
    ``voxel_size`` (> 0, units of the clouds): see the module docstring."""
    options = options or Open3DFeatureRANSACOptions()
    if not (isinstance(voxel_size, (int, float)) and np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number, got {voxel_size!r}")
    if int(options.iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {options.iterations}")
    if not 0 < float(options.confidence) < 1:
        raise ValueError(f"confidence must be in (0, 1), got {options.confidence}")
    source, target = _points(source, "source"), _points(target, "target")
    o3d = _open3d()
    reg = o3d.pipelines.registration
    start = time.perf_counter()
    (src, f_src), (tgt, f_tgt) = _preprocess(o3d, source, voxel_size), _preprocess(o3d, target, voxel_size)
    for cloud, side in ((src, "source"), (tgt, "target")):
        if len(cloud.points) < 3:
            raise ValueError(f"{side}: {len(cloud.points)} point(s) after {voxel_size:g} voxel downsampling; "
                             "open3d-feature-ransac needs at least 3 (voxel size too large?)")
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
    return Open3DFeatureRANSACResult(
        np.array(res.transformation, dtype=np.float64),
        {"features": t_features, "ransac": total - t_features, "total": total}, reliable=bool(reliable),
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
        t0 = time.perf_counter()
        T, res = open3d_ransac_pose(problem.p, problem.q, problem.threshold, options.iterations,
                                    options.confidence, problem.seed, self.name)
        timings = {"open3d_ransac": time.perf_counter() - t0}
        diagnostics = {"open3d_fitness": float(res.fitness), "open3d_inlier_rmse": float(res.inlier_rmse),
                       "given_correspondences": True}
        return Estimate(T[:3, :3], T[:3, 3], int(options.iterations), timings, diagnostics)

    def register_clouds(self, source, target, voxel_size: float,
                        options: Open3DFeatureRANSACOptions) -> Open3DFeatureRANSACResult:
        """Raw scans -> pose (``qreg3d bench --correspondences raw``): :func:`open3d_feature_ransac`."""
        return open3d_feature_ransac(source, target, voxel_size, options)

__all__ = ["FEATURE_MAX_NN", "FEATURE_RADIUS_VOXELS", "NORMAL_MAX_NN", "NORMAL_RADIUS_VOXELS", "Open3DFeatureRANSAC",
           "Open3DFeatureRANSACOptions", "Open3DFeatureRANSACResult", "THRESHOLD_VOXELS", "open3d_feature_ransac"]
