"""Pose refinement: weighted Kabsch, point-to-plane Gauss-Newton and the local optimisation of
section 3.3 ("Inference Time": local re-sampling and re-fitting of inliers on positions and normals,
after Lebeda et al. 2012, "Fixing the locally optimized RANSAC").

``kabsch`` is array-API code (numpy or torch, differentiable); the rest is numpy inference code.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from array_api_compat import array_namespace, device

from .scoring import squared_residuals, truncated_cost


def kabsch(p, q, weights=None):
    """Weighted least-squares rotation and translation with ``q ~ R p + t`` (Kabsch-Umeyama, no scale).

    Args:
        p, q: (..., K, 3) matched source / target points.  weights: optional (..., K) non-negative.
    Returns:
        R (..., 3, 3) proper rotation, t (..., 3).
    """
    xp = array_namespace(p, q)
    w = (xp.ones(p.shape[:-1], dtype=p.dtype, device=device(p)) if weights is None
         else xp.asarray(weights, dtype=p.dtype, device=device(p)))
    w = w / xp.sum(w, axis=-1, keepdims=True)
    mp = xp.sum(w[..., None] * p, axis=-2)
    mq = xp.sum(w[..., None] * q, axis=-2)
    cov = xp.matmul(xp.matrix_transpose((p - mp[..., None, :]) * w[..., None]), q - mq[..., None, :])
    U, _, Vt = xp.linalg.svd(cov)
    d = xp.sign(xp.linalg.det(xp.matmul(xp.matrix_transpose(Vt), xp.matrix_transpose(U))))
    d = xp.where(d == 0, xp.ones_like(d), d)
    ones = xp.ones_like(d)
    D = xp.stack([ones, ones, d], axis=-1)
    R = xp.matmul(xp.matrix_transpose(Vt) * D[..., None, :], xp.matrix_transpose(U))
    t = mq - xp.matmul(R, mp[..., None])[..., 0]
    return R, t


def _rodrigues(w):
    theta = np.linalg.norm(w)
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def point_to_plane_step(R, t, p, q, normals, weights, plane_weight: float = 4.0, iterations: int = 2):
    """Gauss-Newton on ``sum_i w_i (|R p_i + t - q_i|^2 + b (n_i . (R p_i + t - q_i))^2)``.

    Point-to-point terms keep the system well posed on planes; the point-to-plane terms (target
    normals ``n_i`` of the fitted quadrics, sign irrelevant) let points slide along the surface, which
    matters where matched points are only approximately the same physical point.
    Args: R (3, 3), t (3,), p, q, normals (K, 3), weights (K,).  Returns refined R, t.
    """
    for _ in range(iterations):
        # Rotate about the weighted centroid c of the moved points, not the frame origin: the same step then
        # results wherever the clouds sit (about the origin, clouds 1 km away gave a different pose).
        c = (weights @ (p @ R.T)) / max(weights.sum(), 1e-300)
        x = p @ R.T - c
        e = x + c + t - q
        # d e / d(omega, delta) = [-[x]_x, I];  n . e  ->  [(x cross n)^T, n^T]
        Jn = np.concatenate([np.cross(x, normals), normals], axis=1)  # (K, 6)
        A = plane_weight * (Jn * weights[:, None]).T @ Jn
        b = plane_weight * (Jn * (weights * np.einsum("ij,ij->i", normals, e))[:, None]).sum(0)
        # point-to-point: J^T J = sum w [[ |x|^2 I - x x^T, [x]_x ], [-[x]_x, I]] (blockwise)
        sw = weights.sum()
        xx = (x * weights[:, None]).T @ x
        sx = (x * weights[:, None]).sum(0)
        Sx = np.array([[0, -sx[2], sx[1]], [sx[2], 0, -sx[0]], [-sx[1], sx[0], 0]])
        A[:3, :3] += np.trace(xx) * np.eye(3) - xx
        A[:3, 3:] += Sx
        A[3:, :3] += Sx.T
        A[3:, 3:] += sw * np.eye(3)
        b[:3] += (np.cross(x, e) * weights[:, None]).sum(0)
        b[3:] += (e * weights[:, None]).sum(0)
        try:
            delta = -np.linalg.solve(A + 1e-9 * np.trace(A) * np.eye(6), b)
        except np.linalg.LinAlgError:
            break
        dR = _rodrigues(delta[:3])
        R, t = dR @ R, t + delta[3:] + c - dR @ c  # e = exp(omega) (R p - c) + c + t + delta - q
    return R, t


@dataclass
class LocalOptimisationResult:
    R: np.ndarray
    t: np.ndarray
    support: float
    cost: float
    improved: bool


def local_optimisation(R, t, p, q, normals, threshold: float, weights=None, *, seed: int = 0,
                       inner_iterations: int = 10, threshold_multiplier: float = 3.0, steps: int = 4,
                       sample_size: int = 12) -> LocalOptimisationResult:
    """LO of Lebeda et al. (2012) around a best-so-far pose, scored like the exhaustive search.

    1. Iterative re-fitting: weighted least squares (Kabsch, then point-to-plane Gauss-Newton, Tukey
       weights) on the inliers of a threshold that shrinks geometrically from ``threshold_multiplier * tau``
       to ``tau``.
    2. Inner re-sampling: ``inner_iterations`` times, fit Kabsch to a random subset of the current
       inliers (``sample_size`` of them, seeded), then run step 1 from it.
    A candidate replaces the current pose only if its MSAC support at ``tau`` (the truncated quadratic
    cost ``sum min(r^2, tau^2)``) improves.  Plain inlier counts made LO reject good refits whenever the
    start pose had collected a couple of chance inliers near ``tau`` (docs/design.md).

    Args:
        R (3, 3), t (3,): starting pose source -> target.  p, q: (K, 3) matched points.
        normals: (K, 3) target-side unit normals.  weights: optional (K,) match weights.
    """
    rng = np.random.default_rng(seed)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)

    def evaluate(R_, t_):
        r2 = squared_residuals(R_, t_, p, q)
        return float(w[r2 < threshold**2].sum()), float(truncated_cost(r2, threshold, w)), r2

    best_support, best_cost, r2 = evaluate(R, t)
    best = (R, t)
    start = (best_support, best_cost)

    def consider(R_, t_):
        nonlocal best, best_support, best_cost, r2
        s, c, r2_ = evaluate(R_, t_)
        if c < best_cost:  # MSAC support: sum of min(r^2, tau^2), so chance inliers near tau weigh little
            best, best_support, best_cost, r2 = (R_, t_), s, c, r2_

    def refit_shrinking(R_, t_):
        taus = np.geomspace(threshold_multiplier * threshold, threshold, steps)
        for level, tau in enumerate(taus):
            r2_ = squared_residuals(R_, t_, p, q)
            inl = r2_ < tau**2
            if inl.sum() < 3:
                return
            wi = w[inl]
            if level == len(taus) - 1:
                # Last level: Tukey biweights.  Outliers that fall inside tau by chance sit near its edge and
                # pull a plain least-squares fit (2e-3 rotation error on exact data, tests/test_cli.py); on
                # every level they made the fit cling to the start pose (1-2 deg worse on synthetic scans).
                wi = wi * (1 - r2_[inl] / tau**2) ** 2
            R_, t_ = kabsch(p[inl], q[inl], wi)
            R_, t_ = point_to_plane_step(R_, t_, p[inl], q[inl], normals[inl], wi)
            consider(R_, t_)

    refit_shrinking(*best)
    for _ in range(inner_iterations):
        inliers = np.flatnonzero(r2 < threshold**2)
        if len(inliers) <= sample_size:
            break
        pick = rng.choice(inliers, size=sample_size, replace=False)
        refit_shrinking(*kabsch(p[pick], q[pick], w[pick]))
    return LocalOptimisationResult(R=best[0], t=best[1], support=best_support, cost=best_cost,
                                   improved=best_cost < start[1])


def top_distinct(R, t, support, best: int, n: int, threshold: float, centre) -> list[int]:
    """Indices of up to ``n`` hypotheses in order of support (``best`` first, ties by index), skipping any
    within ~3 deg and one threshold of an already chosen one.  R (H, 3, 3), t (H, 3), support (H,).

    Positions are compared where each pose puts ``centre`` (3,) (the matched source points' mean), not as raw
    translations, which would depend on how far the clouds sit from the origin."""
    order = np.lexsort((np.arange(len(support)), -support))
    moved = R @ np.asarray(centre) + t
    chosen = [best]
    for i in order[: 50 * n]:
        if len(chosen) >= n:
            break
        Rc, mc = R[chosen], moved[chosen]
        near = (np.linalg.norm(Rc - R[i], axis=(1, 2)) < 0.07) & (np.linalg.norm(mc - moved[i], axis=1) < threshold)
        if not near.any():
            chosen.append(int(i))
    return chosen


def multi_start_local_optimisation(R, t, support, best: int, p, q, normals, threshold: float, weights, options,
                                   seed: int):
    """The LO stage of ``qreg`` (and of ``rl``, so the comparison isolates the hypothesis generator).

    A 1-point pose a few degrees off collects little support, often less than a wrong pose's chance
    support (docs/design.md), so the shrinking re-fit runs from the ``options.lo_candidates`` best distinct
    hypotheses, and the one with the lowest MSAC cost gets the full local optimisation.
    Args: R (H, 3, 3), t (H, 3), support (H,), best: index of the top hypothesis, p, q, normals (K, 3),
        options with the ``lo_*`` fields of :class:`qreg3d.estimators.qreg.QRegOptions`.
    Returns: (LocalOptimisationResult, diagnostics dict).
    """
    lo_args = dict(threshold_multiplier=options.lo_threshold_multiplier, steps=options.lo_steps,
                   sample_size=options.lo_sample_size, seed=seed)
    starts = top_distinct(R, t, support, best, options.lo_candidates, threshold, p.mean(axis=0))
    quick = [local_optimisation(R[i], t[i], p, q, normals, threshold, weights, inner_iterations=0, **lo_args)
             for i in starts]
    pick = min(range(len(quick)), key=lambda j: (quick[j].cost, j))
    lo = local_optimisation(quick[pick].R, quick[pick].t, p, q, normals, threshold, weights,
                            inner_iterations=options.lo_inner_iterations, **lo_args)
    return lo, {"lo_starts": len(starts), "lo_start_rank": pick, "lo_support": lo.support}
