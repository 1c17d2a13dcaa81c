"""Compiled anchored re-solve of the local optimisation's one-point starts (docs/quality.md; issue 21).

The reference is :func:`qreg3d.core.refine.anchored_refinement` (numpy, batched over chunks of hypotheses as
(S, m, 9) products over each anchor's length-consistent matches); this kernel does the same per hypothesis with
explicit loops: the matches length-consistent with the anchor are listed once, then for each angle the Tukey-
weighted anchored Wahba problem is solved by a 3x3 SVD (Kabsch's step, as ``refine._rotation_from_cov``).
Residuals are computed directly (``|R a - b|^2``) rather than by the reference's expansion: equal to ~1e-16 of
``|a|^2 + |b|^2``.  Serial over hypotheses, so the results do not depend on the thread count.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _rotation_from_cov(M, R):
    """The proper rotation maximising tr(R M) into R (3, 3)."""
    U, _, Vt = np.linalg.svd(M)
    for i in range(3):
        for j in range(3):
            R[i, j] = Vt[0, i] * U[j, 0] + Vt[1, i] * U[j, 1] + Vt[2, i] * U[j, 2]
    det = (R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1]) - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
           + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))
    if det < 0:  # V diag(1, 1, -1) U^T
        for i in range(3):
            for j in range(3):
                R[i, j] -= 2 * Vt[2, i] * U[j, 2]


@njit(cache=True)
def _residuals(R, A, B, NP, NQ, m, cos_agree, r2, agree):
    for j in range(m):
        acc, dot = 0.0, 0.0
        for i in range(3):
            ra = R[i, 0] * A[j, 0] + R[i, 1] * A[j, 1] + R[i, 2] * A[j, 2]
            acc += (ra - B[j, i]) ** 2
            dot += NQ[j, i] * (R[i, 0] * NP[j, 0] + R[i, 1] * NP[j, 1] + R[i, 2] * NP[j, 2])
        r2[j] = acc
        agree[j] = abs(dot) >= cos_agree


@njit(cache=True)
def anchored(R, anchors, p, q, normals_p, normals_q, w_m, threshold, sines, prior, cos_agree, R_out, t_out, support):
    """``anchored_refinement`` of S hypotheses R (S, 3, 3) about their anchors (S,) int64; p, q, normals (K, 3),
    w_m (K,) weights, sines (n,) of the angles; R_out (S, 3, 3), t_out (S, 3), support (S,) outputs."""
    K = p.shape[0]
    A, B, NP, NQ = np.empty((K, 3)), np.empty((K, 3)), np.empty((K, 3)), np.empty((K, 3))
    dist, wm, r2, agree = np.empty(K), np.empty(K), np.empty(K), np.empty(K, dtype=np.bool_)
    M, Rc = np.empty((3, 3)), np.empty((3, 3))
    for s in range(R.shape[0]):
        a = anchors[s]
        m = 0  # the matches length-consistent with the anchor, in index order
        for j in range(K):
            da = np.sqrt((p[j, 0] - p[a, 0]) ** 2 + (p[j, 1] - p[a, 1]) ** 2 + (p[j, 2] - p[a, 2]) ** 2)
            db = np.sqrt((q[j, 0] - q[a, 0]) ** 2 + (q[j, 1] - q[a, 1]) ** 2 + (q[j, 2] - q[a, 2]) ** 2)
            if abs(da - db) < threshold:
                for i in range(3):
                    A[m, i], B[m, i] = p[j, i] - p[a, i], q[j, i] - q[a, i]
                    NP[m, i], NQ[m, i] = normals_p[j, i], normals_q[j, i]
                dist[m], wm[m] = da, w_m[j]
                m += 1
        for i in range(3):  # explicit copies: array assignment compiles numba's broadcasting (seconds of JIT)
            for k in range(3):
                Rc[i, k] = R[s, i, k]
        _residuals(Rc, A, B, NP, NQ, m, cos_agree, r2, agree)
        for sin_theta in sines:
            for i in range(3):
                for k in range(3):
                    M[i, k] = prior * threshold ** 2 * Rc[k, i]  # the pull towards the current R
            for j in range(m):
                rad2 = (threshold + dist[j] * sin_theta) ** 2
                if agree[j] and r2[j] < rad2:
                    wj = wm[j] * (1 - r2[j] / rad2) ** 2
                    for i in range(3):
                        for k in range(3):
                            M[i, k] += wj * A[j, i] * B[j, k]
            _rotation_from_cov(M, Rc)
            _residuals(Rc, A, B, NP, NQ, m, cos_agree, r2, agree)
        for i in range(3):
            for k in range(3):
                R_out[s, i, k] = Rc[i, k]
        acc = 0.0
        for j in range(m):
            if agree[j] and r2[j] < threshold ** 2:
                acc += wm[j]
        support[s] = acc
        for i in range(3):
            t_out[s, i] = q[a, i] - (Rc[i, 0] * p[a, 0] + Rc[i, 1] * p[a, 1] + Rc[i, 2] * p[a, 2])


__all__ = ["anchored"]
