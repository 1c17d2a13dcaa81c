"""How far to trust a pose: an a-contrario test of its support, and the calibrated ``confidence``.

A wrong pose still collects inliers by chance, and how many depends on K, the threshold and where the matched
points lie (on 2-D surfaces, packed into the overlap, ...), so a fixed "at least 6 inliers" says little.  Following
the a-contrario model of Moisan & Stival (2004, AC-RANSAC / ORSA) the support is compared with what the same pose
would collect if the matches carried no information:

* an inlier must agree in position (``|R p_i + t - q_i| < tau``) and in surface orientation: the PCA normals
  of the two points (from the k = 50 neighbourhoods of the surface fits; k = 16 kept only 74-83 % of true
  3DMatch matches within 30 deg, k = 50 80-95 %), the source one rotated by R, within ``NORMAL_ANGLE`` degrees (sign-free).  True matches
  mostly agree (PCA normals of true matches differ by 7.8 deg median, docs/design.md), chance ones mostly not;
* null hypothesis: the target side of each match is one of the K matched target points drawn at random (the
  matches are shuffled).  Under the pose, match i is then a chance inlier with probability
  ``pi_i = #{j : q_j within tau of R p_i + t, normals agreeing} / K``, measured on the data themselves, so it
  accounts for the geometry of the matched points (surfaces, dominant floor / wall orientations) without any
  volume or density model;
* chance inliers of correlated matches (a matcher maps the neighbours of one point to the neighbours of its
  match) count once: inliers closer than ``SPREAD_RADIUS`` thresholds to an already counted one are not counted
  (greedy, in index order);
* ``log10 NFA = log10(num_tests) + log10 P(Binomial(K, mean pi) >= n_spread)``: the expected number of poses
  among the ``num_tests`` scored that are this well supported by chance (meaningful when far below 0).

``confidence`` is a logistic function of ``-log10 NFA``, of how spread the inliers' normals are (all on one plane
leaves the pose free to slide) and of ``log2`` of the spread support (inliers at least one threshold apart) at
the threshold and at half of it (a support profile: true inliers sit well inside, chance ones anywhere), fitted by ``python benchmarks/trust_suite.py --fit`` on synthetic pairs and
half of the shared real pairs, reported on the rest (docs/trust.md).  Every quantity is invariant to moving,
rotating or uniformly scaling both clouds together (with the threshold scaled alike, as the default rule does).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import betainc

from . import kernels
from .scoring import Residuals, residuals_of
from .surface import unique_rows

__all__ = ["Trust", "assess_pose", "calibrated_confidence", "calibration_features", "chance_inlier_probability",
           "log10_nfa", "match_normals", "runner_up_support", "spread_count", "support_and_runner_up"]

NORMAL_ANGLE = 30.0  # degrees; an inlier's two normals must agree this well (sign-free)
RADIUS_FRACTIONS = (0.25, 0.5, 1.0)  # the a-contrario test runs at these fractions of the inlier threshold
SPREAD_RADIUS = 2.0  # inliers closer than this many thresholds (source side) count once in the NFA
SUPPORT_RADIUS = 1.0  # ... and this many for the calibration's support features (docs/trust.md)
CLOSE_FRACTION = 0.5  # the second support feature counts inliers within this fraction of the threshold
FAR_DISPLACEMENT = 3.0  # a hypothesis "disagrees" when it moves the matched points by > 3 thresholds (RMS)
LOG10_NFA_CLIP = 50.0
# normal_spread enters on a log scale (floored here): one plane (~0.01) must weigh far less than two (~0.1)
NORMAL_SPREAD_FLOOR = 1e-3
# |log10 NFA| beyond LOG10_NFA_CLIP carries no more information for the calibration.
MARGIN_CLIP = 5.0  # log2 support ratio: a runner-up of 0 (nothing disagrees) counts as 32x
# Logistic calibration, fitted by `python benchmarks/trust_suite.py --fit` (docs/trust.md):
#   confidence = sigmoid(intercept + nfa * clip(-log10 NFA) + normal_spread * log10(max(normal_spread, 1e-3))
#                        + support * log2(max(support_spread, 1)) + close_support * log2(max(close_support_spread, 1)))
# The margin over the runner-up is reported but not used: fitted with it, its weight came out negative.
CALIBRATION = {"intercept": -10.464, "nfa": 0.286, "normal_spread": 1.299, "support": 0.527,
               "close_support": 3.278}
RELIABLE_CONFIDENCE = 0.9  # reliable = confidence >= this (and the estimator raised no concern)


@dataclass(frozen=True)
class Trust:
    """Evidence for one pose and the resulting ``confidence`` in [0, 1].

    Attributes:
        num_inliers: n, correspondences within the threshold.  num_spread: those whose normals also agree
            (when normals are given) and that lie at least
            ``SPREAD_RADIUS`` thresholds apart on the source side (greedy, in index order).
        chance_inliers: K * mean pi, the support expected if the matches were shuffled.
        log10_nfa: log10 of the number of false alarms (see the module docstring); <= 0 is meaningful.
        margin: log2(support / support of the best disagreeing hypothesis); None when unknown.
        normal_spread: second eigenvalue of the scatter matrix of the inliers' (target) normals, in [0, 0.5]:
            ~0 when all inliers lie on one plane (the pose is then not pinned down).
        support_spread: inliers kept by :func:`spread_count` at ``SUPPORT_RADIUS`` thresholds (no normal test).
        close_support_spread: the same for the inliers within ``CLOSE_FRACTION`` of the threshold.
        confidence: calibrated probability that the pose is right.
    """

    num_inliers: int
    num_spread: int
    chance_inliers: float
    log10_nfa: float
    margin: float | None
    normal_spread: float
    support_spread: int
    close_support_spread: int
    confidence: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def match_normals(problem, side: str) -> np.ndarray:
    """(K, 3) unit PCA normals (sign arbitrary) at the matched points of ``side`` ("source": p, "target": q) of
    an :class:`~qreg3d.estimators.Problem`, from the k-neighbourhoods it already gathered: one fit per distinct
    point (:meth:`Problem.unique`), so a point matched several times costs one fit."""
    inverse = problem.unique(side)[1]
    return kernels.pca_normals(problem.source if side == "source" else problem.target,  # = pca_frames' normals
                               problem.neighbours(side, unique=True))[inverse]


def chance_inlier_probability(p_moved: np.ndarray, q: np.ndarray, radii, n_moved=None, n_q=None,
                              min_cos: float = 0.0) -> np.ndarray:
    """(S, K) probability that match i is an inlier at each radius if its target were a random one of the K
    matched targets.

    Args:
        p_moved: (K, 3) source points of the matches, moved into the target frame by the pose.
        q: (K, 3) target points of the matches.  radii: (S,) inlier distances, ascending.
        n_moved, n_q: optional (K, 3) unit normals (source ones rotated by the pose); a chance inlier then
            also needs ``|n_moved_i . n_q_j| >= min_cos``.
    """
    radii = np.asarray(radii, dtype=np.float64)
    # A point matched several times (large K on a small cloud) is one row on each side, a repeated target
    # counting its multiplicity: the number of (i, j) pairs then stays that of the distinct points (not ~K^2).
    a = p_moved if n_moved is None else np.c_[p_moved, n_moved]
    b = q if n_q is None else np.c_[q, n_q]
    (a_first, a_inv), (b_first, b_inv) = unique_rows(a), unique_rows(b)
    a, b = a[a_first], b[b_first]
    mult = np.bincount(b_inv, minlength=len(b)).astype(np.float64)
    pairs = cKDTree(a[:, :3]).sparse_distance_matrix(cKDTree(b[:, :3]), radii[-1], output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    d2 = np.sum((a[i, :3] - b[j, :3]) ** 2, axis=1)
    if n_moved is not None:
        keep = np.abs(np.einsum("ij,ij->i", a[i, 3:], b[j, 3:])) >= min_cos
        i, j, d2 = i[keep], j[keep], d2[keep]
    counts = np.stack([np.bincount(i[d2 < r * r], weights=mult[j[d2 < r * r]], minlength=len(a)) for r in radii])
    return counts[:, a_inv] / len(q)


def spread_count(points: np.ndarray, radius: float) -> int:
    """Number of points kept by a greedy pass in index order that skips any point within ``radius`` of a
    kept one; points (n, 3).  Rigid-motion invariant (index order and distances only)."""
    if len(points) <= 1:
        return len(points)
    # One thread: for the usual tens of inliers, starting worker threads cost more than the query.
    near = cKDTree(points).query_ball_point(points, radius)
    removed = np.zeros(len(points), dtype=bool)
    kept = 0
    for i in range(len(points)):
        if not removed[i]:
            kept += 1
            removed[near[i]] = True
    return kept


def log10_nfa(num_spread: int, K: int, p0: float, num_tests: int) -> float:
    """log10(num_tests * P(Binomial(K, p0) >= num_spread)), clipped to +-``LOG10_NFA_CLIP``."""
    if num_spread <= 0:
        return float(np.log10(max(num_tests, 1)))
    p0 = min(max(p0, 1e-12), 1.0)
    if num_spread > K:
        return -LOG10_NFA_CLIP
    # P(Binomial(K, p0) >= k) = I_p0(k, K - k + 1): scipy.special's betainc is the same Boost ibeta that
    # scipy.stats.binom.logsf evaluates (bit-identical on 20 000 random (k, K, p0)); scipy.stats itself would add
    # ~0.5 s to every process's start (issue 21), scipy.special already comes with scipy.spatial.
    tail = np.log(betainc(num_spread, K - num_spread + 1, p0)) / np.log(10)
    return float(np.clip(np.log10(max(num_tests, 1)) + tail, -LOG10_NFA_CLIP, LOG10_NFA_CLIP))


def runner_up_support(R: np.ndarray, t: np.ndarray, support: np.ndarray, best_R: np.ndarray,
                      best_t: np.ndarray, p: np.ndarray, threshold: float) -> float:
    """Highest support among hypotheses that disagree with the pose (best_R, best_t).

    A hypothesis disagrees when it moves the matched source points p (K, 3) by more than ``FAR_DISPLACEMENT``
    thresholds RMS from where the pose puts them: ``mean |dR p_i + dt|^2 = tr(dR^T dR C) + |dR m + dt|^2``
    with ``dR = R_h - R``, ``dt = t_h - t``, m and C the mean and covariance of p.  Measured on the points,
    not on raw translation vectors, so it does not depend on where the clouds sit or how they are turned.

    Args:
        R: (H, 3, 3), t: (H, 3) hypotheses source -> target; support: (H,) their support.
    Returns:
        The runner-up support (0.0 when no hypothesis disagrees).
    """
    m = p.mean(axis=0)
    C = np.cov(p.T, bias=True) if len(p) > 1 else np.zeros((3, 3))
    dR, dt = R - best_R, t - best_t
    shift = np.einsum("hij,j->hi", dR, m) + dt
    msd = np.einsum("hki,hkj,ij->h", dR, dR, C) + np.einsum("hi,hi->h", shift, shift)
    far = msd > (FAR_DISPLACEMENT * threshold) ** 2
    return float(support[far].max()) if far.any() else 0.0


def support_and_runner_up(hypotheses, best_R, best_t, p, r2, threshold: float) -> tuple[float, float]:
    """(support of the pose (count, or weighted count with the hypotheses' weights (K,)), :func:`runner_up_support`).

    Args:
        hypotheses: the estimator's scored :class:`~qreg3d.estimators.Hypotheses` (R (H, 3, 3), t (H, 3),
            support (H,), weights (K,) or None).
        best_R (3, 3), best_t (3,): its pose.  p: (K, 3) source points.  r2: (K,) the pose's squared residuals
            (:class:`~qreg3d.core.scoring.Residuals`, not recomputed here).  threshold: inlier distance.
    """
    inl = r2 < threshold**2
    w = hypotheses.weights
    own = float(inl.sum() if w is None else w[inl].sum())
    return own, runner_up_support(hypotheses.R, hypotheses.t, hypotheses.support, best_R, best_t, p, threshold)


def calibration_features(log10_nfa_value: float, normal_spread: float, support_spread: int,
                         close_support_spread: int) -> np.ndarray:
    """(4,) the calibration's inputs, in the order of ``CALIBRATION`` after the intercept; all are counts,
    probabilities or eigenvalues of unit normals, so invariant to moving, rotating and scaling both clouds."""
    return np.array([min(-log10_nfa_value, LOG10_NFA_CLIP), np.log10(max(normal_spread, NORMAL_SPREAD_FLOOR)),
                     np.log2(max(support_spread, 1)), np.log2(max(close_support_spread, 1))])


def calibrated_confidence(log10_nfa_value: float, normal_spread: float, support_spread: int,
                          close_support_spread: int) -> float:
    """sigmoid of the ``CALIBRATION`` linear score of :func:`calibration_features`."""
    c = CALIBRATION
    x = calibration_features(log10_nfa_value, normal_spread, support_spread, close_support_spread)
    z = c["intercept"] + float(np.dot([c["nfa"], c["normal_spread"], c["support"], c["close_support"]], x))
    return float(1.0 / (1.0 + np.exp(-z)))


def assess_pose(R: np.ndarray, t: np.ndarray, p: np.ndarray, q: np.ndarray, threshold: float, *,
                num_tests: int, normals_p=None, normals_q=None, support: float | None = None,
                runner_up: float | None = None, residuals: Residuals | None = None) -> Trust:
    """Trust in the pose x_target = R x_source + t given the matches (p, q).

    Args:
        R: (3, 3), t: (3,) the pose source -> target.  p, q: (K, 3) float64 matched points.
        threshold: inlier distance.  num_tests: hypotheses the estimator scored (the a-contrario multiplicity).
        normals_p, normals_q: optional (K, 3) unit normals at p (source frame) and q (:func:`match_normals`);
            with them an inlier must also agree in orientation (``NORMAL_ANGLE``).
        support, runner_up: the estimator's support of the pose and of the best disagreeing hypothesis (same
            units, e.g. weighted); None when the estimator has no competing hypotheses.
        residuals: the pose's :class:`~qreg3d.core.scoring.Residuals` on (p, q) when already computed.
    Returns:
        Trust.
    """
    residuals = residuals_of(R, t, p, q) if residuals is None else residuals
    moved, r2 = residuals.moved, residuals.squared
    n = int((r2 < threshold**2).sum())
    min_cos = float(np.cos(np.radians(NORMAL_ANGLE)))
    n_moved = None if normals_p is None else normals_p @ R.T
    agree = (np.ones(len(p), dtype=bool) if n_moved is None
             else np.abs(np.einsum("ij,ij->i", n_moved, normals_q)) >= min_cos)
    # Several radii, as AC-RANSAC adapts its threshold: true inliers sit well inside tau, chance ones spread
    # over the whole ball; the best scale counts, and the number of scales joins the multiplicity.
    radii = threshold * np.asarray(RADIUS_FRACTIONS)
    pi = chance_inlier_probability(moved, q, radii, n_moved, normals_q, min_cos)
    K, nfa, n_spread = len(p), np.inf, 0
    for s, r in enumerate(radii):
        spread = spread_count(p[(r2 < r * r) & agree], SPREAD_RADIUS * threshold)
        value = log10_nfa(spread, K, float(pi[s].mean()), num_tests * len(radii))
        if value < nfa:
            nfa, n_spread, chance = value, spread, float(K * pi[s].mean())
    # Support on one plane leaves the pose free to slide and turn in it: the second eigenvalue of the inliers'
    # normal scatter is ~0 then (wrong FPFH poses on 3DLoMatch), 0.15-0.35 for correct room poses.
    inl_normals = normals_q[(r2 < threshold**2) & agree] if normals_q is not None else np.zeros((0, 3))
    normal_spread = (float(np.linalg.eigvalsh(inl_normals.T @ inl_normals / len(inl_normals))[1])
                     if len(inl_normals) else 0.0)
    margin = None
    if runner_up is not None and support is not None:
        margin = float(np.clip(np.log2(max(support, 1e-9) / max(runner_up, 1e-9)), -MARGIN_CLIP, MARGIN_CLIP))
    # Support counted once per threshold-sized neighbourhood: clustered matches count once, independent
    # true matches (which the 2-threshold NFA spread undercounts) all count.
    support_spread = spread_count(p[r2 < threshold**2], SUPPORT_RADIUS * threshold)
    close_spread = spread_count(p[r2 < (CLOSE_FRACTION * threshold) ** 2], SUPPORT_RADIUS * threshold)
    return Trust(num_inliers=n, num_spread=n_spread, chance_inliers=chance, log10_nfa=nfa, margin=margin,
                 normal_spread=normal_spread, support_spread=support_spread, close_support_spread=close_spread,
                 confidence=calibrated_confidence(nfa, normal_spread, support_spread, close_spread))
