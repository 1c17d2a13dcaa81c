"""KISS-Matcher (Lim et al., ICRA 2025; ``pip install "qreg3d[kiss]"``, kiss-matcher 1.0.2) as a peer.

Two entry points, each configured the way KISS-Matcher's own Python example configures it,
``KISSMatcher(KISSMatcherConfig(voxel_size))`` with every other setting at its default:

* ``kiss-matcher`` (estimator): given correspondences -> ``prune_and_solve``: ROBIN max-core outlier pruning
  (pairwise length consistency within ``voxel_size``), then a GNC-TLS rotation and component-wise translation
  (noise bound ``0.75 voxel_size``).  The voxel passed is qreg3d's inlier threshold unless ``voxel_size=`` is
  given (why: docs/peers.md).
* :func:`kiss_matcher_register_clouds`: raw scans -> ``estimate``: its own voxel grid, FasterPFH, matching,
  pruning and solver, end to end.

All poses map source to target: ``x_target = R x_source + t``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..checks import Bounds
from .base import Estimate, Problem, RawScanResult, raw_scan_points

MIN_VOXEL = 5e-3  # KISSMatcherConfig refuses this voxel and smaller ones ("Too small voxel size")


def _kiss_matcher():
    try:
        import kiss_matcher
    except ImportError as e:
        raise ImportError(f'kiss-matcher needs the KISS-Matcher package: pip install "qreg3d[kiss]" [{e}]') from e
    return kiss_matcher


def _matcher(voxel_size: float):
    """A fresh ``KISSMatcher(KISSMatcherConfig(voxel_size))`` (the config constructor: the float one leaves
    the matcher's stages unset)."""
    km = _kiss_matcher()
    # the library refuses 5 mm itself (RuntimeError): our error names the option first
    Bounds(float, MIN_VOXEL, open_low=True).check("kiss-matcher: voxel_size (KISS-Matcher's own limit)", voxel_size)
    return km.KISSMatcher(km.KISSMatcherConfig(float(voxel_size)))


def _pose(solution) -> tuple[np.ndarray, np.ndarray]:
    return (np.array(solution.rotation, dtype=np.float64).reshape(3, 3),
            np.array(solution.translation, dtype=np.float64).reshape(3))


def _diagnostics(matcher, solution, voxel_size: float) -> tuple[dict, str]:
    """KISS-Matcher's counts and validity flag, and the message when it found no valid solution."""
    diagnostics = {"kiss_valid": bool(solution.valid), "kiss_voxel_size": float(voxel_size),
                   "kiss_rotation_inliers": int(matcher.get_num_rotation_inliers()),
                   "kiss_final_inliers": int(matcher.get_num_final_inliers())}
    return diagnostics, "" if solution.valid else "KISS-Matcher found no valid solution (too few consistent matches)"


@dataclass
class KISSMatcherOptions:
    """Options of ``kiss-matcher``.

    Attributes:
        voxel_size: the ``KISSMatcherConfig`` voxel (ROBIN noise bound = voxel, solver noise bound =
            0.75 voxel); None (default): qreg3d's inlier threshold, so the peer gets the same tolerance as
            every other estimator.  Must be > 5 mm.
    """

    voxel_size: float | None = None


class KISSMatcherEstimator:
    """KISS-Matcher's ``prune_and_solve`` on the given matches (ROBIN max-core pruning + GNC-TLS).
    Deterministic; match scores are ignored."""

    Options = KISSMatcherOptions
    min_correspondences = 3

    def __init__(self, name: str = "kiss-matcher"):
        self.name = name

    def estimate(self, problem: Problem, options: KISSMatcherOptions) -> Estimate:
        voxel = problem.threshold if options.voxel_size is None else float(options.voxel_size)
        t0 = time.perf_counter()
        matcher = _matcher(voxel)
        # float32 (K, 3): the type its binding takes (a sequence of 3-vectors)
        solution = matcher.prune_and_solve(np.ascontiguousarray(problem.p, np.float32),
                                           np.ascontiguousarray(problem.q, np.float32))
        timings = {"kiss_matcher": time.perf_counter() - t0}
        R, t = _pose(solution)
        diagnostics, message = _diagnostics(matcher, solution, voxel)
        return Estimate(R, t, 1, timings, diagnostics, message=message)

    def register_clouds(self, source, target, voxel_size: float, options: KISSMatcherOptions):
        """Raw scans -> pose with KISS-Matcher's own pipeline (``qreg3d bench --correspondences raw``): its
        users run ``estimate`` on the clouds, not our FPFH matches; ``options.voxel_size`` overrides the voxel."""
        return kiss_matcher_register_clouds(source, target, voxel_size if options.voxel_size is None
                                            else float(options.voxel_size))


KISSMatcherResult = RawScanResult  # the name of earlier releases


def kiss_matcher_register_clouds(source, target, voxel_size: float) -> RawScanResult:
    """Raw scans in, pose out, all inside KISS-Matcher: ``KISSMatcher(KISSMatcherConfig(voxel_size))
    .estimate(source, target)`` (voxel grid at ``voxel_size``, FasterPFH, matching, ROBIN, GNC-TLS).

    Args:
        source (N, 3), target (M, 3): array-likes of points (converted to float32, as the binding takes them).
        voxel_size: KISS-Matcher's resolution (``KISSMatcherConfig``'s default is 0.3 m), > 5 mm.
    """
    start = time.perf_counter()
    clouds = [raw_scan_points(x, side, np.float32) for x, side in ((source, "source"), (target, "target"))]
    matcher = _matcher(float(voxel_size))
    solution = matcher.estimate(*clouds)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _pose(solution)
    timings = {"voxelization": matcher.get_processing_time(), "features": matcher.get_extraction_time(),
               "matching": matcher.get_matching_time(), "pruning": matcher.get_rejection_time(),
               "solver": matcher.get_solver_time(), "total": time.perf_counter() - start}
    diagnostics, message = _diagnostics(matcher, solution, voxel_size)
    diagnostics["num_matches"] = len(matcher.get_initial_correspondences())
    return RawScanResult(T, timings, "kiss-matcher", reliable=bool(solution.valid), message=message,
                         diagnostics=diagnostics)

__all__ = ["KISSMatcherEstimator", "KISSMatcherOptions", "KISSMatcherResult", "MIN_VOXEL",
           "kiss_matcher_register_clouds"]
