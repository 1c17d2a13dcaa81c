"""RANSAC baselines: 3-point RANSAC + Kabsch (``ransac``, ``ransac-1k``, ``ransac-50k``), the paper's
ablation RL (RANSAC-50K + the local optimisation of qreg).  Open3D's RANSAC: :mod:`.open3d_ransac`.

All poses map source to target: ``x_target = R x_source + t``."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import POSITIVE_INT, Checked
from ..core.refine import LocalOptimisationOptions, kabsch, multi_start_local_optimisation
from ..core.scoring import score_hypotheses, squared_residuals
from ..core.surface import fit_local_quadrics, local_frames
from .base import Estimate, Hypotheses, Problem, options_with_defaults, timed


@dataclass
class RANSACOptions(Checked):
    """Options of ``ransac`` / ``ransac-1k`` / ``ransac-50k``.

    Attributes:
        iterations: minimal samples drawn and scored (default 50_000; 1_000 for ``ransac-1k``).
            Triplets with a repeated index or a near-collinear side (triangle height below tau / 10) are
            redrawn, so exactly ``iterations`` hypotheses are scored unless the data are degenerate.
        use_scores: weight each inlier by its match score (scoring and final refit) when scores are given.
    """

    iterations: int = 50_000
    use_scores: bool = True

    CHECKS = {"iterations": POSITIVE_INT}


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
    timings, weights = {}, problem.weights(options.use_scores)
    with timed(timings, "ransac"):
        R, t = sample_hypotheses(problem, int(options.iterations), np.random.default_rng(problem.seed))
        out = None if len(R) == 0 else (R, t, score_hypotheses(R, t, problem.p, problem.q, problem.threshold,
                                                               weights))
    return out, weights, timings


def _degenerate(timings) -> Estimate:
    return Estimate(np.eye(3), np.zeros(3), 0, timings, {"num_hypotheses": 0},
                    message="every sampled triplet was degenerate (repeated or collinear points); "
                            "returning the identity")


class _FromRansacHypotheses:
    """What RANSAC and RL share: seeded 3-point hypotheses scored on every match, a final pose from ``_finish``,
    and the hypotheses for the trust step's runner-up."""

    min_correspondences = 3

    def estimate(self, problem: Problem, options) -> Estimate:
        out, weights, timings = ransac_hypotheses(problem, options)
        if out is None:
            return _degenerate(timings)
        R, t, scores = out
        best_R, best_t, diagnostics = self._finish(problem, options, R, t, scores, weights, timings)
        return Estimate(best_R, best_t, len(R), timings, diagnostics,
                        hypotheses=Hypotheses(R, t, scores.support, weights))


class RANSAC(_FromRansacHypotheses):
    """3-point RANSAC with Kabsch, exhaustive scoring and a least-squares refit on the best inlier set."""

    def __init__(self, name: str = "ransac", default_iterations: int = 50_000):
        self.name = name
        self.Options = options_with_defaults(RANSACOptions, iterations=default_iterations)  # this variant's cap

    def _finish(self, problem, options, R, t, scores, weights, timings):
        with timed(timings, "refit"):
            best_R, best_t = R[scores.best], t[scores.best]
            inl = squared_residuals(best_R, best_t, problem.p, problem.q) < problem.threshold**2
            if inl.sum() >= 3:  # final least-squares polish on the inliers of the best hypothesis
                w = None if weights is None or weights[inl].sum() <= 0 else weights[inl]
                best_R, best_t = kabsch(problem.p[inl], problem.q[inl], w)
        return best_R, best_t, {"best_support": float(scores.support[scores.best]), "refit_inliers": int(inl.sum()),
                                "median_support": float(np.median(scores.support))}


@dataclass
class RLOptions(RANSACOptions, LocalOptimisationOptions):
    """Options of ``rl``: RANSAC options (``iterations`` default 50_000, ``use_scores``) plus qreg's
    local optimisation options, the same dataclass with the same defaults
    (:class:`qreg3d.core.refine.LocalOptimisationOptions`)."""


def target_normals(problem: Problem) -> np.ndarray:
    """(K, 3) unit normals of the local quadrics fitted around the target points ``problem.q``."""
    return local_frames(fit_local_quadrics(problem.target[problem.neighbours("target")], problem.q)).normals


class RL(_FromRansacHypotheses):
    """The paper's RL ablation: RANSAC hypotheses, then exactly qreg's local optimisation."""

    Options = RLOptions

    def __init__(self, name: str = "rl"):
        self.name = name

    def _finish(self, problem, options, R, t, scores, weights, timings):
        with timed(timings, "surfaces"):
            normals = target_normals(problem)
        with timed(timings, "local_optimisation"):
            lo, diagnostics = multi_start_local_optimisation(R, t, scores.support, scores.best, problem.p,
                                                             problem.q, normals, problem.threshold, weights, options,
                                                             problem.seed)
        diagnostics.update(best_support=float(scores.support[scores.best]))
        return lo.R, lo.t, diagnostics

__all__ = ["RANSAC", "RANSACOptions", "RL", "RLOptions", "ransac_hypotheses", "sample_hypotheses", "target_normals"]
