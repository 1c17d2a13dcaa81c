"""Scoring of pose hypotheses on the correspondences (paper section 3.3, "Inference"): exhaustive, or sequential.

``||R p + t - q||^2`` expands into a 17-term dot product of one vector per hypothesis and one per
correspondence, so the (H, K) matrix of squared residuals is one matrix product; it is formed in chunks
of hypotheses to bound memory.  The paper scores every hypothesis on all K (cost H K, quadratic since H ~ K);
``sequential=True`` stops hopeless hypotheses after a prefix of the correspondences and counts only the
survivors on all K (docs/speed.md).  Scoring is inference only and uses numpy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import point_indices
from ..geometry import rotate_translate

CHUNK_BYTES = 8 * 2**20  # residual block per chunk: keeps memory flat whatever H and K are


def _features(R, t, p, q):
    """Hypothesis features (H, 17) and correspondence features (17, K), float32, after centring.

    With ``p = p' + mp``, ``q = q' + mq``: ``R p + t - q = R p' + t' - q'`` with ``t' = R mp + t - mq``;
    centring keeps the float32 cancellation error far below any inlier threshold.
    """
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    pc, qc = p - mp, q - mq
    tc = R @ mp + t - mq
    # |R p + t - q|^2 = |p|^2 + |q|^2 + |t|^2 + 2 (R^T t).p - 2 t.q - 2 sum_ab R_ab q_a p_b
    h = np.concatenate([R.reshape(-1, 9), np.einsum("hji,hj->hi", R, tc), tc,
                        np.sum(tc * tc, axis=1, keepdims=True), np.ones((len(R), 1))], axis=1)
    outer = (qc[:, :, None] * pc[:, None, :]).reshape(-1, 9)
    c = np.concatenate([-2 * outer, 2 * pc, -2 * qc, np.ones((len(p), 1)),
                        np.sum(pc * pc, axis=1, keepdims=True) + np.sum(qc * qc, axis=1, keepdims=True)],
                       axis=1)
    return h.astype(np.float32), np.ascontiguousarray(c.T, dtype=np.float32)


@dataclass(frozen=True)
class Residuals:
    """The residuals of one pose on the matches, computed once by :func:`residuals_of` and shared by the result's
    inliers and the trust step (issue 20).

    Attributes:
        moved: (K, 3) float64 ``R p_i + t``, the source points in the target frame.
        vectors: (K, 3) float64 ``R p_i + t - q_i``.  squared: (K,) float64 ``|R p_i + t - q_i|^2``.
    """

    moved: np.ndarray
    vectors: np.ndarray
    squared: np.ndarray

    def inliers(self, threshold: float) -> np.ndarray:
        """(K,) bool: the matches within ``threshold`` under the pose."""
        return self.squared < threshold**2


def residuals_of(R, t, p, q) -> Residuals:
    """:class:`Residuals` of the pose x_target = R x_source + t, R (3, 3), t (3,), on the matches p, q (K, 3).

    Example:
        >>> import numpy as np
        >>> residuals_of(np.eye(3), np.zeros(3), np.zeros((1, 3)), np.ones((1, 3))).squared
        array([3.])
    """
    moved = rotate_translate(R, t, p)
    d = moved - q
    return Residuals(moved=moved, vectors=d, squared=np.einsum("ij,ij->i", d, d))


def squared_residuals(R, t, p, q):
    """Exact float64 squared residuals ``|R p_i + t - q_i|^2``: R (3, 3), t (3,) -> (K,), or S poses at once,
    R (S, 3, 3), t (S, 3) -> (S, K); p, q (K, 3)."""
    if np.ndim(R) == 2:
        return residuals_of(R, t, p, q).squared
    d = rotate_each(R, p) + t[:, None, :] - q
    return np.einsum("skj,skj->sk", d, d)


class PoseResiduals:
    """Squared residuals ``|R_s p_i + t_s - q_i|^2`` of S poses on fixed matches, float64, as one (S, 15) x (15, K)
    matrix product (the 17-term expansion of the module docstring, after centring p and q on their means): built
    once per set of matches and called for every batch of poses of the local optimisation, ~9x faster than the
    direct (S, K, 3) arithmetic at S = 20, K = 5000 (docs/speed.md).  The expansion's rounding is ~1e-16 of
    ``|p_i - mean p|^2 + |q_i - mean q|^2``, far below any inlier threshold; results are clamped at 0.

    Args: p, q (K, 3).  ``__call__(R (S, 3, 3), t (S, 3))`` -> (S, K).
    """

    def __init__(self, p, q):
        self.mp, self.mq = p.mean(axis=0), q.mean(axis=0)
        pc, qc = p - self.mp, q - self.mq
        self.c = np.ascontiguousarray(np.concatenate(
            [-2 * (qc[:, :, None] * pc[:, None, :]).reshape(-1, 9), 2 * pc, -2 * qc,
             (np.einsum("ki,ki->k", pc, pc) + np.einsum("ki,ki->k", qc, qc))[:, None]], axis=1).T)

    def __call__(self, R, t):
        tc = R @ self.mp + t - self.mq  # translation between the centred clouds
        r2 = np.concatenate([R.reshape(-1, 9), np.einsum("hji,hj->hi", R, tc), tc], axis=1) @ self.c[:15]
        r2 += self.c[15]
        r2 += np.einsum("hi,hi->h", tc, tc)[:, None]
        return np.maximum(r2, 0.0, out=r2)


def rotate_each(R, p):
    """``p @ R_s^T`` for each of S rotations R (S, 3, 3): (S, K, 3) from p (K, 3), as ONE (K, 3) x (3, 3S) product
    (a broadcast ``np.matmul(p, R^T)`` takes numpy's slow non-BLAS loop: 1 s at S = 20, K = 100 000)."""
    S, K = len(R), len(p)
    return np.moveaxis((p @ np.swapaxes(R, 1, 2).transpose(1, 0, 2).reshape(3, 3 * S)).reshape(K, S, 3), 1, 0)


def truncated_cost(r2, threshold, weights=None):
    """MSAC cost ``sum_i w_i min(r_i^2, tau^2) / tau^2`` (lower is better); r2 (..., K)."""
    c = np.minimum(r2, threshold**2) / threshold**2
    return c.sum(axis=-1) if weights is None else c @ weights


@dataclass
class Scores:
    """Support of every hypothesis and the selected best one.

    Attributes:
        support: (H,) float64 inlier count (or score-weighted count) of each hypothesis.
        best: index of the best hypothesis: highest support, then lowest truncated cost, then lowest index.
        best_cost: its truncated (MSAC) cost, computed in float64.
        exact: (H,) bool, True where ``support`` was counted on all K (all of them unless scored sequentially).
    """

    support: np.ndarray
    best: int
    best_cost: float
    exact: np.ndarray | None = None


def _count_block(h, c, thr2, w32, support, rows=None):
    """Add to ``support`` the (weighted) inlier counts of hypotheses ``rows`` (all when None) on the
    correspondence columns ``c`` (17, n); float32 residuals from one matrix product per chunk of rows."""
    subset, rows = rows is not None, np.arange(len(h)) if rows is None else rows
    K = c.shape[1]
    step = max(1, min(len(rows), CHUNK_BYTES // (4 * max(K, 1))))
    block, mask = np.empty((step, K), np.float32), np.empty((step, K), bool)
    acc = np.uint16 if K < 2**16 else np.uint32  # narrow accumulator: the row count is 4x faster than count_nonzero
    for s in range(0, len(rows), step):
        r = rows[s:s + step] if subset else slice(s, min(s + step, len(rows)))
        n = min(step, len(rows) - s)
        np.matmul(h[r], c, out=block[:n])
        np.less(block[:n], thr2, out=mask[:n])
        support[r] += (np.add.reduce(mask[:n].view(np.uint8), axis=1, dtype=acc) if w32 is None
                       else mask[:n].astype(np.float32) @ w32)


def _sequential_counts(h, c, thr2, w32, first: int, keep: int, z: float, count=None):
    """Counts of H hypotheses on a growing prefix of the correspondences, dropping hopeless ones on the way.

    A race in the spirit of Chum & Matas' sequential test (R-RANSAC) and Nister's preemptive scoring: after
    ``first``, ``2 first``, ``4 first``, ... correspondences (columns of ``c``, already in a fixed random order),
    a hypothesis stops when its count trails the best count by more than ``z`` standard deviations of a
    difference of two Poisson counts, ``c_best - c_h > z sqrt(c_best + c_h + 1)`` (weights are divided by
    their maximum, so a weighted count's variance stays below its value), unless it is among the ``keep``
    best so far.  The survivors are counted on all K.
    Returns (counts (H,), n_seen (H,) correspondences each count covers).
    """
    H, K = len(h), c.shape[1]
    support, seen = np.zeros(H), np.zeros(H, dtype=np.int64)
    scale = 1.0 if w32 is None else float(max(w32.max(), 1e-30))
    active, start, stop = np.arange(H), 0, min(first, K)
    count = count or _count_block
    while True:
        count(h, np.ascontiguousarray(c[:, start:stop]), thr2, None if w32 is None else w32[start:stop],
                     support, None if len(active) == H else active)
        seen[active] = stop
        if stop >= K:
            return support, seen
        cnt = support[active] / scale
        if len(active) > keep:
            alive = cnt.max() - cnt <= z * np.sqrt(cnt.max() + cnt + 1)
            alive[np.argpartition(-cnt, keep - 1)[:keep]] = True  # (deterministic: no random pivots)
            active = active[alive]
        start, stop = stop, (K if len(active) <= keep else min(2 * stop, K))


# Sequential scoring (``score_hypotheses(..., sequential=True)``): first checkpoint, survivors that always get
# scored on all K, and the z of the drop test; benchmarks/speed.py measures them against the exhaustive search.
SEQUENTIAL_FIRST, SEQUENTIAL_KEEP, SEQUENTIAL_Z = 500, 64, 4.0


def _expanded_support(R, t, p, q, threshold, weights, sequential, seed):
    """(support (H,), exact (H,) bool): float32 counts from the 17-term expansion, raced or on all K; counted by
    the compiled ``kernels.count_block`` (``_count_block`` is its numpy reference)."""
    from . import kernels
    H, K = len(R), len(p)
    h, c = _features(R, t, p, q)
    thr2 = np.float32(threshold**2)
    w32 = None if weights is None else np.asarray(weights, dtype=np.float32)
    if sequential and K > 2 * SEQUENTIAL_FIRST and H > SEQUENTIAL_KEEP:
        order = np.random.default_rng(seed).permutation(K)
        support, seen = _sequential_counts(h, c[:, order], thr2, None if w32 is None else w32[order],
                                           SEQUENTIAL_FIRST, SEQUENTIAL_KEEP, SEQUENTIAL_Z, count=kernels.count_block)
        exact = seen == K
        support[~exact] *= K / seen[~exact]
        return support, exact
    support = np.zeros(H)
    kernels.count_block(h, c, thr2, w32, support)
    return support, np.ones(H, dtype=bool)


def _anchored_support(R, t, anchors, p, q, threshold, weights, sequential, seed):
    """As :func:`_expanded_support` (the same race on the same match order), from the compiled anchored counts
    (``kernels.anchored_counts``: only the matches length-consistent with each hypothesis's anchor are tested)."""
    from . import kernels
    H, K = len(R), len(p)
    race = sequential and K > 2 * SEQUENTIAL_FIRST and H > SEQUENTIAL_KEEP
    stops = [K]  # the race's checkpoints 500, 1000, 2000, ... below K, then K
    if race:
        stops = [SEQUENTIAL_FIRST * 2**i for i in range(int(np.log2(K / SEQUENTIAL_FIRST)) + 2)
                 if SEQUENTIAL_FIRST * 2**i < K] + [K]
    order = np.random.default_rng(seed).permutation(K) if race else np.arange(K)
    rank = np.empty(K, dtype=np.int64)
    rank[order] = np.arange(K)
    counts = kernels.anchored_counts(R, t, anchors, p, q, threshold, np.searchsorted(stops, rank, side="right"),
                                     len(stops), weights)
    if not race:
        return counts[:, 0], np.ones(H, dtype=bool)
    col = {s: i for i, s in enumerate(stops)}

    def count(h, cols, thr2, w32, support, rows=None):  # the bins of the matches [start, stop) the race asks for
        lo, hi = np.searchsorted(stops, int(cols[0, 0]), side="right"), col[int(cols[0, -1]) + 1] + 1
        rows = slice(None) if rows is None else rows
        support[rows] += counts[rows, lo:hi].sum(axis=1)

    w32 = None if weights is None else np.asarray(weights, dtype=np.float32)[order]
    support, seen = _sequential_counts(np.empty((H, 0)), np.arange(K)[None, :], None, w32, SEQUENTIAL_FIRST,
                                       SEQUENTIAL_KEEP, SEQUENTIAL_Z, count=count)
    exact = seen == K
    support[~exact] *= K / seen[~exact]
    return support, exact


def score_hypotheses(R, t, p, q, threshold: float, weights=None, *, sequential: bool = False,
                     seed: int = 0, anchors=None) -> Scores:
    """Score H hypotheses on the K correspondences; deterministic.

    Args:
        R: (H, 3, 3), t: (H, 3) poses source -> target.  p, q: (K, 3) matched source / target points.
        threshold: inlier distance tau (same units as the points).
        weights: optional (K,) non-negative weights (match confidences); inliers count ``w_i`` each.
        sequential: False: every hypothesis on all K (the paper's exhaustive search, section 3.3).  True: the
            hypotheses race on the correspondences in a fixed random order (``seed``), the hopeless ones stop
            early (:func:`_sequential_counts`) and the rest are counted on all K, so the cost grows ~linearly
            with K instead of quadratically (docs/speed.md).
        anchors: optional (H,) int: a match each hypothesis maps within ``threshold`` (one-point poses: their
            correspondence; two-point poses: their pair's first match).  Then the counts are exact float64 ones
            from a compiled kernel that tests only the matches length-consistent with the anchor (the same
            counts as on all K, by the triangle inequality; the same race), ~10x less work where most matches
            are outliers (docs/speed.md).
    Returns:
        Scores.  Ties in support (within the float32 resolution of the count) are broken by the exact
        float64 truncated quadratic cost, then by hypothesis index.  With ``sequential``, ``exact`` marks
        the hypotheses counted on all K; the others' support is their count scaled by K / (correspondences seen).
    """
    R, t, p, q = (np.asarray(a, dtype=np.float64) for a in (R, t, p, q))
    H = len(R)  # H >= 1: every caller (the estimators) returns before scoring no hypothesis
    if anchors is not None:
        anchors = point_indices(anchors, len(p), "anchors", length=H)
        support, exact = _anchored_support(R, t, anchors, p, q, threshold, weights, sequential, seed)
    else:
        support, exact = _expanded_support(R, t, p, q, threshold, weights, sequential, seed)
    # float32 counts can differ from float64 ones only for residuals within ~1e-6 of tau; re-score the
    # top candidates exactly so the choice never depends on those roundings.
    slack = 1.0 if weights is None else 1e-3 * support[exact].max() + 1e-6
    top = np.flatnonzero(exact & (support >= support[exact].max() - slack))[:256]
    wd = None if weights is None else np.asarray(weights, dtype=np.float64)
    d = np.einsum("hij,kj->hki", R[top], p) + t[top, None, :] - q[None]
    r2 = np.einsum("hki,hki->hk", d, d)
    inl = r2 < threshold**2
    exact_support = inl.sum(axis=1).astype(np.float64) if wd is None else inl @ wd
    support[top] = exact_support
    cost = truncated_cost(r2, threshold, wd)
    order = np.lexsort((top, cost, -exact_support))  # last key is primary
    return Scores(support=support, best=int(top[order[0]]), best_cost=float(cost[order[0]]), exact=exact)

__all__ = ["CHUNK_BYTES", "PoseResiduals", "Residuals", "Scores", "residuals_of", "rotate_each", "score_hypotheses",
           "squared_residuals", "truncated_cost"]
