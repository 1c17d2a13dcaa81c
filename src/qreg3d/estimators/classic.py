"""Classic non-sampling baselines of the paper: weighted Kabsch on all matches (``wk``, estimator (i))
and RANSAC-50K followed by point-to-point ICP on the full clouds (``icp``, estimator (ii)).

All poses map source to target: ``x_target = R x_source + t``."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import rotate_translate
from ..core.refine import kabsch
from .base import Estimate, Problem, timed
from .ransac import RANSAC, RANSACOptions


@dataclass
class WeightedKabschOptions:
    """Options of ``wk``.

    Attributes:
        use_scores: weight each correspondence by its match score when scores are given (uniform otherwise,
            and when all scores are zero).
    """

    use_scores: bool = True


class WeightedKabsch:
    """Weighted Kabsch-Umeyama (no scale) on ALL K correspondences; not robust to outliers, by design."""

    Options = WeightedKabschOptions
    min_correspondences = 3

    def __init__(self, name: str = "wk"):
        self.name = name

    def estimate(self, problem: Problem, options: WeightedKabschOptions) -> Estimate:
        timings = {}
        with timed(timings, "kabsch"):
            w = problem.weights(options.use_scores)
            w = w if (w is not None and w.sum() > 0) else None  # all-zero scores: uniform
            R, t = kabsch(problem.p, problem.q, w)
        return Estimate(R, t, 1, timings, {"weighted": w is not None})


@dataclass
class ICPOptions:
    """Options of ``icp``.

    Attributes:
        iterations: RANSAC iterations of the initialisation (default 50_000).
        use_scores: use match scores in the RANSAC initialisation when given.
        max_distance: ICP max correspondence distance; None (default) means the inlier threshold (2x let
            partial-overlap outliers pull a room scan from 0.04 to 1.6 deg, 1x: 0.4 deg).
        max_iterations: maximum ICP iterations (default 30).
        tolerance: stop when ``|R_new - R|_F + |t_new - t| / threshold`` falls below it (default 1e-6).
    """

    iterations: int = 50_000
    use_scores: bool = True
    max_distance: float | None = None
    max_iterations: int = 30
    tolerance: float = 1e-6


class ICP:
    """RANSAC initialisation on the correspondences, refined by point-to-point ICP of ``problem.source``
    (N, 3) against ``problem.target`` (M, 3): nearest neighbours in ``problem.target_tree``, Kabsch."""

    Options = ICPOptions
    min_correspondences = 3

    def __init__(self, name: str = "icp"):
        self.name = name
        self._ransac = RANSAC(f"{name}/ransac")

    def estimate(self, problem: Problem, options: ICPOptions) -> Estimate:
        init = self._ransac.estimate(problem, RANSACOptions(options.iterations, options.use_scores))
        timings = dict(init.timings)
        diagnostics = {f"ransac_{k}": v for k, v in init.diagnostics.items()}
        if init.message:
            return Estimate(init.R, init.t, init.num_hypotheses, timings, diagnostics, init.message)
        with timed(timings, "icp"):
            max_d = problem.threshold if options.max_distance is None else float(options.max_distance)
            R, t, src = init.R, init.t, problem.source
            n_iter, converged, matched, rmse = 0, False, 0, 0.0
            for n_iter in range(1, options.max_iterations + 1):
                d, j = problem.target_tree.query(rotate_translate(R, t, src), distance_upper_bound=max_d, workers=-1)
                ok = np.isfinite(d)
                if ok.sum() < 3:
                    break
                matched, rmse = int(ok.sum()), float(np.sqrt(np.mean(d[ok] ** 2)))
                R_new, t_new = kabsch(src[ok], problem.target[j[ok]])
                change = np.linalg.norm(R_new - R) + np.linalg.norm(t_new - t) / problem.threshold
                R, t = R_new, t_new
                if change < options.tolerance:
                    converged = True
                    break
        diagnostics.update(icp_iterations=n_iter, icp_converged=converged, icp_matched=matched,
                           icp_fitness=matched / len(src), icp_rmse=rmse)
        return Estimate(R, t, init.num_hypotheses, timings, diagnostics)

__all__ = ["ICP", "ICPOptions", "WeightedKabsch", "WeightedKabschOptions"]
