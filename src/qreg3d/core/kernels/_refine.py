"""Compiled point-to-plane Gauss-Newton of the local optimisation (paper section 3.3; issue 21).

The reference is :func:`qreg3d.core.refine.point_to_plane_step` (batched numpy over S poses); this kernel does the
same arithmetic per pose with explicit loops over the matches of non-zero weight (a refit chain uses only its
inliers, so most of the (S, K) weights are 0 and are skipped), a 6x6 Cholesky solve (the system is J^T J plus a
ridge: symmetric positive definite) and the exponential map as scipy's ``Rotation.from_rotvec`` computes it.
Serial: poses are refined one after the other, so the results do not depend on the thread count.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ._linalg import cholesky_solve


@njit(cache=True)
def _rotvec_matrix(v, out):
    """``Rotation.from_rotvec(v).as_matrix()``: through the unit quaternion, with scipy's small-angle series."""
    theta = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if theta <= 1e-3:
        t2 = theta * theta
        scale = 0.5 - t2 / 48 + t2 * t2 / 3840
    else:
        scale = np.sin(theta / 2) / theta
    x, y, z, w = scale * v[0], scale * v[1], scale * v[2], np.cos(theta / 2)
    out[0, 0], out[1, 1], out[2, 2] = x * x - y * y - z * z + w * w, -x * x + y * y - z * z + w * w, \
        -x * x - y * y + z * z + w * w
    out[0, 1], out[1, 0] = 2 * (x * y - z * w), 2 * (x * y + z * w)
    out[0, 2], out[2, 0] = 2 * (x * z + y * w), 2 * (x * z - y * w)
    out[1, 2], out[2, 1] = 2 * (y * z - x * w), 2 * (y * z + x * w)


@njit(cache=True)
def _moved_centroid(R, p, w, c):
    """c (3,) = the w-weighted centroid of R p (the rows of weight 0 skipped); returns the weight sum."""
    sw = 0.0
    for a in range(3):
        c[a] = 0.0
    for i in range(p.shape[0]):
        if w[i] != 0.0:
            sw += w[i]
            for a in range(3):
                c[a] += w[i] * (R[a, 0] * p[i, 0] + R[a, 1] * p[i, 1] + R[a, 2] * p[i, 2])
    for a in range(3):
        c[a] /= max(sw, 1e-300)
    return sw


@njit(cache=True)
def _system(R, t, p, q, normals, w, plane_weight, A, b, c):
    """Normal equations A (6, 6), b (6,) of one pose about the weighted centroid c (3,) of the moved points;
    returns the weight sum."""
    K = p.shape[0]
    sw = _moved_centroid(R, p, w, c)
    for a in range(6):
        b[a] = 0.0
        for d in range(6):
            A[a, d] = 0.0
    J = np.empty(6)
    for i in range(K):
        wi = w[i]
        if wi == 0.0:
            continue
        x0 = R[0, 0] * p[i, 0] + R[0, 1] * p[i, 1] + R[0, 2] * p[i, 2] - c[0]
        x1 = R[1, 0] * p[i, 0] + R[1, 1] * p[i, 1] + R[1, 2] * p[i, 2] - c[1]
        x2 = R[2, 0] * p[i, 0] + R[2, 1] * p[i, 1] + R[2, 2] * p[i, 2] - c[2]
        e0, e1, e2 = x0 + c[0] + t[0] - q[i, 0], x1 + c[1] + t[1] - q[i, 1], x2 + c[2] + t[2] - q[i, 2]
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        # point-to-plane row [(x cross n)^T, n^T], weight b w
        J[0], J[1], J[2] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
        J[3], J[4], J[5] = n0, n1, n2
        wn = plane_weight * wi
        r = wn * (n0 * e0 + n1 * e1 + n2 * e2)
        for a in range(6):
            b[a] += r * J[a]
            for d in range(a, 6):
                A[a, d] += wn * J[a] * J[d]
        # point-to-point: sum w [[|x|^2 I - x x^T, [x]_x], [-[x]_x, I]], b += w [x cross e, e]
        xx = x0 * x0 + x1 * x1 + x2 * x2
        A[0, 0] += wi * (xx - x0 * x0)
        A[1, 1] += wi * (xx - x1 * x1)
        A[2, 2] += wi * (xx - x2 * x2)
        A[0, 1] -= wi * x0 * x1
        A[0, 2] -= wi * x0 * x2
        A[1, 2] -= wi * x1 * x2
        A[0, 4] -= wi * x2
        A[0, 5] += wi * x1
        A[1, 3] += wi * x2
        A[1, 5] -= wi * x0
        A[2, 3] -= wi * x1
        A[2, 4] += wi * x0
        b[0] += wi * (x1 * e2 - x2 * e1)
        b[1] += wi * (x2 * e0 - x0 * e2)
        b[2] += wi * (x0 * e1 - x1 * e0)
        b[3] += wi * e0
        b[4] += wi * e1
        b[5] += wi * e2
    for a in range(3, 6):
        A[a, a] += sw
    for a in range(6):
        for d in range(a):
            A[a, d] = A[d, a]
    return sw


@njit(cache=True)
def point_to_plane(R, t, p, q, normals, w, plane_weight, iterations, R_out, t_out):
    """``point_to_plane_step`` of S poses: R (S, 3, 3), t (S, 3), p, q, normals (K, 3), w (S, K) float64;
    refined poses into R_out (S, 3, 3), t_out (S, 3) (a pose whose weights are all 0 is copied unchanged)."""
    A, b, c, dR, Rn = np.empty((6, 6)), np.empty(6), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for s in range(R.shape[0]):
        for i in range(3):  # explicit copies: array assignment compiles numba's broadcasting (seconds of JIT)
            t_out[s, i] = t[s, i]
            for j in range(3):
                R_out[s, i, j] = R[s, i, j]
        for _ in range(iterations):
            sw = _system(R_out[s], t_out[s], p, q, normals, w[s], plane_weight, A, b, c)
            if not sw > 0:
                break
            tr = 0.0
            for a in range(6):
                tr += A[a, a]
            for a in range(6):
                A[a, a] += 1e-9 * tr
            cholesky_solve(A, b)  # b <- A^-1 b; the step is -b
            for a in range(3):
                b[a] = -b[a]
            _rotvec_matrix(b[:3], dR)
            for i in range(3):
                for j in range(3):
                    Rn[i, j] = dR[i, 0] * R_out[s, 0, j] + dR[i, 1] * R_out[s, 1, j] + dR[i, 2] * R_out[s, 2, j]
            for i in range(3):
                t_out[s, i] += -b[3 + i] + c[i] - (dR[i, 0] * c[0] + dR[i, 1] * c[1] + dR[i, 2] * c[2])
            for i in range(3):
                for j in range(3):
                    R_out[s, i, j] = Rn[i, j]


@njit(cache=True)
def pose_residuals(R, t, p, q, out):
    """``|R_s p_i + t_s - q_i|^2`` of S poses R (S, 3, 3), t (S, 3) on p, q (K, 3) into out (S, K): the direct
    float64 arithmetic of ``scoring.squared_residuals`` (the reference), ~3 ulp of the residual."""
    for s in range(R.shape[0]):
        for i in range(p.shape[0]):
            acc = 0.0
            for a in range(3):
                d = R[s, a, 0] * p[i, 0] + R[s, a, 1] * p[i, 1] + R[s, a, 2] * p[i, 2] + t[s, a] - q[i, a]
                acc += d * d
            out[s, i] = acc


__all__ = ["point_to_plane", "pose_residuals"]
