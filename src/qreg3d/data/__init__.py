"""Data loading: point cloud, correspondence and transform files, and benchmark dataset loaders.

``DATASETS`` maps a dataset name to a :class:`~qreg3d.data.pairs.PairLoader`
``(root, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]`` (``voxel_size`` None = the dataset's default,
``limit`` = at most this many pairs; ``root`` is ignored by the synthetic suites).  Module map: docs/data.md.
"""

from .io import (
    PointCloudIOError,
    read_correspondences,
    read_points,
    read_transform,
    write_points,
    write_transform,
)
from .geotransformer import load_geotransformer_output
from .kitti import load_kitti
from .modelnet import load_modellonet, load_modelnet
from .pairs import BenchPair, DatasetDefaults, PairLoader
from .safe_pickle import UnsafeFileError
from .stanford import load_bunny
from .suites import (
    load_synthetic_indoor,
    load_synthetic_indoor_lo,
    load_synthetic_lidar,
    load_synthetic_objects,
)
from .threedmatch import load_3dlomatch, load_3dmatch, load_3dmatch_all

DATASETS: dict[str, PairLoader] = {
    "3dmatch": load_3dmatch,
    "3dlomatch": load_3dlomatch,
    "3dmatch-all": load_3dmatch_all,
    "kitti": load_kitti,
    "modelnet": load_modelnet,
    "modellonet": load_modellonet,
    "bunny": load_bunny,
    "synthetic-indoor": load_synthetic_indoor,
    "synthetic-indoor-lo": load_synthetic_indoor_lo,
    "synthetic-lidar": load_synthetic_lidar,
    "synthetic-objects": load_synthetic_objects,
    "geotransformer-output": load_geotransformer_output,
}

# Each dataset's benchmark defaults, beside its loader.  3DMatch / 3DLoMatch: FPFH at 5 cm and the info-matrix
# protocol of the benchmark's gt.info.  3dmatch-all (the 19 shared pairs, benchmarks/real_pairs.py): one 7.5 cm
# threshold (3 x the 2.5 cm voxel, 1.5 x the 5 cm FPFH voxel) for every method, and a true match = the GT nearest
# neighbour within one 2.5 cm voxel.  KITTI: FPFH at 0.6 m.
DEFAULTS: dict[str, DatasetDefaults] = {name: DatasetDefaults() for name in DATASETS} | {
    "3dmatch": DatasetDefaults("3dmatch-info", feature_voxel=0.05),
    "3dlomatch": DatasetDefaults("3dmatch-info", feature_voxel=0.05),
    "3dmatch-all": DatasetDefaults("3dmatch-rmse", feature_voxel=0.05, threshold=0.075, match_radius=0.025),
    "kitti": DatasetDefaults("kitti", feature_voxel=0.6),
    "synthetic-lidar": DatasetDefaults("kitti", feature_voxel=0.6),
    "modelnet": DatasetDefaults("modelnet"),
    "modellonet": DatasetDefaults("modelnet"),
}

__all__ = [
    "BenchPair",
    "DATASETS",
    "DEFAULTS",
    "DatasetDefaults",
    "PairLoader",
    "PointCloudIOError",
    "UnsafeFileError",
    "load_3dlomatch",
    "load_3dmatch",
    "load_3dmatch_all",
    "load_bunny",
    "load_kitti",
    "load_modellonet",
    "load_modelnet",
    "load_synthetic_indoor",
    "load_synthetic_indoor_lo",
    "load_synthetic_lidar",
    "load_synthetic_objects",
    "read_correspondences",
    "read_points",
    "read_transform",
    "write_points",
    "write_transform",
]
