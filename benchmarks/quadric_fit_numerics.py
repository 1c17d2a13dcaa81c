"""Numerics of the local quadric fit (docs/design.md, "Quadric normalisation").

Eigenvalue error of the fit on exact ellipsoid patches (50 nearest neighbours of 20000 samples) for plain vs
Jacobi-scaled normal equations at several ridges, and the time of the normal-equation solve vs QR for 5000 patches.

    python benchmarks/quadric_fit_numerics.py
"""
from __future__ import annotations

import time

import numpy as np
from _common import markdown_table

from qreg3d.core.surface import fit_local_quadrics, neighbourhoods


def design_rows(patches, centres):
    y = patches - centres[:, None, :]
    y = y / np.sqrt((y**2).sum(-1).mean(-1))[:, None, None]
    a, b, c = y[..., 0], y[..., 1], y[..., 2]
    D = np.stack([a*a + b*b - 2*c*c, a*a + c*c - 2*b*b, 2*a*b, 2*a*c, 2*b*c, 2*a, 2*b, 2*c], axis=-1)
    return D, (y**2).sum(-1)


def main():
    rng = np.random.default_rng(0)
    Dq = np.diag([1.0, 1 / 0.49, 1 / 0.16])
    u = rng.normal(size=(20000, 3))
    X = u / np.linalg.norm(u, axis=1, keepdims=True) / np.sqrt(np.diag(Dq))
    idx, _ = neighbourhoods(X, X[:200], 50)
    patches, centres = X[idx], X[:200]
    truth = np.sort(np.linalg.eigvalsh(-3 * Dq / np.trace(Dq)))
    D, d = design_rows(patches, centres)
    N, r = np.einsum("kni,knj->kij", D, D), np.einsum("kni,kn->ki", D, d)
    rows = []
    for ridge in (1e-8, 1e-10, 1e-12, 1e-14):
        w = np.linalg.solve(N + ridge * np.mean(np.diagonal(N, axis1=1, axis2=2), axis=1)[:, None, None] * np.eye(8),
                            r[..., None])[..., 0]
        A, B, C = w[:, 0] + w[:, 1] - 1, w[:, 0] - 2 * w[:, 1] - 1, -2 * w[:, 0] + w[:, 1] - 1
        P = np.stack([np.stack([A, w[:, 2], w[:, 3]], -1), np.stack([w[:, 2], B, w[:, 4]], -1),
                      np.stack([w[:, 3], w[:, 4], C], -1)], -2)
        plain = np.abs(np.linalg.eigvalsh(P) - truth).max()
        scaled = np.abs(np.linalg.eigvalsh(fit_local_quadrics(patches, centres, ridge=ridge).P) - truth).max()
        rows.append([f"{ridge:g}", f"{plain:.2e}", f"{scaled:.2e}"])
    print("## Max eigenvalue error on 200 exact ellipsoid patches (k = 50)\n")
    print(markdown_table(["ridge", "plain normal equations (ridge x mean diagonal)", "Jacobi-scaled (qreg3d)"], rows))

    P5 = rng.normal(size=(5000, 50, 3))
    D, d = design_rows(P5, P5[:, 0])
    aug = np.concatenate([D, np.broadcast_to(1e-7 * np.eye(8), (5000, 8, 8))], axis=1)
    rhs = np.concatenate([d, np.zeros((5000, 8))], axis=1)
    t0 = time.perf_counter()
    Q, R = np.linalg.qr(aug)
    np.linalg.solve(R, np.einsum("kji,kj->ki", Q, rhs)[..., None])
    t_qr = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit_local_quadrics(P5, P5[:, 0])
    t_fit = time.perf_counter() - t0
    print(f"\n5000 patches: QR least squares {1000 * t_qr:.0f} ms; qreg3d's whole fit (scaled normal equations) "
          f"{1000 * t_fit:.0f} ms")


if __name__ == "__main__":
    main()
