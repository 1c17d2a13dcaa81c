"""The pose's information / covariance (qreg3d.core.uncertainty) and inputs that no pose can settle (issue 23)."""
import numpy as np
import pytest
from helpers import random_rotation

import qreg3d
from qreg3d.core.degeneracy import SLIDE_STIFFNESS
from qreg3d.core.uncertainty import pose_uncertainty
from qreg3d.data.scenes_selfsimilar import scene_points, self_similar_pair


def _scene(kind, length, seed=0, noise=0.01):
    """Two noisy copies (source, target) of the same surface samples, registered by the identity."""
    rng = np.random.default_rng(seed)
    pts = scene_points(kind, rng, length)
    return pts + rng.normal(0, noise, pts.shape), pts + rng.normal(0, noise, pts.shape)


def test_corridor_weakest_direction_is_its_axis_and_grows_with_length():
    slides, stds = [], []
    for length in (8.0, 16.0, 32.0):
        x, y = _scene("room", length)  # a closed corridor: only its end walls fix the axis
        u = pose_uncertainty(x, y, np.eye(3), np.zeros(3), 0.3)
        assert abs(u.weakest_translation[0]) > 0.95, (length, u.weakest_translation)
        slides.append(u.translation_slide)
        stds.append(u.translation_std)
    assert slides[0] < slides[1] < slides[2] and stds[0] < stds[1] < stds[2], (slides, stds)
    u = pose_uncertainty(*_scene("corridor", 32.0), np.eye(3), np.zeros(3), 0.3)
    assert u.translation_stiffness < SLIDE_STIFFNESS and abs(u.weakest_translation[0]) > 0.95


def test_box_room_is_pinned_in_all_six_directions():
    u = pose_uncertainty(*_scene("room", 4.0), np.eye(3), np.zeros(3), 0.3)
    std = np.sqrt(np.diag(u.covariance))
    assert np.all(std[3:] < 0.01) and np.all(np.degrees(std[:3]) < 0.5), std
    assert u.translation_stiffness > 0.05 and u.rotation_stiffness > 0.01
    assert u.translation_slide < 2.0 and u.rotation_slide_deg < 30


@pytest.mark.parametrize("seed", [1, 2])
def test_information_moves_with_both_clouds(seed):
    pr = self_similar_pair("road", seed, length=20.0)
    tau = 0.4
    R, t = pr.transformation[:3, :3], pr.transformation[:3, 3]
    a = pose_uncertainty(pr.source, pr.target, R, t, tau)
    rng = np.random.default_rng(seed)
    Rg, d = random_rotation(rng, 180.0), rng.normal(size=3) * 100.0
    # both clouds mapped by x -> Rg x + d: the pose becomes G T G^-1
    b = pose_uncertainty(pr.source @ Rg.T + d, pr.target @ Rg.T + d, Rg @ R @ Rg.T, Rg @ t + d - Rg @ R @ Rg.T @ d,
                         tau)
    dx = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    M = np.block([[Rg.T, np.zeros((3, 3))], [-Rg.T @ dx, Rg.T]])
    assert np.allclose(b.information, M.T @ a.information @ M, rtol=1e-6, atol=1e-6 * np.abs(b.information).max())
    assert abs(abs(b.weakest_translation @ (Rg @ a.weakest_translation)) - 1) < 1e-6
    for f in ("translation_std", "translation_slide", "rotation_std_deg", "rotation_slide_deg", "num_points"):
        assert np.isclose(getattr(a, f), getattr(b, f), rtol=1e-6), f


def test_register_reports_information_covariance_and_weakest_direction():
    pr = self_similar_pair("room", 0, length=6.0)
    corr = np.c_[np.arange(0, len(pr.source), 7), np.arange(0, len(pr.source), 7)]
    tgt = pr.source @ pr.transformation[:3, :3].T + pr.transformation[:3, 3]
    res = qreg3d.register(pr.source, tgt, corr, tolerance=(5.0, 0.5))
    assert res.information.shape == res.covariance.shape == (6, 6)
    assert res.reliable and res.tolerance == [5.0, 0.5]
    unc = res.diagnostics["uncertainty"]
    assert len(unc["weakest_translation"]) == 3 and unc["translation_std"] < 0.05 and unc["rotation_std_deg"] < 1
    assert res.to_dict()["information"] == res.information.tolist()
    with pytest.raises(ValueError, match="tolerance"):
        qreg3d.register(pr.source, tgt, corr, tolerance=(5.0, -1.0))


def _degenerate_inputs():
    rng = np.random.default_rng(0)
    n = 3000
    line = np.c_[np.linspace(0, 10, n), np.zeros((n, 2))] + rng.normal(0, 1e-3, (n, 3))
    plane = np.c_[rng.uniform(0, 5, (n, 2)), rng.normal(0, 1e-3, n)]
    scene = qreg3d.data.load_synthetic_objects(limit=1)[0].source
    return {"collinear": (line, line + [0.1, 0, 0]), "single plane": (plane, plane + [0.1, 0.05, 0]),
            "mirrored": (scene, scene * [-1, 1, 1])}


DEGENERATE = _degenerate_inputs()
METHODS = [m for m in qreg3d.methods() if m not in ("file", "lgr")]  # these two need inputs of their own


@pytest.mark.parametrize("kind", list(DEGENERATE))
def test_degenerate_inputs_are_never_reliable_whatever_the_method(kind):
    src, tgt = DEGENERATE[kind]
    idx = np.random.default_rng(1).choice(len(src), 1000, replace=False)
    for method in METHODS:
        try:
            res = qreg3d.register(src, tgt, np.c_[idx, idx], method=method)
        except ImportError:  # an extra (open3d, kiss-matcher) not installed
            continue
        assert not res.reliable and res.confidence == 0.0 and res.message, (kind, method, res.message)
