"""Raw scans -> putative matches: keypoints and FPFH descriptors (:mod:`.descriptors`, Open3D), exact
feature-space nearest neighbours (:mod:`.knn`), matching (:mod:`.matching`), and :func:`match_clouds`
(:mod:`.clouds`), the front end of ``register_clouds``.  The learned matcher is :mod:`.learned` (torch)."""
from .clouds import FEATURES, KEYPOINT_CAP, ORIENT_VOXELS, Matches, PreparedCloud, match_clouds, prepare_cloud
from .descriptors import feature_points, fpfh, keypoint_subset, orient_normals_by_curvature
from .knn import nearest_neighbours
from .matching import MAX_KEYPOINTS, MIN_FEATURE_POINTS, fpfh_correspondences, match_features

__all__ = ["FEATURES", "KEYPOINT_CAP", "MAX_KEYPOINTS", "ORIENT_VOXELS", "MIN_FEATURE_POINTS", "Matches",
           "PreparedCloud", "prepare_cloud", "feature_points", "fpfh", "fpfh_correspondences", "keypoint_subset", "match_clouds", "match_features",
           "nearest_neighbours", "orient_normals_by_curvature"]
