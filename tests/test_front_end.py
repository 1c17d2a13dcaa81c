"""The raw-scan front end's building blocks against brute-force definitions: the fast paths of
``orient_normals_by_curvature`` (pairs below the neighbour cap, a k-NN query above it), ``voxel_downsample``
(one int64 key per voxel, or the (N, 3) keys of a huge extent) and ``as_points``' NaN check."""
from __future__ import annotations

import numpy as np
import pytest

from qreg3d.checks import as_points
from qreg3d.frontend.descriptors import orient_normals_by_curvature
from qreg3d.preprocess import voxel_downsample


def _brute_orientation(points, normals, radius, cap):
    """sign of sum_j (p_j - p_i) . n_i over the (at most ``cap``, nearest first) points closer than radius."""
    out = normals.copy()
    for i, (p, n) in enumerate(zip(points, normals)):
        d = np.linalg.norm(points - p, axis=1)
        near = np.argsort(d, kind="stable")[:cap]
        near = near[d[near] < radius]
        side = (points[near] - p).sum(axis=0) @ n
        out[i] = -n if side < 0 else n
    return out


def _bumpy_surface(n, seed, cluster=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1, 1, size=(n, 2))
    xy[:cluster] = rng.uniform(-0.02, 0.02, size=(cluster, 2))  # a dense spot: its rows exceed a small cap
    z = 0.3 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])
    normals = rng.normal(size=(n, 3))
    return np.c_[xy, z], normals / np.linalg.norm(normals, axis=1, keepdims=True)


@pytest.mark.parametrize("radius, cap, cluster", [
    (0.15, 128, 0),  # sparse: every row below the cap, all from the pairs
    (0.1, 32, 60),  # the dense spot's rows above the cap get the k-NN query, the others the pairs
    (0.6, 128, 0)])  # dense: most rows reach the cap, all queried
def test_orientation_matches_its_definition(radius, cap, cluster):
    points, normals = _bumpy_surface(800, seed=int(radius * 100) + cap, cluster=cluster)
    got = orient_normals_by_curvature(points, normals, radius, max_neighbours=cap)
    np.testing.assert_array_equal(got, _brute_orientation(points, normals, radius, cap))


def test_orientation_points_to_the_concave_side():
    # a sphere seen from inside: every point's neighbours lie towards the centre
    rng = np.random.default_rng(3)
    u = rng.normal(size=(2000, 3))
    points = u / np.linalg.norm(u, axis=1, keepdims=True)
    outward = points * np.where(rng.random(2000) < 0.5, 1.0, -1.0)[:, None]  # random signs in
    got = orient_normals_by_curvature(points, outward, 0.3)
    assert (np.einsum("ij,ij->i", got, -points) > 0).all()


def _brute_voxels(points, v):
    groups = {}
    for p in points:
        groups.setdefault(tuple(np.floor(p / v).astype(np.int64)), []).append(p)
    return np.array([np.mean(groups[k], axis=0) for k in sorted(groups)])


@pytest.mark.parametrize("scale", [1.0, 1e16])  # 1e16: the voxel grid exceeds 2^62 cells, keys stay (N, 3)
def test_voxel_downsample_is_the_centroid_per_voxel_in_key_order(scale):
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, size=(3000, 3)) * scale
    got = voxel_downsample(points, 0.2 * scale ** 0.25)
    np.testing.assert_allclose(got, _brute_voxels(points, 0.2 * scale ** 0.25), rtol=1e-12, atol=0)


def test_as_points_names_the_first_bad_row():
    x = np.zeros((10, 3))
    x[7, 1], x[9, 0] = np.nan, np.inf
    with pytest.raises(ValueError, match=r"cloud: 2 point\(s\) contain NaN or inf \(first at row 7\)"):
        as_points(x, "cloud")
    assert as_points(np.ones((4, 3), dtype=np.float32), "cloud").dtype == np.float64


def test_orientation_never_lists_the_pairs_of_a_dense_cloud(monkeypatch):
    # a radius spanning the whole cloud: N^2 / 2 pairs; the sample sends it to the capped k-NN path instead
    from scipy.spatial import cKDTree

    import qreg3d.frontend.descriptors as descriptors

    class NoPairs(cKDTree):
        def query_pairs(self, *args, **kwargs):
            raise AssertionError("query_pairs called on a dense cloud")

    monkeypatch.setattr(descriptors, "cKDTree", NoPairs)
    points, normals = _bumpy_surface(1500, seed=5)
    got = orient_normals_by_curvature(points, normals, 10.0, max_neighbours=64)
    np.testing.assert_array_equal(got, _brute_orientation(points, normals, 10.0, 64))


@pytest.mark.parametrize("fa, fb, match", [(np.ones((5, 33)), np.ones((0, 33)), r"M >= 1, .* got \(5, 33\) and \(0, 33\)"),
                                           (np.ones((5, 33)), np.ones((5, 32)), r"\(5, 33\) and \(5, 32\)"),
                                           (np.ones(33), np.ones((5, 33)), "must be")])
def test_match_features_names_bad_descriptors(fa, fb, match):
    from qreg3d.frontend import match_features

    with pytest.raises(ValueError, match=match):
        match_features(fa, fb)


def test_point_pair_features_keep_the_bits_of_the_summed_form():
    pytest.importorskip("torch", reason="qreg3d.frontend.learned needs the torch extra")
    from qreg3d.frontend.learned.inputs import point_pair_features

    rng = np.random.default_rng(1)
    points, normals = _bumpy_surface(300, seed=2)
    idx = rng.integers(0, 300, size=(300, 12))
    d = points[idx] - points[:, None, :]
    dist = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(dist, 1e-12)[..., None]
    ni, nj = normals[:, None, :], normals[idx]
    summed = np.stack([dist / 0.05, np.abs((ni * d).sum(-1)) / 0.05, np.abs((ni * u).sum(-1)),
                       np.abs((nj * u).sum(-1)), np.abs((ni * nj).sum(-1))], axis=-1)
    np.testing.assert_array_equal(point_pair_features(points, normals, idx, 0.05), summed)
