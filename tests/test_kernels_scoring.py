"""The compiled anchored counts (core/kernels/_scoring.py; issue 21) against the float64 reference counts on all K,
and ``score_hypotheses(..., anchors=)`` against the float32 expansion it replaces in the two-point step."""
import numpy as np
import pytest
from helpers import DATA

from qreg3d.core import kernels
from qreg3d.core.hypotheses import hypotheses_from_oriented_pairs
from qreg3d.core.scoring import score_hypotheses, squared_residuals
from qreg3d.geometry import so3_exp


def matches(rng, K=3000, inliers=60, tau=0.05):
    p = rng.uniform(-2, 2, (K, 3))
    R, t = so3_exp(rng.normal(size=3)), rng.normal(size=3)
    q = rng.uniform(-2, 2, (K, 3))
    q[:inliers] = p[:inliers] @ R.T + t + rng.normal(scale=tau / 4, size=(inliers, 3))
    return p, q


def two_point(rng, p, q, n=400):
    pairs = np.stack([rng.integers(0, 80, n), rng.integers(0, len(p), n)], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    normals = rng.normal(size=p.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    R, t = hypotheses_from_oriented_pairs(p, q, normals, normals, pairs)
    return R, t, pairs


def reference_counts(R, t, p, q, tau, bins, n_bins, w):
    inl = squared_residuals(R, t, p, q) < tau**2
    return np.stack([(inl & (bins == c)) @ w for c in range(n_bins)], axis=1)


@pytest.mark.parametrize("weighted", [False, True])
def test_anchored_counts_equal_the_counts_on_all_matches(weighted):
    rng = np.random.default_rng(0)
    p, q = matches(rng)
    tau = 0.05
    R, t, pairs = two_point(rng, p, q)
    # the anchors of the pairs that keep the anchor within tau; the others must be counted on all K (fallback)
    r_a = np.linalg.norm(np.einsum("hij,hj->hi", R, p[pairs[:, 0]]) + t - q[pairs[:, 0]], axis=1)
    assert (r_a < tau).any() and (r_a > tau).any()  # both code paths run
    bins = rng.integers(0, 3, len(p))
    w = rng.uniform(0.1, 1.0, len(p)) if weighted else np.ones(len(p))
    got = kernels.anchored_counts(R, t, pairs[:, 0], p, q, tau, bins, 3, w if weighted else None)
    ref = reference_counts(R, t, p, q, tau, bins, 3, w)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)


@pytest.mark.parametrize("sequential", [True, False])
def test_anchored_scores_select_the_same_hypothesis(sequential):
    rng = np.random.default_rng(1)
    p, q = matches(rng, K=4000, inliers=20)
    R, t, pairs = two_point(rng, p, q, n=3000)
    a = score_hypotheses(R, t, p, q, 0.05, sequential=sequential, seed=3)
    b = score_hypotheses(R, t, p, q, 0.05, sequential=sequential, seed=3, anchors=pairs[:, 0])
    assert a.best == b.best and a.best_cost == b.best_cost
    np.testing.assert_array_equal(a.exact, b.exact)
    np.testing.assert_array_equal(a.support, b.support)  # float32 and float64 counts agree off the boundary


@pytest.mark.skipif(not (DATA / "3dmatch").is_dir(), reason="shared 3DMatch data not available")
def test_anchored_counts_on_a_real_pair():
    from qreg3d.data.synthetic import correspondences_from_ground_truth
    from qreg3d.data.threedmatch import load_fragment_pairs
    pr = load_fragment_pairs(DATA / "3dmatch", voxel_size=0.025)[0]
    c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.003, seed=0,
                                             match_radius=0.025)
    p, q = pr.source[c[:, 0]], pr.target[c[:, 1]]
    rng = np.random.default_rng(2)
    R, t, pairs = two_point(rng, p, q, n=2000)
    bins = rng.integers(0, 4, len(p))
    got = kernels.anchored_counts(R, t, pairs[:, 0], p, q, 0.075, bins, 4)
    np.testing.assert_array_equal(got, reference_counts(R, t, p, q, 0.075, bins, 4, np.ones(len(p))))


def real_matches(ratio=0.003):
    from qreg3d.core.surface import neighbourhoods
    from qreg3d.data.synthetic import correspondences_from_ground_truth
    from qreg3d.data.threedmatch import load_fragment_pairs
    pr = load_fragment_pairs(DATA / "3dmatch", voxel_size=0.025)[0]
    c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, ratio, seed=0,
                                             match_radius=0.025)
    p, q = pr.source[c[:, 0]], pr.target[c[:, 1]]
    normals = [kernels.pca_normals(cloud, neighbourhoods(cloud, x, 30)[0]) for cloud, x in
               ((pr.source, p), (pr.target, q))]
    return p, q, normals[0], normals[1]


def check_count_block(h, c, weighted, rows=None):
    from qreg3d.core.scoring import _count_block
    rng = np.random.default_rng(4)
    w32 = rng.uniform(0.1, 1, c.shape[1]).astype(np.float32) if weighted else None
    thr2 = np.float32(0.075**2)
    a, b = np.zeros(len(h)), np.zeros(len(h))
    _count_block(h, c, thr2, w32, a, rows)
    kernels.count_block(h, c, thr2, w32, b, rows)
    if weighted:  # float32 BLAS sum vs a float64 one
        np.testing.assert_allclose(b, a, rtol=1e-5)
    else:
        np.testing.assert_array_equal(b, a)


@pytest.mark.parametrize("weighted", [False, True])
def test_count_block_matches_the_reference(weighted):
    from qreg3d.core.scoring import _features
    rng = np.random.default_rng(5)
    p, q = matches(rng, K=2000, inliers=200, tau=0.075)
    R, t, _ = two_point(rng, p, q, n=500)
    h, c = _features(R, t, p, q)
    check_count_block(h, c, weighted)
    check_count_block(h, c, weighted, rows=np.arange(0, len(h), 3))


@pytest.mark.skipif(not (DATA / "3dmatch").is_dir(), reason="shared 3DMatch data not available")
def test_count_block_and_pair_tests_on_a_real_pair():
    from qreg3d.core.scoring import _features
    p, q, n_p, n_q = real_matches()
    rng = np.random.default_rng(6)
    R, t = hypotheses_from_oriented_pairs(p, q, n_p, n_q, rng.integers(0, len(p), (600, 2)))
    h, c = _features(R, t, p, q)
    check_count_block(h, c, False)
    check_pair_kernels(p, q, n_p, n_q, 0.075, rng)


def check_pair_kernels(p, q, n_p, n_q, tau, rng):
    from qreg3d.core.hypotheses import oriented_pair_consistency
    ml = 3 * tau
    pairs = rng.integers(0, len(p), (20000, 2))
    ref = oriented_pair_consistency(p, q, n_p, n_q, pairs, tau, min_length=ml, angle_tol=20.0)
    np.testing.assert_array_equal(kernels.oriented_pair_consistency(p, q, n_p, n_q, pairs, tau, min_length=ml), ref)
    top = rng.choice(len(p), 40, replace=False)
    dA = np.linalg.norm(p[None] - p[top, None], axis=-1)
    dB = np.linalg.norm(q[None] - q[top, None], axis=-1)
    rows, cols = np.nonzero((np.abs(dA - dB) < 2 * tau) & (dA > ml))
    found = np.stack([top[rows], cols], axis=1)
    r, c = np.nonzero(oriented_pair_consistency(p, q, n_p, n_q, found, tau, min_length=ml, angle_tol=20.0))
    got_pairs, got_cols = kernels.oriented_anchor_pairs(p, q, n_p, n_q, top, tau, min_length=ml)
    assert len(r) > 0
    np.testing.assert_array_equal(got_pairs, found[r])
    np.testing.assert_array_equal(got_cols, c)


def test_pair_kernels_match_the_reference_on_random_matches():
    rng = np.random.default_rng(7)
    p, q = matches(rng, K=1500, inliers=300, tau=0.2)
    n_p = rng.normal(size=p.shape)
    n_p /= np.linalg.norm(n_p, axis=1, keepdims=True)
    n_q = n_p + 0.1 * rng.normal(size=p.shape)
    n_q /= np.linalg.norm(n_q, axis=1, keepdims=True)
    check_pair_kernels(p, q, n_p, n_q, 0.2, rng)


def test_bad_anchors_are_named():
    p = np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"anchors must lie in \[0, 5\)"):
        score_hypotheses(np.eye(3)[None], np.zeros((1, 3)), p, p, 0.1, anchors=[7])
    with pytest.raises(ValueError, match=r"anchors must be 1 \(one per row\) of integer point indices"):
        score_hypotheses(np.eye(3)[None], np.zeros((1, 3)), p, p, 0.1, anchors=[1, 2])
