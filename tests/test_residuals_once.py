"""The final pose's residuals on the matches are computed once per ``register`` and shared by the result's
inliers / fitness / RMSE and the trust step (issue 20).  Counted by wrapping every module's ``rotate_translate``
(where ``R p + t`` of one pose is formed) and keeping the calls on the K matches under the final pose, split
into those inside the estimator (its search may meet the final pose as a candidate) and those after it returned."""
import sys

import numpy as np
import pytest

import qreg3d
import qreg3d.geometry
from qreg3d.estimators import ESTIMATORS


@pytest.fixture
def pose_moves(monkeypatch):
    """Records (R (3, 3), t (3,), rows, after the estimator returned) of every single-pose ``rotate_translate``
    call in the package, and whether each Estimate returned carried its residuals (``calls``, ``handed``)."""
    real, calls, estimates, state = qreg3d.geometry.rotate_translate, [], [], {"after": False}

    def counting(R, t, X):
        if np.ndim(R) == 2:
            calls.append((np.array(R), np.array(t), len(X), state["after"]))
        return real(R, t, X)

    for name, module in list(sys.modules.items()):
        if name.startswith("qreg3d") and getattr(module, "rotate_translate", None) is real:
            monkeypatch.setattr(module, "rotate_translate", counting)
    for estimator in set(ESTIMATORS.values()):
        def estimate(problem, options, _real=estimator.estimate):
            state["after"] = False
            out = _real(problem, options)
            estimates.append(out.residuals is not None)  # handed over by the estimator
            state["after"] = True
            return out
        monkeypatch.setattr(estimator, "estimate", estimate)
    return calls, estimates


def _times(calls, R, t, K, after) -> int:
    return sum(1 for Rc, tc, n, a in calls if a == after and n == K and np.array_equal(Rc, R)
               and np.array_equal(tc, t))


@pytest.fixture
def pair(room):
    pr, c = room
    return pr.source, pr.target, c


@pytest.mark.parametrize("method", ["qreg", "q", "ransac-1k", "rl", "sc2pcr", "wk"])
def test_the_final_residuals_are_computed_once(pair, pose_moves, method):
    source, target, c = pair
    calls, handed = pose_moves
    options = {"iterations": 300} if method in ("ransac-1k", "rl") else {}
    res = qreg3d.register(source, target, c, method=method, seed=0, **options)
    handed_over = handed[-1]  # sc2pcr: its refinement's last residuals
    assert handed_over == (method == "sc2pcr")
    assert _times(calls, res.rotation, res.translation, len(c), after=True) == (0 if handed_over else 1), method
    r2 = np.sum((source[c[:, 0]] @ res.rotation.T + res.translation - target[c[:, 1]]) ** 2, axis=1)
    np.testing.assert_array_equal(res.inliers, np.flatnonzero(r2 < res.inlier_threshold**2))
    trust = res.diagnostics["trust"]
    assert trust["num_inliers"] == res.num_inliers
    if method in ("qreg", "q", "ransac-1k", "rl"):  # estimators with competing hypotheses: the runner-up is known
        assert trust["runner_up_support"] is not None and trust["margin"] is not None
    else:
        assert trust["runner_up_support"] is None and trust["margin"] is None


def test_icp_refinement_scores_the_refined_pose_and_trusts_the_unrefined_one(pair, pose_moves):
    source, target, c = pair
    calls, _ = pose_moves
    base = qreg3d.register(source, target, c, method="wk")
    calls.clear()
    res = qreg3d.register(source, target, c, method="wk", refine="icp")
    K = len(c)
    assert _times(calls, base.rotation, base.translation, K, after=True) == 1  # trust's (the unrefined pose)
    assert _times(calls, res.rotation, res.translation, K, after=True) == 1  # the refined pose's inliers
    assert res.confidence == base.confidence and res.reliable == base.reliable
