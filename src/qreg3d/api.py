"""``qreg3d.register`` (correspondences -> pose) and ``qreg3d.register_clouds`` (raw scans -> pose): the whole
path in one screen each; the checks live in :mod:`qreg3d.checks`, the front end in :mod:`qreg3d.frontend.clouds`."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .checks import (NEIGHBOURS, POSITIVE, as_points, at_least, check_scores, check_threshold, correspondence_points,
                     integer, one_of)
from .core import kernels
from .core.verdict import judge
from .estimators import Problem, get_estimator
from .frontend.clouds import ORIENT_VOXELS, match_clouds
from .preprocess import median_spacing
from .core.scoring import squared_residuals

__all__ = ["THRESHOLD_SPACINGS", "RegistrationResult", "default_threshold", "register", "register_clouds"]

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
        confidence: calibrated probability in [0, 1] that the pose is right (:mod:`qreg3d.core.confidence`;
            calibration in docs/trust.md).  reliable: ``confidence >= RELIABLE_CONFIDENCE`` (0.9) and no
            concern raised by the estimator; when False, ``message`` says why.
        diagnostics: estimator-specific counts (e.g. how many correspondences each filter dropped),
            ``"trust"``: the evidence behind ``confidence`` (:mod:`qreg3d.core.verdict`) and ``"uncertainty"``:
            the weakest translation direction and its std (units of the clouds), the weakest rotation axis and
            its std (degrees), and how far the surfaces let the pose slide (:class:`~qreg3d.core.uncertainty.PoseUncertainty`).
        information: (6, 6) point-to-plane information of the overlap at the pose, parameter order
            (rx, ry, rz, tx, ty, tz) about the target origin, as Open3D's (:func:`qreg3d.core.uncertainty.pose_information`).
        covariance: (6, 6) ``sigma^2 information^-1`` (sigma^2: the residual variance), same order.
        tolerance: (degrees, translation) the question ``confidence`` answers: P(rotation error <= degrees and
            translation error <= translation).
        correspondences: ``(p (K, 3), q (K, 3))`` float64, the matched coordinates the pose was fitted on
            (source frame, target frame), in the order ``inliers`` indexes (``register_clouds``: its feature
            matches); not part of ``to_dict``.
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
    information: np.ndarray | None = None
    covariance: np.ndarray | None = None
    tolerance: tuple | None = None
    correspondences: tuple | None = field(default=None, repr=False, compare=False)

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
                "message": self.message, "tolerance": None if self.tolerance is None else list(self.tolerance),
                "information": None if self.information is None else self.information.tolist(),
                "covariance": None if self.covariance is None else self.covariance.tolist(),
                "timings": self.timings, "diagnostics": self.diagnostics}


def register(source, target, correspondences, *, method: str = "qreg", scores=None,
             inlier_threshold: float | None = None, k: int = 50, seed: int = 0, tolerance=None,
             refine: str | None = None, **options) -> RegistrationResult:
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
        tolerance: (degrees, translation) within which a pose counts as right for ``confidence``; default
            (5, 2 x the inlier threshold) (:func:`qreg3d.core.verdict.default_tolerance`, docs/trust.md).
        refine: None (the paper's pose) or "icp": point-to-plane ICP from it (:func:`qreg3d.icp.refine_pose`).
        **options: estimator options (see ``qreg3d.estimators.ESTIMATORS[method].Options``).
    Returns:
        RegistrationResult.
    """
    start = time.perf_counter()
    _check_refine(refine)
    # 1-2. Check the input once and hold it, with the kd-trees built once, in one Problem.
    estimator = get_estimator(method)
    opts = _options(estimator, method, options)
    problem = _problem(estimator, method, source, target, correspondences, scores, inlier_threshold, k, seed)
    source, target, p, q, threshold = problem.source, problem.target, problem.p, problem.q, problem.threshold
    # 3. Estimate the pose with the chosen method.
    est = estimator.estimate(problem, opts)
    # 4. Score it: inliers and their RMS residual under the pose, at the threshold.
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = est.R, est.t
    r2 = est.with_residuals(problem).squared  # once (or the estimator's own), shared with trust (step 5)
    if refine == "icp":  # 4b. the fine step (T in place); trust (step 5) stays that of the Q-REG pose it refines
        _refine_icp(est, source, target, T, threshold)
        r2 = squared_residuals(T[:3, :3], T[:3, 3], p, q)  # the refined pose's, for its inliers
    inliers = np.flatnonzero(r2 < threshold**2).astype(np.int64)
    # 5. Assess trust, the same way for every method: support test, surfaces' constraint, rival basin, mirror
    #    -> calibrated confidence (docs/trust.md); an estimator's own concern (est.message) makes it unreliable.
    warmup = est.timings.get("warmup", 0.0) + kernels.warmup()  # trust's kernels too, whatever the method
    t_trust = time.perf_counter()
    verdict = judge(problem, est, _tolerance(tolerance, threshold))
    message = "; ".join(verdict.reasons)
    # 6. Build the result.
    # "warmup" (numba's import and JIT compile / cache load, once per process) is reported apart, not in "total"
    timings = dict(est.timings, trust=time.perf_counter() - t_trust, total=time.perf_counter() - start - warmup,
                   **({"warmup": warmup} if warmup else {}))
    unc = verdict.uncertainty
    return RegistrationResult(
        transformation=T, inliers=inliers, num_inliers=len(inliers), fitness=len(inliers) / len(p),
        inlier_rmse=float(np.sqrt(r2[inliers].mean())) if len(inliers) else 0.0,
        num_hypotheses=est.num_hypotheses, timings=timings, method=method, inlier_threshold=threshold,
        reliable=verdict.reliable, confidence=verdict.confidence, message=message,
        diagnostics=dict(est.diagnostics, trust=verdict.evidence, uncertainty=unc.to_dict()),
        information=unc.information, covariance=unc.covariance, tolerance=verdict.evidence["tolerance"],
        correspondences=(p, q))


def _problem(estimator, method, source, target, correspondences, scores, inlier_threshold, k, seed) -> Problem:
    """The checked input of :func:`register` (the clouds, k, the matches, their scores, the threshold) as one
    :class:`~qreg3d.estimators.Problem` (keywords only), with the kd-trees built once."""
    source, target = as_points(source, "source"), as_points(target, "target")
    k, seed = _neighbours(k, source, target), integer(seed, "seed")
    p, q = correspondence_points(correspondences, source, target)
    at_least(f"method {method!r}", len(p), estimator.min_correspondences, "correspondences")
    scores = check_scores(scores, len(p))
    # sliding-midpoint trees: half the build time of the default balanced ones, the same exact queries (docs/speed.md)
    trees = [cKDTree(x, balanced_tree=False, compact_nodes=False) for x in (source, target)]
    threshold = _inlier_threshold(inlier_threshold, source, target, trees)
    return Problem(source=source, target=target, p=p, q=q, scores=scores, threshold=threshold,
                   k=k, seed=seed, source_tree=trees[0], target_tree=trees[1])


def _check_refine(refine) -> None:
    if refine is not None:
        one_of("refine", refine, ("icp",))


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
    NEIGHBOURS.check("k", integer(k, "k"))
    for cloud, name in ((source, "source"), (target, "target")):
        at_least(name, len(cloud), k, f"points for k={k} neighbours")
    return int(k)


def default_threshold(source: np.ndarray, target: np.ndarray, trees=(None, None)) -> float:
    """The default inlier threshold of :func:`register`: ``THRESHOLD_SPACINGS`` x the larger median point spacing
    of source (N, 3) and target (M, 3) (``trees``: their kd-trees, if built).

    Example:
        >>> import numpy as np
        >>> grid = np.stack(np.meshgrid(*[np.arange(10.0)] * 3), -1).reshape(-1, 3)  # spacing 1
        >>> default_threshold(grid, grid)
        5.0
    """
    return THRESHOLD_SPACINGS * max(median_spacing(source, trees[0]), median_spacing(target, trees[1]))


def _inlier_threshold(inlier_threshold, source, target, trees) -> float:
    """The given threshold (positive, finite) or the default: ``THRESHOLD_SPACINGS`` x the larger median spacing."""
    if inlier_threshold is None:
        inlier_threshold = default_threshold(source, target, trees)
        if inlier_threshold <= 0:
            raise ValueError("inlier_threshold: cannot derive a default, the clouds have no distinct points "
                             "(every sampled point coincides with all its neighbours); pass inlier_threshold=")
    return check_threshold(inlier_threshold, "inlier_threshold")


def _tolerance(tolerance, threshold: float):
    """None (the default rule) or a checked (degrees, translation) pair of positive finite numbers."""
    if tolerance is None:
        return None
    if not (isinstance(tolerance, (tuple, list, np.ndarray)) and len(tolerance) == 2):
        raise ValueError(f"tolerance must be (degrees, translation), two positive numbers, got {tolerance!r}")
    return tuple(float(POSITIVE.check(f"tolerance {what}", v))
                 for v, what in zip(tolerance, ("degrees", "translation")))


def register_clouds(source, target, *, voxel_size: float, method: str = "qreg", features: str = "fpfh",
                    mutual: bool | None = None, checkpoint=None, max_keypoints: int | str | None = "auto",
                    orient_voxels: float | None = ORIENT_VOXELS,
                    **kwargs) -> RegistrationResult:
    """Two raw scans in, pose out: :func:`qreg3d.frontend.clouds.match_clouds` (downsample at ``voxel_size``, describe,
    match; surfaces in the clouds downsampled at ``voxel_size / 2``), then :func:`register` on the matches given
    as coordinates.  Downsampling does not move the frames, so the transform is valid for the original clouds.

    Args:
        source (N, 3), target (M, 3): raw clouds (numpy, torch or open3d), or
            :class:`~qreg3d.frontend.clouds.PreparedCloud` (:func:`~qreg3d.frontend.clouds.prepare_cloud`, the same
            front-end settings): the same pose, without redoing a scan's own front end.  voxel_size: feature voxel.
        features: "fpfh" (Open3D) or "learned" (the committed learned matcher, torch).
        mutual, checkpoint, max_keypoints, orient_voxels: as for :func:`~qreg3d.frontend.clouds.match_clouds`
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
                                             "total": time.perf_counter() - start - res.timings.get("warmup", 0.0)},
                               diagnostics=dict(res.diagnostics, num_matches=len(m)))
