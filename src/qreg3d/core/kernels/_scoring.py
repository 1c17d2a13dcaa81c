"""Compiled anchored counting of pose hypotheses (paper section 3.3's support; issue 21, the two-point step).

Every hypothesis of qreg maps one correspondence a (its anchor) within tau: a one-point pose maps it exactly, a
two-point pose (``hypotheses_from_oriented_pairs``) within ``| |q_j - q_i| - |p_j - p_i| | / 2 < tau``.  A rigid
motion keeps lengths, so by the triangle inequality an inlier j of such a hypothesis has
``| |p_j - p_a| - |q_j - q_a| | <= r_j + r_a < 2 tau``: counting the hypothesis on the matches length-consistent
with its anchor (listed once per anchor) gives the same count as counting it on all K, at ~1/10 of the work on
random outlier matches.  A hypothesis whose anchor residual exceeds tau is counted on all K (never happens for
qreg's hypotheses, kept for safety).  Residuals are direct float64 ``|R p + t - q|^2`` (the exact re-score's
arithmetic), not the float32 expansion of :func:`qreg3d.core.scoring.score_hypotheses`.

The counts are binned by the rank of each match in the sequential race's fixed order, so the race's prefix
counts (500, 1000, 2000, ... matches) are cumulative sums of the bins.  Serial over hypotheses.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# the lists hold matches within LIST_SLACK * 2 tau; a hypothesis uses them where its anchor residual is within
# (2 LIST_SLACK - 1) tau, a margin of 1e-4 tau over tau for rounding
LIST_SLACK = 1.0001


@njit(cache=True)
def _length_consistent(p, q, a, bound, out):
    """Indices j (into out) with ``| |p_j - p_a| - |q_j - q_a| | < bound``, ascending; returns their number."""
    m = 0
    for j in range(p.shape[0]):
        da = np.sqrt((p[j, 0] - p[a, 0]) ** 2 + (p[j, 1] - p[a, 1]) ** 2 + (p[j, 2] - p[a, 2]) ** 2)
        db = np.sqrt((q[j, 0] - q[a, 0]) ** 2 + (q[j, 1] - q[a, 1]) ** 2 + (q[j, 2] - q[a, 2]) ** 2)
        if abs(da - db) < bound:
            out[m] = j
            m += 1
    return m


@njit(cache=True)
def _residual2(R, t, p, q, h, j):
    r0 = R[h, 0, 0] * p[j, 0] + R[h, 0, 1] * p[j, 1] + R[h, 0, 2] * p[j, 2] + t[h, 0] - q[j, 0]
    r1 = R[h, 1, 0] * p[j, 0] + R[h, 1, 1] * p[j, 1] + R[h, 1, 2] * p[j, 2] + t[h, 1] - q[j, 1]
    r2 = R[h, 2, 0] * p[j, 0] + R[h, 2, 1] * p[j, 1] + R[h, 2, 2] * p[j, 2] + t[h, 2] - q[j, 2]
    return r0 * r0 + r1 * r1 + r2 * r2


@njit(cache=True)
def _gather_by_bin(p, q, w, bins, idx, m, n_bins, P, Q, W, start):
    """The m listed matches idx[:m] copied into P, Q (3, m) and W (m,), grouped by bin (a stable counting sort, so
    ascending index within a bin); start (n_bins + 1,) the bins' boundaries."""
    for c in range(n_bins + 1):
        start[c] = 0
    for s in range(m):
        start[bins[idx[s]] + 1] += 1
    for c in range(n_bins):
        start[c + 1] += start[c]
    fill = start[:n_bins].copy()
    for s in range(m):
        j = idx[s]
        d = fill[bins[j]]
        fill[bins[j]] += 1
        for a in range(3):
            P[a, d], Q[a, d] = p[j, a], q[j, a]
        W[d] = w[j]


@njit(cache=True)
def _count_range(R, t, h, P, Q, W, lo, hi, thr2, weighted):
    """The weight of the inliers of hypothesis h among the gathered matches [lo, hi) (a loop that vectorises)."""
    r00, r01, r02, r10, r11, r12 = R[h, 0, 0], R[h, 0, 1], R[h, 0, 2], R[h, 1, 0], R[h, 1, 1], R[h, 1, 2]
    r20, r21, r22, t0, t1, t2 = R[h, 2, 0], R[h, 2, 1], R[h, 2, 2], t[h, 0], t[h, 1], t[h, 2]
    px, py, pz, qx, qy, qz = P[0], P[1], P[2], Q[0], Q[1], Q[2]
    if weighted:
        s = 0.0
        for k in range(lo, hi):
            e0 = r00 * px[k] + r01 * py[k] + r02 * pz[k] + t0 - qx[k]
            e1 = r10 * px[k] + r11 * py[k] + r12 * pz[k] + t1 - qy[k]
            e2 = r20 * px[k] + r21 * py[k] + r22 * pz[k] + t2 - qz[k]
            if e0 * e0 + e1 * e1 + e2 * e2 < thr2:
                s += W[k]
        return s
    cnt = np.int64(0)
    for k in range(lo, hi):
        e0 = r00 * px[k] + r01 * py[k] + r02 * pz[k] + t0 - qx[k]
        e1 = r10 * px[k] + r11 * py[k] + r12 * pz[k] + t1 - qy[k]
        e2 = r20 * px[k] + r21 * py[k] + r22 * pz[k] + t2 - qz[k]
        cnt += np.int64(1) if e0 * e0 + e1 * e1 + e2 * e2 < thr2 else np.int64(0)
    return float(cnt)


@njit(cache=True)
def anchored_counts(R, t, anchors, order, p, q, tau, bins, w, weighted, out):
    """Binned inlier counts of H hypotheses R (H, 3, 3), t (H, 3) with anchors (H,) int64, visited in ``order``
    (H,) (grouped by anchor); p, q (K, 3); bins (K,) int64 race bin of each match; w (K,) weights (``weighted``
    False: all 1); out (H, C) zeroed: out[h, c] = sum of w_j over the inliers j (``|R p_j + t - q_j|^2 < tau^2``)
    of bin c."""
    K, C = p.shape[0], out.shape[1]
    idx, every = np.empty(K, dtype=np.int64), np.arange(K)
    P, Q, W, start = np.empty((3, K)), np.empty((3, K)), np.empty(K), np.empty(C + 1, dtype=np.int64)
    Pa, Qa, Wa, start_a = np.empty((3, K)), np.empty((3, K)), np.empty(K), np.empty(C + 1, dtype=np.int64)
    _gather_by_bin(p, q, w, bins, every, K, C, Pa, Qa, Wa, start_a)  # all K, for the (never seen) fallback
    thr2 = tau * tau
    r_max2 = ((2 * LIST_SLACK - 1) * tau) ** 2
    last = -1
    for n in range(order.shape[0]):
        h = order[n]
        a = anchors[h]
        if a != last:
            _gather_by_bin(p, q, w, bins, idx, _length_consistent(p, q, a, 2 * LIST_SLACK * tau, idx), C, P, Q, W,
                           start)
            last = a
        use_list = _residual2(R, t, p, q, h, a) <= r_max2
        for c in range(C):
            if use_list:
                out[h, c] = _count_range(R, t, h, P, Q, W, start[c], start[c + 1], thr2, weighted)
            else:
                out[h, c] = _count_range(R, t, h, Pa, Qa, Wa, start_a[c], start_a[c + 1], thr2, weighted)


@njit(cache=True)
def _count_row(g, c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15, c16, thr2):
    """Columns whose 17-term residual with coefficients g (17,) is below thr2 (summed in index order)."""
    h0, h1, h2, h3, h4, h5, h6, h7, h8 = g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8]
    h9, h10, h11, h12, h13, h14, h15, h16 = g[9], g[10], g[11], g[12], g[13], g[14], g[15], g[16]
    cnt = np.int32(0)
    for k in range(c0.shape[0]):
        v = h0 * c0[k] + h1 * c1[k]
        v = v + h2 * c2[k] + h3 * c3[k] + h4 * c4[k] + h5 * c5[k] + h6 * c6[k] + h7 * c7[k] + h8 * c8[k]
        v = v + h9 * c9[k] + h10 * c10[k] + h11 * c11[k] + h12 * c12[k] + h13 * c13[k] + h14 * c14[k]
        v = v + h15 * c15[k] + h16 * c16[k]
        cnt += np.int32(1) if v < thr2 else np.int32(0)
    return cnt


@njit(cache=True)
def expanded_counts(h, c, thr2, rows, w, out):
    """``scoring._count_block`` for the hypotheses ``rows`` (R,) int64 of h (H, 17) float32 on the match columns
    c (17, n) float32: out[r] += the (weighted, w (n,) float32 or empty) number of columns whose float32 17-term
    residual ``h[rows[r]] . c[:, k]`` is below thr2.  The terms are summed in index order (one multiply, one add
    each; BLAS may fuse them), so a count can differ from the reference's where a residual rounds across tau^2.
    Unweighted, the coefficients are held in scalars so that the loop over columns vectorises."""
    c0, c1, c2, c3, c4, c5, c6, c7, c8 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
    c9, c10, c11, c12, c13, c14, c15, c16 = c[9], c[10], c[11], c[12], c[13], c[14], c[15], c[16]
    for r in range(rows.shape[0]):
        g = h[rows[r]]
        if w.shape[0] == 0:
            out[r] += _count_row(g, c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15, c16, thr2)
            continue
        s = 0.0
        for k in range(c.shape[1]):
            v = g[0] * c[0, k]
            for m in range(1, 17):
                v += g[m] * c[m, k]
            if v < thr2:
                s += w[k]
        out[r] += s

__all__ = ["LIST_SLACK", "anchored_counts", "expanded_counts"]
