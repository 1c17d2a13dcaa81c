"""End-to-end registration on built-in synthetic scans and on a real 3DMatch pair."""
import numpy as np
import pytest

import qreg3d
from qreg3d.data.synthetic import correspondences_from_ground_truth, scan_pair
from qreg3d.lab.metrics import pose_errors


@pytest.mark.parametrize("kind, overlap, seed", [("room", 0.5, 0), ("room", 0.3, 1), ("objects", 0.6, 2)])
def test_synthetic_scans_with_95_percent_outliers(kind, overlap, seed):
    pair = scan_pair(kind, overlap=overlap, seed=seed)
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 2000, 0.05, seed=seed)
    res = qreg3d.register(pair.source, pair.target, corr)
    e = pose_errors(res.transformation, pair.transformation, pair.source)
    assert e["rre"] < 1.0 and e["rte"] < 2 * pair.voxel_size, e
    assert res.reliable


@pytest.mark.open3d
def test_open3d_point_clouds_are_accepted():
    o3d = pytest.importorskip("open3d")
    pair = scan_pair("room", overlap=0.6, seed=3)
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 1000, 0.1, seed=3)
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.source))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.target))
    res = qreg3d.register(a, b, corr)
    np.testing.assert_array_equal(res.transformation, qreg3d.register(pair.source, pair.target, corr).transformation)


def test_real_3dmatch_pair_at_one_percent_inliers(shared_data):
    from qreg3d.data.threedmatch import load_fragment_pairs

    pair = next(p for p in load_fragment_pairs(shared_data / "3dmatch") if p.name.endswith("/0-6"))
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 5000, 0.01,
                                                seed=0, match_radius=0.025)
    res = qreg3d.register(pair.source, pair.target, corr)
    spacing = max(qreg3d.api.median_spacing(pair.source), qreg3d.api.median_spacing(pair.target))
    assert 0.01 < spacing < 0.025  # voxel centroids of a 2.5 cm grid
    assert res.inlier_threshold == pytest.approx(qreg3d.api.THRESHOLD_SPACINGS * spacing)  # default rule
    e = pose_errors(res.transformation, pair.transformation, pair.source)
    assert e["rmse"] < 0.2 and e["rre"] < 5, e  # registration recall criterion, and a tight rotation


@pytest.mark.open3d
def test_fpfh_correspondences_on_a_real_pair(shared_data):
    pytest.importorskip("open3d")
    from qreg3d.data.threedmatch import load_fragment_pairs

    pair = next(p for p in load_fragment_pairs(shared_data / "3dmatch") if p.name.endswith("/0-6"))
    src, tgt, corr, scores = qreg3d.frontend.fpfh_correspondences(pair.source, pair.target, 0.05)
    assert corr.dtype == np.int64 and corr.shape[1] == 2 and len(corr) == len(scores) > 500
    assert corr[:, 0].max() < len(src) and corr[:, 1].max() < len(tgt)
    assert ((0 < scores) & (scores <= 1)).all()
    res = qreg3d.register(pair.source, pair.target, (src[corr[:, 0]], tgt[corr[:, 1]]), scores=scores)
    assert pose_errors(res.transformation, pair.transformation, pair.source)["rmse"] < 0.2


@pytest.mark.open3d
def test_wrong_fpfh_pose_is_flagged(shared_data):
    """On 3DLoMatch (0, 34) FPFH holds 3 true matches of 568: the pose is wrong and must say so."""
    pytest.importorskip("open3d")
    from qreg3d.data.threedmatch import load_fragment_pairs

    pair = next(p for p in load_fragment_pairs(shared_data / "3dmatch") if p.name.endswith("/0-34"))
    src, tgt, corr, _ = qreg3d.frontend.fpfh_correspondences(pair.source, pair.target, 0.05)
    res = qreg3d.register(pair.source, pair.target, (src[corr[:, 0]], tgt[corr[:, 1]]), inlier_threshold=0.075)
    assert pose_errors(res.transformation, pair.transformation, pair.source)["rmse"] > 0.2
    assert not res.reliable and "low confidence" in res.message and res.confidence < 0.5
