"""Open3D's correspondence RANSAC as its users run it (``open3d-ransac``, ``-1k``, ``-50k``).

Open3D 0.20's global-registration recipe (tutorial ``pipelines/global_registration``, and
``examples/python/pipelines/registration_ransac.py``): 3-point samples, point-to-point Kabsch without scaling,
the two cheap pre-checks ``CorrespondenceCheckerBasedOnEdgeLength(0.9)`` and
``CorrespondenceCheckerBasedOnDistance(threshold)`` that reject a sample before it is scored on all K matches,
and ``RANSACConvergenceCriteria(max_iteration, 0.999)``.  The tutorial caps at 100 000 iterations; the paper's
peer is RANSAC-50K, so 50 000 is the default here and the variants differ only in that cap (docs/peers.md).

All poses map source to target: ``x_target = R x_source + t``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..checks import POSITIVE_INT, Bounds, Checked
from .base import Estimate, Problem, options_with_defaults

EDGE_LENGTH_RATIO = 0.9  # the tutorial's CorrespondenceCheckerBasedOnEdgeLength(0.9)


@dataclass
class Open3DRANSACOptions(Checked):
    """Options of ``open3d-ransac`` / ``open3d-ransac-1k`` / ``open3d-ransac-50k``.

    Attributes:
        iterations: maximum RANSAC iterations (default 50_000; 1_000 for ``open3d-ransac-1k``).  Open3D stops
            earlier once ``confidence`` is reached and does not report how many it ran, so ``num_hypotheses``
            is this upper bound.
        confidence: RANSAC stopping confidence (default 0.999, the recipe's).
    """

    iterations: int = 50_000
    confidence: float = 0.999

    CHECKS = {"iterations": POSITIVE_INT, "confidence": Bounds(float, 0, open_low=True, high=1, open_high=True)}


def open3d_ransac_pose(p: np.ndarray, q: np.ndarray, threshold: float, iterations: int, confidence: float,
                       seed: int, name: str = "open3d-ransac"):
    """Open3D's recipe on matched points p (K, 3) -> q (K, 3) (float64, row i of p matches row i of q).

    Returns (T (4, 4) float64 source -> target, Open3D's RegistrationResult).  Open3D's RANSAC runs its
    iterations in parallel (OpenMP): ``o3d.utility.random.seed`` fixes the draws, but under load the winning
    sample can differ between calls, so results are reproducible in accuracy, not bit for bit."""
    try:
        import open3d as o3d
    except (ImportError, OSError) as e:
        raise ImportError(f"{name} needs Open3D: pip install 'qreg3d[open3d]' (open3d-cpu; on Linux "
                          f"it needs the system library libusb-1.0-0) [{e}]") from e
    reg = o3d.pipelines.registration
    cloud = lambda x: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))  # noqa: E731
    corres = o3d.utility.Vector2iVector(np.repeat(np.arange(len(p), dtype=np.int32)[:, None], 2, 1))
    o3d.utility.random.seed(int(seed))
    res = reg.registration_ransac_based_on_correspondence(
        cloud(p), cloud(q), corres, float(threshold), reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(EDGE_LENGTH_RATIO),
         reg.CorrespondenceCheckerBasedOnDistance(float(threshold))],
        reg.RANSACConvergenceCriteria(int(iterations), float(confidence)))
    return np.array(res.transformation, dtype=np.float64), res


class Open3DRANSAC:
    """Open3D 0.20 ``registration_ransac_based_on_correspondence`` with the tutorial's checkers (edge length 0.9,
    distance = ``problem.threshold``), inlier distance ``problem.threshold``.  Match scores are ignored."""

    min_correspondences = 3

    def __init__(self, name: str = "open3d-ransac", default_iterations: int = 50_000):
        self.name = name
        self.Options = options_with_defaults(Open3DRANSACOptions, iterations=default_iterations)  # this variant's cap

    def estimate(self, problem: Problem, options: Open3DRANSACOptions) -> Estimate:
        return open3d_ransac_estimate(problem, options.iterations, options.confidence, self.name)


def open3d_ransac_estimate(problem: Problem, iterations: int, confidence: float, name: str, **diagnostics) -> Estimate:
    """:func:`open3d_ransac_pose` on a Problem's matches p -> q at ``problem.threshold`` and ``problem.seed`` ->
    Estimate (``num_hypotheses``: the iteration cap; ``diagnostics``: Open3D's fitness and inlier RMSE, plus any
    given)."""
    t0 = time.perf_counter()
    T, res = open3d_ransac_pose(problem.p, problem.q, problem.threshold, iterations, confidence, problem.seed, name)
    timings = {"open3d_ransac": time.perf_counter() - t0}
    diagnostics = {"open3d_fitness": float(res.fitness), "open3d_inlier_rmse": float(res.inlier_rmse), **diagnostics}
    return Estimate(T[:3, :3], T[:3, 3], int(iterations), timings, diagnostics)

__all__ = ["EDGE_LENGTH_RATIO", "Open3DRANSAC", "Open3DRANSACOptions", "open3d_ransac_estimate",
           "open3d_ransac_pose"]
