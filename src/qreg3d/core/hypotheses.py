"""One-correspondence rigid poses from matched local frames (paper section 3.2), and their filters; and the
two-correspondence poses of oriented points (section 3.2's second case: two equal eigenvalues leave only the
point and its normal, so two matches are needed).

Array-API code (numpy for inference, torch for gradients).
"""
from __future__ import annotations

import numpy as np
from array_api_compat import array_namespace, device

from ..geometry import cross_rows

# Sign patterns S with det(S) = +1: with proper frames V_p, V_q, R = V_q S V_p^T is a rotation exactly
# for these four (eigenvector signs are only defined up to +-1 per axis).
PROPER_SIGNS = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)


def hypotheses_from_frames(p, q, axes_p, axes_q, signs=None):
    """Rigid poses ``x -> R x + t`` (source -> target), one per correspondence and sign pattern.

    ``R = V_q S V_p^T`` (section 3.2, with the permutation fixed by eigenvalue order) and
    ``t = q - R p``, so the pose maps ``p`` exactly onto ``q``.

    Args:
        p: (K, 3) source points.  q: (K, 3) target points.
        axes_p, axes_q: (K, 3, 3) proper local frames, columns matched by eigenvalue order.
        signs: (S, 3) sign patterns (default: the single identity pattern).
    Returns:
        R (K*S, 3, 3), t (K*S, 3), corr (K*S,) int64 index of the correspondence of each hypothesis;
        hypotheses are ordered correspondence-major (all sign patterns of correspondence 0 first).
    """
    xp = array_namespace(p, axes_p)
    if signs is None:
        signs = PROPER_SIGNS[:1]
    S = xp.asarray(signs, dtype=axes_p.dtype, device=device(axes_p))
    K, n = axes_p.shape[0], S.shape[0]
    # (K, S, 3, 3): V_q diag(s) V_p^T
    R = xp.matmul(axes_q[:, None, :, :] * S[None, :, None, :], xp.matrix_transpose(axes_p)[:, None, :, :])
    R = xp.reshape(R, (K * n, 3, 3))
    rep = lambda a: xp.reshape(xp.broadcast_to(a[:, None, :], (K, n, 3)), (K * n, 3))  # noqa: E731
    t = rep(q) - xp.matmul(R, rep(p)[..., None])[..., 0]
    corr = np.repeat(np.arange(K, dtype=np.int64), n)
    return R, t, corr


def distinct_spectrum(gap, tol: float = 1e-3):
    """True where all three eigenvalues are distinct: the one-correspondence case of section 3.2
    (``l1 != l2 != l3`` with the paper's 1e-3 tolerance on the relative gap).  (K,) bool."""
    return gap > tol


def consistent_spectra(eig_p, eig_q, tol: float):
    """Motion prior: a rigid motion leaves the trace-normalised spectrum unchanged, so a true
    correspondence has (nearly) equal eigenvalues on both sides.  (K,) bool where
    ``max_j |l_j(P_p) - l_j(P_q)| <= tol``; ``tol=inf`` disables the prior."""
    xp = array_namespace(eig_p, eig_q)
    return xp.max(xp.abs(eig_p - eig_q), axis=-1) <= tol

# Sign patterns (s_i, s_j) of the two target normals of an oriented pair: a quadric normal (direction of g) has
# its sign fixed by the trace normalisation only where the patch is curved (the sign of the mean curvature), and
# the patches of the two-point case are mostly planar, where that sign is fitting noise (on the shared 3DMatch
# pairs the signs of true matches with a relative gap < 1e-2 agree little better than by chance, docs/quality.md).
PAIR_SIGNS = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=np.float64)


def _unit(xp, v):
    n = xp.linalg.vector_norm(v, axis=-1, keepdims=True)
    return v / xp.where(n > 0, n, xp.ones_like(n))


def _frame_about(xp, v):
    """(P, 3, 3) proper frames whose first column is the unit vector v (P, 3); the other two complete it
    (any completion: the rotation solved below does not depend on it)."""
    axis = xp.argmin(xp.abs(v), axis=-1)
    helper = xp.astype(xp.arange(3, device=device(v))[None, :] == axis[:, None], v.dtype)
    u = _unit(xp, helper - xp.sum(helper * v, axis=-1, keepdims=True) * v)
    return xp.stack([v, u, cross_rows(v, u)], axis=-1)


def _pair_arrays(p, q, normals_p, normals_q, pairs):
    # no checks here: the pairs are built by the estimator (qreg's two-point search) from arrays register checked
    xp = array_namespace(p, q)
    i, j = pairs[:, 0], pairs[:, 1]
    take = lambda a, k: xp.take(a, k, axis=0)  # noqa: E731
    return xp, i, j, take(p, i), take(p, j), take(q, i), take(q, j), take(normals_p, i), take(normals_p, j), \
        take(normals_q, i), take(normals_q, j)


def hypotheses_from_oriented_pairs(p, q, normals_p, normals_q, pairs, signs=None):
    """Rigid poses ``x -> R x + t`` (source -> target) from pairs of oriented correspondences.

    For a pair (i, j) the rotation maps the source direction ``d = p_j - p_i`` exactly onto the target one
    ``e = q_j - q_i`` (a pair of matched points fixes it to ~1 deg at 30 cm with 1 cm noise, better than the
    normals), and the remaining angle about ``e`` is the least-squares (Wahba) fit of the normals
    ``n_i, n_j -> s_i m_i, s_j m_j``: exact for two exact oriented correspondences with ``d`` not parallel to
    both normals.  ``t`` maps the pair's source midpoint onto its target midpoint.

    Args:
        p, q: (K, 3) source / target points.  normals_p, normals_q: (K, 3) unit normals (source / target frame).
        pairs: (P, 2) int correspondence indices (i, j) in [0, K), not checked (the estimator builds them).
        signs: (P, 2) signs (+1 / -1) of the target normals ``m_i, m_j`` of each pair (default all +1), e.g. the
            rows of :data:`PAIR_SIGNS` that :func:`oriented_pair_consistency` accepts.
    Returns:
        R (P, 3, 3) proper rotations, t (P, 3).
    """
    xp, _, _, pi, pj, qi, qj, ni, nj, mi, mj = _pair_arrays(p, q, normals_p, normals_q, pairs)
    if signs is not None:
        signs = xp.asarray(signs, dtype=p.dtype, device=device(p))
        mi, mj = mi * signs[:, :1], mj * signs[:, 1:]
    Fs, Ft = _frame_about(xp, _unit(xp, pj - pi)), _frame_about(xp, _unit(xp, qj - qi))
    # normals in the frames: column 0 along d (resp. e); R = Ft Rx(theta) Fs^T with Rx about the first axis
    A = xp.matmul(xp.stack([ni, nj], axis=1), Fs)  # (P, 2, 3): rows n^T Fs
    B = xp.matmul(xp.stack([mi, mj], axis=1), Ft)
    c = xp.sum(A[..., 1] * B[..., 1] + A[..., 2] * B[..., 2], axis=-1)
    s = xp.sum(A[..., 1] * B[..., 2] - A[..., 2] * B[..., 1], axis=-1)
    theta = xp.atan2(s, c)
    cos, sin, one, zero = xp.cos(theta), xp.sin(theta), xp.ones_like(theta), xp.zeros_like(theta)
    Rx = xp.stack([xp.stack([one, zero, zero], axis=-1), xp.stack([zero, cos, -sin], axis=-1),
                   xp.stack([zero, sin, cos], axis=-1)], axis=-2)
    R = xp.matmul(xp.matmul(Ft, Rx), xp.matrix_transpose(Fs))
    t = (qi + qj) / 2 - xp.matmul(R, ((pi + pj) / 2)[..., None])[..., 0]
    return R, t


def oriented_pair_consistency(p, q, normals_p, normals_q, pairs, threshold: float, *, min_length: float,
                              angle_tol: float = 20.0, min_normal_angle: float = 20.0):
    """Cheap necessary conditions for a pair of oriented correspondences to be two true ones, per sign pattern.

    A rigid motion keeps the pair's length (within ``2 threshold``: each end within ``threshold``), the angle
    between the two normals and the angle of each normal with the direction ``d = p_j - p_i``, and the handedness
    of (d, n_i, n_j).  Pairs shorter than ``min_length`` (either side) are rejected (d too poorly defined), and
    so are pairs whose source normals are both within ``min_normal_angle`` of d (rotation about d undefined).

    Args:
        p, q, normals_p, normals_q: (K, 3) as in :func:`hypotheses_from_oriented_pairs`.  pairs: (P, 2) int.
        threshold: inlier distance (units of the points).  min_length: same units.  angles in degrees.
    Returns:
        (P, 4) bool: column c is True where the pair is consistent with the target normal signs ``PAIR_SIGNS[c]``.
    """
    xp, _, _, pi, pj, qi, qj, ni, nj, mi, mj = _pair_arrays(p, q, normals_p, normals_q, pairs)
    d, e = pj - pi, qj - qi
    ld, le = xp.linalg.vector_norm(d, axis=-1), xp.linalg.vector_norm(e, axis=-1)
    ok = (xp.abs(ld - le) < 2 * threshold) & (ld > min_length) & (le > min_length)
    d, e = _unit(xp, d), _unit(xp, e)
    dot = lambda a, b: xp.sum(a * b, axis=-1)  # noqa: E731
    sin_min = float(np.sin(np.radians(min_normal_angle)))
    ok = ok & (xp.maximum(xp.linalg.vector_norm(cross_rows(ni, d), axis=-1),
                          xp.linalg.vector_norm(cross_rows(nj, d), axis=-1)) > sin_min)
    tol = float(np.radians(angle_tol))
    angle = lambda c: xp.acos(xp.clip(c, -1.0, 1.0))  # noqa: E731
    src = (dot(ni, nj), dot(ni, d), dot(nj, d), dot(d, cross_rows(ni, nj)))
    tgt = (dot(mi, mj), dot(mi, e), dot(mj, e), dot(e, cross_rows(mi, mj)))
    cols = []
    for si, sj in PAIR_SIGNS.tolist():
        good = ok
        for a, b in zip(src[:3], (si * sj * tgt[0], si * tgt[1], sj * tgt[2])):
            good = good & (xp.abs(angle(a) - angle(b)) < tol)
        # handedness: the triple product d . (n_i x n_j) keeps its sign (a reflection passes the three angles)
        good = good & (xp.abs(src[3] - si * sj * tgt[3]) < 2 * float(np.sin(tol)))
        cols.append(good)
    return xp.stack(cols, axis=-1)

__all__ = ["PAIR_SIGNS", "PROPER_SIGNS", "consistent_spectra", "distinct_spectrum", "hypotheses_from_frames",
           "hypotheses_from_oriented_pairs", "oriented_pair_consistency"]
