"""SC2-PCR estimator (qreg3d.estimators.sc2pcr): compatibility matrices, seeds, accuracy, determinism, scale."""
import dataclasses

import numpy as np
import pytest
from conftest import random_rotation

import qreg3d
from qreg3d.data.synthetic import correspondences_from_ground_truth, scan_pair
from qreg3d.estimators.sc2pcr import (SC2PCR, SC2PCROptions, compatibility_matrix, pick_seeds,
                                      second_order_compatibility)
from qreg3d.lab.metrics import rotation_error


@pytest.fixture(autouse=True)
def sc2pcr_registered(monkeypatch):
    """Register the estimator for these tests (independently of the registry line in estimators/__init__)."""
    monkeypatch.setitem(qreg3d.estimators.ESTIMATORS, "sc2pcr", SC2PCR())


def random_problem(K, inlier_ratio, seed=0, noise=0.005):
    """Uniform points in a 2 m cube, a random rigid motion, the first K * inlier_ratio rows true matches."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1, 1, (max(K, 200), 3))
    R, t = random_rotation(rng), rng.normal(size=3)
    tgt = src @ R.T + t + rng.normal(scale=noise, size=src.shape)
    n = int(round(K * inlier_ratio))
    corr = np.c_[np.arange(K), np.arange(K)]
    corr[n:, 1] = rng.integers(0, len(src), K - n)
    return src, tgt, corr, R, t, n


def test_compatibility_matrices_on_hand_made_example():
    # 0, 1, 2: identical in both clouds.  3: q3 = (-1, 0, 0) keeps |.-q0| = 1 and |.-q2| = sqrt 2 but not
    # |.-q1| (2 vs sqrt 2).  4: far apart in the two clouds, compatible with none.
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]], float)
    q = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [9, 9, 9]], float)
    C = compatibility_matrix(p, q, 0.1)
    C_hand = [[0, 1, 1, 1, 0],
              [1, 0, 1, 0, 0],
              [1, 1, 0, 1, 0],
              [1, 0, 1, 0, 0],
              [0, 0, 0, 0, 0]]
    assert C.dtype == np.float32
    np.testing.assert_array_equal(C, C_hand)
    # SC2_ij = C_ij * #common compatible neighbours: (0, 2) share {1, 3}; (1, 3) share {0, 2} but C_13 = 0.
    SC2_hand = [[0, 1, 2, 1, 0],
                [1, 0, 1, 0, 0],
                [2, 1, 0, 1, 0],
                [1, 0, 1, 0, 0],
                [0, 0, 0, 0, 0]]
    np.testing.assert_array_equal(second_order_compatibility(C), SC2_hand)
    np.testing.assert_array_equal(second_order_compatibility(C, np.array([2, 4])), np.array(SC2_hand)[[2, 4]])
    # a looser threshold admits (1, 3): | sqrt 2 - 2 | = 0.59
    assert compatibility_matrix(p, q, 0.6)[1, 3] == 1


def test_seed_nms_keeps_local_maxima_first():
    p = np.array([[0, 0, 0], [0.05, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    score = np.array([0.5, 0.9, 0.2, 0.2])
    seeds, n_max = pick_seeds(p, score, radius=0.1, num=4)
    # 0 is suppressed by its neighbour 1; 2 and 3 tie and are isolated; suppressed ones come last
    assert n_max == 3 and seeds.tolist() == [1, 2, 3, 0]


def test_easy_random_problem():
    src, tgt, corr, R, t, n = random_problem(500, 0.3)
    res = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03)
    assert rotation_error(res.rotation, R) < 1.0
    assert np.linalg.norm(res.translation - t) < 0.02
    assert res.reliable and res.method == "sc2pcr"
    assert len(set(res.inliers.tolist()) & set(range(n))) >= 0.95 * n
    d = res.diagnostics
    assert res.num_hypotheses == d["num_seeds"] == 50
    assert {"compatibility", "seeds", "sc2", "consensus", "scoring", "refinement"} <= set(res.timings)


def test_structured_scans_at_5_percent_inliers():
    pair = scan_pair("room", overlap=0.5, seed=0)
    corr, is_inlier = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 2000, 0.05)
    res = qreg3d.register(pair.source, pair.target, corr, method="sc2pcr")
    T = pair.transformation
    assert rotation_error(res.rotation, T[:3, :3]) < 1.0
    assert np.linalg.norm(res.translation - T[:3, 3]) < 2 * res.inlier_threshold
    assert is_inlier[res.inliers].sum() >= 90  # of the 100 true matches


def test_same_input_gives_bit_identical_output():
    src, tgt, corr, *_ = random_problem(800, 0.1, seed=3)
    a = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03)
    b = qreg3d.register(src.copy(), tgt.copy(), corr.copy(), method="sc2pcr", inlier_threshold=0.03)
    np.testing.assert_array_equal(a.transformation, b.transformation)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    assert a.diagnostics == b.diagnostics


def test_defaults():
    defaults = {f.name: f.default for f in dataclasses.fields(SC2PCROptions)}
    assert defaults == dict(compatibility_threshold=None, nms_radius=None, seed_ratio=0.1, k1=30, k2=20,
                            power_iterations=10, refine_iterations=20)
    src, tgt, corr, *_ = random_problem(730, 0.3, seed=1)
    res = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03)
    d = res.diagnostics
    assert d["num_seeds"] == res.num_hypotheses == 73  # int(0.1 K)
    assert d["compatibility_threshold"] == d["nms_radius"] == res.inlier_threshold == 0.03
    res = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03, compatibility_threshold=0.05,
                          nms_radius=0.01, seed_ratio=0.05)
    d = res.diagnostics
    assert d["compatibility_threshold"] == 0.05 and d["nms_radius"] == 0.01 and d["num_seeds"] == 36


def test_few_correspondences_and_bad_options():
    src, tgt, corr, R, _, _ = random_problem(12, 1.0, seed=2, noise=0.0)
    res = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03)  # K < k2 < k1
    assert rotation_error(res.rotation, R) < 1e-3 and res.diagnostics["num_seeds"] == 1
    with pytest.raises(ValueError, match=r"k1 \(at least k2\) must be an integer >= 20, got 10"):
        qreg3d.register(src, tgt, corr, method="sc2pcr", k1=10, k2=20)
    with pytest.raises(TypeError, match="no option"):
        qreg3d.register(src, tgt, corr, method="sc2pcr", ratio=0.2)


def test_5000_correspondences_in_a_few_seconds():
    src, tgt, corr, R, t, _ = random_problem(5000, 0.05, seed=4)
    res = qreg3d.register(src, tgt, corr, method="sc2pcr", inlier_threshold=0.03)
    assert rotation_error(res.rotation, R) < 1.0
    assert res.diagnostics["num_seeds"] == 500
    assert res.timings["total"] < 10.0  # about 1.2 s on 2 CPU cores (module docstring)
