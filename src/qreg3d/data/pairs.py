"""The one pair type every loader yields and the bench harness consumes, and the loader contract."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["BenchPair", "DatasetDefaults", "PairLoader"]


@dataclass
class BenchPair:
    """One registration problem with ground truth.

    Attributes:
        dataset: e.g. "3dmatch", "kitti", "modelnet", "synthetic-indoor".
        scene: scene / sequence / category name (recall is averaged per scene where the protocol says so).
        name: unique id within the dataset, e.g. "7-scenes-redkitchen/0-4"; used as file name stem
            (may contain "/"; the harness replaces it).
        source: (N, 3) float64 points in the source frame.  target: (M, 3) float64 points in the target frame.
        transformation: (4, 4) float64 ground truth mapping source points into the target frame.
        info: extra protocol data, e.g. {"gt_info": (6, 6) information matrix, "overlap": float,
            "source_raw": ..., "target_raw": ... (ModelNet Chamfer), "frag_ids": (i, j), "voxel_size": float}.
    """

    dataset: str
    scene: str
    name: str
    source: np.ndarray
    target: np.ndarray
    transformation: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def overlap(self) -> float | None:
        """``info["overlap"]``: fraction of source points with a target point nearby under the GT (None if unknown)."""
        return self.info.get("overlap")

    @property
    def voxel_size(self) -> float | None:
        """``info["voxel_size"]``: nominal point spacing of the source (synthetic pairs; None if unknown)."""
        return self.info.get("voxel_size")


class PairLoader(Protocol):
    """What ``qreg3d.data.DATASETS`` maps a dataset name to.

    ``root``: the dataset folder (ignored by the synthetic suites).  ``voxel_size``: None = the dataset's default,
    0 = keep every point.  ``limit``: at most this many pairs (the first ones, whatever the limit).  ``seed``:
    randomness of generated pairs (unused by fixed benchmarks).  Loaders may take further keyword options.
    """

    def __call__(self, root, *, voxel_size: float | None = None, limit: int | None = None,
                 seed: int = 0) -> list[BenchPair]: ...


@dataclass(frozen=True)
class DatasetDefaults:
    """What a benchmark of a dataset uses unless told otherwise, kept beside its loader (``qreg3d.data.DEFAULTS``).

    Attributes:
        protocol: the metric protocol (``qreg3d.lab.metrics.PROTOCOLS``): "3dmatch-info", "3dmatch-rmse", "kitti",
            "modelnet".
        feature_voxel: FPFH voxel in metres (None: 2 x the median point spacing).
        threshold: inlier threshold in metres (None: the estimator's default rule).
        match_radius: GT + outlier correspondences: a true match's radius in metres (None: the generator's rule).
    """

    protocol: str = "3dmatch-rmse"
    feature_voxel: float | None = None
    threshold: float | None = None
    match_radius: float | None = None
