"""The edges of :func:`qreg3d.register_many`: each scan's own work once (:func:`prepare_scan`: the front end of
``register_clouds`` and the ICP cloud), then each candidate pair (``_edge_task``: Q-REG, then point-to-plane ICP).
Both are picklable tasks for any ``map_fn`` (a process pool, Dask).

Frames: an edge (i, j), i < j, holds the pose of cloud j (source) in the frame of cloud i (target).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .api import register_clouds
from .frontend.clouds import PreparedCloud, prepare_cloud
from .icp import icp, point_normals
from .preprocess import voxel_downsample

__all__ = ["FRONT_END", "ICP_SCHEDULE", "MIN_FITNESS", "Edge", "Scan", "prepare_scan"]

MIN_FITNESS = 0.05  # ICP inlier share below which a confident pose still cannot be refined: the edge is dropped
ICP_SCHEDULE = (1.0, 0.5, 0.25)  # ICP cut-offs in feature voxels, coarse to fine
FRONT_END = ("features", "max_keypoints", "orient_voxels")  # register_clouds options a prepared scan depends on


@dataclass(frozen=True)
class Edge:
    """One pairwise registration: cloud ``j`` (source) -> frame of cloud ``i`` (target), i < j.

    transformation: (4, 4) float64 after ICP.  confidence: Q-REG's calibrated confidence.  fitness: ICP's
    inlier share.  information: (6, 6) float64 (rotation first, in frame i).  kept: used by the graph;
    otherwise ``reason`` says why not.  seconds: time spent on the edge.
    """

    i: int
    j: int
    transformation: np.ndarray
    confidence: float
    fitness: float
    information: np.ndarray
    kept: bool
    reason: str = ""
    seconds: float = 0.0


@dataclass(frozen=True)
class Scan:
    """One scan's own work, done once for all its edges (:func:`prepare_scan`): ``front`` the front end of
    :func:`~qreg3d.register_clouds` (:class:`~qreg3d.frontend.clouds.PreparedCloud`), ``fine`` (F, 3) float64 the
    scan at a quarter voxel (ICP) and ``normals`` (F, 3) float64 its normals."""

    front: PreparedCloud
    fine: np.ndarray
    normals: np.ndarray


def prepare_scan(task) -> Scan:
    """One scan, a picklable ``(cloud, voxel, options)`` task (``options``: those of register_clouds; the
    front-end ones, ``FRONT_END``, shape the prepared cloud): :class:`Scan`."""
    cloud, voxel, options = task
    front = prepare_cloud(cloud, voxel, **{k: options[k] for k in FRONT_END if k in options})
    fine = voxel_downsample(cloud, voxel / 4)
    return Scan(front, fine, point_normals(fine))


def _edge_task(task) -> Edge:
    """One edge, a picklable ``(i, j, source, target, voxel, options)`` task (source, target: :class:`Scan`):
    Q-REG on the prepared scans, then ICP on the fine clouds (cut-offs ``ICP_SCHEDULE`` voxels)."""
    import time

    i, j, source, target, voxel, options = task
    start = time.perf_counter()
    res = register_clouds(source.front, target.front, voxel_size=voxel, **options)
    T, fit, info = res.transformation, 0.0, np.zeros((6, 6))
    if res.reliable:
        for f in ICP_SCHEDULE:
            out = icp(source.fine, target.fine, T, max_distance=f * voxel, target_normals=target.normals)
            T, fit, info = out.transformation, out.fitness, out.information
    reason = "" if res.reliable else f"pairwise: {res.message}"
    if res.reliable and fit < MIN_FITNESS:
        reason = f"ICP fitness {fit:.3f} < {MIN_FITNESS}"
    return Edge(i, j, T, float(res.confidence), float(fit), info, not reason, reason,
                time.perf_counter() - start)
