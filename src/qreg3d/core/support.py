"""Normal-consistent support (issue 22, docs/quality.md): an inlier counts only when its two quadric normals agree.

The paper scores a pose by how many matches it moves within tau of their partner (section 3.3, "Inference").
At 0.2 % inliers and tau = 10-15 cm a wrong pose collects more such chance inliers than the true pose's ~10.
Q-REG has a local quadric at both ends of every match (section 3.1), so a pose also predicts each inlier's
surface orientation: ``|n_q . R n_p| >= cos(angle)`` (sign-free: a near-planar patch's normal sign is fitting
noise) holds for most true matches and for a fraction of chance ones only.  Here

* :func:`score_hypotheses_normals` is :func:`qreg3d.core.scoring.score_hypotheses` with that extra test: the
  residual and the normal dot product are both matrix products of per-hypothesis and per-match features
  (``n_q^T R n_p = vec(R) . vec(n_q n_p^T)``), counted in the same sequential race;
* :class:`NormalGatedResiduals` gives the local optimisation squared residuals in which a disagreeing match
  sits at infinity, so its inlier sets, MSAC costs and reported support are all normal-consistent.

Numpy inference code, like scoring.py.
"""
from __future__ import annotations

from functools import partial

import numpy as np

from . import scoring
from .scoring import PoseResiduals, Scores, truncated_cost

__all__ = ["NormalGatedResiduals", "distance_polish", "normal_agreement", "profile_support",
           "score_hypotheses_normals"]


PROFILE_SCALES = (1.0, 0.5, 0.25)  # fractions of tau of the support profile (docs/quality.md)


def profile_cost(x):
    """Support-profile cost of squared residuals in units of tau^2, ``x = r^2 / tau^2`` (any shape): the mean over
    the scales s of ``PROFILE_SCALES`` of the MSAC cost ``min(x / s^2, 1)`` at ``s tau`` (a MAGSAC-like
    marginalisation over the noise scale, Barath et al. 2019): 1 at and beyond tau, ~0 for a true inlier well
    inside it, ~0.8 on average for a chance inlier spread over a surface patch of radius tau."""
    return sum(np.minimum(x / s**2, 1.0) for s in PROFILE_SCALES) / len(PROFILE_SCALES)


def _normal_columns(n_p, n_q, dtype=np.float64):
    """(9, K) columns ``vec(n_q n_p^T)``: ``vec(R) . column_i = n_q_i . R n_p_i`` (row-major vec)."""
    return np.ascontiguousarray((n_q[:, :, None] * n_p[:, None, :]).reshape(-1, 9).T, dtype=dtype)


def normal_agreement(R, n_p, n_q, cos_min: float):
    """(S, K) bool: ``|n_q_i . R_s n_p_i| >= cos_min`` for S rotations R (S, 3, 3) and unit normals (K, 3)."""
    return np.abs(np.reshape(R, (-1, 9)) @ _normal_columns(n_p, n_q)) >= cos_min


def profile_support(R, t, p, q, threshold: float, weights=None) -> float:
    """Support profile of one pose: each match within tau counts ``1 - profile_cost(r^2 / tau^2)`` (~0.5-1 for a
    true inlier, ~0.2 for a chance one spread over the tau ball), so it does not grow with tau as a count does.

    Args: R (3, 3), t (3,) pose source -> target; p, q (K, 3) matched points; threshold: tau;
        weights: optional (K,) match weights.
    Returns: the (weighted) profile support, float.

    Example:
        >>> import numpy as np
        >>> p = np.random.default_rng(0).normal(size=(20, 3))
        >>> profile_support(np.eye(3), np.zeros(3), p, p, 0.1)
        20.0
    """
    x = np.sum((np.asarray(p) @ np.asarray(R).T + t - q) ** 2, axis=1) / threshold**2
    inl = np.where(x < 1, 1 - profile_cost(x), 0.0)
    return float(inl.sum() if weights is None else inl @ np.asarray(weights, dtype=np.float64))


class NormalGatedResiduals:
    """Squared residuals ``|R_s p_i + t_s - q_i|^2`` (S, K), ``inf`` where match i's normals disagree under R_s
    (:func:`normal_agreement`; ``cos_min=None``: no normal test, as qreg's profile two-point rule uses): a drop-in
    for :class:`qreg3d.core.scoring.PoseResiduals` in the local optimisation, so a disagreeing match is an
    outlier at every threshold and costs tau^2.  With ``threshold`` (the support profile), a residual below it
    becomes ``tau^2 profile_cost(r^2 / tau^2)`` (monotone, the same inliers at tau, r^2 itself beyond it), so
    the MSAC costs the LO compares are the profile's.

    Args: p, q, n_p, n_q (K, 3) matched points and unit normals; cos_min: cosine of the agreement angle or None;
    threshold: tau for the profile, None for plain squared residuals.
    ``__call__(R (S, 3, 3), t (S, 3))`` -> (S, K) float64.
    """

    def __init__(self, p, q, n_p, n_q, cos_min: float | None, threshold: float | None = None):
        self.residuals, self.columns, self.cos_min = PoseResiduals(p, q), _normal_columns(n_p, n_q), cos_min
        self.threshold = threshold

    def __call__(self, R, t):
        r2 = self.residuals(R, t)
        if self.threshold is not None:
            tau2 = self.threshold**2
            r2 = np.where(r2 < tau2, tau2 * profile_cost(r2 / tau2), r2)
        if self.cos_min is not None:
            r2[np.abs(R.reshape(-1, 9) @ self.columns) < self.cos_min] = np.inf
        return r2


def _count_agreeing(h, c, thr2, w32, support, rows=None, *, cos_min, profile=False):
    """``scoring._count_block`` with the normal test: h (H, 26) = 17 residual + 9 rotation features, c (26, n);
    an inlier counts when its float32 squared residual is below thr2 and ``|vec(R) . vec(n_q n_p^T)| >= cos_min``.
    The normal dot products are formed only for the distance inliers (a fraction of a percent of the (H, n)
    pairs at low inlier ratios), so the cost stays that of the distance count (docs/quality.md).  ``profile``: an
    inlier counts ``1 - profile_cost(r^2 / tau^2)`` (near 1 for a true inlier, ~0.2 for a chance one)."""
    subset, rows = rows is not None, np.arange(len(h)) if rows is None else rows
    K = c.shape[1]
    step = max(1, min(len(rows), scoring.CHUNK_BYTES // (4 * max(K, 1))))
    block, mask = np.empty((step, K), np.float32), np.empty((step, K), bool)
    cr, cn = np.ascontiguousarray(c[:17]), np.ascontiguousarray(c[17:].T)  # (17, K), (K, 9)
    for s in range(0, len(rows), step):
        r = rows[s:s + step] if subset else slice(s, min(s + step, len(rows)))
        hr = h[r]
        n = len(hr)
        np.matmul(hr[:, :17], cr, out=block[:n])
        np.less(block[:n], thr2, out=mask[:n])
        i, j = np.nonzero(mask[:n])
        agree = np.abs(np.einsum("ij,ij->i", hr[i, 17:], cn[j])) >= cos_min
        if profile:
            agree = agree * (1 - profile_cost(block[i, j] / thr2))
        support[r] += np.bincount(i, weights=agree if w32 is None else agree * w32[j], minlength=n)


def _race(h, c, thr2, w32, H: int, K: int, cos_min: float, profile: bool, sequential: bool, seed: int):
    """(support (H,), exact (H,) bool) of :func:`score_hypotheses_normals`: the sequential race on
    normal-consistent counts (``sequential``), or every hypothesis counted on all K matches."""
    count = partial(_count_agreeing, cos_min=np.float32(cos_min), profile=profile)
    if sequential and K > 2 * scoring.SEQUENTIAL_FIRST and H > scoring.SEQUENTIAL_KEEP:
        # the race runs on normal-consistent counts: profile weights (~0.2 per chance inlier) shrink the counts
        # and with them the drop test's power (4 s instead of 0.5 s at 5 % inliers); the survivors are then
        # counted with the profile on all K
        order = np.random.default_rng(seed).permutation(K)
        support, seen = scoring._sequential_counts(h, c[:, order], thr2, None if w32 is None else w32[order],
                                                   scoring.SEQUENTIAL_FIRST, scoring.SEQUENTIAL_KEEP,
                                                   scoring.SEQUENTIAL_Z,
                                                   count=partial(_count_agreeing, cos_min=np.float32(cos_min)))
        exact = seen == K
        support[~exact] *= K / seen[~exact]
        if profile:
            rows = np.flatnonzero(exact)
            support[rows] = 0.0
            count(h, c, thr2, w32, support, rows)
    else:
        support, exact = np.zeros(H), np.ones(H, dtype=bool)
        count(h, c, thr2, w32, support)
    return support, exact


def score_hypotheses_normals(R, t, p, q, n_p, n_q, threshold: float, weights=None, *, cos_min: float,
                             profile: bool = False, sequential: bool = False, seed: int = 0) -> Scores:
    """Normal-consistent support of H hypotheses on K correspondences; deterministic.

    As :func:`qreg3d.core.scoring.score_hypotheses` (same sequential race, same float64 re-score of the top
    candidates, ties broken by the truncated cost, then by index), but a match within ``threshold`` is an inlier
    only when ``|n_q . R n_p| >= cos_min``, and a disagreeing match costs tau^2 in the truncated cost.

    Args:
        R: (H, 3, 3), t: (H, 3) poses source -> target.  p, q: (K, 3) matched points.
        n_p, n_q: (K, 3) unit normals at p (source frame) and q (target frame), signs irrelevant.
        threshold: inlier distance tau.  weights: optional (K,) non-negative match weights.
        cos_min: cosine of the largest angle between ``R n_p`` and ``n_q`` (sign-free) of an inlier.
        profile: each inlier counts ``1 - profile_cost(r^2 / tau^2)`` instead of 1, and ties are broken by the
            profile's cost (:func:`profile_cost`).
    Returns:
        :class:`qreg3d.core.scoring.Scores` of the normal-consistent support.

    Example:
        >>> import numpy as np
        >>> p = np.random.default_rng(0).normal(size=(50, 3)); n = np.tile([0.0, 0.0, 1.0], (50, 1))
        >>> s = score_hypotheses_normals(np.eye(3)[None], np.zeros((1, 3)), p, p, n, n, 0.1, cos_min=0.9)
        >>> float(s.support[0])
        50.0
    """
    R, t, p, q, n_p, n_q = (np.asarray(a, dtype=np.float64) for a in (R, t, p, q, n_p, n_q))
    H, K = len(R), len(p)  # H >= 1, as in score_hypotheses
    h, c = scoring._features(R, t, p, q)
    h = np.concatenate([h, R.reshape(-1, 9).astype(np.float32)], axis=1)
    c = np.concatenate([c, _normal_columns(n_p, n_q, np.float32)], axis=0)
    thr2, w32 = np.float32(threshold**2), None if weights is None else np.asarray(weights, dtype=np.float32)
    support, exact = _race(h, c, thr2, w32, H, K, cos_min, profile, sequential, seed)
    # exact float64 re-score of the top candidates (as score_hypotheses: no choice hangs on float32 rounding)
    slack = 1.0 if weights is None else 1e-3 * support[exact].max() + 1e-6
    top = np.flatnonzero(exact & (support >= support[exact].max() - slack))[:256]
    wd = None if weights is None else np.asarray(weights, dtype=np.float64)
    r2 = NormalGatedResiduals(p, q, n_p, n_q, cos_min, threshold if profile else None)(R[top], t[top])
    inl = np.where(r2 < threshold**2, 1 - r2 / threshold**2 if profile else 1.0, 0.0)
    support[top] = inl.sum(axis=1) if wd is None else inl @ wd
    cost = truncated_cost(r2, threshold, wd)
    pick = np.lexsort((top, cost, -support[top]))[0]  # last key is primary
    return Scores(support=support, best=int(top[pick]), best_cost=float(cost[pick]), exact=exact)


def distance_polish(R, t, p, q, n_p, n_q, threshold: float, weights=None, *, cos_min: float,
                    profile: bool = False):
    """Re-fit a pose chosen by normal-consistent support on all its distance inliers; kept when not worse.

    The normal gate drops a third of the true inliers from the local optimisation's fits (quadric normals of true
    3DMatch matches agree within 30 deg for ~65 % of them), which costs accuracy at ~10 true inliers.  Here the
    pose is refitted on every match within tau (Kabsch + point-to-plane, then Tukey weights:
    :func:`qreg3d.core.refine.local_optimisation` at one threshold, no re-sampling) and the refit replaces the
    pose only when its normal-gated MSAC cost is no higher, so the polish cannot leave the pose the normals chose.

    Args: R (3, 3), t (3,) pose source -> target; p, q, n_p, n_q (K, 3); weights: optional (K,);
        profile: compare the support profile's gated costs (:class:`NormalGatedResiduals`).
    Returns: (R, t, polished: bool).
    """
    from .refine import local_optimisation  # refine imports scoring only: no cycle

    lo = local_optimisation(R, t, p, q, n_q, threshold, weights, inner_iterations=0, threshold_multiplier=1.0,
                            steps=2)
    gated = NormalGatedResiduals(p, q, n_p, n_q, cos_min, threshold if profile else None)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    before, after = (float(truncated_cost(gated(a[None], b[None])[0], threshold, w)) for a, b in ((R, t), (lo.R, lo.t)))
    return (lo.R, lo.t, True) if after <= before else (R, t, False)
