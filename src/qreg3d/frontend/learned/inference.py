"""Inference with the learned matcher: keypoint matches of two clouds (:func:`match`) and the raw-cloud front end
(:func:`learned_correspondences`, the contract of :func:`qreg3d.frontend.matching.fpfh_correspondences`)."""
from __future__ import annotations

import numpy as np
import torch

from ..descriptors import feature_points, keypoint_subset
from .checkpoint import load_matcher
from .network import Matcher

__all__ = ["MAX_KEYPOINTS", "MAX_MATCHES", "learned_correspondences", "match"]

MAX_MATCHES = 1000
# Keypoints described and matched per cloud by the raw-scan front end (register_clouds); above it an evenly strided
# subset.  Chosen with benchmarks/keypoint_cap.py (results_keypoint_cap.md): the 19 3DMatch pairs at 5 cm (3.8k-6.2k
# keypoints) each in 3 poses, RR 93.0 % with every keypoint, 94.7 % at 2500 and 2000, 93.0 % at 3000, 91.2 % at 4000;
# 6 synthetic rooms (~11k keypoints) 6 of 6 at every cap; a pair's time 903 -> 630 ms (the dual softmax is N x M,
# the descriptors N).  The matches' inlier ratio falls with the cap (28 -> 21 % on 3DMatch, 32 -> 13 % in the
# rooms: a sparser target has no keypoint within 10 cm of some true matches) while RR holds.
MAX_KEYPOINTS = 2500


@torch.no_grad()
def match(model: Matcher, src: np.ndarray, tgt: np.ndarray, voxel_size: float, *, mutual: bool = False,
          max_matches: int | None = MAX_MATCHES, max_keypoints: int | None = None):
    """Match keypoints src (N, 3), tgt (M, 3) (already downsampled at ``voxel_size``).

    Every source keypoint's best target (dual-softmax argmax; ``mutual``: only mutual ones), then the
    ``max_matches`` most confident.  The confidence decides: on the held-out pairs (an 800-step model) top-1000
    by confidence gave IR 11.3 % vs 5.6 % for all mutual matches, top-500 14.2 % (docs/design.md).
    ``max_keypoints``: a cloud with more keypoints is described and matched at an evenly strided subset of that
    many (:func:`qreg3d.frontend.descriptors.keypoint_subset`; their neighbourhoods still reach every keypoint), None: all.

    Returns corr (K, 2) int64 indices into src and tgt, scores (K,) float64, sorted by decreasing score; at most
    ``max_matches``.
    """
    keep_s, keep_t = keypoint_subset(len(src), max_keypoints), keypoint_subset(len(tgt), max_keypoints)
    gs, gt = model.geometry(src, voxel_size, keep_s), model.geometry(tgt, voxel_size, keep_t)
    fs, ft = model.describe(gs), model.describe(gt)
    out = model.match(fs, ft)  # no soft coordinates
    j = out["j"]
    rows = torch.arange(len(fs))
    if mutual:
        i_back = out["log_p"].argmax(0)
        keep = i_back[j] == rows
        rows, j = rows[keep], j[keep]
    score = out["score"][rows]
    order = torch.argsort(score, descending=True)[:max_matches]
    corr = torch.stack([rows[order], j[order]], 1).numpy().astype(np.int64)
    for col, kept in enumerate((keep_s, keep_t)):  # subset rows -> keypoint indices
        if kept is not None:
            corr[:, col] = kept[corr[:, col]]
    return corr, score[order].numpy().astype(np.float64)


def learned_correspondences(source, target, voxel_size: float, checkpoint=None, *, mutual: bool = False,
                            max_matches: int | None = MAX_MATCHES, max_keypoints: int | None = MAX_KEYPOINTS,
                            model: Matcher | None = None):
    """Voxel-downsample both clouds, describe with the learned matcher and match (:func:`match`: the top
    ``max_matches`` by confidence; ``max_keypoints`` keypoints per cloud at most, default ``MAX_KEYPOINTS``).

    Args: source (N, 3), target (M, 3) raw clouds; voxel_size: keypoint voxel (5 cm for rooms / 3DMatch);
        checkpoint: path (None: the committed ``checkpoints/matcher_qreg.pt``); model: an already loaded one.
    Returns:
        (src_down (N', 3), tgt_down (M', 3), corr (K, 2) int64 indices into the downsampled clouds,
        scores (K,) in (0, 1)), like :func:`qreg3d.frontend.matching.fpfh_correspondences`.
    """
    model = load_matcher(checkpoint) if model is None else model
    src, tgt = feature_points(source, target, voxel_size, 33, "the learned matcher")  # 32 neighbouring keypoints
    corr, scores = match(model, src, tgt, voxel_size, mutual=mutual, max_matches=max_matches,
                         max_keypoints=max_keypoints)
    return src, tgt, corr, scores
