"""Pose refinement: weighted Kabsch, point-to-plane Gauss-Newton and the local optimisation of
section 3.3 ("Inference Time": local re-sampling and re-fitting of inliers on positions and normals,
after Lebeda et al. 2012, "Fixing the locally optimized RANSAC").

``kabsch`` is array-API code (numpy or torch, differentiable); the rest is numpy inference code, batched over
poses: the LO refits all its starts at once (one (S, K) array per quantity) instead of looping (docs/speed.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from array_api_compat import array_namespace, device
from scipy.spatial.transform import Rotation

from ..checks import Checked
from ..geometry import cross_rows
from . import kernels
from .scoring import rotate_each, squared_residuals, truncated_cost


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


def point_to_plane_step(R, t, p, q, normals, weights, plane_weight: float = 4.0, iterations: int = 2):
    """Gauss-Newton on ``sum_i w_i (|R p_i + t - q_i|^2 + b (n_i . (R p_i + t - q_i))^2)``, for S poses at once.

    Point-to-point terms keep the system well posed on planes; the point-to-plane terms (target
    normals ``n_i`` of the fitted quadrics, sign irrelevant) let points slide along the surface, which
    matters where matched points are only approximately the same physical point.
    Args: R (S, 3, 3) or (3, 3), t (S, 3) or (3,), p, q, normals (K, 3), weights (S, K) or (K,) (0 leaves a
        match out).  Returns refined R, t of the same shapes; a pose whose weights are all 0 is returned unchanged.
    """
    single = np.ndim(R) == 2
    R, t, w = (R[None], t[None], np.asarray(weights)[None]) if single else (R, t, weights)
    eye3, eye6 = np.eye(3), np.eye(6)
    ok = w.sum(axis=1) > 0  # an empty weight set has no step (the ridge below keeps every other system regular)
    for _ in range(iterations):
        # Rotate about the weighted centroid c of the moved points, not the frame origin: the same step then
        # results wherever the clouds sit (about the origin, clouds 1 km away gave a different pose).
        # Weighted sums over the K matches are written as (S, 1, K) x (S, K, m) products: numpy's sum over the
        # middle axis of an (S, K, 3) array was ~10x slower (docs/speed.md).
        sw = w.sum(axis=1)
        moved = rotate_each(R, p)  # (S, K, 3)
        c = np.matmul(w[:, None, :], moved)[:, 0] / np.maximum(sw, 1e-300)[:, None]
        x = moved - c[:, None, :]
        e = x + (c + t)[:, None, :] - q
        # d e / d(omega, delta) = [-[x]_x, I];  n . e  ->  [(x cross n)^T, n^T]
        xn = cross_rows(x, normals)  # (S, K, 3)
        wn = plane_weight * w
        xnw = xn * wn[..., None]
        A = np.empty((len(R), 6, 6))
        A[:, :3, :3] = np.matmul(np.swapaxes(xnw, 1, 2), xn)
        A[:, :3, 3:] = np.matmul(np.swapaxes(xnw, 1, 2), normals)
        A[:, 3:, :3] = np.swapaxes(A[:, :3, 3:], 1, 2)
        A[:, 3:, 3:] = (wn @ _outer_rows(normals, normals)).reshape(-1, 3, 3)
        bn = wn * np.einsum("kj,skj->sk", normals, e)  # (S, K)
        b = np.concatenate([np.matmul(bn[:, None, :], xn)[:, 0], bn @ normals], axis=1)
        # point-to-point: J^T J = sum w [[ |x|^2 I - x x^T, [x]_x ], [-[x]_x, I]] (blockwise)
        xx = np.matmul(np.swapaxes(x * w[..., None], 1, 2), x)
        sx = np.matmul(w[:, None, :], x)[:, 0]
        Sx = np.zeros((len(R), 3, 3))
        Sx[:, 0, 1], Sx[:, 0, 2], Sx[:, 1, 2] = -sx[:, 2], sx[:, 1], -sx[:, 0]
        Sx -= np.swapaxes(Sx, 1, 2)
        A[:, :3, :3] += np.trace(xx, axis1=1, axis2=2)[:, None, None] * eye3 - xx
        A[:, :3, 3:] += Sx
        A[:, 3:, :3] += np.swapaxes(Sx, 1, 2)
        A[:, 3:, 3:] += sw[:, None, None] * eye3
        b[:, :3] += np.matmul(w[:, None, :], cross_rows(x, e))[:, 0]
        b[:, 3:] += np.matmul(w[:, None, :], e)[:, 0]
        A[~ok] = eye6
        A += 1e-9 * np.trace(A, axis1=1, axis2=2)[:, None, None] * eye6
        delta = -np.linalg.solve(A, b[..., None])[..., 0]
        dR = Rotation.from_rotvec(delta[:, :3]).as_matrix()  # batched exp map (geometry.so3_exp for one pose)
        # e = exp(omega) (R p - c) + c + t + delta - q
        R_new, t_new = np.matmul(dR, R), t + delta[:, 3:] + c - np.matmul(dR, c[..., None])[..., 0]
        R, t = np.where(ok[:, None, None], R_new, R), np.where(ok[:, None], t_new, t)
    return (R[0], t[0]) if single else (R, t)


@dataclass
class LocalOptimisationOptions(Checked):
    """The local optimisation options of ``qreg`` and ``rl`` (one set, shared by both estimators).

    Attributes:
        lo_candidates: number of distinct top-scored hypotheses refined by the shrinking-threshold re-fit
            before the best of them gets the full local optimisation (1 = only the best; docs/design.md).
        lo_anchored: number of top-scored one-point hypotheses whose rotation is re-solved about their anchor
            (:func:`anchored_refinement`) to give further LO starts; 0 = off (only estimators whose hypotheses
            have an anchor, i.e. ``qreg``; docs/quality.md).
        lo_anchored_below: the anchored starts are only tried when the best refit of the ordinary starts has
            less support than this (inliers; weights divided by their maximum): above it the one-point ranking
            has already found the pose (at 2-5 % inliers the anchored starts changed no registration and cost
            most of the time, docs/quality.md).
        lo_anchor_pick: how the LO start is chosen among the refitted starts: "msac" (lowest MSAC cost) or
            "normals" (lowest MSAC cost counting only inliers whose normals agree; needs source normals).
        lo_inner_iterations, lo_threshold_multiplier, lo_steps, lo_sample_size: see :func:`local_optimisation`
            (``inner_iterations``, ``threshold_multiplier``, ``steps``, ``sample_size``).
    """

    lo_candidates: int = 20
    lo_anchored: int = 1024
    lo_anchored_below: float = 50.0
    lo_anchor_pick: str = "msac"
    lo_inner_iterations: int = 10
    lo_threshold_multiplier: float = 3.0
    lo_steps: int = 4
    lo_sample_size: int = 12

    CHECKS = {"lo_anchor_pick": ("msac", "normals")}


@dataclass
class LocalOptimisationResult:
    R: np.ndarray
    t: np.ndarray
    support: float
    cost: float
    improved: bool


@dataclass
class _Refits:
    """Best pose of each of S refit chains: R (S, 3, 3), t (S, 3), support, cost (S,), r2 (S, K) its residuals."""

    R: np.ndarray
    t: np.ndarray
    support: np.ndarray
    cost: np.ndarray
    r2: np.ndarray


def _refit_shrinking(R, t, p, q, normals, w, threshold, multiplier, steps, include_start: bool,
                     residuals=None) -> _Refits:
    """Iterative re-fitting (step 1 of :func:`local_optimisation`) of S poses R (S, 3, 3), t (S, 3) at once.

    Each level refits, on the inliers of a threshold shrinking geometrically from ``multiplier * threshold`` to
    ``threshold``, Kabsch then point-to-plane Gauss-Newton (Tukey biweights on the last level); a chain stops
    when fewer than 3 inliers remain.  Returns, per chain, the pose of lowest MSAC cost among its refits (and
    its start with ``include_start``; ties keep the earlier one).  ``residuals``: (S, K) squared residuals of
    poses (default :class:`PoseResiduals`; core/support.py's normal-gated ones for ``qreg:support=normals``)."""
    taus = np.geomspace(multiplier * threshold, threshold, steps)
    if residuals is None:
        def residuals(R, t):  # compiled squared_residuals of S poses (PoseResiduals' numbers to ~1e-16 |p|^2)
            return kernels.pose_residuals(R, t, p, q)
    r2 = residuals(R, t)
    cost = truncated_cost(r2, threshold, w)
    best = _Refits(R.copy(), t.copy(), (r2 < threshold**2) @ w, cost if include_start else np.full(len(R), np.inf),
                   r2)
    alive = np.ones(len(R), dtype=bool)
    for level, tau in enumerate(taus):
        inl = r2 < tau**2
        alive &= inl.sum(axis=1) >= 3
        if not alive.any():
            break
        wi = np.where(inl & alive[:, None], w, 0.0)
        if level == len(taus) - 1:
            # Last level: Tukey biweights.  Outliers that fall inside tau by chance sit near its edge and
            # pull a plain least-squares fit (2e-3 rotation error on exact data, tests/test_cli.py); on
            # every level they made the fit cling to the start pose (1-2 deg worse on synthetic scans).
            wi = wi * np.where(inl, 1 - r2 / tau**2, 0.0) ** 2
        # Fit on the matches some chain uses (all the others have weight 0 everywhere): with one chain these are
        # its inliers, as in a per-start loop; dead chains get any regular fit, discarded below.
        cols = np.flatnonzero((wi > 0).any(axis=0))
        wc = wi[:, cols]
        R, t = kabsch(p[cols], q[cols], np.where(alive[:, None], wc, 1.0))
        R, t = kernels.point_to_plane_step(R, t, p[cols], q[cols], normals[cols], wc)  # = point_to_plane_step
        r2 = residuals(R, t)
        cost = truncated_cost(r2, threshold, w)
        # MSAC support: sum of min(r^2, tau^2), so chance inliers near tau weigh little
        better = alive & (cost < best.cost)
        best.R[better], best.t[better], best.cost[better], best.r2[better] = R[better], t[better], cost[better], r2[better]
        best.support[better] = ((r2[better] < threshold**2) @ w)
    return best


def local_optimisation(R, t, p, q, normals, threshold: float, weights=None, *, seed: int = 0,
                       inner_iterations: int = 10, threshold_multiplier: float = 3.0, steps: int = 4,
                       sample_size: int = 12, residuals=None) -> LocalOptimisationResult:
    """LO of Lebeda et al. (2012) around a best-so-far pose, scored like the exhaustive search.

    1. Iterative re-fitting: weighted least squares (Kabsch, then point-to-plane Gauss-Newton, Tukey
       weights) on the inliers of a threshold that shrinks geometrically from ``threshold_multiplier * tau``
       to ``tau``.
    2. Inner re-sampling: ``inner_iterations`` times, fit Kabsch to a random subset (``sample_size``, seeded)
       of the inliers of the pose step 1 returned (Lebeda et al.'s I_k), then run step 1 from it; the samples
       are independent, so all of them are refitted at once.
    A candidate replaces the current pose only if its MSAC support at ``tau`` (the truncated quadratic
    cost ``sum min(r^2, tau^2)``) improves.  Plain inlier counts made LO reject good refits whenever the
    start pose had collected a couple of chance inliers near ``tau`` (docs/design.md).

    Args:
        R (3, 3), t (3,): starting pose source -> target.  p, q: (K, 3) matched points.
        normals: (K, 3) target-side unit normals.  weights: optional (K,) match weights.
        residuals: optional squared residuals of poses, as :func:`_refit_shrinking` takes.
    """
    rng = np.random.default_rng(seed)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    fit = dict(p=p, q=q, normals=normals, w=w, threshold=threshold, multiplier=threshold_multiplier, steps=steps,
               residuals=residuals)
    r2 = squared_residuals(R, t, p, q) if residuals is None else residuals(R[None], t[None])[0]
    start_cost = float(truncated_cost(r2, threshold, w))
    best = _refit_shrinking(R[None], t[None], include_start=True, **fit)
    inliers = np.flatnonzero(best.r2[0] < threshold**2)
    if inner_iterations > 0 and len(inliers) > sample_size:
        # Lebeda et al.'s inner RANSAC: every sample from the inliers I_k of the pose step 1 returned, so the
        # chains are independent and run as one batch.
        picks = np.stack([rng.choice(inliers, size=sample_size, replace=False) for _ in range(inner_iterations)])
        Rk, tk = kabsch(p[picks], q[picks], w[picks])
        cand = _refit_shrinking(Rk, tk, include_start=False, **fit)
        j = int(np.argmin(cand.cost))  # first of equal costs, as a sequential loop with a strict "<" keeps
        if cand.cost[j] < best.cost[0]:
            best = _Refits(cand.R[j:j + 1], cand.t[j:j + 1], cand.support[j:j + 1], cand.cost[j:j + 1],
                           cand.r2[j:j + 1])
    return LocalOptimisationResult(R=best.R[0], t=best.t[0], support=float(best.support[0]),
                                   cost=float(best.cost[0]), improved=float(best.cost[0]) < start_cost)


def top_distinct(R, t, support, best: int, n: int, threshold: float, centre) -> list[int]:
    """Indices of up to ``n`` hypotheses in order of support (``best`` first, ties by index), skipping any
    within ~3 deg and one threshold of an already chosen one.  R (H, 3, 3), t (H, 3), support (H,).

    Positions are compared where each pose puts ``centre`` (3,) (the matched source points' mean), not as raw
    translations, which would depend on how far the clouds sit from the origin."""
    order = np.lexsort((np.arange(len(support)), -support))[: 50 * n]
    Rc, moved = R[order], R[order] @ np.asarray(centre) + t[order]
    chosen, free = [best], np.ones(len(order), dtype=bool)
    while True:  # greedy in support order: each chosen pose rules out the candidates near it
        j = chosen[-1]
        free &= ~((np.linalg.norm(Rc - R[j], axis=(1, 2)) < 0.07)
                  & (np.linalg.norm(moved - (R[j] @ np.asarray(centre) + t[j]), axis=1) < threshold))
        nxt = np.flatnonzero(free)
        if len(chosen) >= n or len(nxt) == 0:
            return chosen
        chosen.append(int(order[nxt[0]]))


# ----------------------------------------------------------------------------- anchored re-solve (docs/quality.md)
ANCHOR_ANGLES = (30.0, 15.0, 5.0, 0.0)  # degrees: rotation error the loose radius allows, per iteration
NORMAL_AGREEMENT = np.cos(np.radians(30.0))  # |n_q . R n_p| of an inlier whose normals agree (as confidence.py)
ANCHOR_CHUNK = 64  # hypotheses per batch: (distinct anchors, K) float64 arrays, 51 MB each at K = 100 000


def _outer_rows(a, b):
    """(K, 9) rows ``vec(a_k b_k^T)`` of (K, 3) arrays a, b."""
    return (a[:, :, None] * b[:, None, :]).reshape(-1, 9)


def _rotation_from_cov(M):
    """Proper rotations maximising ``tr(R M)`` for (S, 3, 3) M (Kabsch's SVD step)."""
    U, _, Vt = np.linalg.svd(M)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    d = np.sign(np.linalg.det(np.matmul(V, Ut)))
    d = np.where(d == 0, 1.0, d)
    return np.matmul(V * np.stack([np.ones_like(d), np.ones_like(d), d], axis=-1)[:, None, :], Ut)


def _anchor_matches(a, p, q, pp, qq, threshold: float, w_m, Onn):
    """Each anchor's length-consistent matches as (S, m) rows (padding: weight 0): AB vec(a b^T), aabb |a|^2 + |b|^2,
    dist |p_j - p_a|, weights, NN vec(n_q n_p^T) (a, b: the matches about the anchor; distances per distinct anchor)."""
    ua, inv = np.unique(a, return_inverse=True)
    pu, qu = p[ua], q[ua]
    dA = np.sqrt(np.maximum(pp[None] - 2 * pu @ p.T + np.einsum("si,si->s", pu, pu)[:, None], 0.0))
    dB = np.sqrt(np.maximum(qq[None] - 2 * qu @ q.T + np.einsum("si,si->s", qu, qu)[:, None], 0.0))
    consistent = np.abs(dA - dB) < threshold
    # gather each anchor's length-consistent matches into (U, m) (padding: weight 0), U = distinct anchors
    m = max(int(consistent.sum(axis=1).max()), 1)
    order_u = np.argsort(~consistent, axis=1, kind="stable")[:, :m]
    A, B = p[order_u] - pu[:, None, :], q[order_u] - qu[:, None, :]  # (U, m, 3) about the anchor
    # |R a - b|^2 = |a|^2 + |b|^2 - 2 vec(R^T) . vec(a b^T) and n_q^T R n_p = vec(R) . vec(n_q n_p^T): batched
    # (S, m, 9) x (S, 9) products instead of small-matrix einsums
    AB = (A[..., :, None] * B[..., None, :]).reshape(len(ua), m, 9)[inv]
    aabb = (np.einsum("umi,umi->um", A, A) + np.einsum("umi,umi->um", B, B))[inv]
    dist, order = np.take_along_axis(dA, order_u, axis=1)[inv], order_u[inv]
    wm = np.where(np.take_along_axis(consistent, order_u, axis=1)[inv], w_m[order], 0.0)
    NN = Onn[order]
    return AB, aabb, dist, wm, NN


def anchored_refinement(R, anchors, p, q, normals_p, normals_q, threshold: float, weights=None,
                        angles=ANCHOR_ANGLES, prior: float = 1.0):
    """Re-solve the rotation of one-point hypotheses about their anchor (docs/quality.md).

    A hypothesis from a true match has its translation right at the anchor ``(p_a, q_a)`` (``t = q_a - R p_a``)
    but often a rotation 10-30 deg off (docs/design.md: 7.4 % of true matches give < 10 deg), so at tau it
    collects almost no support.  Here, for each angle theta of ``angles``, the matches j that are
    length-consistent with the anchor (``| |p_j - p_a| - |q_j - q_a| | < tau``: a rigid motion keeps distances),
    whose normals agree under R (``|n_q . R n_p| >= cos 30 deg``) and whose residual is below the distance-scaled
    radius ``tau + |p_j - p_a| sin(theta)`` (what a rotation error theta moves them by) re-solve R by the
    anchored Wahba problem ``min sum_j w_j |R (p_j - p_a) - (q_j - q_a)|^2`` (Tukey weights in the radius, plus
    ``prior * tau^2`` times a pull towards the current R, which keeps one-inlier problems regular).  Only each
    anchor's length-consistent matches (a few percent of K) take part: ~S K distance tests, S fixed.

    Args:
        R: (S, 3, 3) rotations; anchors: (S,) int index of each hypothesis' correspondence;
        p, q, normals_p, normals_q: (K, 3) matched points and unit normals (sign-free);
        weights: optional (K,) match weights.
    Returns:
        R (S, 3, 3), t (S, 3) (``t = q_a - R p_a``) and support (S,): weighted count of the matches within
        ``threshold`` whose normals agree.
    """
    w_m = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    pp, qq = np.einsum("ki,ki->k", p, p), np.einsum("ki,ki->k", q, q)
    Onn = _outer_rows(normals_q, normals_p)  # n_q^T R n_p = vec(R) . Onn_j
    sines = np.sin(np.radians(np.asarray(angles, dtype=np.float64)))
    R_out, t_out, support = np.empty((len(R), 3, 3)), np.empty((len(R), 3)), np.empty(len(R))
    for s in range(0, len(R), ANCHOR_CHUNK):
        Rc, a = np.array(R[s:s + ANCHOR_CHUNK], dtype=np.float64), anchors[s:s + ANCHOR_CHUNK]
        pa, qa = p[a], q[a]
        AB, aabb, dist, wm, NN = _anchor_matches(a, p, q, pp, qq, threshold, w_m, Onn)

        def residuals(Rc):
            return (np.maximum(aabb - 2 * np.matmul(AB, np.swapaxes(Rc, 1, 2).reshape(-1, 9, 1))[..., 0], 0.0),
                    np.abs(np.matmul(NN, Rc.reshape(-1, 9, 1))[..., 0]) >= NORMAL_AGREEMENT)

        r2, agree = residuals(Rc)
        for sin_theta in sines:
            rad2 = (threshold + dist * sin_theta) ** 2
            w = np.where(agree & (r2 < rad2), wm * (1 - r2 / rad2) ** 2, 0.0)
            M = np.matmul(w[:, None, :], AB)[:, 0].reshape(-1, 3, 3)  # sum_j w_j a_j b_j^T
            Rc = _rotation_from_cov(M + prior * threshold**2 * np.swapaxes(Rc, 1, 2))
            r2, agree = residuals(Rc)
        R_out[s:s + len(Rc)], t_out[s:s + len(Rc)] = Rc, qa - np.einsum("sij,sj->si", Rc, pa)
        # length-inconsistent matches cannot be within tau of a pose that maps p_a onto q_a exactly
        support[s:s + len(Rc)] = (((r2 < threshold**2) & agree) * wm).sum(axis=1)
    return R_out, t_out, support


def multi_start_local_optimisation(R, t, support, best: int, p, q, normals, threshold: float, weights, options,
                                   seed: int, anchors=None, normals_p=None, residuals=None):
    """The LO stage of ``qreg`` (and of ``rl``, so the comparison isolates the hypothesis generator).

    A 1-point pose a few degrees off collects little support, often less than a wrong pose's chance
    support (docs/design.md), so the shrinking re-fit runs from the ``options.lo_candidates`` best distinct
    hypotheses (all at once), and the one with the lowest MSAC cost gets the full local optimisation.
    With ``options.lo_anchored`` > 0 and ``anchors``, the ``lo_anchored`` best hypotheses are also re-solved
    about their anchor (:func:`anchored_refinement`) and their ``lo_candidates`` best distinct results are
    further starts (docs/quality.md).
    Args: R (H, 3, 3), t (H, 3), support (H,), best: index of the top hypothesis, p, q, normals (K, 3),
        options: :class:`LocalOptimisationOptions`; anchors: optional (H,) int correspondence of each
        one-point hypothesis (t = q_a - R p_a); normals_p: optional (K, 3) source normals; residuals: optional
        squared residuals of poses for every refit and cost (:func:`_refit_shrinking`).
    Returns: (LocalOptimisationResult, diagnostics dict).
    """
    centre = p.mean(axis=0)
    starts = top_distinct(R, t, support, best, options.lo_candidates, threshold, centre)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    quick = _refit_shrinking(R[starts], t[starts], p, q, normals, w, threshold, options.lo_threshold_multiplier,
                             options.lo_steps, include_start=True, residuals=residuals)
    n_anchored, w_max = 0, max(float(w.max()), 1e-300)
    if (options.lo_anchored > 0 and anchors is not None and normals_p is not None
            and quick.support[int(np.argmin(quick.cost))] / w_max < options.lo_anchored_below):
        top = np.lexsort((np.arange(len(support)), -support))[:options.lo_anchored]
        Ra, ta, sa = kernels.anchored_refinement(R[top], np.asarray(anchors)[top], p, q, normals_p, normals,  # =
                                                 threshold, weights, ANCHOR_ANGLES, NORMAL_AGREEMENT)  # compiled
        more = top_distinct(Ra, ta, sa, int(np.lexsort((np.arange(len(sa)), -sa))[0]), options.lo_candidates,
                            threshold, centre)
        extra = _refit_shrinking(Ra[more], ta[more], p, q, normals, w, threshold, options.lo_threshold_multiplier,
                                 options.lo_steps, include_start=True, residuals=residuals)
        quick = _Refits(*(np.concatenate([getattr(quick, f), getattr(extra, f)])
                          for f in ("R", "t", "support", "cost", "r2")))
        n_anchored = len(more)
    cost = quick.cost
    if options.lo_anchor_pick == "normals" and normals_p is not None:
        # MSAC cost in which a match inside tau whose normals disagree counts as an outlier: chance inliers
        # of a wrong pose mostly disagree, true ones mostly agree (confidence.py uses the same test)
        agree = np.abs(quick.R.reshape(-1, 9) @ _outer_rows(normals, normals_p).T) >= NORMAL_AGREEMENT
        cost = np.where(agree, np.minimum(quick.r2, threshold**2) / threshold**2, 1.0) @ w
    pick = int(np.argmin(cost))  # first of equal costs (the ordinary starts come first)
    lo = local_optimisation(quick.R[pick], quick.t[pick], p, q, normals, threshold, weights, seed=seed,
                            inner_iterations=options.lo_inner_iterations,
                            threshold_multiplier=options.lo_threshold_multiplier, steps=options.lo_steps,
                            sample_size=options.lo_sample_size, residuals=residuals)
    return lo, {"lo_starts": len(quick.cost), "lo_anchored_starts": n_anchored, "lo_start_rank": pick,
                "lo_support": lo.support}

__all__ = ["ANCHOR_ANGLES", "ANCHOR_CHUNK", "LocalOptimisationOptions", "LocalOptimisationResult",
           "NORMAL_AGREEMENT", "anchored_refinement", "kabsch", "local_optimisation",
           "multi_start_local_optimisation", "point_to_plane_step", "top_distinct"]
