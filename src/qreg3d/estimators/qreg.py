"""Q-REG: exhaustive search over one-correspondence poses from local quadrics (paper section 3),
with (``qreg``, the paper's QL) or without (``q``) the local optimisation of section 3.3."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..checks import NON_NEGATIVE_INT, Bounds
from ..core import kernels
from ..core.hypotheses import (PAIR_SIGNS, PROPER_SIGNS, consistent_spectra, distinct_spectrum, hypotheses_from_frames,
                          hypotheses_from_oriented_pairs)
from ..core.refine import LocalOptimisationOptions, multi_start_local_optimisation
from ..core.scoring import Scores, score_hypotheses
from ..core.support import (NormalGatedResiduals, distance_polish, profile_support,
                            score_hypotheses_normals)
from ..core.surface import curvature_frames, fit_local_quadrics, local_frames, orient_axes_by_moments, pca_frames
from .base import Estimate, Hypotheses, Problem, options_with_defaults, timed

FRAME_KINDS = {  # patches (K, k, 3), centres (K, 3) -> Frames
    "quadric": lambda patches, centres: local_frames(fit_local_quadrics(patches, centres)),  # section 3.1
    "pca": pca_frames,  # ablation (v)
    "pcd": curvature_frames,  # ablation (vi)
}
# Motion-prior tolerance per frame kind; calibrated for the trace-normalised quadric spectrum only
# (benchmarks/frame_quality.py), so it is off for the ablation frames.
DEFAULT_SPECTRUM_TOL = {"quadric": 1.0, "pca": np.inf, "pcd": np.inf}


TWO_POINT_MODES = ("off", "neighbours", "anchors", "both")
SUPPORT_MODES = ("distance", "normals", "normals-profile")
TWO_POINT_GATES = ("count", "profile")
PROFILE_GATE_SHARE = 0.6  # two_point_gate="profile": gate at 0.6 x two_point_below = 12 (docs/quality.md)


@dataclass
class QRegOptions(LocalOptimisationOptions):
    """Options of ``qreg`` / ``q``.

    Attributes:
        distinct_tol: minimum relative eigenvalue gap for a usable patch (section 3.2; paper: 1e-3).
        spectrum_tol: motion prior, maximum difference of the two spectra (``inf`` disables it); None: the
            frame kind's default (quadric: 1.0, chosen with benchmarks/frame_quality.py; pca, pcd: off).
        signs: "enumerate" (the four proper sign patterns are separate hypotheses) or "moments"
            (one hypothesis, axes oriented by third moments).  Measured in docs/design.md.
        use_scores: weight each inlier by its match score when scores are given.
        scoring: "sequential" (default: hopeless hypotheses stop after a prefix of the correspondences, the rest
            are counted on all K; cost ~linear in K) or "exhaustive" (the paper: every hypothesis on all K).
            :func:`qreg3d.core.scoring.score_hypotheses`; compared in benchmarks/speed.py (docs/speed.md).
        two_point: extra two-correspondence hypotheses from oriented points (section 3.2's second case;
            :func:`two_point_hypotheses`, measured in benchmarks/two_point.py): "off", "neighbours"
            (each match whose patch fails ``distinct_tol`` paired with its ``two_point_neighbours`` nearest
            matched source points beyond ``TWO_POINT_MIN_LENGTH`` thresholds), "anchors" (the correspondences of
            the ``two_point_anchors`` best one-point hypotheses, each paired with every match; the default), or
            "both".
            They are scored like the one-point ones and join the LO starts.
        two_point_anchors, two_point_neighbours: sizes of those pair sets (cost ~ anchors x K, neighbours x K).
        two_point_below: the two-point hypotheses are only formed when the local optimisation's pose (``q``: the
            best one-point hypothesis) has less support than this (inliers; weights divided by their maximum;
            scaled for "profile" below); then the LO runs again from both kinds of hypotheses.  Above it the
            one-point search has found the pose and the pairs only cost time (docs/quality.md); ``inf``: always.
        two_point_gate: with ``support="distance"``, "count" (the default: the gate on the inlier count, the
            lower MSAC cost wins) or "profile" (issue 22, not the default, docs/quality.md): the gate compares the
            LO pose's support profile (:func:`qreg3d.core.support.profile_support`, which a wrong pose's chance
            inliers barely raise at any tau) with 0.6 x ``two_point_below``; the second LO picks its start and
            accepts refits by the profile's cost, and the higher profile support wins.  ``q`` and the normal
            supports keep "count".
        support: what counts as an inlier wherever support decides between poses (hypothesis scoring, the
            local optimisation's inlier sets and MSAC costs, the two-point gate): "distance" (the paper's, section
            3.3: residual below the threshold) or "normals" (also ``|n_q . R n_p| >= cos(support_angle)`` for
            the two quadric normals; :mod:`qreg3d.core.support`, measured in benchmarks/thresholds.py,
            docs/quality.md) or "normals-profile" (as "normals", and every support and cost is the support profile over
            tau, tau / 2, tau / 4: :func:`qreg3d.core.support.profile_cost`); not the default (docs/quality.md).
        support_angle: degrees, the normal agreement of ``support="normals"``.
        support_gate_share: with normal support, ``two_point_below`` and ``lo_anchored_below`` are multiplied
            by this (the share of true inliers whose normals pass the test, docs/quality.md), so the gates fire
            at the same inlier ratios as with distance support.
        support_polish: with normal support, refit the final pose on all its distance inliers, kept when its
            normal-gated cost is no higher (:func:`qreg3d.core.support.distance_polish`).
        lo_*: the local optimisation (:class:`qreg3d.core.refine.LocalOptimisationOptions`); ignored by ``q``.
    """

    distinct_tol: float = 1e-3
    spectrum_tol: float | None = None
    signs: str = "enumerate"
    use_scores: bool = True
    scoring: str = "sequential"
    two_point: str = "anchors"
    two_point_anchors: int = 512
    two_point_neighbours: int = 12
    two_point_below: float = 20.0
    two_point_gate: str = "count"
    support: str = "distance"
    support_angle: float = 30.0
    support_gate_share: float = 0.65
    support_polish: bool = True

    CHECKS = {"signs": ("enumerate", "moments"), "scoring": ("sequential", "exhaustive"),
              "two_point": TWO_POINT_MODES, "two_point_anchors": NON_NEGATIVE_INT,
              "two_point_neighbours": NON_NEGATIVE_INT, "two_point_gate": TWO_POINT_GATES, "support": SUPPORT_MODES,
              "support_angle": Bounds(float, 0, open_low=True, high=90),
              "two_point_below": Bounds(float, 0, high=math.inf)}


TWO_POINT_MIN_LENGTH = 4.0  # pair length in thresholds: d = p_j - p_i to a few degrees with ~1 cm noise
TWO_POINT_ANGLE_TOL = 20.0  # degrees; most true near-planar matches' normals agree within it (docs/quality.md)
TWO_POINT_QUERY = 256  # nearest matched points searched for the neighbours beyond the minimum length


@dataclass
class PatchFrames:
    """Frames, normals and spectra of both sides of K correspondences (numpy)."""

    axes_p: np.ndarray
    axes_q: np.ndarray
    eig_p: np.ndarray
    eig_q: np.ndarray
    gap_p: np.ndarray
    gap_q: np.ndarray
    normals_p: np.ndarray
    normals_q: np.ndarray


FIT_CHUNK = 4096  # surface fits per batch: keeps the (chunk, 8, k) design arrays small whatever K is


def correspondence_frames(problem: Problem, signs: str = "enumerate", kind: str = "quadric") -> PatchFrames:
    """Local frames around both points of every correspondence (section 3.1: ``kind="quadric"``).

    One fit per distinct point (:meth:`Problem.unique`), in chunks of ``FIT_CHUNK``: every fit depends on its own
    patch only, so this gives the same frames as one batched fit of all K.  (The two sides in two threads were
    slower on FPFH matches and 6 % faster at K = 5000: the kd-tree queries already use both cores; docs/speed.md.)"""

    def side_frames(side):
        first, inverse = problem.unique(side)
        centres = (problem.p if side == "source" else problem.q)[first]
        if kind == "quadric" and signs == "enumerate":  # the compiled fused fit (core/kernels, tested to the reference)
            fr = kernels.quadric_frames(problem.source if side == "source" else problem.target,
                                        problem.neighbours(side, unique=True), centres)
            return [a[inverse] for a in (fr.axes, fr.eigenvalues, fr.gap, fr.normals)]
        every = problem.patches(side)
        parts = []
        for s in range(0, len(every), FIT_CHUNK):
            patches, c = every[s:s + FIT_CHUNK], centres[s:s + FIT_CHUNK]
            frames = FRAME_KINDS[kind](patches, c)
            axes = orient_axes_by_moments(frames.axes, patches, c) if signs == "moments" else frames.axes
            parts.append((axes, frames.eigenvalues, frames.gap, frames.normals))
        return [np.concatenate(a)[inverse] for a in zip(*parts)]

    (ap, lp, gp, n_p), (aq, lq, gq, nq) = map(side_frames, ("source", "target"))
    return PatchFrames(ap, aq, lp, lq, gp, gq, n_p, nq)


class QReg:
    """Q-REG estimator; ``local_optimisation=False`` gives the paper's plain Q; ``frames`` picks the local
    frames ("quadric", or the ablation's "pca" / "pcd").  Only ``qreg`` adds the two-point hypotheses by default:
    ``q`` and the frame ablations stay the paper's one-point search (``two_point="off"``) unless asked."""

    Options = QRegOptions
    min_correspondences = 3

    def __init__(self, name: str, local_optimisation: bool, frames: str = "quadric"):
        self.name, self.local_optimisation, self.frames = name, local_optimisation, frames
        if not (local_optimisation and frames == "quadric"):
            self.Options = options_with_defaults(QRegOptions, two_point="off")

    def estimate(self, problem: Problem, options: QRegOptions) -> Estimate:
        timings = {}
        warmup = kernels.warmup()  # the first call in a process: numba's import and compile / cache load
        if warmup:
            timings["warmup"] = warmup
        with timed(timings, "surfaces"):  # section 3.1: a local frame at both ends of every match
            fr = correspondence_frames(problem, options.signs, self.frames)
        with timed(timings, "hypotheses"):  # section 3.2: usable frames only, one pose per match and sign pattern
            search, R, t, anchors = _one_point_hypotheses(problem, options, fr, self.frames)
        if R is None:
            return Estimate(np.eye(3), np.zeros(3), 0, timings, search.diagnostics,
                            message="no correspondence has a usable local frame (every patch is degenerate, "
                                    "e.g. planar or cylindrical, or fails the motion prior); returning the "
                                    "identity. Q-REG needs curved surfaces: for planar scenes use a method "
                                    "that needs only point positions, e.g. method='sc2pcr' or 'ransac'")
        diagnostics = search.diagnostics
        with timed(timings, "scoring"):  # section 3.3: support of every hypothesis, the best one
            scores = search.score(R, t)
            best_R, best_t = R[scores.best], t[scores.best]
        # Gate (two_point_below): the pairs only where the search found little support -- after the LO for qreg
        # (at 0.5-5 % inliers it has found the pose, and the pairs only cost time: docs/quality.md), on the best
        # one-point hypothesis for q.
        if (options.two_point != "off" and not self.local_optimisation
                and scores.support[scores.best] / search.w_max < options.two_point_below):
            with timed(timings, "two_point"):
                R, t, anchors, scores = search.with_two_point(R, t, anchors, scores)
                best_R, best_t = R[scores.best], t[scores.best]
        diagnostics.update(best_correspondence=int(anchors[scores.best]),
                           best_support=float(scores.support[scores.best]),
                           median_support=float(np.median(scores.support)),
                           exactly_scored=int(scores.exact.sum()))
        if self.local_optimisation:
            best_R, best_t, R, t, scores = search.local_optimisation(R, t, anchors, scores, timings)
        # The hypotheses go to the trust step (core/verdict.py): the strongest one that disagrees with the final
        # pose estimates what a wrong pose reaches by chance on this input.
        return Estimate(best_R, best_t, len(R), timings, diagnostics,
                        hypotheses=Hypotheses(R, t, scores.support, search.weights))


def _one_point_hypotheses(problem: Problem, options: QRegOptions, fr: PatchFrames, frames: str):
    """Section 3.2: the matches whose frames are usable (distinct spectra, consistent motion) and their poses.
    Returns (the :class:`_Search` of this estimate, R (H, 3, 3), t (H, 3), anchors (H,)); R is None when no
    match is usable."""
    ok_p, ok_q = distinct_spectrum(fr.gap_p, options.distinct_tol), distinct_spectrum(fr.gap_q, options.distinct_tol)
    tol = DEFAULT_SPECTRUM_TOL[frames] if options.spectrum_tol is None else options.spectrum_tol
    ok_motion = consistent_spectra(fr.eig_p, fr.eig_q, tol)
    valid = np.flatnonzero(ok_p & ok_q & ok_motion)
    diagnostics = {
        "num_correspondences": len(problem.p),
        "dropped_degenerate_source": int((~ok_p).sum()),
        "dropped_degenerate_target": int((ok_p & ~ok_q).sum()),
        "dropped_motion_prior": int((ok_p & ok_q & ~ok_motion).sum()),
        "num_valid": len(valid),
    }
    search = _Search(problem, options, fr, ~(ok_p & ok_q), diagnostics)
    if len(valid) == 0:
        return search, None, None, None
    signs = PROPER_SIGNS if options.signs == "enumerate" else PROPER_SIGNS[:1]
    R, t, corr = hypotheses_from_frames(problem.p[valid], problem.q[valid], fr.axes_p[valid], fr.axes_q[valid],
                                        signs)
    return search, R, t, valid[corr]  # anchors: the match each hypothesis maps exactly


class _Search:
    """What the scoring, two-point and local-optimisation steps of one qreg / q estimate share."""

    def __init__(self, problem: Problem, options: QRegOptions, fr: PatchFrames, degenerate, diagnostics: dict):
        self.problem, self.options, self.fr, self.degenerate, self.diagnostics = (problem, options, fr, degenerate,
                                                                                  diagnostics)
        self.weights = problem.weights(options.use_scores)
        self.cos_min = float(np.cos(np.radians(options.support_angle)))
        self.w_max = 1.0 if self.weights is None else max(float(np.max(self.weights)), 1e-300)
        # the normal supports keep their own (normal-consistent) gate and MSAC pick
        self.profile_rule = options.two_point_gate == "profile" and options.support == "distance"

    def score(self, R, t, anchors=None):
        """Section 3.3's support; "normals": an inlier's quadric normals must agree (core/support).  ``anchors``
        (H,): a match each hypothesis maps within tau (the compiled anchored counts, distance support only)."""
        problem, options = self.problem, self.options
        if options.support != "distance":
            return score_hypotheses_normals(R, t, problem.p, problem.q, self.fr.normals_p, self.fr.normals_q,
                                            problem.threshold, self.weights, cos_min=self.cos_min,
                                            profile=options.support == "normals-profile",
                                            sequential=options.scoring == "sequential", seed=problem.seed)
        return score_hypotheses(R, t, problem.p, problem.q, problem.threshold, self.weights,
                                sequential=options.scoring == "sequential", seed=problem.seed, anchors=anchors)

    def with_two_point(self, R, t, anchors, scores):
        """The hypotheses plus the two-point ones (QRegOptions.two_point), scored; merged (R, t, anchors, scores)."""
        R2, t2, pairs = two_point_hypotheses(self.problem, self.fr, self.degenerate, anchors, scores.support,
                                             self.options)
        self.diagnostics["two_point_hypotheses"] = len(R2)
        if not len(R2):
            return R, t, anchors, scores
        s2 = self.score(R2, t2, anchors=pairs[:, 0])  # each two-point pose maps its first match within tau
        return (np.concatenate([R, R2]), np.concatenate([t, t2]), np.concatenate([anchors, pairs[:, 0]]),
                merge_scores(scores, s2))

    def profile_support(self, lo) -> float:
        """:func:`qreg3d.core.support.profile_support` of a LO result's pose, weights divided by their maximum."""
        problem = self.problem
        return profile_support(lo.R, lo.t, problem.p, problem.q, problem.threshold, self.weights) / self.w_max

    def two_point_wanted(self, lo, gate_share: float) -> bool:
        """The two-point gate on the first LO's pose (``QRegOptions.two_point_gate``)."""
        options = self.options
        if not self.profile_rule:
            return lo.support / self.w_max < options.two_point_below * gate_share
        self.diagnostics["lo_profile_support"] = support = self.profile_support(lo)
        return support < options.two_point_below * PROFILE_GATE_SHARE

    def second_wins(self, lo, lo2) -> bool:
        """Does the LO from both kinds of hypotheses beat the first one?  "count": lower MSAC cost;
        "profile": higher profile support (the two costs are at different scales), ties by MSAC cost."""
        if not self.profile_rule:
            return bool(lo2.cost < lo.cost)
        a, b = self.diagnostics["lo_profile_support"], self.profile_support(lo2)
        self.diagnostics["two_point_profile_support"] = b
        return bool(b > a or (b == a and lo2.cost < lo.cost))

    def local_optimisation(self, R, t, anchors, scores, timings):
        """Section 3.3: the LO from the best distinct hypotheses, then, where its support is low, again with the
        two-point hypotheses; returns (best R, best t, and the hypotheses R, t, scores the runner-up reads)."""
        problem, options, fr, diagnostics = self.problem, self.options, self.fr, self.diagnostics
        residuals = (NormalGatedResiduals(problem.p, problem.q, fr.normals_p, fr.normals_q, self.cos_min,
                                          problem.threshold if options.support == "normals-profile" else None)
                     if options.support != "distance" else None)  # the LO's inlier sets and costs alike
        # the gates count normal-consistent inliers then: scaled by the share of true ones that pass
        gate_share = 1.0 if options.support == "distance" else options.support_gate_share
        lo_options = options if gate_share == 1.0 else dataclasses.replace(
            options, lo_anchored_below=options.lo_anchored_below * gate_share)

        def lo_from(R, t, anchors, scores):
            return multi_start_local_optimisation(R, t, scores.support, scores.best, problem.p, problem.q,
                                                  fr.normals_q, problem.threshold, self.weights, lo_options,
                                                  problem.seed, anchors=anchors, normals_p=fr.normals_p,
                                                  residuals=residuals)

        with timed(timings, "local_optimisation"):
            lo, lo_diag = lo_from(R, t, anchors, scores)
        if options.two_point != "off" and self.two_point_wanted(lo, gate_share):
            with timed(timings, "two_point"):  # the LO again, its starts now from both kinds of hypotheses
                R, t, anchors, scores = self.with_two_point(R, t, anchors, scores)
                if self.profile_rule:  # the second LO's starts and costs by the support profile
                    residuals = NormalGatedResiduals(problem.p, problem.q, fr.normals_p, fr.normals_q, None,
                                                     problem.threshold)
                lo2, lo2_diag = lo_from(R, t, anchors, scores)
                diagnostics["two_point_used"] = self.second_wins(lo, lo2)
                if diagnostics["two_point_used"]:
                    lo, lo_diag = lo2, lo2_diag
        best_R, best_t = lo.R, lo.t
        diagnostics.update(lo_diag)
        if options.support != "distance" and options.support_polish:
            best_R, best_t, diagnostics["support_polished"] = distance_polish(
                best_R, best_t, problem.p, problem.q, fr.normals_p, fr.normals_q, problem.threshold, self.weights,
                cos_min=self.cos_min, profile=options.support == "normals-profile")
        return best_R, best_t, R, t, scores

def two_point_hypotheses(problem: Problem, fr: PatchFrames, degenerate, anchors, support, options: QRegOptions):
    """Two-correspondence poses of oriented points (``QRegOptions.two_point``), ~linear in K.

    Pairs: "neighbours": each ``degenerate`` (K,) bool match (its patch has two nearly equal eigenvalues, so no
    one-point pose) with its ``two_point_neighbours`` nearest matched source points farther than
    ``TWO_POINT_MIN_LENGTH`` thresholds; "anchors": the first ``two_point_anchors`` distinct correspondences of
    the one-point hypotheses in support order (``anchors`` (H,), ``support`` (H,)), each with every other match.
    Only pairs and normal sign patterns that pass :func:`qreg3d.core.hypotheses.oriented_pair_consistency` (quadric
    normals) become hypotheses.  Returns R (H2, 3, 3), t (H2, 3), pairs (H2, 2) int64 (source -> target poses).
    """
    p, q, tau, K = problem.p, problem.q, problem.threshold, len(problem.p)
    min_length = TWO_POINT_MIN_LENGTH * tau
    tests = dict(min_length=min_length, angle_tol=TWO_POINT_ANGLE_TOL)  # core.hypotheses.oriented_pair_consistency
    pairs, cols = [np.empty((0, 2), np.int64)], [np.empty(0, np.int64)]
    if options.two_point in ("neighbours", "both") and degenerate.any() and options.two_point_neighbours > 0:
        centres = np.flatnonzero(degenerate)
        dist, idx = cKDTree(p).query(p[centres], k=min(TWO_POINT_QUERY, K))
        dist, idx = dist.reshape(len(centres), -1), idx.reshape(len(centres), -1)
        far = dist > min_length
        # the first m neighbours beyond the minimum length (kd-tree order: ascending distance)
        keep = far & (np.cumsum(far, axis=1) <= options.two_point_neighbours)
        rows, cols_n = np.nonzero(keep)
        found = np.stack([centres[rows], idx[rows, cols_n]], axis=1).astype(np.int64)
        rows, c = np.nonzero(kernels.oriented_pair_consistency(p, q, fr.normals_p, fr.normals_q, found, tau,
                                                               **tests))
        pairs.append(found[rows]), cols.append(c)
    if options.two_point in ("anchors", "both") and options.two_point_anchors > 0:
        order = anchors[np.lexsort((np.arange(len(support)), -support))]
        first = np.sort(np.unique(order, return_index=True)[1])[:options.two_point_anchors]
        # compiled: the length consistency (cheap, rejects most pairs), then the normal tests on the survivors
        found, c = kernels.oriented_anchor_pairs(p, q, fr.normals_p, fr.normals_q, order[first], tau, **tests)
        pairs.append(found), cols.append(c)
    pairs, cols = np.concatenate(pairs), np.concatenate(cols)
    R, t = hypotheses_from_oriented_pairs(p, q, fr.normals_p, fr.normals_q, pairs, PAIR_SIGNS[cols])
    return R, t, pairs


def merge_scores(a: Scores, b: Scores) -> Scores:
    """Scores of hypotheses ``a`` then ``b`` (scored separately on the same matches): the best is chosen as
    :func:`qreg3d.core.scoring.score_hypotheses` does (support, then truncated cost, then index)."""
    sa, sb = a.support[a.best], b.support[b.best]
    take_b = sb > sa or (sb == sa and b.best_cost < a.best_cost)
    return Scores(support=np.concatenate([a.support, b.support]), best=len(a.support) + b.best if take_b else a.best,
                  best_cost=b.best_cost if take_b else a.best_cost, exact=np.concatenate([a.exact, b.exact]))

__all__ = ["DEFAULT_SPECTRUM_TOL", "FIT_CHUNK", "FRAME_KINDS", "PatchFrames", "QReg", "QRegOptions", "SUPPORT_MODES",
           "TWO_POINT_ANGLE_TOL", "TWO_POINT_MIN_LENGTH", "TWO_POINT_MODES", "TWO_POINT_QUERY",
           "correspondence_frames", "merge_scores", "two_point_hypotheses"]
