"""``qreg3d.register`` (correspondences -> pose) and ``qreg3d.register_clouds`` (raw scans -> pose): the whole
path in one screen each; the checks live in :mod:`qreg3d.checks`, the front end in :mod:`qreg3d.features`."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .checks import as_points, check_scores, correspondence_points, integer, real_number
from .confidence import RELIABLE_CONFIDENCE, assess_pose, match_normals
from .estimators import Problem, get_estimator
from .features import ORIENT_VOXELS, match_clouds
from .preprocess import median_spacing
from .scoring import squared_residuals

__all__ = ["THRESHOLD_SPACINGS", "RegistrationResult", "register", "register_clouds"]

THRESHOLD_SPACINGS = 5.0  # default inlier threshold = 5 x median point spacing (docs/design.md)


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of a registration, in the spirit of Open3D's ``RegistrationResult`` (read-only).

    Attributes:
        transformation: (4, 4) float64, maps source points into the target frame.
        inliers: (n,) int64 indices of the correspondences within ``inlier_threshold`` under it.
        num_inliers: n.  fitness: n / K.  inlier_rmse: RMS residual of the inliers (0 when n = 0).
        num_hypotheses: hypotheses actually scored.  timings: stage name -> seconds (incl. "total").
        method: estimator name.  inlier_threshold: the threshold used (given, or the default rule).
        confidence: calibrated probability in [0, 1] that the pose is right (:mod:`qreg3d.confidence`;
            calibration in docs/trust.md).  reliable: ``confidence >= RELIABLE_CONFIDENCE`` (0.9) and no
            concern raised by the estimator; when False, ``message`` says why.
        diagnostics: estimator-specific counts (e.g. how many correspondences each filter dropped) and
            ``"trust"``: the evidence behind ``confidence`` (:class:`qreg3d.confidence.Trust`).
    """

    transformation: np.ndarray
    inliers: np.ndarray
    num_inliers: int
    fitness: float
    inlier_rmse: float
    num_hypotheses: int
    timings: dict
    method: str
    inlier_threshold: float
    reliable: bool = True
    confidence: float = 1.0
    message: str = ""
    diagnostics: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        return (f"RegistrationResult(method={self.method!r}, fitness={self.fitness:.3f}, inliers={self.num_inliers}, "
                f"rmse={self.inlier_rmse:.4g}, reliable={self.reliable}, confidence={self.confidence:.2f})")

    @property
    def rotation(self) -> np.ndarray:
        return self.transformation[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.transformation[:3, 3]

    def to_dict(self) -> dict:
        """JSON-serialisable summary."""
        return {"method": self.method, "transformation": self.transformation.tolist(),
                "inliers": self.inliers.tolist(), "num_inliers": self.num_inliers, "fitness": self.fitness,
                "inlier_rmse": self.inlier_rmse, "num_hypotheses": self.num_hypotheses,
                "inlier_threshold": self.inlier_threshold, "reliable": self.reliable, "confidence": self.confidence,
                "message": self.message,
                "timings": self.timings, "diagnostics": self.diagnostics}


def register(source, target, correspondences, *, method: str = "qreg", scores=None, inlier_threshold=None,
             k: int = 50, seed: int = 0, refine: str | None = None, **options) -> RegistrationResult:
    """Rigid transform source -> target from putative correspondences.

    Args:
        source: (N, 3) points (numpy, torch or open3d.geometry.PointCloud).  target: (M, 3) likewise.
        correspondences: (K, 2) int (source index, target index) rows, or a pair
            ``(source_points (K, 3), target_points (K, 3))``; neighbourhoods are then taken around those
            coordinates in the full clouds.
        method: a name from :func:`qreg3d.methods`.
        scores: optional (K,) non-negative match confidences (weights and tie-breaks).
        inlier_threshold: inlier distance; default ``THRESHOLD_SPACINGS`` (5) x the larger median point
            spacing of the clouds.
        k: neighbours per local surface fit.  seed: seed of randomised steps (results are reproducible).
        refine: None (the paper's pose) or "icp": point-to-plane ICP from it (:func:`qreg3d.icp.refine_pose`).
        **options: estimator options (see ``qreg3d.estimators.ESTIMATORS[method].Options``).
    Returns:
        RegistrationResult.
    """
    start = time.perf_counter()
    _check_refine(refine)
    # 1. Check the input: the method and its options, the clouds, k, the matches, their scores, the threshold.
    estimator = get_estimator(method)
    opts = _options(estimator, method, options)
    source, target = as_points(source, "source"), as_points(target, "target")
    k, seed = _neighbours(k, source, target), integer(seed, "seed")
    p, q = correspondence_points(correspondences, source, target)
    if len(p) < estimator.min_correspondences:
        raise ValueError(f"method {method!r} needs at least {estimator.min_correspondences} correspondences, "
                         f"got {len(p)}")
    scores = check_scores(scores, len(p))
    # sliding-midpoint trees: half the build time of the default balanced ones, the same exact queries (docs/speed.md)
    trees = [cKDTree(x, balanced_tree=False, compact_nodes=False) for x in (source, target)]
    threshold = _inlier_threshold(inlier_threshold, source, target, trees)
    # 2. One Problem (keywords only) holds the checked input and the kd-trees built once.
    problem = Problem(source=source, target=target, p=p, q=q, scores=scores, threshold=threshold,
                      k=k, seed=seed, source_tree=trees[0], target_tree=trees[1])
    # 3. Estimate the pose with the chosen method.
    est = estimator.estimate(problem, opts)
    # 4. Score it: inliers and their RMS residual under the pose, at the threshold.
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = est.R, est.t
    if refine == "icp":  # 4b. the fine step (T in place); trust (step 5) stays that of the Q-REG pose it refines
        _refine_icp(est, source, target, T, threshold)
    r2 = squared_residuals(T[:3, :3], T[:3, 3], p, q)
    inliers = np.flatnonzero(r2 < threshold**2).astype(np.int64)
    # 5. Assess trust: a-contrario support test + margin over the best disagreeing hypothesis -> calibrated
    #    confidence (docs/trust.md); an estimator's own concern (est.message) makes the pose unreliable.
    t_trust = time.perf_counter()
    trust = assess_pose(est.R, est.t, p, q, threshold, num_tests=max(est.num_hypotheses, 1),
                        normals_p=match_normals(problem, "source"), normals_q=match_normals(problem, "target"),
                        support=est.support, runner_up=est.runner_up)
    confidence = 0.0 if est.message else trust.confidence
    reasons = [est.message] if est.message else []
    if not est.message and confidence < RELIABLE_CONFIDENCE:
        reasons.append(_low_confidence_message(trust))
    message = "; ".join(reasons)
    # 6. Build the result.
    timings = dict(est.timings, trust=time.perf_counter() - t_trust, total=time.perf_counter() - start)
    return RegistrationResult(
        transformation=T, inliers=inliers, num_inliers=len(inliers), fitness=len(inliers) / len(p),
        inlier_rmse=float(np.sqrt(r2[inliers].mean())) if len(inliers) else 0.0,
        num_hypotheses=est.num_hypotheses, timings=timings, method=method, inlier_threshold=threshold,
        reliable=not message, confidence=confidence, message=message,
        diagnostics=dict(est.diagnostics, trust=trust.to_dict()))


def _check_refine(refine) -> None:
    if refine not in (None, "icp"):
        raise ValueError(f"refine must be None or 'icp', got {refine!r}")


def _refine_icp(est, source, target, T, threshold) -> None:
    """Refine T (4, 4, in place) by :func:`qreg3d.icp.refine_pose`; its fitness, RMSE and steps go to
    ``est.diagnostics["icp"]``, its time to ``est.timings["icp"]``; inliers are then counted under the new T."""
    from .icp import refine_pose

    t0 = time.perf_counter()
    out = refine_pose(source, target, T, threshold)
    T[:] = out.transformation
    est.diagnostics["icp"] = {"fitness": out.fitness, "inlier_rmse": out.inlier_rmse,
                              "num_iterations": out.num_iterations}
    est.timings["icp"] = time.perf_counter() - t0


def _options(estimator, method: str, options: dict):
    """``estimator.Options(**options)``; TypeError naming unknown options and listing the method's own."""
    fields = {f.name for f in dataclasses.fields(estimator.Options)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise TypeError(f"method {method!r} has no option(s) {', '.join(unknown)}; "
                        f"its options are: {', '.join(sorted(fields)) or 'none'}")
    return estimator.Options(**options)


def _neighbours(k, source: np.ndarray, target: np.ndarray) -> int:
    """k as an int >= 9 (8 quadric coefficients) that both clouds can supply."""
    if integer(k, "k") < 9:
        raise ValueError(f"k must be an integer >= 9 (8 quadric coefficients), got {k!r}")
    for cloud, name in ((source, "source"), (target, "target")):
        if len(cloud) < k:
            raise ValueError(f"{name}: {len(cloud)} points are too few for k={k} neighbours")
    return int(k)


def _inlier_threshold(inlier_threshold, source, target, trees) -> float:
    """The given threshold (positive, finite) or the default: ``THRESHOLD_SPACINGS`` x the larger median spacing."""
    if inlier_threshold is None:
        inlier_threshold = THRESHOLD_SPACINGS * max(median_spacing(source, trees[0]),
                                                    median_spacing(target, trees[1]))
        if inlier_threshold <= 0:
            raise ValueError("inlier_threshold: cannot derive a default, the clouds have no distinct points "
                             "(every sampled point coincides with all its neighbours); pass inlier_threshold=")
    elif not np.isfinite(real_number(inlier_threshold, "inlier_threshold")) or inlier_threshold <= 0:
        raise ValueError(f"inlier_threshold must be a positive finite number, got {inlier_threshold!r}")
    return float(inlier_threshold)


def _low_confidence_message(trust) -> str:
    why = (f"{trust.num_inliers} inlier(s), {trust.num_spread} of them spread out, against "
           f"{trust.chance_inliers:.1f} expected by chance (log10 NFA {trust.log10_nfa:.1f})")
    if trust.margin is not None:
        why += f", {2 ** trust.margin:.2f}x the support of the best disagreeing pose"
    return f"low confidence {trust.confidence:.2f}: {why}"


def register_clouds(source, target, *, voxel_size: float, method: str = "qreg", features: str = "fpfh",
                    mutual: bool | None = None, checkpoint=None, max_keypoints: int | str | None = "auto",
                    orient_voxels: float | None = ORIENT_VOXELS,
                    **kwargs) -> RegistrationResult:
    """Two raw scans in, pose out: :func:`qreg3d.features.match_clouds` (downsample at ``voxel_size``, describe,
    match; surfaces in the clouds downsampled at ``voxel_size / 2``), then :func:`register` on the matches given
    as coordinates.  Downsampling does not move the frames, so the transform is valid for the original clouds.

    Args:
        source (N, 3), target (M, 3): raw clouds (numpy, torch or open3d).  voxel_size: feature voxel, > 0.
        features: "fpfh" (Open3D) or "learned" (the committed learned matcher, torch).
        mutual, checkpoint, max_keypoints, orient_voxels: as for :func:`~qreg3d.features.match_clouds`
            (keypoints per cloud at most, "auto": each front end's measured cap, None: all; FPFH normals oriented
            by curvature within ``ORIENT_VOXELS`` = 3 voxels, None: Open3D's signs).
        method, **kwargs: as for :func:`register` (``scores``: the FPFH match confidences; none for the
        learned matcher, whose confidences only pick its matches).
    Returns:
        RegistrationResult; ``timings["features"]``: the front end; ``diagnostics["num_matches"]``: the matches.
    """
    start = time.perf_counter()
    m = match_clouds(source, target, voxel_size, features=features, mutual=mutual, checkpoint=checkpoint,
                     max_keypoints=max_keypoints, orient_voxels=orient_voxels)
    t_features = time.perf_counter() - start
    # The learned matcher's confidences select its top matches but are NOT used as support weights: weighted,
    # a few confident wrong matches outvote the rest (held-out pairs, 3 seeds: qreg RR 44 % weighted vs 70 %
    # with plain inlier counts, the paper's scoring; benchmarks/results_learned_matcher*.md).
    default_scores = None if features == "learned" else m.scores
    res = register(m.dense_source, m.dense_target, (m.p, m.q), method=method,
                   scores=kwargs.pop("scores", default_scores), **kwargs)
    return dataclasses.replace(res, timings={"features": t_features, **res.timings,
                                             "total": time.perf_counter() - start},
                               diagnostics=dict(res.diagnostics, num_matches=len(m)))
