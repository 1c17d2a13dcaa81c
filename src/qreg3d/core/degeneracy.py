"""Inputs no rigid pose can settle, whatever the estimator: surfaces that let it slide, a rival pose in another
basin with similar support, matches that fit a mirror image (issue 23, docs/trust.md).

* **Sliding** (:mod:`qreg3d.core.uncertainty`): the overlap's point-to-plane stiffness along the weakest
  translation (rotation) is below ``SLIDE_STIFFNESS`` (``TURN_STIFFNESS``).  Measured (``python
  benchmarks/trust_suite.py --degeneracy``): open corridor 3e-3, tunnel 4e-4, one plane 2e-4, two walls 2e-4,
  against 0.035 for a closed 40 m corridor, 0.12 for a 10 m box, 0.14-0.23 for 3DMatch and 0.21 for KITTI pairs.
* **Rival basin**: along each axis of the translation information, the support (matches within the threshold)
  of the pose shifted by s is counted for every s at which some match fits exactly; the best shift farther than
  the tolerance is the rival (repeated poles or facades every few metres, a street the pose slid along).
* **Mirror**: the best improper orthogonal map (det -1) fitted to the matches, refined on its own inliers, has
  more matches within half the threshold than the pose: the target is (close to) a mirror image of the source,
  for which no rigid answer exists.

Example:
    >>> import numpy as np
    >>> from qreg3d.core.degeneracy import mirror_support
    >>> p = np.random.default_rng(0).normal(size=(200, 3)); q = p * [-1, 1, 1]
    >>> rigid, mirrored = mirror_support(p, q, np.eye(3), np.zeros(3), 0.05)
    >>> mirrored > rigid
    True
"""
from __future__ import annotations

import numpy as np

from ..geometry import rotate_translate

__all__ = ["MIRROR_RATIO", "RIVAL_RATIO", "SLIDE_STIFFNESS", "TURN_STIFFNESS", "mirror_support", "rival_shift"]

SLIDE_STIFFNESS = 0.01  # translation stiffness below this: "undetermined" (slide > 10 thresholds)
TURN_STIFFNESS = 1e-3  # rotation stiffness below this (closed 40 m corridor: 3e-3, tunnel / plane / walls < 5e-4)
RIVAL_RATIO = 0.5  # a rival pose beyond the tolerance with at least this share of the support: not reliable
MIRROR_RATIO = 1.5  # a mirror map with this many times the close support of the pose (and 5 more): not reliable
MIRROR_ROUNDS = 3


def rival_shift(p, q, R, t, directions, threshold: float, min_shift: float, residuals=None):
    """Best support of the pose shifted by ``s * u`` with ``|s| > min_shift``, over the rows u of ``directions``.

    Match i fits the shifted pose when ``|q_i - (R p_i + t) - s u| < threshold``, i.e. when s lies within
    ``sqrt(threshold^2 - perp_i^2)`` of ``a_i = e_i . u`` (e_i the residual, perp_i its part across u); the
    support at every candidate ``s = a_i`` is counted with two sorted searches.

    Args:
        p, q: (K, 3) matches.  R (3, 3), t (3,): the pose.  directions: (D, 3) unit directions (target frame).
        threshold: inlier distance.  min_shift: shifts closer than this are the pose's own basin.
        residuals: the pose's :class:`~qreg3d.core.scoring.Residuals` on (p, q) when already computed.
    Returns:
        (own support, rival support, rival shift (3,) vector): own = matches within the threshold.
    """
    if residuals is None:
        e = q - rotate_translate(R, t, p)
        e2 = np.einsum("ij,ij->i", e, e)
    else:  # e = -(R p + t - q) exactly, and |e|^2 the same squares
        e, e2 = -residuals.vectors, residuals.squared
    own = int((e2 < threshold**2).sum())
    best, best_shift = 0, np.zeros(3)
    for u in np.atleast_2d(directions):
        a = e @ u
        perp2 = e2 - a * a
        near = perp2 < threshold**2
        a, h = a[near], np.sqrt(threshold**2 - perp2[near])
        far = np.abs(a) > min_shift
        if not far.any():
            continue
        lo, hi = np.sort(a - h), np.sort(a + h)
        s = a[far]
        counts = np.searchsorted(lo, s, side="left") - np.searchsorted(hi, s, side="right")
        i = int(np.argmax(counts))
        if counts[i] > best:
            best, best_shift = int(counts[i]), s[i] * u
    return own, best, best_shift


def _improper_fit(p, q):
    """(M, c) with det M = -1 minimising sum |M p_i + c - q_i|^2 (Kabsch with the reflection forced)."""
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    U, _, Vt = np.linalg.svd((q - mq).T @ (p - mp))
    d = -np.sign(np.linalg.det(U @ Vt)) or -1.0
    M = U @ np.diag([1.0, 1.0, d]) @ Vt
    return M, mq - M @ mp


def mirror_support(p, q, R, t, threshold: float, r2=None) -> tuple[int, int]:
    """(matches within threshold / 2 under the pose, the same under the best improper map).

    The improper map starts from the pose's inliers and is refitted ``MIRROR_ROUNDS`` times on its own inliers
    at the threshold; p, q (K, 3), R (3, 3), t (3,); r2: (K,) the pose's squared residuals when already computed."""
    r2 = np.sum((rotate_translate(R, t, p) - q) ** 2, axis=1) if r2 is None else r2
    close = (threshold / 2) ** 2
    rigid = int((r2 < close).sum())
    inl = r2 < threshold**2
    best = 0
    for _ in range(MIRROR_ROUNDS):
        if inl.sum() < 4:
            break
        M, c = _improper_fit(p[inl], q[inl])
        m2 = np.sum((rotate_translate(M, c, p) - q) ** 2, axis=1)
        best = max(best, int((m2 < close).sum()))
        inl = m2 < threshold**2
    return rigid, best
