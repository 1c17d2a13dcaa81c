"""Deterministic synthetic benchmark suites (no files needed; ``root`` is ignored).

* "synthetic-indoor": room scans from :func:`qreg3d.data.depth.scan_pair`, requested overlaps spread over
  0.35-0.9, kept only if the measured overlap is in [0.3, 0.95].
* "synthetic-indoor-lo": room scans, requests over 0.12-0.28, measured overlap kept in [0.1, 0.3] (3DLoMatch-like).
* "synthetic-objects": partial scans of curved objects on a table, requests over 0.3-0.8, measured in [0.25, 0.9].
* "synthetic-lidar": :func:`qreg3d.data.lidar.lidar_pair`: a spinning multi-beam LiDAR (vertical angles -25..+3
  deg, 0.2-0.4 deg azimuth steps) raycasting a random street (:func:`qreg3d.data.scenes.street_scene`: ground
  plane, building facades (boxes), parked cars (boxes), poles (cylinders) and trees (cylinder trunks, ellipsoid
  crowns)). The source scan is taken a few metres further along the street than the target, with a small yaw.
  Voxel 0.3 m, like KITTI.

Pair i of a suite uses a requested overlap from a golden-ratio sequence over the suite's range. So the first
k pairs are the same whatever ``limit`` is. A scene whose measured overlap is outside the accepted range is
replaced by the next candidate seed (``10000 * seed + 100 * i + attempt``). This is all deterministic in ``seed``.
``info``: overlap (measured: fraction of source points with a target point within 2 voxels under GT),
requested_overlap, scene_seed, voxel_size.
"""
from __future__ import annotations

import numpy as np

from ..checks import NON_NEGATIVE_INT, one_of
from ..preprocess import voxel_downsample
from .depth import scan_pair
from .files import resolve_voxel
from .lidar import lidar_pair
from .pairs import BenchPair

__all__ = ["SUITES", "DEFAULT_LIMIT", "load_suite", "load_synthetic_indoor", "load_synthetic_indoor_lo",
           "load_synthetic_objects", "load_synthetic_lidar"]

DEFAULT_LIMIT = 8
_GOLDEN = (np.sqrt(5.0) - 1) / 2
_MAX_ATTEMPTS = 20

SUITES = {  # depth-camera suites: scene kind, requested overlap range, accepted measured range
    "synthetic-indoor": dict(kind="room", request=(0.35, 0.9), accept=(0.3, 0.95)),
    "synthetic-indoor-lo": dict(kind="room", request=(0.12, 0.28), accept=(0.1, 0.3)),
    "synthetic-objects": dict(kind="objects", request=(0.3, 0.8), accept=(0.25, 0.9)),
}


def _check(seed, limit):
    NON_NEGATIVE_INT.check("seed", seed)
    return int(seed), int(NON_NEGATIVE_INT.check("limit", DEFAULT_LIMIT if limit is None else limit))


def _requested(i, lo, hi):
    return float(lo + (hi - lo) * ((i * _GOLDEN) % 1.0))


def _coarsen(points, native, voxel_size):
    return voxel_downsample(points, voxel_size) if voxel_size and voxel_size > native else points


def load_suite(name, root=None, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """Pairs of one depth-camera suite of :data:`SUITES` (or "synthetic-lidar")."""
    if name == "synthetic-lidar":
        return load_synthetic_lidar(root, voxel_size=voxel_size, limit=limit, seed=seed)
    one_of("suite", name, sorted([*SUITES, "synthetic-lidar"]))
    seed, limit = _check(seed, limit)
    cfg, out = SUITES[name], []
    lo, hi = cfg["accept"]
    for i in range(limit):
        req = _requested(i, *cfg["request"])
        best = None
        for attempt in range(_MAX_ATTEMPTS):
            s = 10000 * seed + 100 * i + attempt
            sp = scan_pair(cfg["kind"], overlap=req, seed=s)
            if lo <= sp.overlap <= hi:
                best = (sp, s)
                break
            if best is None or abs(sp.overlap - req) < abs(best[0].overlap - req):
                best = (sp, s)
        sp, s = best
        out.append(BenchPair(name, cfg["kind"], f"{cfg['kind']}-s{s}-o{req:.2f}",
                             _coarsen(sp.source, sp.voxel_size, voxel_size),
                             _coarsen(sp.target, sp.voxel_size, voxel_size), sp.transformation,
                             {"overlap": sp.overlap, "requested_overlap": req, "scene_seed": s,
                              "voxel_size": max(sp.voxel_size, voxel_size or 0.0)}))
    return out


def load_synthetic_indoor(root=None, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """Room scans, overlap 0.3-0.95 (requests 0.35-0.9)."""
    return load_suite("synthetic-indoor", root, voxel_size=voxel_size, limit=limit, seed=seed)


def load_synthetic_indoor_lo(root=None, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """Room scans, overlap 0.1-0.3 (requests 0.12-0.28)."""
    return load_suite("synthetic-indoor-lo", root, voxel_size=voxel_size, limit=limit, seed=seed)


def load_synthetic_objects(root=None, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """Partial scans of objects on a table, overlap 0.25-0.9 (requests 0.3-0.8)."""
    return load_suite("synthetic-objects", root, voxel_size=voxel_size, limit=limit, seed=seed)


def load_synthetic_lidar(root=None, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """Street LiDAR scan pairs (voxel_size None = 0.3 m)."""
    seed, limit = _check(seed, limit)
    voxel = resolve_voxel(voxel_size, 0.3)
    return [lidar_pair(10000 * seed + 100 * i, voxel_size=voxel) for i in range(limit)]
