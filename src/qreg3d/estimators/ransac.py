"""RANSAC baselines: 3-point RANSAC + Kabsch (``ransac``, ``ransac-1k``, ``ransac-50k``), the paper's
ablation RL (RANSAC-50K + the local optimisation of qreg) and Open3D's correspondence RANSAC.

All poses map source to target: ``x_target = R x_source + t``."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..confidence import support_and_runner_up
from ..refine import kabsch, multi_start_local_optimisation
from ..scoring import score_hypotheses, squared_residuals
from ..surface import fit_local_quadrics, local_frames
from .base import Estimate, Problem


@dataclass
class RANSACOptions:
    """Options of ``ransac`` / ``ransac-1k`` / ``ransac-50k``.

    Attributes:
        iterations: minimal samples drawn and scored (default 50_000; 1_000 for ``ransac-1k``).
            Triplets with a repeated index or a near-collinear side (triangle height below tau / 10) are
            redrawn, so exactly ``iterations`` hypotheses are scored unless the data are degenerate.
        use_scores: weight each inlier by its match score (scoring and final refit) when scores are given.
    """

    iterations: int = 50_000
    use_scores: bool = True


def sample_hypotheses(problem: Problem, iterations: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch poses R (H, 3, 3), t (H, 3) of H <= ``iterations`` non-degenerate random triplets."""
    p, q, K = problem.p, problem.q, len(problem.p)
    picked, have = [], 0
    for _ in range(20):  # rounds of vectorised draws; a round rarely rejects more than a few percent
        idx = rng.integers(0, K, size=(int(1.2 * (iterations - have)) + 16, 3))
        ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])
        for x in (p[idx], q[idx]):  # height of each triangle = 2 area / longest edge, on both sides
            e = x[:, [1, 2, 0]] - x  # (n, 3 edges, 3)
            area2 = np.linalg.norm(np.cross(e[:, 0], e[:, 2]), axis=1)
            ok &= area2 > 0.1 * problem.threshold * np.linalg.norm(e, axis=2).max(axis=1)
        picked.append(idx[ok][: iterations - have])
        have += len(picked[-1])
        if have >= iterations:
            break
    idx = np.concatenate(picked)
    return kabsch(p[idx], q[idx])


def ransac_hypotheses(problem: Problem, options):
    """Sample and score RANSAC hypotheses (the first stage of ``ransac``, ``rl`` and ``icp``).

    Returns (R, t, Scores) or None when every triplet is degenerate, the inlier weights, and the timings so far."""
    if options.iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {options.iterations}")
    t0 = time.perf_counter()
    weights = _weights(problem, options.use_scores)
    R, t = sample_hypotheses(problem, int(options.iterations), np.random.default_rng(problem.seed))
    out = None if len(R) == 0 else (R, t, score_hypotheses(R, t, problem.p, problem.q, problem.threshold, weights))
    return out, weights, {"ransac": time.perf_counter() - t0}


def _weights(problem: Problem, use_scores: bool):
    return problem.scores if (use_scores and problem.scores is not None) else None


def _degenerate(timings) -> Estimate:
    return Estimate(np.eye(3), np.zeros(3), 0, timings, {"num_hypotheses": 0},
                    message="every sampled triplet was degenerate (repeated or collinear points); "
                            "returning the identity")


class RANSAC:
    """3-point RANSAC with Kabsch, exhaustive scoring and a least-squares refit on the best inlier set."""

    min_correspondences = 3

    def __init__(self, name: str = "ransac", default_iterations: int = 50_000):
        self.name = name
        # Per-instance Options whose default is this variant's; an explicit ``iterations=`` still overrides.
        self.Options = dataclasses.make_dataclass(
            "RANSACOptions", [("iterations", int, dataclasses.field(default=default_iterations))],
            bases=(RANSACOptions,))
        self.Options.__doc__ = RANSACOptions.__doc__

    def estimate(self, problem: Problem, options: RANSACOptions) -> Estimate:
        out, weights, timings = ransac_hypotheses(problem, options)
        if out is None:
            return _degenerate(timings)
        R, t, scores = out
        t0 = time.perf_counter()
        best_R, best_t = R[scores.best], t[scores.best]
        inl = squared_residuals(best_R, best_t, problem.p, problem.q) < problem.threshold**2
        if inl.sum() >= 3:  # final least-squares polish on the inliers of the best hypothesis
            w = None if weights is None or weights[inl].sum() <= 0 else weights[inl]
            best_R, best_t = kabsch(problem.p[inl], problem.q[inl], w)
        timings["refit"] = time.perf_counter() - t0
        diagnostics = {"best_support": float(scores.support[scores.best]), "refit_inliers": int(inl.sum()),
                       "median_support": float(np.median(scores.support))}
        support, runner_up = support_and_runner_up(R, t, scores.support, best_R, best_t, problem.p, problem.q,
                                                   problem.threshold, weights)
        return Estimate(best_R, best_t, len(R), timings, diagnostics, support=support, runner_up=runner_up)


@dataclass
class RLOptions(RANSACOptions):
    """Options of ``rl``: RANSAC options (``iterations`` default 50_000, ``use_scores``) plus qreg's
    local optimisation options with qreg's defaults (see :class:`qreg3d.estimators.qreg.QRegOptions`)."""

    lo_candidates: int = 20
    lo_inner_iterations: int = 10
    lo_threshold_multiplier: float = 3.0
    lo_steps: int = 4
    lo_sample_size: int = 12


def target_normals(problem: Problem) -> np.ndarray:
    """(K, 3) unit normals of the local quadrics fitted around the target points ``problem.q``."""
    return local_frames(fit_local_quadrics(problem.target[problem.neighbours("target")], problem.q)).normals


class RL:
    """The paper's RL ablation: RANSAC hypotheses, then exactly qreg's local optimisation."""

    Options = RLOptions
    min_correspondences = 3

    def __init__(self, name: str = "rl"):
        self.name = name

    def estimate(self, problem: Problem, options: RLOptions) -> Estimate:
        out, weights, timings = ransac_hypotheses(problem, options)
        if out is None:
            return _degenerate(timings)
        R, t, scores = out
        t0 = time.perf_counter()
        normals = target_normals(problem)
        timings["surfaces"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        lo, diagnostics = multi_start_local_optimisation(R, t, scores.support, scores.best, problem.p, problem.q,
                                                         normals, problem.threshold, weights, options, problem.seed)
        timings["local_optimisation"] = time.perf_counter() - t0
        diagnostics.update(best_support=float(scores.support[scores.best]))
        support, runner_up = support_and_runner_up(R, t, scores.support, lo.R, lo.t, problem.p, problem.q,
                                                   problem.threshold, weights)
        return Estimate(lo.R, lo.t, len(R), timings, diagnostics, support=support, runner_up=runner_up)


@dataclass
class Open3DRANSACOptions:
    """Options of ``open3d-ransac``.

    Attributes:
        iterations: maximum RANSAC iterations (default 50_000); Open3D stops earlier once ``confidence``
            is reached, and does not report how many it ran (``num_hypotheses`` is this upper bound).
        confidence: RANSAC stopping confidence (default 0.999).
    """

    iterations: int = 50_000
    confidence: float = 0.999


class Open3DRANSAC:
    """``open3d.pipelines.registration.registration_ransac_based_on_correspondence`` on the matched points
    (3-point samples, point-to-point Kabsch, no checkers, inlier distance = ``problem.threshold``).
    Match scores are ignored."""

    Options = Open3DRANSACOptions
    min_correspondences = 3

    def __init__(self, name: str = "open3d-ransac"):
        self.name = name

    def estimate(self, problem: Problem, options: Open3DRANSACOptions) -> Estimate:
        try:
            import open3d as o3d
        except (ImportError, OSError) as e:
            raise ImportError(f"{self.name} needs Open3D: pip install 'qreg3d[open3d]' (open3d-cpu; on Linux "
                              f"it needs the system library libusb-1.0-0) [{e}]") from e
        reg, t0 = o3d.pipelines.registration, time.perf_counter()
        cloud = lambda x: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x))  # noqa: E731
        corres = o3d.utility.Vector2iVector(np.repeat(np.arange(len(problem.p), dtype=np.int32)[:, None], 2, 1))
        o3d.utility.random.seed(problem.seed)
        res = reg.registration_ransac_based_on_correspondence(
            cloud(problem.p), cloud(problem.q), corres, problem.threshold,
            reg.TransformationEstimationPointToPoint(False), 3, [],
            reg.RANSACConvergenceCriteria(int(options.iterations), float(options.confidence)))
        T = np.array(res.transformation, dtype=np.float64)
        timings = {"open3d_ransac": time.perf_counter() - t0}
        diagnostics = {"open3d_fitness": float(res.fitness), "open3d_inlier_rmse": float(res.inlier_rmse)}
        return Estimate(T[:3, :3], T[:3, 3], int(options.iterations), timings, diagnostics)
