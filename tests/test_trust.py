"""``reliable`` and ``confidence``: never vouch for a wrong pose, invariant to moving the clouds together."""
import numpy as np
import pytest
from helpers import random_rotation, wavy_surface

import qreg3d
import qreg3d.lab.trust_suite
from qreg3d.lab.metrics import rotation_error
from qreg3d.core.confidence import (RELIABLE_CONFIDENCE, assess_pose, chance_inlier_probability,
                               runner_up_support, spread_count)
from qreg3d.lab.trust_suite import build_cases, run_case, similarity

MOVES = [similarity(1, 10.0), similarity(2, 1000.0), similarity(3, 1000.0, 10.0), similarity(4, 0.0, 0.01)]


def _easy_pair(seed=5, n=4000, K=600, ratio=0.3):
    rng = np.random.default_rng(seed)
    src = wavy_surface(rng, n, noise=0.002)
    R, t = random_rotation(rng, 50.0), np.array([0.3, -0.2, 0.5])
    tgt = src @ R.T + t
    corr = np.c_[rng.integers(0, n, K), rng.integers(0, n, K)]
    true = rng.choice(n, int(ratio * K), replace=False)
    corr[: len(true)] = np.c_[true, true]
    return src, tgt, corr, R


def test_correct_pose_is_reliable_and_confident():
    src, tgt, corr, R = _easy_pair()
    res = qreg3d.register(src, tgt, corr)
    assert rotation_error(res.rotation, R) < 1.0
    assert res.reliable and res.confidence >= RELIABLE_CONFIDENCE and res.message == ""
    trust = res.diagnostics["trust"]
    assert trust["log10_nfa"] < -10 and trust["num_spread"] > 20


def test_random_matches_are_never_reliable():
    rng = np.random.default_rng(7)
    src, tgt = wavy_surface(rng, 3000), wavy_surface(rng, 3000)
    for K in (100, 1000, 3000):
        corr = np.c_[rng.integers(0, 3000, K), rng.integers(0, 3000, K)]
        res = qreg3d.register(src, tgt, corr)
        assert not res.reliable and res.confidence < 0.5 and "low confidence" in res.message, K


@pytest.mark.parametrize("move", range(len(MOVES)))
def test_trust_is_invariant_to_moving_rotating_and_scaling_both_clouds(move):
    src, tgt, corr, _ = _easy_pair(seed=9, ratio=0.02, K=2000)
    case = qreg3d.lab.trust_suite.TrustCase("easy", "synthetic", "tune", src, tgt, src[corr[:, 0]], tgt[corr[:, 1]],
                                        None)
    a, b = run_case(case), run_case(case, transform=MOVES[move])
    assert a["reliable"] == b["reliable"]
    assert abs(a["confidence"] - b["confidence"]) < 1e-3  # float rounding of coordinates 1 km out
    assert a["trust_num_spread"] == b["trust_num_spread"]
    assert a["trust_support_spread"] == b["trust_support_spread"]
    assert a["trust_close_support_spread"] == b["trust_close_support_spread"]


def test_runner_up_does_not_depend_on_where_the_clouds_sit():
    """The old ambiguity test compared raw translations: 1 km from the origin, 1 deg moved t by 17 m."""
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (500, 3))
    R = np.stack([random_rotation(rng, a) for a in (0.0, 1.0, 30.0)])
    t = np.zeros((3, 3))
    support = np.array([100.0, 90.0, 40.0])
    near = runner_up_support(R, t, support, R[0], t[0], p, 0.05)
    far_p = p + 1000.0
    t_far = np.array([1000.0 - Ri @ np.full(3, 1000.0) for Ri in R])  # the same motions, expressed 1 km away
    assert runner_up_support(R, t_far, support, R[0], t_far[0], far_p, 0.05) == near == 40.0


def test_spread_count_and_chance_probability():
    rng = np.random.default_rng(4)
    cluster = rng.normal(scale=0.001, size=(50, 3))
    assert spread_count(cluster, 0.1) == 1
    assert spread_count(np.eye(3) * 10, 1.0) == 3
    q = rng.uniform(0, 1, (20000, 3))
    p = rng.uniform(0, 1, (20000, 3))
    pi = chance_inlier_probability(p, q, [0.05])
    expected = 4 / 3 * np.pi * 0.05**3  # volume of the ball in the unit cube (edge effects lower it a little)
    assert 0.7 * expected < pi.mean() < 1.05 * expected


def test_assess_pose_counts_only_agreeing_normals():
    rng = np.random.default_rng(6)
    p = rng.uniform(-1, 1, (300, 3))
    normals = np.tile([0.0, 0.0, 1.0], (300, 1))
    flipped = np.tile([1.0, 0.0, 0.0], (300, 1))
    good = assess_pose(np.eye(3), np.zeros(3), p, p, 0.05, num_tests=1000, normals_p=normals, normals_q=normals)
    bad = assess_pose(np.eye(3), np.zeros(3), p, p, 0.05, num_tests=1000, normals_p=normals, normals_q=flipped)
    assert good.num_spread > 50 and bad.num_spread == 0 and bad.confidence < good.confidence


def test_planar_support_is_not_trusted():
    """All inliers on one plane leave the pose free to slide in it (normal_spread ~ 0)."""
    rng = np.random.default_rng(8)
    p = np.c_[rng.uniform(-2, 2, (40, 2)), np.zeros(40)]
    n = np.tile([0.0, 0.0, 1.0], (40, 1))
    trust = assess_pose(np.eye(3), np.zeros(3), p, p, 0.05, num_tests=1000, normals_p=n, normals_q=n)
    assert trust.normal_spread < 1e-9


@pytest.mark.open3d
def test_trust_suite_synthetic_and_real(shared_data):
    """A slice of benchmarks/trust_suite.py: no wrong pose reliable, moving the clouds changes nothing."""
    pytest.importorskip("open3d")
    cases = build_cases(shared_data, synthetic=1, real_limit=4, ratios=(0.05, 0.003))
    assert {c.group for c in cases} >= {"synthetic-gt", "3dmatch-gt", "3dmatch-fpfh", "3dmatch-random"}
    rows = [run_case(c) for c in cases]
    wrong = [r["name"] for r in rows if r["reliable"] and not r["correct"]]
    assert not wrong, wrong
    correct = [r for r in rows if r["correct"]]
    assert len(correct) >= 8 and np.mean([r["reliable"] for r in correct]) >= 0.75
    for r, c in zip(rows[:6], cases[:6]):
        m = run_case(c, transform=MOVES[2])
        assert m["reliable"] == r["reliable"] and abs(m["confidence"] - r["confidence"]) < 1e-3, c.name


def test_chance_probability_counts_repeated_matches_like_distinct_ones():
    from qreg3d.core.confidence import chance_inlier_probability

    rng = np.random.default_rng(8)
    q = rng.uniform(0, 1, (300, 3))
    p = q + rng.normal(scale=0.05, size=q.shape)
    n = rng.normal(size=q.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rep = rng.integers(0, 300, 900)  # the same matches several times
    radii = np.array([0.05, 0.1])
    got = chance_inlier_probability(p[rep], q[rep], radii, n[rep], n[rep], 0.5)
    d2 = ((p[rep][:, None] - q[rep][None]) ** 2).sum(-1)
    agree = np.abs(n[rep] @ n[rep].T) >= 0.5
    want = np.stack([((d2 < r * r) & agree).sum(1) for r in radii]) / len(rep)
    np.testing.assert_array_equal(got, want)


def test_trust_suite_builds_a_second_real_pair_suite(shared_data):
    """The "new" split: every real pair reversed, other ratios and seeds, never used to fit the calibration."""
    cases = build_cases(shared_data, synthetic=0, real_limit=2, ratios=(0.01,), with_fpfh=False, new_suite=True)
    new = [c for c in cases if c.split == "new"]
    assert {c.group for c in new} == {"new-3dmatch-gt", "new-3dmatch-random"}
    assert {c.name.rsplit("/", 1)[1] for c in new} >= {"gt-1%", "gt-0.25%", "random"}
    old = {c.name: c for c in cases if c.split != "new"}
    for c in new:
        if c.transformation is not None:  # the reversed pair: target onto source, inverse ground truth
            twin = old[c.name.replace("new/", "").replace("-reversed", "").replace("0.25%", "1%")]
            np.testing.assert_allclose(c.transformation @ twin.transformation, np.eye(4), atol=1e-9)
            assert c.source is twin.target


def test_confidence_grows_with_spread_support_and_drops_on_a_plane():
    """The calibration's inputs: more independent inliers raise confidence, all inliers on one plane lower it."""
    from qreg3d.core.confidence import calibrated_confidence

    assert calibrated_confidence(-5.0, 0.3, 20, 10) > calibrated_confidence(-5.0, 0.3, 10, 10)
    assert calibrated_confidence(-5.0, 0.3, 20, 15) > calibrated_confidence(-5.0, 0.3, 20, 5)
    assert calibrated_confidence(-5.0, 0.3, 20, 10) > calibrated_confidence(-5.0, 0.0, 20, 10)
    assert calibrated_confidence(-20.0, 0.3, 20, 10) > calibrated_confidence(-5.0, 0.3, 20, 10)
