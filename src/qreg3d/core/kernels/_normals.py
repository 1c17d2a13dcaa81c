"""Compiled PCA normals of the matched points' neighbourhoods: the trust step's normals (issue 21).

The reference is :func:`qreg3d.core.surface.pca_frames` (``normals``: the covariance eigenvector of the smallest
eigenvalue, the covariance taken about the patch mean), which :func:`qreg3d.core.confidence.match_normals` runs on
the (U, k, 3) patches; this kernel reads the patches through the neighbour indices the surface fits already used,
so nothing of size (U, k, 3) is gathered.  Serial: ~2 ms for 5000 patches of k = 50, so a parallel loop would buy
little and cost compile time (the cold start, docs/speed.md).  Each normal depends on its own patch only.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ._linalg import eigh3, zero2


@njit(cache=True)
def pca_normals(cloud, idx, normals):
    """Unit normals (U, 3) (sign the kernel's own) of the U patches ``cloud[idx[u]]``: the eigenvector of the
    smallest eigenvalue of each patch's covariance about its mean (``surface.pca_frames(...).normals``).

    Args: cloud (N, 3) float64, idx (U, k) int64, normals (U, 3) float64 output."""
    n, k = idx.shape
    cov, V, lam, mean = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)
    for u in range(n):
        mean[0] = mean[1] = mean[2] = 0.0
        for j in range(k):
            for d in range(3):
                mean[d] += cloud[idx[u, j], d]
        for d in range(3):
            mean[d] /= k
        zero2(cov)
        for j in range(k):
            r = idx[u, j]
            y0, y1, y2 = cloud[r, 0] - mean[0], cloud[r, 1] - mean[1], cloud[r, 2] - mean[2]
            cov[0, 0] += y0 * y0
            cov[0, 1] += y0 * y1
            cov[0, 2] += y0 * y2
            cov[1, 1] += y1 * y1
            cov[1, 2] += y1 * y2
            cov[2, 2] += y2 * y2
        cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
        eigh3(cov, lam, V)
        for d in range(3):
            normals[u, d] = V[d, 0]


__all__ = ["pca_normals"]
