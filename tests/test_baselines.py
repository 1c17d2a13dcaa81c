"""Baseline estimators: RANSAC variants, RL, weighted Kabsch, RANSAC + ICP, and the peers Open3D RANSAC (its
tutorial's recipe) and KISS-Matcher."""
import importlib.util

import numpy as np
import pytest
from conftest import random_rotation

import qreg3d
import qreg3d.estimators
from qreg3d.data.synthetic import correspondences_from_ground_truth, scan_pair
from qreg3d.estimators.classic import ICP, WeightedKabsch
from qreg3d.estimators.kiss_matcher import KISSMatcherEstimator, kiss_matcher_register_clouds
from qreg3d.estimators.open3d_ransac import EDGE_LENGTH_RATIO, Open3DRANSAC
from qreg3d.estimators.ransac import RANSAC, RL
from qreg3d.lab.metrics import rotation_error

BASELINES = {
    "ransac": RANSAC("ransac"),
    "ransac-1k": RANSAC("ransac-1k", default_iterations=1000),
    "ransac-50k": RANSAC("ransac-50k", default_iterations=50_000),
    "rl": RL("rl"),
    "open3d-ransac": Open3DRANSAC("open3d-ransac"),
    "open3d-ransac-1k": Open3DRANSAC("open3d-ransac-1k", default_iterations=1000),
    "open3d-ransac-50k": Open3DRANSAC("open3d-ransac-50k", default_iterations=50_000),
    "kiss-matcher": KISSMatcherEstimator("kiss-matcher"),
    "wk": WeightedKabsch("wk"),
    "icp": ICP("icp"),
}
try:
    import open3d  # noqa: F401

    HAS_OPEN3D = True
except (ImportError, OSError):  # absent, or installed without libusb-1.0-0
    HAS_OPEN3D = False
needs_open3d = pytest.mark.skipif(not HAS_OPEN3D, reason="open3d not importable")
HAS_KISS = importlib.util.find_spec("kiss_matcher") is not None
needs_kiss = pytest.mark.skipif(not HAS_KISS, reason='kiss_matcher not installed (pip install "qreg3d[kiss]")')


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    for name, est in BASELINES.items():
        monkeypatch.setitem(qreg3d.estimators.ESTIMATORS, name, est)


def make_easy(inlier_ratio, seed=3, n=3000, K=500, noise=1e-3):
    """Random points in a 2 m cube, a random pose, K index correspondences of which a share are true."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1, 1, (n, 3))
    R, t = random_rotation(rng), np.array([0.4, -0.3, 1.2])
    tgt = src @ R.T + t + rng.normal(scale=noise, size=src.shape)
    corr = np.c_[rng.choice(n, K, replace=False), np.zeros(K, np.int64)]
    corr[:, 1] = corr[:, 0]
    n_out = K - int(round(K * inlier_ratio))
    corr[:n_out, 1] = rng.integers(0, n, n_out)
    return src, tgt, corr, R, t


@pytest.fixture(scope="module")
def easy():
    return make_easy(0.5)


@pytest.fixture(scope="module")
def room():
    pair = scan_pair("room", overlap=0.6, seed=0)
    return pair, pair.transformation[:3, :3], pair.transformation[:3, 3]


def run(data, method, **kw):
    src, tgt, corr = data[:3]
    return qreg3d.register(src, tgt, corr, method=method, **{"inlier_threshold": 0.01, **kw})


@pytest.mark.parametrize("method", [
    "ransac", "ransac-1k", "ransac-50k", "rl", *(pytest.param(m, marks=needs_open3d) for m in
                                                 ("open3d-ransac", "open3d-ransac-1k", "open3d-ransac-50k")),
    pytest.param("kiss-matcher", marks=needs_kiss)])
def test_sampling_estimators_find_easy_pose(easy, method):
    res = run(easy, method)
    R, t = easy[3:]
    assert rotation_error(res.rotation, R) < 1.0
    assert np.linalg.norm(res.translation - t) < 0.01
    assert res.reliable and res.method == method and res.num_inliers >= 240
    assert res.num_hypotheses > 0 and all(v >= 0 for v in res.timings.values())


def test_weighted_kabsch_on_clean_noisy_matches():
    data = make_easy(1.0)
    res = run(data, "wk")
    assert rotation_error(res.rotation, data[3]) < 0.1 and np.linalg.norm(res.translation - data[4]) < 1e-3
    assert res.num_hypotheses == 1 and res.diagnostics["weighted"] is False
    # scores act as weights: zero weight on a gross outlier removes its pull entirely
    src, tgt, corr = data[:3]
    corr = corr.copy()
    corr[0, 1] = (corr[0, 1] + 1) % len(tgt)
    scores = np.ones(len(corr))
    scores[0] = 0.0
    w = qreg3d.register(src, tgt, corr, method="wk", scores=scores, inlier_threshold=0.01)
    u = qreg3d.register(src, tgt, corr, method="wk", scores=scores, inlier_threshold=0.01, use_scores=False)
    assert w.diagnostics["weighted"] and rotation_error(w.rotation, data[3]) < rotation_error(u.rotation, data[3])


def test_wk_is_not_robust(easy):
    res = run(easy, "wk")  # by design: 50 % outliers pull the fit off the 250 true matches
    assert res.num_inliers < 50 and not res.reliable and rotation_error(res.rotation, easy[3]) > 2.0


def test_icp_on_scan_pair(room):
    pair, R, t = room
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 1000, 0.2)
    # Threshold 2 voxels, so the ICP max distance is 4 voxels.  (With the default 5-spacing threshold the
    # 2-threshold ICP distance lets non-overlapping parts of the partial scans drag it ~1 deg off.)
    res = qreg3d.register(pair.source, pair.target, corr, method="icp", inlier_threshold=2 * pair.voxel_size)
    assert rotation_error(res.rotation, R) < 1.0 and np.linalg.norm(res.translation - t) < 0.05
    d = res.diagnostics
    assert 1 <= d["icp_iterations"] <= 30 and d["icp_matched"] > 0.3 * len(pair.source)
    assert {"ransac", "icp"} <= set(res.timings)
    short = qreg3d.register(pair.source, pair.target, corr, method="icp", inlier_threshold=2 * pair.voxel_size,
                            iterations=2000, max_iterations=2)
    assert short.diagnostics["icp_iterations"] <= 2 and short.num_hypotheses == 2000


def test_ransac_at_5_percent_inliers_on_scan_pair(room):
    pair, R, t = room
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 2000, 0.05)
    res = qreg3d.register(pair.source, pair.target, corr, method="ransac")
    assert rotation_error(res.rotation, R) < 1.0 and np.linalg.norm(res.translation - t) < 0.05
    assert res.num_inliers >= 95 and res.num_hypotheses == 50_000


# Open3D's RANSAC is OpenMP-parallel: under load the winning sample can differ between calls with the same seed,
# so it is checked for accuracy (above), not bit-identity.  KISS-Matcher has no randomness.
@pytest.mark.parametrize("method", ["ransac", "rl", "wk", pytest.param("kiss-matcher", marks=needs_kiss)])
def test_same_seed_is_reproducible(easy, method):
    kw = {} if method in ("wk", "kiss-matcher") else {"seed": 5, "iterations": 500}
    a, b = run(easy, method, **kw), run(easy, method, **kw)
    np.testing.assert_array_equal(a.transformation, b.transformation)


def test_different_seeds_draw_different_samples(easy):
    a, b = (run(easy, "ransac", seed=s, iterations=1) for s in (0, 1))
    assert not np.array_equal(a.transformation, b.transformation)


def test_iterations_option(easy):
    assert run(easy, "ransac-1k").num_hypotheses == 1000
    assert run(easy, "ransac-1k", iterations=200).num_hypotheses == 200
    assert run(easy, "rl", iterations=300).num_hypotheses == 300
    assert BASELINES["ransac-50k"].Options().iterations == 50_000 == BASELINES["ransac"].Options().iterations
    assert BASELINES["ransac-1k"].Options().iterations == 1000
    assert (BASELINES["open3d-ransac"].Options().iterations == 50_000
            == BASELINES["open3d-ransac-50k"].Options().iterations)
    assert BASELINES["open3d-ransac-1k"].Options().iterations == 1000
    if HAS_OPEN3D:
        assert run(easy, "open3d-ransac", iterations=100).num_hypotheses <= 100
        assert run(easy, "open3d-ransac-1k").num_hypotheses == 1000
    with pytest.raises(ValueError, match="iterations"):
        run(easy, "ransac", iterations=0)


@pytest.mark.parametrize("method", sorted(BASELINES))
def test_unknown_option_is_a_type_error(easy, method):
    with pytest.raises(TypeError, match="bogus_option"):
        run(easy, method, bogus_option=1)


def test_degenerate_samples_give_identity_and_message():
    rng = np.random.default_rng(0)
    line = np.c_[np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)]
    src = np.r_[line, rng.uniform(-1, 1, (200, 3))]
    corr = np.c_[np.arange(50), np.arange(50)]
    res = qreg3d.register(src, src, corr, method="ransac", inlier_threshold=0.01, iterations=100)
    assert not res.reliable and "degenerate" in res.message and res.num_hypotheses == 0
    np.testing.assert_array_equal(res.transformation, np.eye(4))


@needs_open3d
def test_open3d_agrees_with_ransac(easy):
    a, b = run(easy, "ransac", iterations=1000), run(easy, "open3d-ransac", iterations=1000)
    assert rotation_error(a.rotation, b.rotation) < 1.0
    assert np.linalg.norm(a.translation - b.translation) < 0.01


def test_open3d_missing_raises_import_error_with_install_hint(easy, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "open3d", None)  # makes `import open3d` fail
    with pytest.raises(ImportError, match=r"pip install 'qreg3d\[open3d\]'"):
        run(easy, "open3d-ransac")


@needs_open3d
def test_open3d_runs_its_tutorial_recipe(easy, monkeypatch):
    """The call Open3D's global-registration tutorial makes: point-to-point without scaling, 3-point samples, the
    edge-length (0.9) and distance (= inlier threshold) checkers, RANSACConvergenceCriteria(cap, 0.999)."""
    reg = open3d.pipelines.registration
    calls = []
    real = reg.registration_ransac_based_on_correspondence

    def spy(source, target, corres, distance, estimation, ransac_n, checkers, criteria):
        calls.append((distance, estimation, ransac_n, checkers, criteria))
        return real(source, target, corres, distance, estimation, ransac_n, checkers, criteria)

    monkeypatch.setattr(reg, "registration_ransac_based_on_correspondence", spy)
    for method, cap in (("open3d-ransac", 50_000), ("open3d-ransac-1k", 1000), ("open3d-ransac-50k", 50_000)):
        run(easy, method)
        distance, estimation, ransac_n, checkers, criteria = calls[-1]
        assert distance == 0.01 and ransac_n == 3 and not estimation.with_scaling
        assert [type(c).__name__ for c in checkers] == ["CorrespondenceCheckerBasedOnEdgeLength",
                                                        "CorrespondenceCheckerBasedOnDistance"]
        assert checkers[0].similarity_threshold == EDGE_LENGTH_RATIO == 0.9 and checkers[1].distance_threshold == 0.01
        assert criteria.max_iteration == cap and criteria.confidence == 0.999


@needs_kiss
@pytest.mark.parametrize("ratio", [0.5, 0.05])
def test_kiss_matcher_on_scan_pair_correspondences(room, ratio):
    pair, R, t = room
    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 1000, ratio)
    res = qreg3d.register(pair.source, pair.target, corr, method="kiss-matcher", inlier_threshold=2 * pair.voxel_size)
    assert rotation_error(res.rotation, R) < 0.5 and np.linalg.norm(res.translation - t) < 0.02
    assert res.num_inliers >= 0.95 * 1000 * ratio and res.diagnostics["kiss_valid"]
    # the voxel passed to KISSMatcherConfig is the inlier threshold unless given
    assert res.diagnostics["kiss_voxel_size"] == 2 * pair.voxel_size and res.num_hypotheses == 1
    own = qreg3d.register(pair.source, pair.target, corr, method="kiss-matcher",
                          inlier_threshold=2 * pair.voxel_size, voxel_size=0.04)
    assert own.diagnostics["kiss_voxel_size"] == 0.04


@needs_kiss
def test_kiss_matcher_raw_scans_end_to_end(room):
    pair, R, t = room
    res = kiss_matcher_register_clouds(pair.source, pair.target, voxel_size=2 * pair.voxel_size)
    assert res.transformation.shape == (4, 4) and res.reliable and res.method == "kiss-matcher"
    T = res.transformation
    assert rotation_error(T[:3, :3], R) < 3.0 and np.linalg.norm(T[:3, 3] - t) < 0.15
    assert res.diagnostics["num_matches"] > res.diagnostics["kiss_final_inliers"] >= 30
    assert {"voxelization", "features", "matching", "pruning", "solver", "total"} <= set(res.timings)
    for too_small in (0.001, 0.005):  # KISS-Matcher itself raises a RuntimeError at exactly 5 mm
        with pytest.raises(ValueError, match=r"voxel_size \(KISS-Matcher's own limit\) must be a number > 0.005"):
            kiss_matcher_register_clouds(pair.source, pair.target, voxel_size=too_small)
    with pytest.raises(ValueError, match=r"source: expected shape \(N, 3\)"):
        kiss_matcher_register_clouds(pair.source[:, :2], pair.target, voxel_size=0.05)


@needs_kiss
def test_kiss_matcher_without_consistent_matches_is_not_reliable():
    rng = np.random.default_rng(1)
    src, tgt = rng.uniform(-1, 1, (500, 3)), rng.uniform(-1, 1, (500, 3))
    corr = np.c_[np.arange(20), rng.permutation(500)[:20]]  # unrelated clouds, random matches
    res = qreg3d.register(src, tgt, corr, method="kiss-matcher", inlier_threshold=0.01)
    assert not res.reliable and res.confidence == 0.0 and not res.diagnostics["kiss_valid"]
    assert "KISS-Matcher found no valid solution" in res.message


def test_kiss_matcher_missing_raises_import_error_with_install_hint(easy, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "kiss_matcher", None)  # makes `import kiss_matcher` fail
    with pytest.raises(ImportError, match=r'pip install "qreg3d\[kiss\]"'):
        run(easy, "kiss-matcher")
    with pytest.raises(ImportError, match=r'pip install "qreg3d\[kiss\]"'):
        kiss_matcher_register_clouds(easy[0], easy[1], voxel_size=0.05)
