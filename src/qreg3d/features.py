"""Putative correspondences from raw clouds: FPFH descriptors (:mod:`qreg3d.descriptors`, Open3D, optional) matched
in feature space, and :func:`match_clouds`, the one raw-scan front end (FPFH or the learned matcher) of
``register_clouds``."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .checks import Bounds, as_points
from .descriptors import feature_points, fpfh, keypoint_subset, orient_normals_by_curvature
from .preprocess import voxel_downsample

MIN_FEATURE_POINTS = 10  # below this a 100-neighbour FPFH is meaningless
KEYPOINT_CAP = Bounds(int, MIN_FEATURE_POINTS)  # an explicit max_keypoints of match_clouds (and the CLI)
# FPFH keypoints described and matched per cloud: above this many voxel centroids an evenly strided subset is
# used.  Chosen with benchmarks/keypoint_cap.py (results_keypoint_cap.md): on the shared LiDAR scans (3 KITTI pairs
# and the fast_gicp pair, ~20k centroids at 0.3 m, each under 6 rigid motions) 5000 registers 24 of 24 like
# 10 000 and 20 000 (all), in 596 ms against 788 and 1338 (median); at 5 cm 3DMatch fragments have 3.8k-6.2k
# centroids and the capped ones register as before (89.5 %); 6 synthetic rooms (~11k centroids): qreg 6 of 6 (5 at
# 10 000 and 20 000), q 5 of 6 (6).  3500 loses a 3DMatch pair and two rooms.
MAX_KEYPOINTS = 5000
# register_clouds' FPFH normals are oriented by curvature within 3 voxels (descriptors.orient_normals_by_curvature),
# which makes the descriptors rotation invariant: on the 19 shared 3DMatch pairs (fragments as stored, 5 cm) RR
# 68.4 -> 89.5 % (13 -> 17 pairs; 5 voxels: 84.2 %), docs/quality.md.  fpfh_correspondences keeps Open3D's
# signs by default: it is the literature's FPFH setting (PointDSC / SC2-PCR) that bench --correspondences fpfh uses.
ORIENT_VOXELS = 3.0
FEATURES = ("fpfh", "learned")

__all__ = ["FEATURES", "KEYPOINT_CAP", "MAX_KEYPOINTS", "ORIENT_VOXELS", "MIN_FEATURE_POINTS", "Matches",
           "feature_points", "fpfh", "fpfh_correspondences", "keypoint_subset", "match_clouds", "match_features",
           "nearest_neighbours", "orient_normals_by_curvature"]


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


def _check_ratio(ratio):
    if ratio is not None and not (isinstance(ratio, (int, float)) and not isinstance(ratio, bool)
                                  and 0 < ratio <= 1):
        raise ValueError(f"ratio must be a number in (0, 1] or None, got {ratio!r}")


def _check_top_k(top_k, mutual):
    if isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer)) or top_k < 1:
        raise ValueError(f"top_k must be an integer >= 1, got {top_k!r}")
    if top_k > 1 and mutual:
        raise ValueError("top_k > 1 keeps several matches per point, which mutual matching rules out; "
                         "pass mutual=False")


def match_features(fa: np.ndarray, fb: np.ndarray, *, mutual: bool = True, ratio: float | None = None,
                   top_k: int = 1):
    """Nearest neighbours in feature space (:func:`nearest_neighbours`: exact, as ``cKDTree``).

    Args: fa (N, D), fb (M, D) descriptors.  mutual: only pairs that are each other's nearest neighbour.
        ratio: also Lowe's ratio test, keep a's nearest neighbour in b only where its distance is below
        ``ratio`` x the second nearest's (exact 2-NN by ``cKDTree``); None (default): no ratio test.
        top_k: each point of a matched to its ``top_k`` nearest in b (exact k-NN by ``cKDTree``; needs
            ``mutual=False``, no ratio test); 1 (default): the nearest only.
    Returns: (corr (K, 2) int64 rows (index in a, index in b), scores (K,) in (0, 1], higher = closer:
        ``1 / (1 + d / median d)`` of the feature distance d of the kept pairs).
    """
    _check_ratio(ratio)
    _check_top_k(top_k, mutual)
    fa, fb = np.asarray(fa), np.asarray(fb)
    if fa.ndim != 2 or fb.ndim != 2 or fa.shape[1] != fb.shape[1]:
        raise ValueError(f"descriptors must be (N, D) and (M, D) with the same D, got {fa.shape} and {fb.shape}")
    if not len(fb):
        raise ValueError("no descriptors to match against (fb is empty)")
    if top_k > 1:
        if ratio is not None:
            raise ValueError("top_k > 1 and a ratio test do not combine (the ratio test keeps one match)")
        k = min(int(top_k), len(fb))
        d, j = cKDTree(np.asarray(fb, dtype=np.float64)).query(np.asarray(fa, dtype=np.float64), k=k, workers=-1)
        d, j = d.reshape(len(fa), k).ravel(), j.reshape(len(fa), k).ravel()
        med = np.median(d) if len(d) else 1.0
        return (np.c_[np.repeat(np.arange(len(fa)), k), j].astype(np.int64), 1.0 / (1.0 + d / (med + 1e-12)))
    d_ab, j = nearest_neighbours(fa, fb)
    rows = np.arange(len(fa))
    keep = np.ones(len(fa), dtype=bool)
    if mutual:  # the way back only from the b's that are some a's nearest (often ~half of b: half the queries)
        hit, where = np.unique(j, return_inverse=True)
        keep &= nearest_neighbours(fb[hit], fa)[1][where.reshape(-1)] == rows
    if ratio is not None and len(fb) >= 2:
        d2 = cKDTree(np.asarray(fb, dtype=np.float64)).query(np.asarray(fa, dtype=np.float64), k=2, workers=-1)[0]
        keep &= d2[:, 0] < ratio * d2[:, 1]
    rows, j, d_ab = rows[keep], j[keep], d_ab[keep]
    med = np.median(d_ab) if len(d_ab) else 1.0
    return np.c_[rows, j].astype(np.int64), 1.0 / (1.0 + d_ab / (med + 1e-12))


def fpfh_correspondences(source, target, voxel_size: float, *, mutual: bool = True,
                         max_keypoints: int | None = MAX_KEYPOINTS, orient_radius: float | None = None,
                         ratio: float | None = None, top_k: int = 1):
    """Voxel-downsample both clouds, compute FPFH and match.

    ``max_keypoints``: a cloud with more voxel centroids is described and matched at an evenly strided subset of
    that many (:func:`keypoint_subset`; the histograms still see every centroid as a neighbour).
    ``orient_radius``: orient the normals by curvature within this radius first (rotation-invariant FPFH,
    :func:`~qreg3d.descriptors.fpfh`); None: Open3D's signs (PointDSC / SC2-PCR settings).
    ``mutual``, ``ratio``, ``top_k``: the matching rule (:func:`match_features`).
    Returns:
        (src_down (N', 3), tgt_down (M', 3), corr (K, 2) int64 indices into the downsampled clouds,
        scores (K,)).
    """
    src, tgt = feature_points(source, target, voxel_size, MIN_FEATURE_POINTS, "FPFH")
    keep = [keypoint_subset(len(c), max_keypoints) for c in (src, tgt)]
    fs, ft = (fpfh(c, voxel_size, orient_radius=orient_radius, indices=k) for c, k in zip((src, tgt), keep))
    corr, scores = match_features(fs, ft, mutual=mutual, ratio=ratio, top_k=top_k)
    for col, k in enumerate(keep):  # back to indices into the downsampled clouds
        if k is not None:
            corr[:, col] = k[corr[:, col]]
    return src, tgt, corr, scores


@dataclass(frozen=True)
class Matches:
    """Putative correspondences of two raw clouds and the clouds to fit surfaces in (:func:`match_clouds`).

    Attributes:
        p (K, 3), q (K, 3): float64 matched keypoints, source frame and target frame.
        scores (K,): match confidences in (0, 1], higher = better (FPFH: feature distance; learned: the
            network's confidence).
        dense_source (N', 3), dense_target (M', 3): the clouds downsampled at ``voxel_size / 2``.
        features: "fpfh" or "learned".
    """

    p: np.ndarray
    q: np.ndarray
    scores: np.ndarray
    dense_source: np.ndarray
    dense_target: np.ndarray
    features: str

    def __len__(self) -> int:
        return len(self.p)

    def __repr__(self) -> str:
        return (f"Matches({self.features}, K={len(self.p)}, dense source {len(self.dense_source)} / target "
                f"{len(self.dense_target)} points)")


def match_clouds(source, target, voxel_size: float, *, features: str = "fpfh", mutual: bool | None = None,
                 checkpoint=None, max_keypoints: int | str | None = "auto",
                 orient_voxels: float | None = ORIENT_VOXELS, ratio: float | None = None,
                 top_k: int = 1) -> Matches:
    """The raw-scan front end: downsample, describe, match; and the denser clouds for the local surfaces.

    Descriptors of the clouds downsampled at ``voxel_size`` (FPFH with Open3D, or ``features="learned"``: the
    committed learned matcher, torch), matched by (mutual) nearest neighbours in feature space; the dense
    clouds are downsampled at ``voxel_size / 2`` (the 5 cm / 2.5 cm split of benchmarks/real_pairs.py).
    Downsampling does not move the frames, so a pose fitted to the matches holds for the original clouds.

    Args:
        source (N, 3), target (M, 3): raw clouds (numpy, torch or open3d).  voxel_size: keypoint voxel, > 0.
        mutual: keep only mutual nearest neighbours; None: True for FPFH, False for the learned matcher
            (which keeps its 1000 most confident matches instead, see :func:`qreg3d.learned.match`).
        checkpoint: ``features="learned"``: a trained model (path, or a loaded ``qreg3d.learned.Matcher``;
            None: the committed Q-REG* checkpoint).
        max_keypoints: keypoints described and matched per cloud at most (an evenly strided subset of the
            voxel centroids above it: :func:`fpfh_correspondences`, :func:`qreg3d.learned.match`); "auto" (default):
            the front end's own cap, chosen by benchmarks/keypoint_cap.py (FPFH ``MAX_KEYPOINTS`` = 5000, the
            learned matcher ``qreg3d.learned.MAX_KEYPOINTS``); None: all.
        orient_voxels: FPFH: orient the normals by curvature within this many voxels (``ORIENT_VOXELS`` = 3,
            chosen by measurement, see the constant); None: Open3D's signs.
        ratio: FPFH: also Lowe's ratio test at this ratio (:func:`match_features`); None (default, chosen by
            measurement: benchmarks/fpfh_front_end.py, docs/quality.md): none.
        top_k: FPFH: each source keypoint matched to its ``top_k`` nearest target descriptors (``mutual=False``);
            1 (default, chosen by the same measurement): the nearest only.
    Returns:
        :class:`Matches`; ValueError when fewer than 3 matches are found.
    """
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; available: {', '.join(map(repr, FEATURES))}")
    if checkpoint is not None and features != "learned":
        raise ValueError("checkpoint= is for features='learned'")
    if ratio is not None and features != "fpfh":
        raise ValueError("ratio= is for features='fpfh'")
    if top_k != 1 and features != "fpfh":
        raise ValueError("top_k= is for features='fpfh'")
    _check_ratio(ratio)
    _check_top_k(top_k, True if mutual is None else mutual)
    auto = isinstance(max_keypoints, str) and max_keypoints == "auto"
    if not (auto or max_keypoints is None or KEYPOINT_CAP.contains(max_keypoints)):
        raise ValueError(f"max_keypoints must be 'auto', None (all) or {KEYPOINT_CAP.describe()}, "
                         f"got {max_keypoints!r}")
    cap = {} if auto else {"max_keypoints": max_keypoints}
    if not (isinstance(voxel_size, (int, float)) and np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number, got {voxel_size!r}")
    if orient_voxels is not None and not (isinstance(orient_voxels, (int, float)) and np.isfinite(orient_voxels)
                                          and orient_voxels > 0):
        raise ValueError(f"orient_voxels must be a positive number or None, got {orient_voxels!r}")
    source, target = as_points(source, "source"), as_points(target, "target")
    if features == "learned":  # the committed learned matcher (needs torch and Open3D, see README)
        try:
            from .learned import Matcher, learned_correspondences
        except ImportError as e:
            raise ImportError(f"features='learned' needs torch: pip install 'qreg3d[torch]' ({e})") from None
        model = checkpoint if isinstance(checkpoint, Matcher) else None
        src, tgt, corr, scores = learned_correspondences(source, target, voxel_size,
                                                         None if model is not None else checkpoint,
                                                         mutual=bool(mutual), model=model, **cap)
    else:
        src, tgt, corr, scores = fpfh_correspondences(source, target, voxel_size,
                                                      mutual=True if mutual is None else mutual,
                                                      ratio=ratio, top_k=top_k, **cap,
                                                      orient_radius=None if orient_voxels is None
                                                      else orient_voxels * voxel_size)
    if len(corr) < 3:
        raise ValueError(f"only {len(corr)} feature matches between the clouds at voxel_size={voxel_size}; "
                         "try a smaller voxel size or mutual=False")
    return Matches(p=src[corr[:, 0]], q=tgt[corr[:, 1]], scores=scores,
                   dense_source=voxel_downsample(source, voxel_size / 2),
                   dense_target=voxel_downsample(target, voxel_size / 2), features=features)
