"""Small dense linear algebra for the numba kernels: a 3x3 symmetric eigen-decomposition (cyclic Jacobi) and an
SPD solve (Cholesky), on caller-provided arrays (no allocation: they run inside ``prange``)."""
from __future__ import annotations

import numpy as np
from numba import njit

SWEEPS = 32  # cyclic Jacobi on 3x3 converges quadratically: ~4-6 sweeps reach the rounding floor


@njit(cache=True)
def zero2(a):
    """a[:] = 0 for a 2-D array, as a plain loop (a slice assignment compiles numba's broadcasting: JIT seconds)."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[i, j] = 0.0


@njit(cache=True)
def eigh3(A, lam, V):
    """Eigen-decomposition of the symmetric 3x3 A (overwritten): ascending eigenvalues lam (3,), eigenvectors as
    the columns of V (3, 3), each column signed so that its largest-magnitude entry is positive (a convention of
    our own: LAPACK's signs are arbitrary, and every caller either enumerates signs or orients the axes itself).

    Cyclic Jacobi with Rutishauser's rotations: eigenvalues accurate to ~eps * ||A||, as LAPACK's ``syevd``."""
    for i in range(3):
        for j in range(3):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(SWEEPS):
        off = abs(A[0, 1]) + abs(A[0, 2]) + abs(A[1, 2])
        if off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = A[p, q]
            if abs(A[p, p]) + 1e2 * abs(apq) == abs(A[p, p]) and abs(A[q, q]) + 1e2 * abs(apq) == abs(A[q, q]):
                A[p, q] = A[q, p] = 0.0  # below the rounding of both diagonal entries (Numerical Recipes' test)
                continue
            theta = (A[q, q] - A[p, p]) / (2.0 * apq)
            t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
            if theta < 0:
                t = -t
            c = 1.0 / np.sqrt(t * t + 1.0)
            s = t * c
            tau = s / (1.0 + c)
            A[p, p] -= t * apq
            A[q, q] += t * apq
            A[p, q] = A[q, p] = 0.0
            r = 3 - p - q  # the third index
            arp, arq = A[r, p], A[r, q]
            A[r, p] = A[p, r] = arp - s * (arq + tau * arp)
            A[r, q] = A[q, r] = arq + s * (arp - tau * arq)
            for i in range(3):
                vip, viq = V[i, p], V[i, q]
                V[i, p] = vip - s * (viq + tau * vip)
                V[i, q] = viq + s * (vip - tau * viq)
    d0, d1, d2 = A[0, 0], A[1, 1], A[2, 2]
    o0, o1, o2 = 0, 1, 2  # ascending order by a 3-element sorting network
    if d0 > d1:
        d0, d1, o0, o1 = d1, d0, o1, o0
    if d1 > d2:
        d1, d2, o1, o2 = d2, d1, o2, o1
    if d0 > d1:
        d0, d1, o0, o1 = d1, d0, o1, o0
    lam[0], lam[1], lam[2] = d0, d1, d2
    for i in range(3):  # permute columns via A's storage (no longer needed)
        A[i, 0], A[i, 1], A[i, 2] = V[i, o0], V[i, o1], V[i, o2]
    for j in range(3):
        big = 0
        for i in range(1, 3):
            if abs(A[i, j]) > abs(A[big, j]):
                big = i
        sign = -1.0 if A[big, j] < 0 else 1.0
        for i in range(3):
            V[i, j] = sign * A[i, j]


@njit(cache=True)
def cholesky_solve(M, b):
    """Solve M x = b in place (x in b) for a symmetric positive definite M (n, n) (overwritten by its Cholesky
    factor).  A non-positive pivot (a singular system, which the ridge prevents for finite patches) gives NaN,
    as the reference's ``solve`` gives inf/NaN there."""
    n = M.shape[0]
    for j in range(n):
        d = M[j, j]
        for t in range(j):
            d -= M[j, t] * M[j, t]
        d = np.sqrt(d) if d > 0 else np.nan
        M[j, j] = d
        for i in range(j + 1, n):
            acc = M[i, j]
            for t in range(j):
                acc -= M[i, t] * M[j, t]
            M[i, j] = acc / d
    for i in range(n):  # forward: L y = b
        acc = b[i]
        for t in range(i):
            acc -= M[i, t] * b[t]
        b[i] = acc / M[i, i]
    for i in range(n - 1, -1, -1):  # back: L^T x = y
        acc = b[i]
        for t in range(i + 1, n):
            acc -= M[t, i] * b[t]
        b[i] = acc / M[i, i]


__all__ = ["cholesky_solve", "eigh3", "zero2"]
