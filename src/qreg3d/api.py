"""``qreg3d.register``: input checks and dispatch to an estimator; the whole path in one screen."""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .checks import as_points, integer, real_number
from .confidence import RELIABLE_CONFIDENCE, assess_pose, match_normals
from .estimators import Problem, get_estimator
from .preprocess import median_spacing
from .scoring import squared_residuals

THRESHOLD_SPACINGS = 5.0  # default inlier threshold = 5 x median point spacing (docs/design.md)


@dataclass
class RegistrationResult:
    """Outcome of a registration, in the spirit of Open3D's ``RegistrationResult``.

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


def _correspondence_points(correspondences, source, target):
    """(p, q) coordinates (K, 3) from index pairs (K, 2) or a pair of coordinate arrays."""
    if isinstance(correspondences, (tuple, list)) and len(correspondences) == 2:
        p = as_points(correspondences[0], "correspondences[0] (source points)")
        q = as_points(correspondences[1], "correspondences[1] (target points)")
        if len(p) != len(q):
            raise ValueError(f"correspondences: {len(p)} source points but {len(q)} target points")
        return p, q
    c = np.asarray(correspondences.detach().cpu().numpy() if type(correspondences).__module__.startswith("torch")
                   else correspondences)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"correspondences: expected (K, 2) index pairs or a (source_points, target_points) "
                         f"pair, got an array of shape {c.shape}")
    if c.dtype.kind not in "iu":
        raise TypeError(f"correspondences: index pairs must be integers, got dtype {c.dtype}; "
                        f"pass (source_points, target_points) for coordinates")
    for col, cloud, side in ((0, source, "source"), (1, target, "target")):
        out = (c[:, col] < 0) | (c[:, col] >= len(cloud))
        if out.any():
            i = int(np.argmax(out))
            raise ValueError(f"correspondences: {out.sum()} {side} index(es) out of range [0, {len(cloud)}), "
                             f"first at row {i}: {c[i, col]}")
    return source[c[:, 0]], target[c[:, 1]]


def register(source, target, correspondences, *, method: str = "qreg", scores=None,
             inlier_threshold: float | None = None, k: int = 50, seed: int = 0, **options) -> RegistrationResult:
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
        **options: estimator options (see ``qreg3d.estimators.ESTIMATORS[method].Options``).
    Returns:
        RegistrationResult.
    """
    start = time.perf_counter()
    estimator = get_estimator(method)
    fields = {f.name for f in dataclasses.fields(estimator.Options)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise TypeError(f"method {method!r} has no option(s) {', '.join(unknown)}; "
                        f"its options are: {', '.join(sorted(fields)) or 'none'}")
    opts = estimator.Options(**options)

    source, target = as_points(source, "source"), as_points(target, "target")
    if integer(k, "k") < 9:
        raise ValueError(f"k must be an integer >= 9 (8 quadric coefficients), got {k!r}")
    seed = integer(seed, "seed")
    for cloud, name in ((source, "source"), (target, "target")):
        if len(cloud) < k:
            raise ValueError(f"{name}: {len(cloud)} points are too few for k={k} neighbours")
    p, q = _correspondence_points(correspondences, source, target)
    if len(p) < estimator.min_correspondences:
        raise ValueError(f"method {method!r} needs at least {estimator.min_correspondences} correspondences, "
                         f"got {len(p)}")
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64).reshape(-1) if np.ndim(scores) else None
        if scores is None or len(scores) != len(p):
            raise ValueError(f"scores: expected shape ({len(p)},), got {np.shape(scores)}")
        if not np.isfinite(scores).all() or (scores < 0).any():
            raise ValueError("scores: must be finite and non-negative")
    trees = cKDTree(source), cKDTree(target)
    if inlier_threshold is None:
        inlier_threshold = THRESHOLD_SPACINGS * max(median_spacing(source, trees[0]),
                                                    median_spacing(target, trees[1]))
        if inlier_threshold <= 0:
            raise ValueError("inlier_threshold: cannot derive a default, the clouds have no distinct points "
                             "(every sampled point coincides with all its neighbours); pass inlier_threshold=")
    elif not np.isfinite(real_number(inlier_threshold, "inlier_threshold")) or inlier_threshold <= 0:
        raise ValueError(f"inlier_threshold must be a positive finite number, got {inlier_threshold!r}")

    problem = Problem(source=source, target=target, p=p, q=q, scores=scores, threshold=float(inlier_threshold),
                      k=int(k), seed=int(seed), source_tree=trees[0], target_tree=trees[1])
    est = estimator.estimate(problem, opts)

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = est.R, est.t
    r2 = squared_residuals(est.R, est.t, p, q)
    inliers = np.flatnonzero(r2 < inlier_threshold**2).astype(np.int64)
    # Trust: a-contrario support test + margin over the best disagreeing hypothesis -> calibrated confidence.
    t_trust = time.perf_counter()
    trust = assess_pose(est.R, est.t, p, q, float(inlier_threshold), num_tests=max(est.num_hypotheses, 1),
                        normals_p=match_normals(source[problem.neighbours("source")], p),
                        normals_q=match_normals(target[problem.neighbours("target")], q),
                        support=est.support, runner_up=est.runner_up)
    confidence = 0.0 if est.message else trust.confidence
    reasons = [est.message] if est.message else []
    if not est.message and confidence < RELIABLE_CONFIDENCE:
        reasons.append(_low_confidence_message(trust))
    message = "; ".join(reasons)
    timings = dict(est.timings, trust=time.perf_counter() - t_trust, total=time.perf_counter() - start)
    return RegistrationResult(
        transformation=T, inliers=inliers, num_inliers=len(inliers), fitness=len(inliers) / len(p),
        inlier_rmse=float(np.sqrt(r2[inliers].mean())) if len(inliers) else 0.0,
        num_hypotheses=est.num_hypotheses, timings=timings, method=method,
        inlier_threshold=float(inlier_threshold), reliable=not message, confidence=confidence, message=message,
        diagnostics=dict(est.diagnostics, trust=trust.to_dict()))


def _low_confidence_message(trust) -> str:
    why = (f"{trust.num_inliers} inlier(s), {trust.num_spread} of them spread out, against "
           f"{trust.chance_inliers:.1f} expected by chance (log10 NFA {trust.log10_nfa:.1f})")
    if trust.margin is not None:
        why += f", {2 ** trust.margin:.2f}x the support of the best disagreeing pose"
    return f"low confidence {trust.confidence:.2f}: {why}"


def register_clouds(source, target, *, voxel_size: float, method: str = "qreg", features: str = "fpfh",
                    mutual: bool | None = None, checkpoint=None, **kwargs) -> RegistrationResult:
    """Two raw scans in, pose out: downsample, describe, match, register.

    FPFH descriptors (Open3D; or ``features="learned"``: the committed learned matcher, torch) are computed
    on clouds downsampled at ``voxel_size`` and matched by
    (mutual) nearest neighbours in feature space; the local surfaces are fitted in clouds downsampled at
    ``voxel_size / 2`` (the 5 cm / 2.5 cm split of benchmarks/real_pairs.py), with the matches given as
    coordinates.  Downsampling does not move the frames, so the transform is valid for the original clouds.

    Args:
        source (N, 3), target (M, 3): raw clouds (numpy, torch or open3d).  voxel_size: feature voxel, > 0.
        method, **kwargs: as for :func:`register` (``scores``: the FPFH match confidences; none for the
        learned matcher, whose confidences only pick its matches).
        mutual: keep only mutual nearest neighbours; None: True for FPFH, False for the learned matcher
        (which keeps its 1000 most confident matches instead, see :func:`qreg3d.learned.match`).
        checkpoint: ``features="learned"``: a trained model (path; None: the committed Q-REG* checkpoint).
    Returns:
        RegistrationResult; ``diagnostics["num_matches"]`` is the number of feature matches.
    """
    from . import features as feats
    from .preprocess import voxel_downsample

    if features not in ("fpfh", "learned"):
        raise ValueError(f"unknown features {features!r}; available: 'fpfh', 'learned'")
    if checkpoint is not None and features != "learned":
        raise ValueError("checkpoint= is for features='learned'")
    if not (isinstance(voxel_size, (int, float)) and np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number, got {voxel_size!r}")
    source, target = as_points(source, "source"), as_points(target, "target")
    start = time.perf_counter()
    if features == "learned":  # the committed learned matcher (needs torch and Open3D, see README)
        try:
            from .learned import learned_correspondences
        except ImportError as e:
            raise ImportError(f"features='learned' needs torch: pip install 'qreg3d[torch]' ({e})") from None

        src, tgt, corr, scores = learned_correspondences(source, target, voxel_size, checkpoint,
                                                         mutual=bool(mutual))
    else:
        src, tgt, corr, scores = feats.fpfh_correspondences(source, target, voxel_size,
                                                            mutual=True if mutual is None else mutual)
    if len(corr) < 3:
        raise ValueError(f"only {len(corr)} feature matches between the clouds at voxel_size={voxel_size}; "
                         "try a smaller voxel size or mutual=False")
    dense_s, dense_t = voxel_downsample(source, voxel_size / 2), voxel_downsample(target, voxel_size / 2)
    t_features = time.perf_counter() - start
    # The learned matcher's confidences select its top matches but are NOT used as support weights: weighted,
    # a few confident wrong matches outvote the rest (held-out pairs, 3 seeds: qreg RR 44 % weighted vs 70 %
    # with plain inlier counts, the paper's scoring; benchmarks/results_learned_matcher*.md).
    default_scores = None if features == "learned" else scores
    res = register(dense_s, dense_t, (src[corr[:, 0]], tgt[corr[:, 1]]), method=method,
                   scores=kwargs.pop("scores", default_scores), **kwargs)
    res.timings = {"features": t_features, **res.timings, "total": time.perf_counter() - start}
    res.diagnostics["num_matches"] = len(corr)
    return res
