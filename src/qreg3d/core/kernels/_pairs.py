"""Compiled pair tests of the two-point step (paper section 3.2's second case; issue 21).

The reference is :func:`qreg3d.core.hypotheses.oriented_pair_consistency` (array API, batched over pairs) and the
length filter of ``estimators.qreg.two_point_hypotheses`` (``| |p_j - p_a| - |q_j - q_a| | < 2 tau`` and
``|p_j - p_a| > min_length`` for each anchor a and every match j).  These kernels do the same per pair with the
reference's association order (numpy sums a row of 3 as ``(x0 + x1) + x2``), so the selections are the same
bits; nothing is gathered into (P, 3) arrays.  Serial over pairs.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _sub_norm(x, i, j, v):
    """v = x_j - x_i (3,); returns |v| as numpy's ``vector_norm``."""
    for c in range(3):
        v[c] = x[j, c] - x[i, c]
    return np.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])


@njit(cache=True)
def _dot(a, b):
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


@njit(cache=True)
def _cross(a, b, out):
    out[0], out[1], out[2] = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _angle(c):
    return np.arccos(min(max(c, -1.0), 1.0))


@njit(cache=True)
def _pair_ok(p, q, normals_p, normals_q, i, j, tau, min_length, sin_min, tol, hand_tol, v, ok):
    """ok (4,) bool: the pair (i, j) passes the tests for each sign pattern of ``PAIR_SIGNS`` (rows ++, +-, -+,
    --); v (8, 3) scratch.  Returns whether any pattern passes."""
    d, e, c = v[0], v[1], v[2]
    ld, le = _sub_norm(p, i, j, d), _sub_norm(q, i, j, e)
    good = (abs(ld - le) < 2 * tau) and ld > min_length and le > min_length
    for a in range(3):
        d[a] /= ld if ld > 0 else 1.0
        e[a] /= le if le > 0 else 1.0
    ni, nj, mi, mj = normals_p[i], normals_p[j], normals_q[i], normals_q[j]
    _cross(ni, d, c)
    s1 = np.sqrt((c[0] * c[0] + c[1] * c[1]) + c[2] * c[2])
    _cross(nj, d, c)
    s2 = np.sqrt((c[0] * c[0] + c[1] * c[1]) + c[2] * c[2])
    good = good and max(s1, s2) > sin_min
    _cross(ni, nj, c)
    src0, src1, src2, src3 = _angle(_dot(ni, nj)), _angle(_dot(ni, d)), _angle(_dot(nj, d)), _dot(d, c)
    _cross(mi, mj, c)
    t0, t1, t2, t3 = _dot(mi, mj), _dot(mi, e), _dot(mj, e), _dot(e, c)
    any_ok = False
    for col in range(4):
        si = 1.0 if col < 2 else -1.0
        sj = 1.0 if col % 2 == 0 else -1.0
        ok[col] = (good and abs(src0 - _angle(si * sj * t0)) < tol and abs(src1 - _angle(si * t1)) < tol
                   and abs(src2 - _angle(sj * t2)) < tol and abs(src3 - si * sj * t3) < hand_tol)
        any_ok = any_ok or ok[col]
    return any_ok


@njit(cache=True)
def pair_consistency(p, q, normals_p, normals_q, pairs, tau, min_length, sin_min, tol, hand_tol, out):
    """out (P, 4) bool: ``oriented_pair_consistency`` of pairs (P, 2) int64."""
    v, ok = np.empty((8, 3)), np.empty(4, dtype=np.bool_)
    for n in range(pairs.shape[0]):
        _pair_ok(p, q, normals_p, normals_q, pairs[n, 0], pairs[n, 1], tau, min_length, sin_min, tol, hand_tol,
                 v, ok)
        for c in range(4):
            out[n, c] = ok[c]


@njit(cache=True)
def anchor_pairs(p, q, normals_p, normals_q, top, tau, min_length, sin_min, tol, hand_tol, pairs, cols):
    """The pairs (a, j), a in ``top`` (in order), j ascending, that pass the length filter and the tests of
    :func:`pair_consistency`, one row per passing sign pattern (pairs (cap, 2), cols (cap,) outputs); returns
    their number (rows beyond the capacity are counted, not written)."""
    K = p.shape[0]
    v, ok, dp, dq = np.empty((8, 3)), np.empty(4, dtype=np.bool_), np.empty(3), np.empty(3)
    n = 0
    for s in range(top.shape[0]):
        a = top[s]
        for j in range(K):
            da, db = _sub_norm(p, a, j, dp), _sub_norm(q, a, j, dq)
            if not (abs(da - db) < 2 * tau and da > min_length):
                continue
            if _pair_ok(p, q, normals_p, normals_q, a, j, tau, min_length, sin_min, tol, hand_tol, v, ok):
                for c in range(4):
                    if ok[c]:
                        if n < pairs.shape[0]:
                            pairs[n, 0], pairs[n, 1], cols[n] = a, j, c
                        n += 1
    return n

__all__ = ["anchor_pairs", "pair_consistency"]
