"""The one trust step of :func:`qreg3d.register`: is the pose within the tolerance, and how sure are we?

It gathers the evidence for every estimator's pose alike: the a-contrario support test and its calibrated
``confidence`` (:mod:`qreg3d.core.confidence`), the surfaces' constraint on the pose
(:mod:`qreg3d.core.uncertainty`), a rival pose in another basin and a mirror fit (:mod:`qreg3d.core.degeneracy`),
and the estimator's own concern.  Each concern is one plain sentence; any concern makes the pose unreliable and
its confidence 0 (the calibration never saw such poses as correct: docs/trust.md).

Example:
    >>> import numpy as np
    >>> from qreg3d.core.verdict import default_tolerance
    >>> default_tolerance(0.1)
    (5.0, 0.2)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .confidence import RELIABLE_CONFIDENCE, assess_pose, match_normals, support_and_runner_up
from .degeneracy import (MIRROR_RATIO, RIVAL_RATIO, SLIDE_STIFFNESS, TURN_STIFFNESS, mirror_support,
                         rival_shift)
from .uncertainty import PoseUncertainty, pose_uncertainty

__all__ = ["TOLERANCE_DEGREES", "TOLERANCE_THRESHOLDS", "Verdict", "default_tolerance", "judge"]

TOLERANCE_DEGREES = 5.0  # the rotation part of the default tolerance (KITTI / 3DMatch registration recall)
TOLERANCE_THRESHOLDS = 2.0  # the translation part, in inlier thresholds (KITTI: 2.2 m ~ 2 m; docs/trust.md)


def default_tolerance(threshold: float) -> tuple[float, float]:
    """(degrees, translation) the question ``confidence`` answers by default: 5 deg and 2 inlier thresholds."""
    return TOLERANCE_DEGREES, TOLERANCE_THRESHOLDS * float(threshold)


@dataclass(frozen=True)
class Verdict:
    """confidence in [0, 1], reliable, reasons (plain sentences; empty when reliable), the evidence (JSON-able
    dict) and the :class:`~qreg3d.core.uncertainty.PoseUncertainty`."""

    confidence: float
    reliable: bool
    reasons: list
    evidence: dict = field(default_factory=dict)
    uncertainty: PoseUncertainty | None = None


def _concerns(unc: PoseUncertainty, rival, mirror, tolerance) -> list[str]:
    out = []
    if unc.translation_stiffness < SLIDE_STIFFNESS:
        out.append(f"translation along one direction undetermined (+-{unc.translation_slide:.3g} along "
                   f"{np.round(unc.weakest_translation, 2).tolist()}: the surfaces let the pose slide)")
    if unc.rotation_stiffness < TURN_STIFFNESS:
        out.append(f"rotation about one axis undetermined (+-{min(unc.rotation_slide_deg, 180):.3g} deg about "
                   f"{np.round(unc.weakest_rotation, 2).tolist()})")
    own, best, shift = rival
    if best >= max(RIVAL_RATIO * own, 3):
        out.append(f"a rival pose {np.linalg.norm(shift):.3g} away (beyond the tolerance {tolerance[1]:.3g}) has "
                   f"{100 * best / max(own, 1):.0f} % of the support ({best} vs {own} matches)")
    rigid, mirrored = mirror
    if mirrored >= MIRROR_RATIO * rigid + 5:
        out.append(f"the matches fit a mirror image better than any rigid pose ({mirrored} vs {rigid} close "
                   f"matches): is the target mirrored?")
    return out


def judge(problem, est, tolerance=None) -> Verdict:
    """The trust step for an :class:`~qreg3d.estimators.Estimate` ``est`` on a
    :class:`~qreg3d.estimators.Problem`; tolerance (degrees, translation) or None for :func:`default_tolerance`.

    Everything is read from ``est``: its pose, its residuals (``est.with_residuals``: computed once per
    registration, shared with the result's inliers) and its competing hypotheses (the runner-up support)."""
    p, q, tau = problem.p, problem.q, problem.threshold
    tolerance = default_tolerance(tau) if tolerance is None else tolerance
    res = est.with_residuals(problem)
    support = runner_up = None
    if est.hypotheses is not None:
        support, runner_up = support_and_runner_up(est.hypotheses, est.R, est.t, p, res.squared, tau)
    trust = assess_pose(est.R, est.t, p, q, tau, num_tests=max(est.num_hypotheses, 1),
                        normals_p=match_normals(problem, "source"), normals_q=match_normals(problem, "target"),
                        support=support, runner_up=runner_up, residuals=res)
    unc = pose_uncertainty(problem.source, problem.target, est.R, est.t, tau, problem.target_tree)
    # the rival search runs along the axes of the translation information (weakest first)
    w, V = np.linalg.eigh(unc.information[3:, 3:])
    rival = rival_shift(p, q, est.R, est.t, V.T, tau, tolerance[1] + tau, residuals=res)
    mirror = mirror_support(p, q, est.R, est.t, tau, r2=res.squared)
    reasons = [est.message] if est.message else []
    if not est.message and trust.confidence < RELIABLE_CONFIDENCE:  # the weakest evidence first
        reasons.append(_low_confidence_message(trust))
    concerns = _concerns(unc, rival, mirror, tolerance)
    reasons += concerns
    confidence = 0.0 if (est.message or concerns) else trust.confidence
    evidence = dict(trust.to_dict(), support=support, runner_up_support=runner_up, rival_support=rival[1],
                    rival_shift=float(np.linalg.norm(rival[2])), own_support=rival[0], mirror_close=mirror[1],
                    rigid_close=mirror[0], tolerance=[float(tolerance[0]), float(tolerance[1])])
    return Verdict(confidence=confidence, reliable=not reasons, reasons=reasons, evidence=evidence, uncertainty=unc)


def _low_confidence_message(trust) -> str:
    why = (f"{trust.num_inliers} inlier(s), {trust.num_spread} of them spread out, against "
           f"{trust.chance_inliers:.1f} expected by chance (log10 NFA {trust.log10_nfa:.1f})")
    if trust.margin is not None:
        why += f", {2 ** trust.margin:.2f}x the support of the best disagreeing pose"
    return f"low confidence {trust.confidence:.2f}: {why}"
