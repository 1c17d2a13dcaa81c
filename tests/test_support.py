"""Normal-consistent support (core/support.py, qreg's ``support`` option; issue 22)."""
import numpy as np
import pytest
from helpers import random_rotation

import qreg3d
from qreg3d.core.scoring import PoseResiduals, score_hypotheses
from qreg3d.core.support import NormalGatedResiduals, normal_agreement, score_hypotheses_normals
from qreg3d.lab.metrics import rotation_error


def problem(rng, K=1500, H=200):
    """Matches (half exact under R, t), unit normals consistent under R for every match, H poses (the true first)."""
    R, t = random_rotation(rng), rng.normal(size=3)
    p = rng.uniform(-1, 1, (K, 3))
    q = p @ R.T + t
    q[K // 2:] = rng.uniform(-1, 1, (K - K // 2, 3)) @ R.T + t + 5.0  # outliers: 5 units off
    n_p = rng.normal(size=(K, 3))
    n_p /= np.linalg.norm(n_p, axis=1, keepdims=True)
    Rs = np.stack([R] + [random_rotation(rng) for _ in range(H - 1)])
    ts = np.concatenate([t[None], rng.normal(size=(H - 1, 3))])
    return Rs, ts, p, q, n_p, (n_p @ R.T) * rng.choice([-1.0, 1.0], (K, 1))


@pytest.mark.parametrize("sequential", [False, True])
def test_agreeing_normals_give_the_distance_support(sequential):
    rng = np.random.default_rng(0)
    R, t, p, q, n_p, _ = problem(rng)
    # normals that agree under every pose: n_q = R_h n_p cannot hold for all h, but cos_min = 0 accepts all
    a = score_hypotheses(R, t, p, q, 0.05, sequential=sequential, seed=1)
    b = score_hypotheses_normals(R, t, p, q, n_p, n_p, 0.05, cos_min=0.0, sequential=sequential, seed=1)
    np.testing.assert_array_equal(a.support, b.support)
    assert a.best == b.best == 0


def test_disagreeing_inliers_do_not_count():
    rng = np.random.default_rng(1)
    R, t, p, q, n_p, n_q = problem(rng)
    K = len(p)
    good = score_hypotheses_normals(R, t, p, q, n_p, n_q, 0.05, cos_min=np.cos(np.radians(30)))
    assert good.best == 0 and good.support[0] == K // 2
    flipped = n_q.copy()
    flipped[: K // 4] = np.cross(n_q[: K // 4], rng.normal(size=(K // 4, 3)))  # perpendicular: 90 deg off
    flipped /= np.linalg.norm(flipped, axis=1, keepdims=True)
    bad = score_hypotheses_normals(R, t, p, q, n_p, flipped, 0.05, cos_min=np.cos(np.radians(30)))
    assert bad.support[0] == K // 2 - K // 4
    prof = score_hypotheses_normals(R, t, p, q, n_p, n_q, 0.05, cos_min=np.cos(np.radians(30)), profile=True)
    assert prof.support[0] == pytest.approx(K // 2)  # exact inliers: weight 1 each


def test_gated_residuals():
    rng = np.random.default_rng(2)
    R, t, p, q, n_p, n_q = problem(rng, K=100, H=3)
    r2 = NormalGatedResiduals(p, q, n_p, n_q, np.cos(np.radians(30)))(R, t)
    agree = normal_agreement(R, n_p, n_q, np.cos(np.radians(30)))
    assert agree[0].all()
    np.testing.assert_array_equal(np.isinf(r2), ~agree)
    np.testing.assert_allclose(r2[agree], PoseResiduals(p, q)(R, t)[agree])


@pytest.mark.parametrize("support", ["distance", "normals", "normals-profile"])
def test_qreg_registers_with_each_support(room, support):
    pair, corr = room
    res = qreg3d.register(pair.source, pair.target, corr, method="qreg", support=support)
    assert rotation_error(res.rotation, pair.transformation[:3, :3]) < 2.0
    assert np.linalg.norm(res.translation - pair.transformation[:3, 3]) < 0.05
    again = qreg3d.register(pair.source, pair.target, corr, method="qreg", support=support)
    np.testing.assert_array_equal(res.transformation, again.transformation)


def test_bad_support_options_name_the_problem():
    x = np.random.default_rng(0).normal(size=(200, 3))
    c = np.c_[np.arange(50), np.arange(50)]
    for opt, what in ((dict(support="frames"), "unknown support 'frames'; available: distance, normals"),
                      (dict(support_angle=0.0), r"support_angle must be a number in \(0, 90\]"),
                      (dict(support_angle=float("nan")), r"support_angle must be a number in \(0, 90\]"),
                      (dict(support_angle=120.0), r"support_angle must be a number in \(0, 90\]")):
        with pytest.raises(ValueError, match=what):
            qreg3d.register(x, x, c, method="qreg", **opt)


def test_profile_cost_is_monotone_and_one_at_tau():
    from qreg3d.core.support import profile_cost

    x = np.linspace(0, 2, 201)
    c = profile_cost(x)
    assert c[0] == 0 and np.all(np.diff(c) >= 0) and np.all(c[x >= 1] == 1)
    assert profile_cost(np.array(1 / 16)) == pytest.approx((1 / 16 + 1 / 4 + 1) / 3)


def test_profile_support_weighs_a_true_inlier_near_one_and_a_chance_one_low():
    from qreg3d.core.support import profile_support

    p = np.zeros((3, 3))
    q = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.09], [0.0, 0.0, 0.2]])  # tau = 0.1: inside, near tau, outside
    s = [profile_support(np.eye(3), np.zeros(3), p[i:i + 1], q[i:i + 1], 0.1) for i in range(3)]
    assert s[0] > 0.9 and 0 < s[1] < 0.1 and s[2] == 0
    assert profile_support(np.eye(3), np.zeros(3), p, q, 0.1, weights=[2.0, 0.0, 1.0]) == pytest.approx(2 * s[0])
