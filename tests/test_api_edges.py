"""Rough edges a new user hit in the Python API: each gives the right answer or a clear error."""
import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

import qreg3d
from qreg3d.lab.metrics import rotation_error


def _pair(seed=11, n=3000):
    rng = np.random.default_rng(seed)
    src = wavy_surface(rng, n, noise=0.001)
    R, t = random_rotation(rng, 30.0), np.array([0.1, 0.2, -0.1])
    tgt = src @ R.T + t
    idx = np.arange(0, n, 6)
    return src, tgt, np.c_[idx, idx], R


def test_every_point_duplicated_registers_like_the_original():
    src, tgt, corr, R = _pair()
    once = qreg3d.register(src, tgt, corr)
    twice = qreg3d.register(np.r_[src, src], np.r_[tgt, tgt], corr)
    assert twice.inlier_threshold == pytest.approx(once.inlier_threshold)
    assert rotation_error(twice.rotation, R) < 1.0 and twice.reliable


def test_all_points_identical_names_the_problem():
    pts = np.ones((200, 3))
    with pytest.raises(ValueError, match="no distinct points"):
        qreg3d.register(pts, pts, np.c_[np.arange(10), np.arange(10)])


@pytest.mark.parametrize("kwargs, exc, words", [
    ({"inlier_threshold": "0.1"}, TypeError, "inlier_threshold must be a number, got str"),
    ({"inlier_threshold": True}, TypeError, "inlier_threshold must be a number"),
    ({"seed": "a"}, TypeError, "seed must be an integer, got str"),
    ({"seed": 1.5}, TypeError, "seed must be an integer"),
    ({"k": "50"}, TypeError, "k must be an integer"),
])
def test_wrongly_typed_arguments_name_themselves(kwargs, exc, words):
    src, tgt, corr, _ = _pair()
    with pytest.raises(exc, match=words):
        qreg3d.register(src, tgt, corr, **kwargs)


def test_planar_cloud_says_what_to_do():
    rng = np.random.default_rng(23)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    res = qreg3d.register(plane, plane, np.c_[np.arange(100), np.arange(100)])
    assert not res.reliable and res.confidence == 0.0
    assert "planar" in res.message and "method='sc2pcr'" in res.message


def test_tiny_voxel_size_is_named_as_too_small():
    src, tgt, _, _ = _pair()
    with pytest.raises(ValueError, match="far below the source cloud's point spacing"):
        qreg3d.register_clouds(src, tgt, voxel_size=1e-6)


def test_readme_fpfh_recipe_gives_the_register_clouds_pose(shared_data):
    """The README's step-by-step recipe and register_clouds are the same computation."""
    pytest.importorskip("open3d")
    from qreg3d.data.threedmatch import load_fragment_pairs
    from qreg3d.preprocess import voxel_downsample

    pair = load_fragment_pairs(shared_data / "3dmatch", voxel_size=None)[0]
    v = 0.05
    src, tgt, corr, scores = qreg3d.frontend.fpfh_correspondences(pair.source, pair.target, voxel_size=v,
                                                                  orient_radius=3 * v)
    res = qreg3d.register(voxel_downsample(pair.source, v / 2), voxel_downsample(pair.target, v / 2),
                          (src[corr[:, 0]], tgt[corr[:, 1]]), scores=scores)
    direct = qreg3d.register_clouds(pair.source, pair.target, voxel_size=v)
    np.testing.assert_array_equal(res.transformation, direct.transformation)


def test_results_print_short_and_are_read_only():
    src, tgt, corr, _ = _pair()
    res = qreg3d.register(src, tgt, corr)
    text = repr(res)
    assert text.startswith("RegistrationResult(method='qreg', fitness=") and "confidence=" in text
    assert "array" not in text and len(text) < 200
    with pytest.raises(AttributeError):
        res.method = "other"


def test_problem_and_estimate_print_without_their_arrays():
    from scipy.spatial import cKDTree

    from qreg3d.estimators import Estimate, Problem

    src, tgt, corr, _ = _pair()
    pb = Problem(source=src, target=tgt, p=src[corr[:, 0]], q=tgt[corr[:, 1]], scores=None, threshold=0.1, k=50,
                 seed=0, source_tree=cKDTree(src), target_tree=cKDTree(tgt))
    assert repr(pb) == ("Problem(K=500, source=3000 points, target=3000 points, threshold=0.1, k=50, seed=0, "
                        "scores=none)")
    assert repr(Estimate(R=np.eye(3), t=np.zeros(3), num_hypotheses=4)) == (
        "Estimate(num_hypotheses=4, hypotheses=none, residuals=none, message='')")


@pytest.mark.parametrize("shape", [(3000, 33), (500, 5)])
def test_feature_nearest_neighbours_are_ckdtree_s_bit_for_bit(shape, monkeypatch):
    """faiss proposes, float64 decides: the same indices and distances as cKDTree, exact ties included."""
    from scipy.spatial import cKDTree

    from qreg3d.frontend import nearest_neighbours

    monkeypatch.setattr(qreg3d.frontend.knn, "_FAISS_MIN_PAIRS", 0)  # the faiss path even for these small sets
    pytest.importorskip("faiss")
    rng = np.random.default_rng(5)
    a, b = rng.gamma(0.5, 20.0, shape), rng.gamma(0.5, 20.0, (shape[0] + 17, shape[1]))
    a[::7], b[::5] = 0.0, 0.0  # all-zero descriptors (isolated points): many exact ties
    a[1::9] = b[3::7][:len(a[1::9])]  # exact duplicates: distance 0 to one point
    coarse = rng.integers(0, 3, (400, shape[1])).astype(float)  # small integers: ties everywhere
    for q, d in ((a, b), (b, a), (coarse, coarse[::-1].copy())):
        dist, idx = nearest_neighbours(q, d)
        ref_d, ref_i = cKDTree(d).query(q)
        np.testing.assert_array_equal(idx, ref_i)
        np.testing.assert_array_equal(dist, ref_d)


def test_fpfh_at_a_keypoint_subset_is_the_full_descriptor_there():
    pytest.importorskip("open3d")
    from qreg3d.frontend import fpfh, keypoint_subset

    src, _, _, _ = _pair()
    keep = keypoint_subset(len(src), 700)
    assert len(keep) == 700 and keep[0] == 0 and keep[-1] == len(src) - 1
    assert keypoint_subset(len(src), None) is None and keypoint_subset(len(src), len(src)) is None
    np.testing.assert_array_equal(fpfh(src, 0.05, indices=keep), fpfh(src, 0.05)[keep])


def test_capped_keypoints_index_the_downsampled_clouds():
    pytest.importorskip("open3d")
    src, tgt, _, R = _pair()
    s, t, corr, _ = qreg3d.frontend.fpfh_correspondences(src, tgt, 0.05, max_keypoints=400)
    full = qreg3d.frontend.fpfh_correspondences(src, tgt, 0.05)
    assert len(s) > 400 and corr[:, 0].max() < len(s) and corr[:, 1].max() < len(t)
    assert 0 < len(corr) < len(full[2])
    res = qreg3d.register(s, t, (s[corr[:, 0]], t[corr[:, 1]]))
    assert rotation_error(res.rotation, R) < 2.0  # the subset's matches still register


def test_match_clouds_is_the_front_end_of_register_clouds():
    pytest.importorskip("open3d")
    src, tgt, _, R = _pair()
    m = qreg3d.frontend.match_clouds(src, tgt, 0.05)
    assert m.p.shape == m.q.shape == (len(m), 3) and m.scores.shape == (len(m),) and m.features == "fpfh"
    assert repr(m).startswith(f"Matches(fpfh, K={len(m)},")
    res = qreg3d.register(m.dense_source, m.dense_target, (m.p, m.q), scores=m.scores)
    direct = qreg3d.register_clouds(src, tgt, voxel_size=0.05)
    np.testing.assert_array_equal(res.transformation, direct.transformation)
    assert direct.diagnostics["num_matches"] == len(m) and set(direct.timings) >= {"features", "total"}
    with pytest.raises(ValueError, match="unknown features 'shot'"):
        qreg3d.frontend.match_clouds(src, tgt, 0.05, features="shot")
    with pytest.raises(ValueError, match="checkpoint: only with features='learned'"):
        qreg3d.frontend.match_clouds(src, tgt, 0.05, checkpoint="x.pt")
    for bad in (0, -1.0, float("nan"), "3"):
        with pytest.raises(ValueError, match="orient_voxels must be a number > 0 or None"):
            qreg3d.frontend.match_clouds(src, tgt, 0.05, orient_voxels=bad)
        with pytest.raises(ValueError, match="orient_radius must be a number > 0 or None"):
            qreg3d.frontend.fpfh_correspondences(src, tgt, 0.05, orient_radius=bad)


def test_match_features_ratio_test_keeps_only_distinct_nearest_neighbours():
    """Lowe's ratio test (``ratio=``): a's nearest neighbour in b is kept only if it is closer than ratio x the
    second nearest; with ``mutual`` both filters apply; no ratio (the default) is today's matching."""
    fa = np.array([[0.0, 0.0], [1.0, 0.0], [8.0, 8.0], [0.3, 0.0]])
    fb = np.array([[0.1, 0.0], [1.0, 0.45], [1.0, -0.48], [9.0, 9.0]])
    match = qreg3d.frontend.match_features
    np.testing.assert_array_equal(match(fa, fb, mutual=False)[0], [[0, 0], [1, 1], [2, 3], [3, 0]])
    ratio, scores = match(fa, fb, mutual=False, ratio=0.9)
    np.testing.assert_array_equal(ratio, [[0, 0], [2, 3], [3, 0]])  # 1: 0.45 is not below 0.9 x 0.48
    assert scores.shape == (3,) and (scores > 0).all()
    np.testing.assert_array_equal(match(fa, fb)[0], [[0, 0], [1, 1], [2, 3]])  # default: mutual, no ratio
    np.testing.assert_array_equal(match(fa, fb, ratio=0.9)[0], [[0, 0], [2, 3]])  # both filters
    for bad in (0, 1.5, -0.1, "0.9", True):
        with pytest.raises(ValueError, match=r"ratio must be a number in \(0, 1\] or None"):
            qreg3d.frontend.match_features(fa, fb, ratio=bad)
    with pytest.raises(ValueError, match="ratio: only with features='fpfh'"):
        qreg3d.frontend.match_clouds(fa, fb, 0.05, features="learned", ratio=0.9)


def test_match_features_top_k_keeps_the_k_nearest_of_each_point():
    """``top_k=2``: every point of a with its two nearest descriptors of b, nearest first (one-way only)."""
    fa = np.array([[0.0, 0.0], [1.0, 0.0], [8.0, 8.0]])
    fb = np.array([[0.1, 0.0], [1.0, 0.45], [1.0, -0.48], [9.0, 9.0]])
    match = qreg3d.frontend.match_features
    corr, scores = match(fa, fb, mutual=False, top_k=2)
    np.testing.assert_array_equal(corr, [[0, 0], [0, 1], [1, 1], [1, 2], [2, 3], [2, 1]])
    assert scores.shape == (6,) and scores[0] > scores[1] and scores[2] > scores[3]
    np.testing.assert_array_equal(match(fa, fb, mutual=False, top_k=1)[0], match(fa, fb, mutual=False)[0])
    with pytest.raises(ValueError, match="pass mutual=False"):
        match(fa, fb, top_k=2)
    with pytest.raises(ValueError, match="do not combine"):
        match(fa, fb, mutual=False, top_k=2, ratio=0.9)
    for bad in (0, 1.5, "2", True):
        with pytest.raises(ValueError, match="top_k must be an integer >= 1"):
            match(fa, fb, mutual=False, top_k=bad)
    with pytest.raises(ValueError, match="top_k: only with features='fpfh'"):
        qreg3d.frontend.match_clouds(fa, fb, 0.05, features="learned", top_k=2)


def test_a_file_path_instead_of_points_says_to_read_it(tmp_path):
    from pathlib import Path

    for path in ("scan.ply", Path(tmp_path) / "scan.ply"):
        with pytest.raises(TypeError, match=r"source: got the path .*scan\.ply.*qreg3d\.read_points\(path\)"):
            qreg3d.register_clouds(path, np.zeros((100, 3)), voxel_size=0.05)
