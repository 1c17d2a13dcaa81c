"""Exact nearest neighbours in feature space: cKDTree, or faiss' float32 candidates certified in float64."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest_neighbours"]


def _ckdtree_sqdist(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,) squared distances between rows of u, v (n, D) float64, summed in scipy's ``cKDTree`` order (four
    running sums over blocks of 4 coordinates, added left to right, then the remaining coordinates), so that
    they are bit-identical to the distances ``cKDTree.query`` returns squared."""
    d2 = (u - v) ** 2
    m = d2.shape[1] - d2.shape[1] % 4
    acc = np.zeros((len(d2), 4))
    for i in range(0, m, 4):
        acc += d2[:, i:i + 4]
    s = ((acc[:, 0] + acc[:, 1]) + acc[:, 2]) + acc[:, 3]
    for i in range(m, d2.shape[1]):
        s += d2[:, i]
    return s


_CANDIDATES = 8  # float32 candidates per query, certified exactly in float64
# faiss from 1e7 query-data pairs on (3DMatch at 5 cm is ~5k x 5k = 2.6e7): on the 19 shared pairs' oriented FPFH
# 40 ms per direction against cKDTree's 51, the same answers on 38 of 38 (docs/speed-frontend.md); below it the
# exactness check eats faiss' gain.
_FAISS_MIN_PAIRS = 10_000_000
_F32_REL_ERROR = 1e-4  # bound on faiss' float32 |a|^2 + |b|^2 - 2ab error, relative to |a|^2 + max|b|^2 (~20x margin)


def nearest_neighbours(queries: np.ndarray, data: np.ndarray):
    """Exact nearest neighbour in ``data`` (M, D) of every row of ``queries`` (N, D), float64.

    The same answer as ``cKDTree(data).query(queries)`` (distances bit for bit, indices too, exact ties
    included), faster in the 33 dimensions of FPFH: faiss-cpu's ``IndexFlatL2`` (BLAS, float32) proposes the
    8 closest candidates, their float64 distances are recomputed the way ``cKDTree`` sums them and the
    smallest wins; a query whose float32 candidates cannot certify the winner (the 8th is within the float32
    error bound of the 1st, or two candidates tie exactly, e.g. the all-zero FPFH of isolated points) is
    answered by ``cKDTree`` itself.  Without faiss (``pip install 'qreg3d[fast]'``), or below 1e7 query-data
    pairs (where ``cKDTree`` is as fast): ``cKDTree`` for all.
    Returns (dist (N,) float64, idx (N,) int64).
    """
    queries, data = np.ascontiguousarray(queries, dtype=np.float64), np.ascontiguousarray(data, dtype=np.float64)
    try:
        import faiss
    except ImportError:
        faiss = None
    if faiss is None or len(queries) * len(data) < _FAISS_MIN_PAIRS or len(data) < 2:
        d, j = cKDTree(data).query(queries, workers=-1)
        return d, j.astype(np.int64)
    index = faiss.IndexFlatL2(data.shape[1])
    index.add(data.astype(np.float32))
    k = min(_CANDIDATES, len(data))
    d32, cand = index.search(queries.astype(np.float32), k)  # (N, k) ascending float32 squared distances
    nq, nd = np.einsum("ij,ij->i", queries, queries), np.einsum("ij,ij->i", data, data)
    window = 2 * _F32_REL_ERROR * (nq + nd.max()) + 1e-30  # the true nearest lies within d32[:, 0] + window
    inside = (d32 <= d32[:, :1] + window[:, None]) & (cand >= 0)
    exact = np.full(cand.shape, np.inf)
    r, c = np.nonzero(inside)
    exact[r, c] = _ckdtree_sqdist(queries[r], data[cand[r, c]])
    best = np.argmin(exact, axis=1)
    rows = np.arange(len(queries))
    sq, idx = exact[rows, best], cand[rows, best].astype(np.int64)
    beyond = inside[:, -1] & (k < len(data))  # the window may hold more candidates than the k returned
    unsure = beyond | ((exact == sq[:, None]).sum(1) > 1)  # ... or two candidates tie exactly
    out = np.sqrt(sq)
    if unsure.any():
        out[unsure], j = cKDTree(data).query(queries[unsure], workers=-1)
        idx[unsure] = j
    return out, idx
