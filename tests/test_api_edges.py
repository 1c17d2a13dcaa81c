"""Rough edges a new user hit in the Python API: each gives the right answer or a clear error."""
import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

import qreg3d
from qreg3d.metrics import rotation_error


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
    src, tgt, corr, scores = qreg3d.features.fpfh_correspondences(pair.source, pair.target, voxel_size=v)
    res = qreg3d.register(voxel_downsample(pair.source, v / 2), voxel_downsample(pair.target, v / 2),
                          (src[corr[:, 0]], tgt[corr[:, 1]]), scores=scores)
    direct = qreg3d.register_clouds(pair.source, pair.target, voxel_size=v)
    np.testing.assert_array_equal(res.transformation, direct.transformation)
