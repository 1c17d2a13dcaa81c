"""qreg3d.register: the public API, its input checks, determinism and robustness."""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

import qreg3d
from qreg3d.lab.metrics import rotation_error


@pytest.fixture(scope="module")
def rigid_pair():
    rng = np.random.default_rng(20)
    src = wavy_surface(rng, 20000)
    R, t = random_rotation(rng), np.array([0.3, -1.0, 2.0])
    tgt = wavy_surface(rng, 20000) @ R.T + t + rng.normal(scale=0.002, size=(20000, 3))
    from scipy.spatial import cKDTree

    K, n_true = 2000, 100  # 95 % outliers
    si = rng.choice(20000, K, replace=False)
    _, ti = cKDTree(tgt).query(src[si] @ R.T + t)
    ti[n_true:] = rng.integers(0, 20000, K - n_true)
    return src, tgt, np.c_[si, ti], R, t


@pytest.mark.parametrize("method", ["qreg", "q"])
def test_registers_with_95_percent_outliers(rigid_pair, method):
    src, tgt, corr, R, t = rigid_pair
    res = qreg3d.register(src, tgt, corr, method=method)
    limit = 0.5 if method == "qreg" else 5.0
    assert rotation_error(res.rotation, R) < limit
    assert np.linalg.norm(res.translation - t) < limit / 50
    assert res.reliable and res.method == method
    assert res.transformation.shape == (4, 4) and res.transformation.dtype == np.float64
    np.testing.assert_array_equal(res.transformation[3], [0, 0, 0, 1])
    assert res.inliers.dtype == np.int64 and res.num_inliers == len(res.inliers)
    assert res.fitness == pytest.approx(res.num_inliers / len(corr))
    assert res.num_hypotheses > 0 and res.timings["total"] > 0
    true_rows = set(range(100))
    if method == "qreg":
        assert len(true_rows & set(res.inliers.tolist())) >= 95
    d = res.diagnostics
    assert d["num_valid"] + d["dropped_degenerate_source"] + d["dropped_degenerate_target"] \
        + d["dropped_motion_prior"] == len(corr)


def test_coordinate_correspondences_match_index_form(rigid_pair):
    src, tgt, corr, _, _ = rigid_pair
    a = qreg3d.register(src, tgt, corr)
    b = qreg3d.register(src, tgt, (src[corr[:, 0]], tgt[corr[:, 1]]))
    np.testing.assert_array_equal(a.transformation, b.transformation)


def test_same_input_gives_bit_identical_output(rigid_pair):
    src, tgt, corr, _, _ = rigid_pair
    a = qreg3d.register(src, tgt, corr)
    b = qreg3d.register(src.copy(), tgt.copy(), corr.copy())
    np.testing.assert_array_equal(a.transformation, b.transformation)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_bit_identical_across_thread_counts(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(
        "import sys, numpy as np, qreg3d\n"
        "sys.path.insert(0, %r)\n"
        "from conftest import random_rotation, wavy_surface\n"
        "rng = np.random.default_rng(21)\n"
        "src = wavy_surface(rng, 8000); R = random_rotation(rng)\n"
        "tgt = wavy_surface(rng, 8000) @ R.T + 1.0\n"
        "corr = np.c_[rng.integers(0, 8000, 1500), rng.integers(0, 8000, 1500)]\n"
        "corr[:200, 1] = qreg3d.api.cKDTree(tgt).query(src[corr[:200, 0]] @ R.T + 1.0)[1]\n"
        "res = qreg3d.register(src, tgt, corr)\n"
        "sys.stdout.write(res.transformation.tobytes().hex())\n" % str(__import__("pathlib").Path(__file__).parent))
    outs = []
    for n in ("1", "2"):
        env = {"OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n, "MKL_NUM_THREADS": n, "PATH": ""}
        outs.append(subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                                   check=True).stdout)
    assert outs[0] == outs[1] and len(outs[0]) == 16 * 8 * 2  # 16 float64 as hex


def test_scores_are_accepted_and_used(rigid_pair):
    src, tgt, corr, R, _ = rigid_pair
    scores = np.full(len(corr), 0.1)
    scores[:100] = 1.0
    res = qreg3d.register(src, tgt, corr, scores=scores)
    assert rotation_error(res.rotation, R) < 0.5


def test_default_threshold_is_reported_and_follows_spacing(rigid_pair):
    src, tgt, corr, _, _ = rigid_pair
    res = qreg3d.register(src, tgt, corr, method="q")
    spacing = max(qreg3d.api.median_spacing(src), qreg3d.api.median_spacing(tgt))
    assert res.inlier_threshold == pytest.approx(qreg3d.api.THRESHOLD_SPACINGS * spacing)
    assert qreg3d.register(src, tgt, corr, method="q", inlier_threshold=0.05).inlier_threshold == 0.05


def test_outliers_only_is_reported_unreliable():
    rng = np.random.default_rng(22)
    src, tgt = wavy_surface(rng, 3000), wavy_surface(rng, 3000) + 5
    corr = np.c_[rng.integers(0, 3000, 300), rng.integers(0, 3000, 300)]
    res = qreg3d.register(src, tgt, corr, inlier_threshold=0.005)
    assert not res.reliable and "inlier" in res.message


def test_degenerate_input_returns_unreliable_identity():
    rng = np.random.default_rng(23)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    corr = np.c_[np.arange(100), np.arange(100)]
    res = qreg3d.register(plane, plane, corr)
    assert res.diagnostics["num_valid"] == 0 and not res.reliable and "degenerate" in res.message


def test_accepts_other_dtypes_and_torch_like_inputs():
    rng = np.random.default_rng(24)
    src = wavy_surface(rng, 2000).astype(np.float32)
    corr = np.c_[np.arange(0, 2000, 10), np.arange(0, 2000, 10)].astype(np.int32)
    res = qreg3d.register(src, src, corr)
    np.testing.assert_allclose(res.transformation, np.eye(4), atol=1e-5)


@pytest.mark.parametrize("make, exc, words", [
    (lambda s, c: dict(source=s[:, :2]), ValueError, "source: expected shape (N, 3)"),
    (lambda s, c: dict(target=np.where(np.arange(len(s))[:, None] == 5, np.nan, s)), ValueError, "NaN"),
    (lambda s, c: dict(source=s[:20], correspondences=np.zeros((5, 2), int)), ValueError,
     "source: 20 points for k=50 neighbours, too few (at least 50)"),
    (lambda s, c: dict(correspondences=c + len(s)), ValueError, "out of range"),
    (lambda s, c: dict(correspondences=-c - 1), ValueError, "out of range"),
    (lambda s, c: dict(correspondences=c[:2]), ValueError, "2 correspondences, too few (at least 3)"),
    (lambda s, c: dict(correspondences=c.astype(float)), TypeError, "integers"),
    (lambda s, c: dict(correspondences=c[:, :1]), ValueError, "(K, 2)"),
    (lambda s, c: dict(correspondences=(s[:10], s[:9])), ValueError, "10 source points but 9"),
    (lambda s, c: dict(scores=np.ones(3)), ValueError, "scores"),
    (lambda s, c: dict(scores=-np.ones(len(c))), ValueError, "non-negative"),
    (lambda s, c: dict(method="nope"), ValueError, "unknown method 'nope'"),
    (lambda s, c: dict(inlier_threshold=-1.0), ValueError, "inlier_threshold"),
    (lambda s, c: dict(k=3), ValueError, "k must be"),
    (lambda s, c: dict(bogus=1), TypeError, "no option(s) bogus"),
    (lambda s, c: dict(source="abc"), TypeError, "source"),
])
def test_bad_input_gives_a_clear_error(make, exc, words):
    rng = np.random.default_rng(25)
    s = wavy_surface(rng, 500)
    c = np.c_[np.arange(50), np.arange(50)]
    kwargs = dict(source=s, target=s, correspondences=c)
    kwargs.update(make(s, c))
    with pytest.raises(exc) as info:
        qreg3d.register(kwargs.pop("source"), kwargs.pop("target"), kwargs.pop("correspondences"), **kwargs)
    assert words in str(info.value)


def test_methods_lists_the_registry():
    assert {"qreg", "q"} <= set(qreg3d.methods())


def test_every_registered_estimator_conforms():
    """Same result type and fields from every estimator, on one easy input, reproducibly."""
    rng = np.random.default_rng(26)
    src = wavy_surface(rng, 4000)
    R, t = random_rotation(rng, 40.0), np.array([0.2, 0.1, -0.3])
    tgt = src @ R.T + t
    corr = np.c_[np.arange(0, 4000, 8), np.arange(0, 4000, 8)]
    corr[250:, 1] = rng.integers(0, 4000, len(corr) - 250)  # 50 % outliers
    for name in qreg3d.methods():
        est = qreg3d.estimators.ESTIMATORS[name]
        kwargs = {"groups": np.arange(len(corr)) // 5} if name == "lgr" else {}
        if name == "file":  # reports the pose stored with the pair: here the true one
            kwargs = {"transformation": np.r_[np.c_[R, t], [[0, 0, 0, 1]]]}
        if name.startswith("open3d"):  # open3d-ransac*, open3d-feature-ransac
            pytest.importorskip("open3d")
        if name == "kiss-matcher":
            pytest.importorskip("kiss_matcher")
        if name == "wk":  # not robust by design: give it the clean half
            c = corr[:250]
        else:
            c = corr
        res = qreg3d.register(src, tgt, c, method=name, **kwargs)
        again = qreg3d.register(src, tgt, c, method=name, **kwargs)
        assert isinstance(res, qreg3d.RegistrationResult) and res.method == name
        assert res.transformation.shape == (4, 4) and res.inliers.dtype == np.int64
        assert set(res.timings) >= {"total"} and res.num_hypotheses >= 1
        assert rotation_error(res.rotation, R) < 2.0, name
        if name.startswith("open3d"):  # Open3D's RANSAC runs its iterations in parallel (OpenMP): under
            # load the winning sample can differ between calls, so only the peer's accuracy is checked twice
            assert rotation_error(again.rotation, R) < 2.0, name
        else:  # our own estimators are bit-for-bit reproducible
            np.testing.assert_array_equal(res.transformation, again.transformation, err_msg=name)
        assert est.min_correspondences >= 1 and dataclasses.is_dataclass(est.Options)


def test_the_result_keeps_the_matches_it_was_fitted_on():
    """``res.correspondences`` are the (p, q) coordinates ``res.inliers`` indexes (the viewer draws them)."""
    rng = np.random.default_rng(3)
    src = rng.uniform(-1, 1, (800, 3))
    tgt = src + [0.1, 0.0, -0.05]
    corr = np.c_[np.arange(100), np.arange(100)]
    res = qreg3d.register(src, tgt, corr)
    p, q = res.correspondences
    np.testing.assert_array_equal(p, src[:100])
    np.testing.assert_array_equal(q, tgt[:100])
    assert res.inliers.max() < len(p) and "correspondences" not in res.to_dict()
