"""qreg3d.geometry: the rigid-motion helpers are bit-identical to the inline formulas they replaced."""
import numpy as np
import pytest
from helpers import random_rotation
from scipy.spatial import cKDTree

from qreg3d.geometry import (overlap_fraction, overlap_mask, relative_pose, rodrigues, rotation_angle_deg,
                             rotation_error_deg, so3_exp, transform_points)


def _pose(rng):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng), rng.normal(size=3)
    return T


def test_transform_points_bit_identical_to_inline():
    rng = np.random.default_rng(0)
    X, T = rng.normal(size=(1000, 3)) * 50, _pose(rng)
    assert np.array_equal(transform_points(T, X), X @ T[:3, :3].T + T[:3, 3])


@pytest.mark.torch
def test_transform_points_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    X, T = rng.normal(size=(50, 3)), _pose(rng)
    out = transform_points(torch.as_tensor(T), torch.as_tensor(X))
    # two libraries' matmuls may round differently (BLAS kernels): a tolerance, never bit equality
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), transform_points(T, X), rtol=1e-12, atol=1e-12)


def test_rotations():
    rng = np.random.default_rng(2)
    R = random_rotation(rng, 30.0)
    assert rotation_angle_deg(R) == pytest.approx(30.0) and rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
    assert rotation_error_deg(np.stack([R, np.eye(3)]), R) == pytest.approx([0.0, 30.0], abs=1e-5)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    w = 0.7 * axis
    assert np.array_equal(so3_exp(w), rodrigues(w / np.linalg.norm(w), np.linalg.norm(w)))
    assert rotation_angle_deg(rodrigues(axis, 0.7)) == pytest.approx(np.degrees(0.7))
    assert np.array_equal(so3_exp(np.zeros(3)), np.eye(3))


def test_relative_pose_and_overlap():
    rng = np.random.default_rng(3)
    Pa, Pb = _pose(rng), _pose(rng)
    T = relative_pose(Pa, Pb)  # b -> a
    X = rng.uniform(-1, 1, size=(2000, 3))
    world = transform_points(Pb, X)
    np.testing.assert_allclose(transform_points(T, X), transform_points(np.linalg.inv(Pa), world), atol=1e-12)
    tgt = transform_points(T, X[:1000])  # half of X lands exactly on target points
    mask = overlap_mask(X, tgt, T, 1e-6)
    assert mask[:1000].all() and mask.dtype == bool
    d, _ = cKDTree(tgt).query(transform_points(T, X))
    assert np.array_equal(mask, d < 1e-6) and overlap_fraction(X, tgt, T, 1e-6) == mask.mean()
    assert overlap_fraction(np.empty((0, 3)), tgt, T, 0.1) == 0.0
