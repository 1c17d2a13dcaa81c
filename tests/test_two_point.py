"""Two-point oriented hypotheses (section 3.2's second case): solver, pair filter, errors, qreg's option."""
import numpy as np
import pytest
from helpers import random_rotation

import qreg3d
from qreg3d.core.hypotheses import PAIR_SIGNS, hypotheses_from_oriented_pairs, oriented_pair_consistency
from qreg3d.lab.metrics import rotation_error


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def oriented_problem(rng, R, t, K=40):
    """K exact oriented correspondences (source -> target by R, t); target normals with random signs."""
    p = rng.uniform(-1, 1, (K, 3))
    n = unit(rng.normal(size=(K, 3)))
    flips = rng.choice([-1.0, 1.0], K)
    return p, p @ R.T + t, n, (n @ R.T) * flips[:, None], flips


def sign_column(si, sj):
    return int(np.flatnonzero((PAIR_SIGNS == [si, sj]).all(axis=1))[0])


@pytest.mark.parametrize("angle", [None, 30.0, 179.9])
def test_two_exact_oriented_correspondences_give_the_exact_pose(angle):
    rng = np.random.default_rng(3)
    R, t = random_rotation(rng, angle), rng.normal(size=3)
    p, q, n, m, flips = oriented_problem(rng, R, t)
    pairs = np.array([[i, (i + 5) % len(p)] for i in range(len(p))])
    ok = oriented_pair_consistency(p, q, n, m, pairs, 0.01, min_length=0.1)
    true_col = np.array([sign_column(flips[i], flips[j]) for i, j in pairs])
    long_enough = np.linalg.norm(p[pairs[:, 1]] - p[pairs[:, 0]], axis=1) > 0.1
    normals_off_d = np.array([max(np.linalg.norm(np.cross(n[i], unit(p[j] - p[i]))),
                                  np.linalg.norm(np.cross(n[j], unit(p[j] - p[i])))) > np.sin(np.radians(20))
                              for i, j in pairs])
    # the true sign pattern of every well-posed pair passes the filter
    np.testing.assert_array_equal(ok[np.arange(len(pairs)), true_col], long_enough & normals_off_d)
    good = np.flatnonzero(ok[np.arange(len(pairs)), true_col])
    Rh, th = hypotheses_from_oriented_pairs(p, q, n, m, pairs[good], PAIR_SIGNS[true_col[good]])
    assert Rh.shape == (len(good), 3, 3) and th.shape == (len(good), 3)
    np.testing.assert_allclose(Rh, np.broadcast_to(R, Rh.shape), atol=1e-9)
    np.testing.assert_allclose(th, np.broadcast_to(t, th.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(Rh), 1.0, atol=1e-12)


def test_default_signs_are_plus_one():
    rng = np.random.default_rng(4)
    R, t = random_rotation(rng), rng.normal(size=3)
    p, q, n, _, _ = oriented_problem(rng, R, t, K=2)
    Rh, th = hypotheses_from_oriented_pairs(p, q, n, n @ R.T, np.array([[0, 1]]))
    np.testing.assert_allclose(Rh[0], R, atol=1e-9)
    np.testing.assert_allclose(th[0], t, atol=1e-9)


def test_filter_rejects_inconsistent_pairs():
    rng = np.random.default_rng(5)
    R, t = random_rotation(rng), rng.normal(size=3)
    # source: two points 1 apart along x, normals well off that direction
    p = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    n = unit(np.array([[0.3, 1.0, 0.2], [0.5, 0.1, 1.0]]))
    q, m = p @ R.T + t, n @ R.T
    pair = np.array([[0, 1]])

    def accepted(p_=p, q_=q, n_=n, m_=m, **kw):
        return oriented_pair_consistency(p_, q_, n_, m_, pair, 0.01, min_length=kw.get("min_length", 0.1))[0]

    assert accepted().tolist() == [True, False, False, False]
    q_long = q.copy()
    q_long[1] += 0.05 * unit(q[1] - q[0])  # 5 cm longer: beyond 2 x the 1 cm threshold
    assert not accepted(q_=q_long).any()
    m_turned = m.copy()
    m_turned[1] = unit(m[1] + 0.8 * np.cross(m[1], unit(q[1] - q[0])))  # ~40 deg about the pair's direction
    assert not accepted(m_=m_turned).any()
    assert not accepted(min_length=2.0).any()  # shorter than the minimum length
    assert accepted(m_=-m).tolist() == [False, False, False, True]  # both target normals flipped
    mirror = np.diag([1.0, 1.0, -1.0])  # a reflection keeps every angle but the handedness
    assert not accepted(q_=p @ mirror, m_=n @ mirror).any()
    along = np.array([[1.0, 0, 0], [1.0, 0.1, 0]])  # both normals near d: rotation about d undefined
    assert not accepted(n_=unit(along), m_=unit(along) @ R.T).any()


def test_unknown_two_point_mode_is_an_error():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    with pytest.raises(ValueError, match="two_point"):
        qreg3d.register(x, x, np.c_[np.arange(50), np.arange(50)], method="qreg", two_point="all")


@pytest.mark.parametrize("mode", ["neighbours", "anchors", "both"])
def test_qreg_with_two_point_hypotheses_registers(room, mode):
    pair, corr = room
    opts = dict(method="qreg", two_point=mode, two_point_anchors=32, two_point_below=np.inf)  # ungated
    res = qreg3d.register(pair.source, pair.target, corr, **opts)
    assert rotation_error(res.rotation, pair.transformation[:3, :3]) < 2.0
    assert np.linalg.norm(res.translation - pair.transformation[:3, 3]) < 0.05
    d = res.diagnostics
    assert d["two_point_hypotheses"] > 0 and res.num_hypotheses > 4 * d["num_valid"]
    again = qreg3d.register(pair.source, pair.target, corr, **opts)
    np.testing.assert_array_equal(res.transformation, again.transformation)


@pytest.mark.parametrize("method, gate", [("qreg", "count"), ("qreg", "profile"), ("q", "count"), ("q", "profile")])
def test_two_point_gate(room, method, gate):
    # 50 true matches of 1000: the found pose has more support (count or profile) than a gate of 10, less than
    # one of 1000
    pair, corr = room
    opts = dict(method=method, two_point="anchors", two_point_gate=gate)
    skipped = qreg3d.register(pair.source, pair.target, corr, two_point_below=10, **opts)
    assert "two_point_hypotheses" not in skipped.diagnostics
    plain = qreg3d.register(pair.source, pair.target, corr, method=method, two_point="off")
    np.testing.assert_array_equal(skipped.transformation, plain.transformation)
    ran = qreg3d.register(pair.source, pair.target, corr, two_point_below=1000, two_point_anchors=32, **opts)
    assert ran.diagnostics["two_point_hypotheses"] > 0
    # q returns an unrefined hypothesis: a few degrees off, as plain q's own
    assert rotation_error(ran.rotation, pair.transformation[:3, :3]) < (2.0 if method == "qreg" else 5.0)
    if method == "qreg" and gate == "profile":  # the pick between the two LO poses is by profile support
        d = ran.diagnostics
        assert d["two_point_used"] == (d["two_point_profile_support"] > d["lo_profile_support"])


def test_off_adds_no_hypotheses(room):
    pair, corr = room
    res = qreg3d.register(pair.source, pair.target, corr, method="qreg")
    assert "two_point_hypotheses" not in res.diagnostics and res.num_hypotheses == 4 * res.diagnostics["num_valid"]


def test_bad_two_point_options_name_the_problem():
    # (the pairs themselves are built by qreg, so core.hypotheses trusts them: issue 20, validation once)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    c = np.c_[np.arange(50), np.arange(50)]
    for opt, what in ((dict(two_point_anchors=-1), "two_point_anchors must be an integer >= 0"),
                      (dict(two_point_anchors=1.5), "two_point_anchors must be an integer >= 0"),
                      (dict(two_point_neighbours=-3), "two_point_neighbours must be an integer >= 0"),
                      (dict(two_point_below=float("nan")), r"two_point_below must be a number in \[0, inf\]"),
                      (dict(two_point_gate="normals"), r"unknown two_point_gate 'normals'; available: count, profile")):
        with pytest.raises(ValueError, match=what):
            qreg3d.register(x, x, c, method="qreg", **opt)
