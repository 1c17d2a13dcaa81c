"""``match_clouds``: the one raw-scan front end (FPFH or the learned matcher) of ``register_clouds``: downsample,
describe, match, and the denser clouds for the local surfaces."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import POSITIVE, Bounds, as_points, at_least, one_of, only_with
from ..preprocess import voxel_downsample
from .matching import MAX_KEYPOINTS, MIN_FEATURE_POINTS, check_ratio, check_top_k, fpfh_correspondences

KEYPOINT_CAP = Bounds(int, MIN_FEATURE_POINTS)  # an explicit max_keypoints of match_clouds (and the CLI)
# register_clouds' FPFH normals are oriented by curvature within 3 voxels (descriptors.orient_normals_by_curvature),
# which makes the descriptors rotation invariant: on the 19 shared 3DMatch pairs (fragments as stored, 5 cm) RR
# 68.4 -> 89.5 % (13 -> 17 pairs; 5 voxels: 84.2 %), docs/quality.md.  fpfh_correspondences keeps Open3D's
# signs by default: it is the literature's FPFH setting (PointDSC / SC2-PCR) that bench --correspondences fpfh uses.
ORIENT_VOXELS = 3.0
FEATURES = ("fpfh", "learned")

__all__ = ["FEATURES", "KEYPOINT_CAP", "MAX_KEYPOINTS", "ORIENT_VOXELS", "Matches", "match_clouds"]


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


def _check_options(features, mutual, checkpoint, max_keypoints, voxel_size, orient_voxels, ratio, top_k) -> dict:
    """ValueError naming the first option of :func:`match_clouds` that is out of range or does not fit
    ``features``; returns the keypoint-cap keyword for the front end ({} for "auto")."""
    one_of("features", features, FEATURES)
    only_with("checkpoint", checkpoint is not None, features == "learned", "features='learned'")
    only_with("ratio", ratio is not None, features == "fpfh", "features='fpfh'")
    only_with("top_k", top_k != 1, features == "fpfh", "features='fpfh'")
    check_ratio(ratio)
    check_top_k(top_k, True if mutual is None else mutual, ratio)
    auto = isinstance(max_keypoints, str) and max_keypoints == "auto"
    if not (auto or max_keypoints is None or KEYPOINT_CAP.contains(max_keypoints)):
        raise ValueError(f"max_keypoints must be 'auto', None (all) or {KEYPOINT_CAP.describe()}, "
                         f"got {max_keypoints!r}")
    cap = {} if auto else {"max_keypoints": max_keypoints}
    POSITIVE.check("voxel_size", voxel_size)
    POSITIVE.check("orient_voxels", orient_voxels, optional=True)
    return cap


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
            (which keeps its 1000 most confident matches instead, see :func:`qreg3d.frontend.learned.match`).
        checkpoint: ``features="learned"``: a trained model (path, or a loaded ``qreg3d.frontend.learned.Matcher``;
            None: the committed Q-REG* checkpoint).
        max_keypoints: keypoints described and matched per cloud at most (an evenly strided subset of the
            voxel centroids above it: :func:`fpfh_correspondences`, :func:`qreg3d.frontend.learned.match`); "auto" (default):
            the front end's own cap, chosen by benchmarks/keypoint_cap.py (FPFH ``MAX_KEYPOINTS`` = 5000, the
            learned matcher ``qreg3d.frontend.learned.MAX_KEYPOINTS``); None: all.
        orient_voxels: FPFH: orient the normals by curvature within this many voxels (``ORIENT_VOXELS`` = 3,
            chosen by measurement, see the constant); None: Open3D's signs.
        ratio: FPFH: also Lowe's ratio test at this ratio (:func:`match_features`); None (default, chosen by
            measurement: benchmarks/fpfh_front_end.py, docs/quality.md): none.
        top_k: FPFH: each source keypoint matched to its ``top_k`` nearest target descriptors (``mutual=False``);
            1 (default, chosen by the same measurement): the nearest only.
    Returns:
        :class:`Matches`; ValueError when fewer than 3 matches are found.
    """
    cap = _check_options(features, mutual, checkpoint, max_keypoints, voxel_size, orient_voxels, ratio, top_k)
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
    at_least(f"voxel_size={voxel_size:g}", len(corr), 3, "feature matches between the clouds (try a smaller voxel "
             "size or mutual=False)")
    return Matches(p=src[corr[:, 0]], q=tgt[corr[:, 1]], scores=scores,
                   dense_source=voxel_downsample(source, voxel_size / 2),
                   dense_target=voxel_downsample(target, voxel_size / 2), features=features)
