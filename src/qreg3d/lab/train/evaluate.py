"""IR / FMR / RR of a matcher on real pairs, each registration the benchmark harness' own."""
from __future__ import annotations

import numpy as np

from ...frontend.learned import MAX_MATCHES, Matcher, match
from ...preprocess import voxel_downsample
from .config import THRESHOLD

__all__ = ["evaluate"]


# ----------------------------------------------------------------------------- evaluation
def evaluate(model, pairs, voxel=0.05, dense_voxel=0.025, methods=("qreg",), seed=0, max_matches=MAX_MATCHES,
             mutual=False, use_scores=True, return_rows=False):
    """IR / FMR / RR (+ RRE, RTE, RMSE) of a matcher on real pairs (objects with name, source, target,
    transformation), one registration per method in ``methods`` (``qreg3d.register`` names).

    model: a :class:`~qreg3d.frontend.learned.Matcher` (matched by :func:`~qreg3d.frontend.learned.match` with ``mutual`` and
    ``max_matches``), or any callable ``(src_kp (N, 3), tgt_kp (M, 3), voxel) -> (corr (K, 2), scores (K,))``
    (e.g. FPFH, for a reference row).  Registration as ``register_clouds``: matches of the ``voxel``
    keypoints given as coordinates, local surfaces in the ``dense_voxel`` clouds, inlier threshold 7.5 cm,
    the confidences passed as ``scores`` (support weights) unless ``use_scores`` is False (plain inlier counts,
    as the paper's inference);
    RR: RMSE of the GT correspondences (dense source points with a GT neighbour within 3.75 cm) < 0.2 m.

    Each registration is the benchmark harness' (:func:`qreg3d.lab.bench.register_pair`, scored by its
    "3dmatch-rmse" protocol): the same call and the same rule as ``qreg3d bench --dataset 3dmatch-all``; the
    matcher, a live model, is the one part no bench configuration can name (docs/bench.md).
    """
    from ..bench import parse_method_spec, register_pair
    from ...data.pairs import BenchPair
    from ..metrics import PROTOCOLS, inlier_ratio

    if isinstance(model, Matcher):
        model.eval()
        net = model

        def model(a, b, v):
            return match(net, a, b, v, mutual=mutual, max_matches=max_matches)
    rows = []
    for i, pr in enumerate(pairs):
        src, tgt = voxel_downsample(pr.source, voxel), voxel_downsample(pr.target, voxel)
        corr, scores = model(src, tgt, voxel)
        p, q = src[corr[:, 0]], tgt[corr[:, 1]]
        T = pr.transformation
        dense = BenchPair("3dmatch-all", pr.name.rsplit("/", 1)[0], pr.name, voxel_downsample(pr.source, dense_voxel),
                          voxel_downsample(pr.target, dense_voxel), T)
        row = {"name": pr.name, "matches": len(corr), "ir": inlier_ratio(p, q, T, 0.1)}
        for m in methods:  # fewer than 3 matches: register_pair's failure, the identity
            Te, _, _, seconds = register_pair(dense, p, q, scores if use_scores else None, parse_method_spec(m),
                                              THRESHOLD, seed + i, superpoint=0.3)
            e = PROTOCOLS["3dmatch-rmse"](Te, dense)
            row[m] = {"rre": e["rre"], "rte": e["rte"], "rmse": e["rmse"], "time": seconds, "ok": e["success"]}
        rows.append(row)
    from ..metrics import feature_match_recall

    summary = {"ir": float(np.mean([r["ir"] for r in rows])),
               "fmr": feature_match_recall([r["ir"] for r in rows])}
    for m in methods:
        summary[f"rr_{m}"] = float(np.mean([r[m]["ok"] for r in rows]))
    return (summary, rows) if return_rows else summary
