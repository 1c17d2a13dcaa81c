"""SC2-PCR (Chen et al., CVPR 2022, "SC2-PCR: A Second Order Spatial Compatibility for Efficient and Robust
Point Cloud Registration"), written from the paper's description in numpy / scipy.

Pipeline (paper section 3; subsections cited by name):
1. first-order spatial compatibility C_ij = [| |p_i - p_j| - |q_i - q_j| | < d_thr], zero diagonal;
2. second-order compatibility SC2 = C * (C @ C), the number of common compatible neighbours of i and j;
3. "seed selection": leading eigenvector of C as a per-correspondence confidence, non-maximum suppression
   in a source-space radius, the top ``max(1, int(K * seed_ratio))``;
4. "two-stage consensus set sampling": per seed the k1 correspondences of highest SC2 to it, then the k2
   of highest local SC2 (SC2 of the k1-set alone) to it; "local spectral matching": the leading
   eigenvector of the k2-set's local SC2 matrix weights a Kabsch fit, giving one pose per seed;
5. "hypothesis selection": the pose with most inliers, then re-fitted on its inliers (weights
   1 / (1 + r^2 / tau^2)) until they stop changing, keeping the refit with most inliers.
Match scores (``problem.scores``) are not used: the method is purely geometric.

The official PyTorch release departs from the paper text in places (soft compatibility for the eigenvector
and the local weights, a halved threshold inside SC2, 2 d_thr in the second stage); this module follows the
paper's hard-compatibility description throughout and uses the release only for default values.

Cost: the K x K matrix C is the only quadratic array (float32, zero diagonal), built in row blocks; SC2 is
formed only for the seeds' rows (S x K, S = 0.1 K), so the matmul is S K^2 and no K^3 work or memory occurs.
Measured for K = 5000 (uniform random points, 30 % inliers, 500 seeds) on a 2-core Xeon shared with other jobs:
peak 135 MB by tracemalloc over ``estimate`` (C itself is 100 MB; C is freed before scoring), 1.1-1.3 s per
estimate (compatibility 0.25 s, eigenvector + NMS 0.25 s, seed SC2 rows + top-k1 0.4 s, scoring 0.3 s).
Deterministic: no randomness; counts in float32 are exact integers, ties are broken by index.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from ..checks import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, RATIO, Bounds, Checked
from ..core.refine import kabsch
from ..core.scoring import residuals_of, score_hypotheses
from .base import Estimate, Problem, timed

BLOCK_BYTES = 8 * 2**20  # float64 distance block per step while building C / running NMS


def _radii(o, threshold: float) -> tuple[float, float]:
    """(compatibility threshold, NMS radius) of options ``o`` (checked when built), both defaulting to the
    inlier threshold."""
    d_thr = threshold if o.compatibility_threshold is None else float(o.compatibility_threshold)
    radius = threshold if o.nms_radius is None else float(o.nms_radius)
    return d_thr, radius


def _refine(R, t, p, q, tau: float, iterations: int):
    """SC2-PCR's post-refinement: refit on the inliers until they stop changing -> (R, t, inliers, refits, the
    pose's :class:`~qreg3d.core.scoring.Residuals`, handed to the trust step)."""
    best_R, best_t, previous, refits, best_n, best_res = R, t, -1, 0, -1, None
    for _ in range(iterations + 1):
        res = residuals_of(R, t, p, q)
        r2 = res.squared
        inl = r2 < tau**2
        n = int(inl.sum())
        if n >= best_n:  # our guard (not in the paper): never end on a refit with fewer inliers
            best_R, best_t, best_n, best_res = R, t, n, res
        if n == previous or n < 3 or refits == iterations:
            break
        previous, refits = n, refits + 1
        R, t = kabsch(p[inl], q[inl], 1.0 / (1.0 + r2[inl] / tau**2))
    return best_R, best_t, best_n, refits, best_res


@dataclass
class SC2PCROptions(Checked):
    """Options of ``sc2pcr``.

    Attributes:
        compatibility_threshold: d_thr of the compatibility test; None -> the inlier threshold (the official
            configs set d_thre = inlier_threshold: 0.1 m on 3DMatch, 0.6 m on KITTI).
        nms_radius: source-space radius of the seed non-maximum suppression; None -> the inlier threshold
            (the official 3DMatch config: nms_radius 0.1 = inlier threshold; its KITTI config keeps 0.1 m with a
            0.6 m threshold, so "= threshold" is our choice, not a rule of the paper).
        seed_ratio: seeds as a fraction of K.  0.1 as asked for this project ("the paper's 0.1"); note that the
            official configs and code default use ratio 0.2, and we have not verified 0.1 in the paper text.
        k1, k2: sizes of the first / second stage consensus sets (paper and official configs: 30 and 20).
        power_iterations: maximum power iterations per leading eigenvector (official code: num_iterations = 10),
            stopping earlier once the vector is stable.
        refine_iterations: maximum refits of the final pose on its inliers (official code: 20, stopping when the
            inlier count no longer changes; weights 1 / (1 + (r / tau)^2) as there).
    """

    compatibility_threshold: float | None = None
    nms_radius: float | None = None
    seed_ratio: float = 0.1
    k1: int = 30
    k2: int = 20
    power_iterations: int = 10
    refine_iterations: int = 20

    CHECKS = {"compatibility_threshold": POSITIVE.or_none(), "nms_radius": NON_NEGATIVE.or_none(), "seed_ratio": RATIO,
              "k2": Bounds(int, 3), "power_iterations": POSITIVE_INT, "refine_iterations": NON_NEGATIVE_INT}

    def __post_init__(self):
        super().__post_init__()
        Bounds(int, self.k2).check("k1 (at least k2)", self.k1)


def _row_blocks(rows: int, width: int):
    """Slices over ``rows`` so that a (block, width) float64 array stays near BLOCK_BYTES."""
    step = max(1, BLOCK_BYTES // (8 * max(width, 1)))
    return (slice(s, min(s + step, rows)) for s in range(0, rows, step))


def compatibility_matrix(p: np.ndarray, q: np.ndarray, threshold: float) -> np.ndarray:
    """First-order hard compatibility (paper, "spatial compatibility"): p, q (K, 3) -> C (K, K) float32 of 0 / 1,
    C_ij = 1 iff | |p_i - p_j| - |q_i - q_j| | < threshold and i != j.  Built in row blocks (no K x K float64)."""
    K = len(p)
    C = np.empty((K, K), dtype=np.float32)
    for b in _row_blocks(K, K):
        d = cdist(p[b], p)
        d -= cdist(q[b], q)
        np.less(np.abs(d, out=d), threshold, out=C[b], casting="unsafe")
    np.fill_diagonal(C, 0.0)
    return C


def second_order_compatibility(C: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """SC2 = C * (C @ C) (paper, "second order spatial compatibility"), float32 exact counts.
    C (..., K, K) symmetric 0 / 1 (batched for local matrices); rows: optional (S,) indices into an unbatched C
    -> only those rows, (S, K), at cost S K^2 instead of K^3."""
    Cr = C if rows is None else C[rows]
    out = Cr @ C
    out *= Cr
    return out


def leading_eigenvector(M: np.ndarray, iterations: int) -> np.ndarray:
    """Power iteration from the all-ones vector (deterministic), batched: M (..., n, n) -> (..., n), unit norm
    (zero where M is zero)."""
    v = np.ones(M.shape[:-1], dtype=M.dtype)
    for _ in range(iterations):
        w = (M @ v[..., None])[..., 0]
        w /= np.linalg.norm(w, axis=-1, keepdims=True) + 1e-12
        done = np.allclose(w, v, rtol=0, atol=1e-6)
        v = w
        if done:
            break
    return v


def pick_seeds(p: np.ndarray, score: np.ndarray, radius: float, num: int) -> tuple[np.ndarray, int]:
    """Seeds by non-maximum suppression (paper, "seed selection"): correspondence i is a local maximum when no
    j with |p_i - p_j| < radius scores higher.  Returns the ``num`` indices (local maxima by score, then the
    rest by score, ties by index) and the number of local maxima.  p (K, 3), score (K,)."""
    is_max = np.empty(len(p), dtype=bool)
    for b in _row_blocks(len(p), len(p)):
        near = cdist(p[b], p) < radius
        is_max[b] = ~(near & (score[None, :] > score[b, None])).any(axis=1)
    order = np.lexsort((np.arange(len(p)), -score, ~is_max))  # last key is primary
    return order[:num], int(is_max.sum())


def _top_k(counts: np.ndarray, k: int) -> np.ndarray:
    """Column indices of the k largest entries per row, ties by lower index (the first k of a stable descending
    sort, but O(n) per row via unique integer keys, in row blocks): counts (S, n) integers in [0, n] -> (S, k)."""
    n = counts.shape[1]
    out = np.empty((len(counts), k), dtype=np.int64)
    for b in _row_blocks(len(counts), n):
        key = counts[b].astype(np.int64)
        key *= -n
        key -= n - 1 - np.arange(n)  # unique keys; ascending = wanted order
        top = np.argpartition(key, k - 1, axis=1)[:, :k]
        out[b] = np.take_along_axis(top, np.argsort(np.take_along_axis(key, top, axis=1), axis=1), axis=1)
    return out


class SC2PCR:
    """SC2-PCR estimator: second-order spatial compatibility, seeds, two-stage sampling, local spectral fits."""

    name = "sc2pcr"
    Options = SC2PCROptions
    min_correspondences = 3

    def estimate(self, problem: Problem, options: SC2PCROptions) -> Estimate:
        o = options
        d_thr, radius = _radii(o, problem.threshold)
        p, q, tau = problem.p, problem.q, problem.threshold
        K = len(p)
        k1, k2 = min(o.k1, K), min(o.k2, K)
        timings = {}
        with timed(timings, "compatibility"):
            C = compatibility_matrix(p, q, d_thr)

        with timed(timings, "seeds"):  # seed selection: global spectral confidence + NMS
            confidence = leading_eigenvector(C, o.power_iterations)
            seeds, num_maxima = pick_seeds(p, confidence, radius, max(1, int(K * o.seed_ratio)))
            S, rows = len(seeds), np.arange(len(seeds))

        with timed(timings, "sc2"):  # first stage: k1 of highest SC2 to each seed, the seed itself first
            sc2 = second_order_compatibility(C, seeds)  # (S, K)
            sc2[rows, seeds] = K  # rank the seed itself first
            idx1 = _top_k(sc2, k1)  # (S, k1) correspondence indices
            del sc2

        with timed(timings, "consensus"):  # second stage on the local SC2 of each k1-set (row 0 = the seed)
            C1 = C[idx1[:, :, None], idx1[:, None, :]]  # (S, k1, k1)
            del C  # the only K x K array; freed before scoring allocates its own blocks
            local = C1[:, :1] @ C1 * C1[:, :1]  # (S, 1, k1): seed row of C1 * (C1 @ C1)
            local[:, 0, 0] = k1
            pick = _top_k(local[:, 0], k2)  # (S, k2)
            idx2 = np.take_along_axis(idx1, pick, axis=1)
            C2 = np.take_along_axis(np.take_along_axis(C1, pick[:, :, None], axis=1), pick[:, None, :], axis=2)
            # local spectral matching: leading eigenvector of the k2-set's SC2 matrix as weights of a Kabsch fit
            w = leading_eigenvector(second_order_compatibility(C2).astype(np.float64), o.power_iterations)
            w = np.where(w.sum(axis=1, keepdims=True) > 0, w, 1.0)
            R, t = kabsch(p[idx2], q[idx2], w)  # (S, 3, 3), (S, 3)

        with timed(timings, "scoring"):  # hypothesis selection: most inliers among the seed poses
            scores = score_hypotheses(R, t, p, q, tau)
            best_R, best_t = R[scores.best], t[scores.best]

        with timed(timings, "refinement"):
            best_R, best_t, best_n, refits, res = _refine(best_R, best_t, p, q, tau, o.refine_iterations)
        diagnostics = {"num_correspondences": K, "num_seeds": S, "num_local_maxima": num_maxima,
                       "compatibility_threshold": d_thr, "nms_radius": radius, "k1": k1, "k2": k2,
                       "best_seed": int(seeds[scores.best]), "best_support": float(scores.support[scores.best]),
                       "refined_support": best_n, "refits": refits}
        return Estimate(best_R, best_t, S, timings, diagnostics, residuals=res)

__all__ = ["BLOCK_BYTES", "SC2PCR", "SC2PCROptions", "compatibility_matrix", "leading_eigenvector", "pick_seeds",
           "second_order_compatibility"]
