"""``match_clouds``: the one raw-scan front end (FPFH or the learned matcher) of ``register_clouds``: downsample,
describe, match, and the denser clouds for the local surfaces."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import POSITIVE, Bounds, as_points, at_least, one_of, only_with
from ..preprocess import voxel_downsample
from .descriptors import feature_cloud
from .matching import MAX_KEYPOINTS, MIN_FEATURE_POINTS, check_ratio, check_top_k, describe_fpfh, match_described

KEYPOINT_CAP = Bounds(int, MIN_FEATURE_POINTS)  # an explicit max_keypoints of match_clouds (and the CLI)
# register_clouds' FPFH normals are oriented by curvature within 3 voxels (descriptors.orient_normals_by_curvature),
# which makes the descriptors rotation invariant: on the 19 shared 3DMatch pairs (fragments as stored, 5 cm) RR
# 68.4 -> 89.5 % (13 -> 17 pairs; 5 voxels: 84.2 %), docs/quality.md.  fpfh_correspondences keeps Open3D's
# signs by default: it is the literature's FPFH setting (PointDSC / SC2-PCR) that bench --correspondences fpfh uses.
ORIENT_VOXELS = 3.0
FEATURES = ("fpfh", "learned")

__all__ = ["FEATURES", "KEYPOINT_CAP", "MAX_KEYPOINTS", "ORIENT_VOXELS", "Matches", "PreparedCloud", "match_clouds",
           "prepare_cloud"]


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
        source (N, 3), target (M, 3): raw clouds (numpy, torch or open3d), or :class:`PreparedCloud` from
            :func:`prepare_cloud` with the same voxel_size, features, max_keypoints and orient_voxels (each scan's
            own work done once for many pairs).  voxel_size: keypoint voxel, > 0.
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
    settings = dict(features=features, max_keypoints=max_keypoints, orient_voxels=orient_voxels)
    src, tgt = (c.check(voxel_size, **settings, name=name) if isinstance(c, PreparedCloud) else
                prepare_cloud(c, voxel_size, **settings, name=name) for c, name in ((source, "source"),
                                                                                     (target, "target")))
    if features == "learned":  # the committed learned matcher (needs torch and Open3D, see README)
        try:
            from .learned import Matcher, learned_correspondences
        except ImportError as e:
            raise ImportError(f"features='learned' needs torch: pip install 'qreg3d[torch]' ({e})") from None
        model = checkpoint if isinstance(checkpoint, Matcher) else None
        down_s, down_t, corr, scores = learned_correspondences(src.points, tgt.points, voxel_size,
                                                               None if model is not None else checkpoint,
                                                               mutual=bool(mutual), model=model, **cap)
    else:
        down_s, down_t = src.points, tgt.points
        corr, scores = match_described(src.descriptors, tgt.descriptors, mutual=True if mutual is None else mutual,
                                       ratio=ratio, top_k=top_k)
    at_least(f"voxel_size={voxel_size:g}", len(corr), 3, "feature matches between the clouds (try a smaller voxel "
             "size or mutual=False)")
    return Matches(p=down_s[corr[:, 0]], q=down_t[corr[:, 1]], scores=scores, dense_source=src.dense,
                   dense_target=tgt.dense, features=features)


@dataclass(frozen=True)
class PreparedCloud:
    """One scan's own share of the front end (:func:`prepare_cloud`), computed once and reusable in every pair
    it is part of (:func:`match_clouds`, :func:`qreg3d.register_clouds`, :func:`qreg3d.register_many`).

    Attributes:
        points: FPFH: (N', 3) float64 the scan downsampled at ``voxel_size``; learned: the (N, 3) raw scan (the
            learned matcher describes the two scans together).
        descriptors: FPFH: (keypoints (n,) int64 indices into ``points`` or None for all, (n, 33) float64
            descriptors); learned: None.
        dense: (M', 3) float64 the scan downsampled at ``voxel_size / 2`` (the local surfaces).
        settings: (voxel_size, features, max_keypoints, orient_voxels) it was prepared with.
    """

    points: np.ndarray
    descriptors: tuple | None
    dense: np.ndarray
    settings: tuple

    def __repr__(self) -> str:
        return f"PreparedCloud({self.settings[1]}, voxel {self.settings[0]:g}, {len(self.dense)} dense points)"

    def check(self, voxel_size, *, features, max_keypoints, orient_voxels, name="cloud") -> "PreparedCloud":
        """Itself, or ValueError naming ``name`` when it was prepared with other front-end settings."""
        if self.settings != (voxel_size, features, max_keypoints, orient_voxels):
            raise ValueError(f"{name}: prepared with (voxel_size, features, max_keypoints, orient_voxels) = "
                             f"{self.settings}, used with {(voxel_size, features, max_keypoints, orient_voxels)}")
        return self


def prepare_cloud(cloud, voxel_size: float, *, features: str = "fpfh", max_keypoints: int | str | None = "auto",
                  orient_voxels: float | None = ORIENT_VOXELS, name: str = "cloud") -> PreparedCloud:
    """A scan's own front-end work, once: downsampled at ``voxel_size`` (FPFH: described) and at ``voxel_size /
    2`` (the surfaces).  Pass it as ``source`` / ``target`` of :func:`match_clouds` or
    :func:`qreg3d.register_clouds` with the same settings: the same matches and pose as from the raw scan.

    Args:
        cloud (N, 3): raw scan (numpy, torch or open3d).  voxel_size, features, max_keypoints, orient_voxels: as
            for :func:`match_clouds`.  name: the scan's name in error messages.
    Returns:
        :class:`PreparedCloud`.

    Example:
        >>> import numpy as np
        >>> from qreg3d.frontend.clouds import prepare_cloud
        >>> g = np.stack(np.meshgrid(*[np.linspace(0, 1, 40)] * 2), -1).reshape(-1, 2)
        >>> scan = np.c_[g, 0.1 * np.sin(6 * g[:, 0]) * np.cos(5 * g[:, 1])]
        >>> prepare_cloud(scan, 0.05).descriptors[1].shape                  # doctest: +SKIP
        (374, 33)
    """
    cap = _check_options(features, None, None, max_keypoints, voxel_size, orient_voxels, None, 1)
    cloud = as_points(cloud, name)
    settings = (voxel_size, features, max_keypoints, orient_voxels)
    dense = voxel_downsample(cloud, voxel_size / 2)
    if features == "learned":
        return PreparedCloud(cloud, None, dense, settings)
    down = feature_cloud(cloud, voxel_size, MIN_FEATURE_POINTS, "FPFH", name)
    described = describe_fpfh(down, voxel_size, cap.get("max_keypoints", MAX_KEYPOINTS),
                              None if orient_voxels is None else orient_voxels * voxel_size)
    return PreparedCloud(down, described, dense, settings)
