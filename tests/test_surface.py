"""Local quadric fits and frames (paper section 3.1)."""
import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods, orient_axes_by_moments, unique_rows


def patch_around(points, i, k=50):
    idx, _ = neighbourhoods(points, points[i:i + 1], k)
    return points[idx], points[i:i + 1]


def quadric_samples(rng, D, n=20000):
    """Points x with x^T D x = 1 (D diagonal; ellipsoid or hyperboloid) via rejection-free parametrisation."""
    d = np.diag(D)
    if (d > 0).all():
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return u / np.sqrt(d)
    # one-sheet hyperboloid x^2/a^2 + y^2/b^2 - z^2/c^2 = 1
    a, b, c = 1 / np.sqrt(d[0]), 1 / np.sqrt(d[1]), 1 / np.sqrt(-d[2])
    s, th = rng.uniform(-1, 1, n), rng.uniform(0, 2 * np.pi, n)
    return np.c_[a * np.cosh(s) * np.cos(th), b * np.cosh(s) * np.sin(th), c * np.sinh(s)]


@pytest.mark.parametrize("D", [np.diag([1.0, 1 / 0.49, 1 / 0.16]), np.diag([1.0, 0.25, -4.0])],
                         ids=["ellipsoid", "hyperboloid"])
def test_fit_recovers_exact_quadrics(D):
    # x^T D x = 1 around p0: (y + p0)^T D (y + p0) - 1 = y^T D y + 2 (D p0)^T y, trace-normalised to -3.
    rng = np.random.default_rng(0)
    X = quadric_samples(rng, D)
    for i in (0, 1, 2):
        patch, c = patch_around(X, i)
        quad = fit_local_quadrics(patch, c)
        s = -3 / np.trace(D)
        np.testing.assert_allclose(quad.P[0], s * D, atol=1e-4)
        np.testing.assert_allclose(quad.g[0], s * D @ c[0], atol=1e-4 * np.abs(s * D @ c[0]).max() + 1e-6)
        assert quad.residual[0] < 1e-6


def test_fit_recovers_paraboloid():
    # z = x^2 / 2 + y^2 / 4: implicit x^2/2 + y^2/4 - z = 0, P = s diag(1/2, 1/4, 0), g = s (0, 0, -1/2)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.3, 0.3, (60, 2))
    pts = np.c_[xy, xy[:, 0] ** 2 / 2 + xy[:, 1] ** 2 / 4]
    quad = fit_local_quadrics(pts[None], np.zeros((1, 3)))
    s = -3 / 0.75
    np.testing.assert_allclose(quad.P[0], s * np.diag([0.5, 0.25, 0.0]), atol=1e-5)
    np.testing.assert_allclose(quad.g[0], s * np.array([0, 0, -0.5]), atol=1e-5)


def test_plane_gives_degenerate_spectrum():
    rng = np.random.default_rng(2)
    pts = np.c_[rng.uniform(-1, 1, (50, 2)), np.zeros(50)]
    f = local_frames(fit_local_quadrics(pts[None], pts[:1]))
    np.testing.assert_allclose(f.eigenvalues[0], [-3, 0, 0], atol=1e-6)
    assert f.gap[0] < 1e-3
    assert np.isfinite(f.axes).all()


@pytest.mark.parametrize("angle", [None, 179.0, 180.0])
def test_frames_move_with_rigid_motion(angle):
    rng = np.random.default_rng(3)
    X = wavy_surface(rng, 20000)
    R, t = random_rotation(rng, angle), rng.normal(size=3) * 5
    Y = X @ R.T + t
    idx = np.arange(0, 20000, 97)
    fx = local_frames(fit_local_quadrics(*_patches(X, idx)))
    fy = local_frames(fit_local_quadrics(*_patches(Y, idx)))
    ok = np.minimum(fx.gap, fy.gap) > 1e-3
    assert ok.sum() >= 50  # enough non-degenerate patches to test on
    np.testing.assert_allclose(fx.eigenvalues[ok], fy.eigenvalues[ok], atol=1e-6)
    # each axis moves with the cloud, up to its sign
    moved = np.einsum("ij,kjl->kil", R, fx.axes[ok])
    cos = np.abs(np.einsum("kil,kil->kl", moved, fy.axes[ok]))
    assert np.median(cos) > 1 - 1e-9 and np.quantile(cos, 0.9) > 1 - 1e-6


def test_frames_are_proper_rotations():
    rng = np.random.default_rng(4)
    X = wavy_surface(rng, 5000, noise=0.002)
    f = local_frames(fit_local_quadrics(*_patches(X, np.arange(0, 5000, 10))))
    np.testing.assert_allclose(np.linalg.det(f.axes), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", f.axes, f.axes), np.broadcast_to(np.eye(3), f.axes.shape),
                               atol=1e-9)
    np.testing.assert_allclose(f.eigenvalues.sum(axis=1), -3.0, atol=1e-9)


def test_moment_orientation_follows_the_cloud():
    rng = np.random.default_rng(5)
    X = wavy_surface(rng, 20000)
    R = random_rotation(rng)
    idx = np.arange(0, 20000, 211)
    patches, centres = _patches(X, idx)
    f = local_frames(fit_local_quadrics(patches, centres))
    a = orient_axes_by_moments(f.axes, patches, centres)
    b = orient_axes_by_moments(np.einsum("ij,kjl->kil", R, f.axes) * np.array([1, -1, -1]),
                               patches @ R.T, centres @ R.T)
    np.testing.assert_allclose(np.einsum("ij,kjl->kil", R, a), b, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(a), 1.0, atol=1e-9)


def _patches(X, idx, k=50):
    nb, _ = neighbourhoods(X, X[idx], k)
    return X[nb], X[idx]


def test_problem_queries_each_distinct_point_once():
    from scipy.spatial import cKDTree

    from qreg3d.estimators import Problem

    rng = np.random.default_rng(5)
    X = wavy_surface(rng, 3000)
    pick = rng.integers(0, 3000, 500)  # many points matched several times
    prob = Problem(source=X, target=X, p=X[pick], q=X[pick], scores=None, threshold=0.1, k=20, seed=0,
                   source_tree=cKDTree(X), target_tree=cKDTree(X))
    first, inverse = prob.unique("source")
    assert len(first) == len(np.unique(pick)) and np.array_equal(X[pick][first][inverse], X[pick])
    np.testing.assert_array_equal(prob.neighbours("source"), neighbourhoods(X, X[pick], 20)[0])
    assert prob.neighbours("source", unique=True).shape == (len(first), 20)


def _similarity(seed, shift, scale):
    rng = np.random.default_rng(seed)
    return scale, random_rotation(rng), shift * rng.normal(size=3)


def test_neighbourhoods_are_the_same_set_however_the_cloud_is_moved():
    # A lattice: the k-th nearest point is tied with the next at almost every centre, and cKDTree breaks such ties
    # by traversal order / rounding, which differ once the cloud is rotated.  Tied points are taken by index.
    g = np.arange(-6, 7, dtype=float)
    X = np.stack(np.meshgrid(g, g, g[:5], indexing="ij"), -1).reshape(-1, 3) * 0.01
    centres = X[::37]
    idx, dist = neighbourhoods(X, centres, 20)
    d_all = np.linalg.norm(X[None] - centres[:, None], axis=-1)
    for row, d in zip(idx, d_all):  # expected: all strictly nearer than the 20th, then the tied ones by index
        kth = np.sort(d)[19]
        near = np.nonzero(d < kth * (1 - 1e-9))[0]
        tied = np.nonzero(np.abs(d - kth) <= kth * 1e-9)[0][:20 - len(near)]
        assert set(row) == set(near) | set(tied)
    for seed, shift, scale in ((1, 10.0, 1.0), (2, 1000.0, 10.0), (3, 0.0, 0.01)):
        s, R, t = _similarity(seed, shift, scale)
        moved_idx, moved_dist = neighbourhoods(s * X @ R.T + t, s * centres @ R.T + t, 20)
        np.testing.assert_array_equal(np.sort(moved_idx, axis=1), np.sort(idx, axis=1))
        np.testing.assert_allclose(moved_dist, s * dist, rtol=1e-9, atol=0)


def test_frames_are_equivariant_to_moving_rotating_and_scaling():
    # Each patch is fitted in its own principal basis, so the spectra (and so the distinctness filter) agree to
    # rounding, far inside the 1e-3 gap threshold, and the axes rotate with the cloud.
    rng = np.random.default_rng(6)
    X = wavy_surface(rng, 20000, noise=0.001)
    idx = np.arange(0, 20000, 13)
    fx = local_frames(fit_local_quadrics(*_patches(X, idx)))
    for seed, shift, scale in ((1, 10.0, 1.0), (2, 1000.0, 10.0), (3, 0.0, 0.01)):
        s, R, t = _similarity(seed, shift, scale)
        fy = local_frames(fit_local_quadrics(*_patches(s * X @ R.T + t, idx)))
        np.testing.assert_allclose(fy.eigenvalues, fx.eigenvalues, atol=1e-10)
        np.testing.assert_allclose(fy.gap, fx.gap, atol=1e-10)
        ok = fx.gap > 1e-3
        assert ok.sum() > 50
        cos = np.abs(np.einsum("kil,kil->kl", np.einsum("ij,kjl->kil", R, fx.axes[ok]), fy.axes[ok]))
        np.testing.assert_allclose(cos, 1.0, atol=1e-9)
        np.testing.assert_allclose(np.abs(np.sum(fy.normals * (fx.normals @ R.T), axis=1)), 1.0, atol=1e-9)


def test_fit_in_blocks_gives_the_numbers_of_one_batch(monkeypatch):
    import qreg3d.core.surface as surface

    rng = np.random.default_rng(8)
    X = wavy_surface(rng, 3000, noise=0.002)
    patches, centres = _patches(X, np.arange(0, 3000, 3))
    one = fit_local_quadrics(patches, centres)
    monkeypatch.setattr(surface, "FIT_BLOCK", 64)
    blocks = fit_local_quadrics(patches, centres)
    for f in ("P", "g", "residual", "P_local", "basis"):
        np.testing.assert_array_equal(getattr(blocks, f), getattr(one, f))


def test_registration_moves_with_both_clouds():
    # Rotate + translate + scale both clouds of a pair on a grid (ties in every neighbourhood) at 2 % inliers:
    # the pose transforms accordingly and reliable / confidence do not change.
    import qreg3d

    rng = np.random.default_rng(9)
    src = np.round(wavy_surface(rng, 4000, noise=0.002) / 0.004) * 0.004
    src = src[unique_rows(src)[0]]
    n, K = len(src), 2000
    R0, t0 = random_rotation(rng, 40.0), np.array([0.2, -0.1, 0.3])
    tgt = src @ R0.T + t0
    corr = np.c_[rng.integers(0, n, K), rng.integers(0, n, K)]
    true = rng.choice(n, 40, replace=False)
    corr[:40] = np.c_[true, true]
    a = qreg3d.register(src, tgt, corr)
    for seed, shift, scale in ((1, 10.0, 1.0), (2, 1000.0, 10.0)):
        s, R, t = _similarity(seed, shift, scale)
        b = qreg3d.register(s * src @ R.T + t, s * tgt @ R.T + t, corr)
        # b's pose in a's frames: x -> R^T (b(s R x + t) - t) / s
        Rb = R.T @ b.rotation @ R
        tb = R.T @ (b.rotation @ t + b.translation - t) / s
        np.testing.assert_allclose(Rb, a.rotation, atol=1e-7)
        np.testing.assert_allclose(tb, a.translation, atol=1e-7)
        assert (b.reliable, b.num_inliers) == (a.reliable, a.num_inliers)
        assert abs(b.confidence - a.confidence) < 1e-6
