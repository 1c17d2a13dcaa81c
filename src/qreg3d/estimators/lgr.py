"""LGR: GeoTransformer's local-to-global registration (Qin et al., CVPR 2022, section 3.4), the paper's
"GeoTr + LGR" baseline.  Correspondences come grouped by superpoint (patch) matches; each group gives
one pose by weighted Kabsch, the pose with most global inliers wins and is refined on its inliers."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import at_least
from ..core.refine import kabsch
from ..core.scoring import score_hypotheses, squared_residuals
from .base import Estimate, Problem, timed


@dataclass
class LGROptions:
    """Options of ``lgr``.

    Attributes:
        groups: (K,) int patch id of each correspondence (GeoTransformer: the superpoint match it came
            from).  Required.
        min_group_size: groups with fewer correspondences give no hypothesis (3 = Kabsch minimum).
        refinement_steps: re-fits on the inliers of the selected pose (GeoTransformer: 5).
        use_scores: weight Kabsch and inlier counts by the match scores when given.
    """

    groups: object = None
    min_group_size: int = 3
    refinement_steps: int = 5
    use_scores: bool = True


class LGR:
    Options = LGROptions
    min_correspondences = 3
    required_options = ("groups",)  # no default: Python API only (qreg3d.estimators.required_options)
    name = "lgr"

    def estimate(self, problem: Problem, options: LGROptions) -> Estimate:
        if options.groups is None:
            raise ValueError("method 'lgr' needs groups=: a (K,) array of patch ids, one per correspondence "
                             "(e.g. GeoTransformer's superpoint match index)")
        groups = np.asarray(options.groups).reshape(-1)
        if len(groups) != len(problem.p) or groups.dtype.kind not in "iu":
            raise ValueError(f"groups: expected ({len(problem.p)},) integer patch ids, got shape {groups.shape} "
                             f"dtype {groups.dtype}")
        timings = {}
        with timed(timings, "hypotheses"):
            w = problem.weights(options.use_scores)
            w = np.ones(len(problem.p)) if w is None else w
            ids, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
            keep = np.flatnonzero(counts >= options.min_group_size)
            at_least("lgr", len(keep), 1, f"group(s) of at least {options.min_group_size} correspondences")
            Rs, ts = [], []
            for g in keep:  # groups differ in size, so one small Kabsch per group
                m = inverse == g
                R, t = kabsch(problem.p[m], problem.q[m], w[m])
                Rs.append(R)
                ts.append(t)
            Rs, ts = np.stack(Rs), np.stack(ts)
        with timed(timings, "scoring"):
            s = score_hypotheses(Rs, ts, problem.p, problem.q, problem.threshold, problem.weights(options.use_scores))
            R, t = Rs[s.best], ts[s.best]
        with timed(timings, "refinement"):
            for _ in range(options.refinement_steps):
                inl = squared_residuals(R, t, problem.p, problem.q) < problem.threshold**2
                if inl.sum() < 3:
                    break
                R, t = kabsch(problem.p[inl], problem.q[inl], w[inl])
        return Estimate(R, t, len(Rs), timings, {"num_groups": len(ids), "num_groups_used": len(keep),
                                                 "best_group": int(ids[keep[s.best]])})

__all__ = ["LGR", "LGROptions"]
