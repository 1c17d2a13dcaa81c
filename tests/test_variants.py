"""Frame variants of the ablation (qreg-pca, qreg-pcd), LGR, and register_clouds."""
import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

import qreg3d
from qreg3d.core.surface import curvature_frames, neighbourhoods, pca_frames


def _pair(seed=40, n=20000, K=1500, n_true=150):
    rng = np.random.default_rng(seed)
    src = wavy_surface(rng, n)
    R, t = random_rotation(rng), rng.normal(size=3)
    tgt = src @ R.T + t
    corr = np.c_[rng.choice(n, K, replace=False), np.zeros(K, int)]
    corr[:, 1] = corr[:, 0]
    corr[n_true:, 1] = rng.integers(0, n, K - n_true)
    return src, tgt, corr, R, t


@pytest.mark.parametrize("frames", [pca_frames, curvature_frames])
def test_variant_frames_move_with_the_cloud(frames):
    rng = np.random.default_rng(41)
    X = wavy_surface(rng, 20000)
    R = random_rotation(rng)
    idx = np.arange(0, 20000, 151)
    nb, _ = neighbourhoods(X, X[idx], 50)
    fa = frames(X[nb], X[idx])
    fb = frames(X[nb] @ R.T, X[idx] @ R.T)
    np.testing.assert_allclose(np.linalg.det(fa.axes), 1, atol=1e-9)
    ok = np.minimum(fa.gap, fb.gap) > 1e-2
    np.testing.assert_allclose(fa.eigenvalues[ok], fb.eigenvalues[ok], atol=1e-8)
    cos = np.abs(np.einsum("kil,kil->kl", np.einsum("ij,kjl->kil", R, fa.axes[ok]), fb.axes[ok]))
    assert np.median(cos) > 1 - 1e-9


def test_curvature_frames_of_a_paraboloid():
    # z = x^2 / 2 + y^2 / 8: principal curvatures 1 and 1/4 along x and y at the apex
    rng = np.random.default_rng(42)
    xy = rng.uniform(-0.2, 0.2, (80, 2))
    pts = np.c_[xy, xy[:, 0] ** 2 / 2 + xy[:, 1] ** 2 / 8]
    f = curvature_frames(pts[None], np.zeros((1, 3)))
    s = np.sqrt(np.mean(np.sum(pts[:, :2] ** 2, axis=1)))  # ~ RMS tangent radius
    np.testing.assert_allclose(sorted(np.abs(f.eigenvalues[0, :2])), [0.25 * s, 1.0 * s], rtol=0.05)
    assert abs(f.axes[0, 0, 1]) > 0.99  # smaller curvature along y
    assert abs(f.axes[0, 2, 2]) > 0.99  # normal along z


@pytest.mark.parametrize("method", ["qreg-pca", "qreg-pcd"])
def test_variants_register(method):
    src, tgt, corr, R, t = _pair()
    res = qreg3d.register(src, tgt, corr, method=method)
    assert np.degrees(np.arccos(np.clip((np.trace(res.rotation.T @ R) - 1) / 2, -1, 1))) < 0.5
    assert res.method == method


def test_lgr_uses_groups_and_needs_them():
    src, tgt, corr, R, t = _pair(n_true=300, K=1200)
    groups = np.arange(len(corr)) // 10  # rows 0-299 (true) form groups 0-29
    res = qreg3d.register(src, tgt, corr, method="lgr", groups=groups)
    np.testing.assert_allclose(res.rotation, R, atol=1e-6)
    assert res.num_hypotheses == 120 and res.diagnostics["best_group"] < 30
    with pytest.raises(ValueError, match="needs groups="):
        qreg3d.register(src, tgt, corr, method="lgr")
    with pytest.raises(ValueError, match="groups: expected"):
        qreg3d.register(src, tgt, corr, method="lgr", groups=groups[:5])


def test_register_clouds_from_raw_scans():
    pytest.importorskip("open3d")
    from qreg3d.data.synthetic import scan_pair
    from qreg3d.lab.metrics import pose_errors

    pair = scan_pair("room", overlap=0.7, seed=4)
    res = qreg3d.register_clouds(pair.source, pair.target, voxel_size=0.05)
    e = pose_errors(res.transformation, pair.transformation, pair.source)
    assert e["rre"] < 2 and e["rte"] < 0.1, e
    assert res.diagnostics["num_matches"] > 100 and "features" in res.timings
    with pytest.raises(ValueError, match="voxel_size"):
        qreg3d.register_clouds(pair.source, pair.target, voxel_size=-1)
    with pytest.raises(ValueError, match="unknown features"):
        qreg3d.register_clouds(pair.source, pair.target, voxel_size=0.05, features="sift")


def test_register_clouds_with_the_learned_matcher():
    pytest.importorskip("torch")
    from qreg3d.data.synthetic import scan_pair

    pair = scan_pair("room", overlap=0.7, seed=5)
    res = qreg3d.register_clouds(pair.source, pair.target, voxel_size=0.05, features="learned")
    assert res.transformation.shape == (4, 4) and res.diagnostics["num_matches"] >= 3
    assert "features" in res.timings  # pose quality of the (weak) committed matcher: benchmarks/learned_matcher.py


def test_front_end_bad_input_is_named():
    pytest.importorskip("open3d")
    from qreg3d.data.synthetic import scan_pair

    pair = scan_pair("room", overlap=0.6, seed=6)
    with pytest.raises(ValueError, match="source: 0 point"):
        qreg3d.register_clouds(np.zeros((0, 3)), pair.target, voxel_size=0.05)
    with pytest.raises(ValueError, match="NaN"):
        qreg3d.frontend.fpfh_correspondences(np.full((100, 3), np.nan), pair.target, 0.05)
    with pytest.raises(ValueError, match="voxel size too large"):
        qreg3d.frontend.fpfh_correspondences(pair.source, pair.target, 100.0)
    with pytest.raises(ValueError, match="expected shape"):
        qreg3d.register_clouds(pair.source[:, :2], pair.target, voxel_size=0.05)
