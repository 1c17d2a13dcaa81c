"""Compiled (numba) quadric fit + local frames: one fused pass per point (paper section 3.1, eq. 4-8).

The reference is the array-API code of :mod:`qreg3d.core.surface` (``fit_local_quadrics`` then ``local_frames``,
which torch runs for gradients); this kernel does the same arithmetic per point with explicit loops, so nothing
of size (K, k, 3) is ever gathered, and it is held to the reference by tests/test_kernels.py.  Parallel over
points only (``prange`` over blocks of points): each point's numbers depend on its own patch alone, so the results
are bit-identical whatever the thread count.  Import through :mod:`qreg3d.core.kernels` (lazy, cache dir set up).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._linalg import cholesky_solve, eigh3, zero2

BLOCK = 32  # points per parallel task: the scratch arrays are allocated once per block, not once per point

# surface._ROWS as its nonzero (row, moment, coefficient) terms; surface._RHS selects the moments 0, 1, 2.
_ROW_TERMS = np.array([[0, 0, 1], [0, 1, 1], [0, 2, -2], [1, 0, 1], [1, 1, -2], [1, 2, 1],
                       [2, 3, 2], [3, 4, 2], [4, 5, 2], [5, 6, 2], [6, 7, 2], [7, 8, 2]], dtype=np.float64)


@njit(cache=True)
def _patch(cloud, nbrs, centre, yt, second, basis, lam):
    """Centred patch yt (3, k), its second moments (surface.patch_basis), their eigenbasis; returns the RMS
    radius (from the trace: a rotation does not change it)."""
    k = nbrs.shape[0]
    zero2(second)
    for j in range(k):
        for d in range(3):
            yt[d, j] = cloud[nbrs[j], d] - centre[d]
        for a in range(3):
            for b in range(a, 3):
                second[a, b] += yt[a, j] * yt[b, j]
    for a in range(3):
        for b in range(a):
            second[a, b] = second[b, a]
    scale = np.sqrt((second[0, 0] + second[1, 1] + second[2, 2]) / k)
    eigh3(second, lam, basis)
    return scale if scale > 0 else 1.0


@njit(cache=True)
def _gram(yt, basis, scale, m, gram):
    """(9, 9) Gram matrix of the 9 moments (xx, yy, zz, xy, xz, yz, x, y, z) of the patch in its basis, in patch
    units (the reference's ``gram``)."""
    zero2(gram)
    for j in range(yt.shape[1]):
        x0, x1, x2 = yt[0, j], yt[1, j], yt[2, j]
        a = (basis[0, 0] * x0 + basis[1, 0] * x1 + basis[2, 0] * x2) / scale
        b = (basis[0, 1] * x0 + basis[1, 1] * x1 + basis[2, 1] * x2) / scale
        c = (basis[0, 2] * x0 + basis[1, 2] * x1 + basis[2, 2] * x2) / scale
        m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8] = a * a, b * b, c * c, a * b, a * c, b * c, a, b, c
        for p in range(9):
            for q in range(p, 9):
                gram[p, q] += m[p] * m[q]
    for p in range(9):
        for q in range(p):
            gram[p, q] = gram[q, p]


@njit(cache=True)
def _solve(gram, ridge, rg, normal, rhs, col, scaled, w):
    """Normal equations of eq. 7 from the Gram matrix, Jacobi-scaled + ridge, solved (w (8,)); returns the
    summed squared algebraic residual w^T N w - 2 w^T b + d^T d (clamped at 0: rounding)."""
    zero2(rg)  # rows @ gram (8, 9)
    for t in range(_ROW_TERMS.shape[0]):
        i, a, v = int(_ROW_TERMS[t, 0]), int(_ROW_TERMS[t, 1]), _ROW_TERMS[t, 2]
        for b in range(9):
            rg[i, b] += v * gram[a, b]
    zero2(normal)
    for t in range(_ROW_TERMS.shape[0]):
        j, b, v = int(_ROW_TERMS[t, 0]), int(_ROW_TERMS[t, 1]), _ROW_TERMS[t, 2]
        for i in range(8):
            normal[i, j] += rg[i, b] * v
    for i in range(8):
        rhs[i] = rg[i, 0] + rg[i, 1] + rg[i, 2]
        col[i] = np.sqrt(normal[i, i] + 1e-30)
    for i in range(8):
        for j in range(8):
            scaled[i, j] = normal[i, j] / (col[i] * col[j])
        scaled[i, i] += ridge
        w[i] = rhs[i] / col[i]
    cholesky_solve(scaled, w)
    ss = 0.0
    for i in range(8):
        w[i] /= col[i]
    for i in range(8):
        acc = 0.0
        for j in range(8):
            acc += normal[i, j] * w[j]
        ss += w[i] * acc
    for i in range(8):
        ss -= 2.0 * w[i] * rhs[i]
    for a in range(3):
        for b in range(3):
            ss += gram[a, b]
    return ss if ss > 0 else 0.0


@njit(cache=True)
def _frame(w, basis, scale, lam_out, axes, normal_out, P, g, s3, W, lam):
    """P_local from w (eq. 6's inverse map), its eigen-frame rotated back to the cloud (local_frames), made
    proper; P = basis P_local basis^T and g in the cloud's frame and units.  Returns the relative gap."""
    A1, B1 = w[0], w[1]
    s3[0, 0], s3[1, 1], s3[2, 2] = A1 + B1 - 1, A1 - 2 * B1 - 1, -2 * A1 + B1 - 1
    s3[0, 1] = s3[1, 0] = w[2]
    s3[0, 2] = s3[2, 0] = w[3]
    s3[1, 2] = s3[2, 1] = w[4]
    for i in range(3):  # P = basis P_local basis^T (before eigh3 overwrites s3)
        for j in range(3):
            acc = 0.0
            for a in range(3):
                for b in range(3):
                    acc += basis[i, a] * s3[a, b] * basis[j, b]
            P[i, j] = acc
    gn = 0.0
    for i in range(3):
        g[i] = (basis[i, 0] * w[5] + basis[i, 1] * w[6] + basis[i, 2] * w[7]) * scale
        gn += g[i] * g[i]
    gn = np.sqrt(gn)
    for i in range(3):
        normal_out[i] = g[i] / gn if gn > 0 else g[i]
    eigh3(s3, lam, W)
    for i in range(3):
        lam_out[i] = lam[i]
        for j in range(3):
            axes[i, j] = basis[i, 0] * W[0, j] + basis[i, 1] * W[1, j] + basis[i, 2] * W[2, j]
    det = (axes[0, 0] * (axes[1, 1] * axes[2, 2] - axes[1, 2] * axes[2, 1])
           - axes[0, 1] * (axes[1, 0] * axes[2, 2] - axes[1, 2] * axes[2, 0])
           + axes[0, 2] * (axes[1, 0] * axes[2, 1] - axes[1, 1] * axes[2, 0]))
    if det < 0:
        for i in range(3):
            axes[i, 2] = -axes[i, 2]
    spread = max(abs(lam[0]), abs(lam[1]), abs(lam[2]))
    return min(lam[1] - lam[0], lam[2] - lam[1]) / spread


# Compiled serial (prange runs as range): numba's parallel layers are not safe for a library's callers.  With the
# OpenMP layer pip's numba picks, a process that forks after one parallel call (multiprocessing's default on
# Linux: bench --workers, a user's Pool) crashes in the child (tests/test_kernels.py); the workqueue layer survives
# fork but aborts when two threads call a kernel at once (dask workers, thread pools).  The loops keep prange to
# say that the items are independent (docs/speed.md).
@njit(cache=True)
def quadric_frames(cloud, idx, centres, ridge, P, g, residual, eigenvalues, axes, normals, gap):
    """Fit a quadric through each centre to its neighbourhood and frame it (fit_local_quadrics + local_frames).

    Args:
        cloud: (N, 3) float64.  idx: (U, k) int64 neighbour rows of ``cloud``.  centres: (U, 3) float64.
        ridge: the reference's Tikhonov weight.
        P (U, 3, 3), g (U, 3), residual (U,), eigenvalues (U, 3), axes (U, 3, 3), normals (U, 3), gap (U,):
        float64 outputs, as ``Quadrics`` and ``Frames`` (cloud frame; axes proper, signs the kernel's own).
    """
    n, k = idx.shape
    for blk in prange((n + BLOCK - 1) // BLOCK):
        yt, second, basis, lam = np.empty((3, k)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
        m, gram, rg = np.empty(9), np.empty((9, 9)), np.empty((8, 9))
        normal, scaled, rhs, col, w = np.empty((8, 8)), np.empty((8, 8)), np.empty(8), np.empty(8), np.empty(8)
        s3, W = np.empty((3, 3)), np.empty((3, 3))
        for u in range(blk * BLOCK, min(n, (blk + 1) * BLOCK)):
            scale = _patch(cloud, idx[u], centres[u], yt, second, basis, lam)
            _gram(yt, basis, scale, m, gram)
            ss = _solve(gram, ridge, rg, normal, rhs, col, scaled, w)
            residual[u] = np.sqrt(ss / k)
            gap[u] = _frame(w, basis, scale, eigenvalues[u], axes[u], normals[u], P[u], g[u], s3, W, lam)


__all__ = ["BLOCK", "quadric_frames"]
