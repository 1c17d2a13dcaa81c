"""Training losses of the learned matcher: matching cross-entropy, confidence BCE and the pose loss L_pose
(paper eq. 9-10) through the differentiable one-point solver (:mod:`qreg3d.core.torch_solver`)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ...geometry import transform_points
from ...core.torch_solver import one_point_poses, pose_loss, pose_rmse

__all__ = ["matcher_losses", "pose_loss_term"]


def matcher_losses(out: dict, positives: torch.Tensor, correct: torch.Tensor) -> dict:
    """Matching CE + confidence BCE.

    Args: out from :meth:`Matcher.match`; positives (N, M) bool GT positives (within 1.5 voxels);
        correct (N,) bool whether out["j"] is a positive.
    """
    valid = positives.any(1)
    if valid.any():
        lp = out["log_p"][valid].masked_fill(~positives[valid], -torch.inf)
        ce = -torch.logsumexp(lp, 1).mean()
    else:
        ce = out["log_p"].sum() * 0.0
    s = out["score"].clamp(1e-6, 1 - 1e-6)
    bce = F.binary_cross_entropy(s, correct.to(s.dtype))
    return {"match": ce, "conf": bce}


def pose_loss_term(out: dict, src_kp: torch.Tensor, src_dense, tgt_dense, T_gt, eval_points,
                   num: int = 128, k: int = 32, gamma: float = 0.2, kind: str = "l1", among=None) -> dict:
    """L_pose (eq. 9-10) of the ``num`` most confident source keypoints (``among``: optional (N,) bool, only
    those; e.g. the matches the ground truth calls correct, so that L_pose ranks correct matches by the
    quality of their own pose and leaves correct-vs-wrong to the confidence loss).

    One-point poses (4 sign patterns) from (source keypoint, SOFT target coordinate) through
    :func:`qreg3d.core.torch_solver.one_point_poses` (float64 fit; the target neighbourhood is the kNN of the soft point in
    the dense target cloud, so gradients reach the soft coordinate); eps of each pose = RMSE over the GT
    correspondences (eval_points, T_gt eval_points) (eq. 9 with exact matches, i.e. the RR metric); the best
    of the 4 signs; degenerate patches (eigen-gap <= 1e-3) get eps = gamma; then
    ``pose_loss(score, eps, gamma)`` with the target not detached.
    """
    score = out["score"].detach()
    if among is not None:
        score = torch.where(torch.as_tensor(among, device=score.device), score, torch.full_like(score, -1.0))
        num = min(num, int(torch.as_tensor(among).sum()))
    n = min(num, len(score))
    if n == 0:
        zero = out["score"].sum() * 0.0
        return {"pose": zero, "pose_ok": 0.0, "pose_good": 0.0}
    sel = torch.topk(score, n).indices
    p = src_kp[sel].to(torch.float64)
    q = out["soft"][sel].to(torch.float64)
    R, t, _, fs, ft = one_point_poses(src_dense, tgt_dense, p, q, k=k, fit_dtype=torch.float64,
                                      return_frames=True)
    ev = torch.as_tensor(eval_points, dtype=torch.float64)
    T = torch.as_tensor(T_gt, dtype=torch.float64)
    eps = pose_rmse(R, t, ev, transform_points(T, ev)).reshape(n, -1)
    eps = torch.nan_to_num(eps, nan=gamma, posinf=gamma).amin(1)
    ok = (fs.gap > 1e-3) & (ft.gap > 1e-3) & torch.isfinite(eps)
    eps = torch.where(ok, eps, torch.full_like(eps, gamma))
    loss = pose_loss(out["score"][sel].to(torch.float64), eps, gamma, kind=kind)
    return {"pose": loss.to(out["score"].dtype), "pose_ok": float(ok.float().mean()),
            "pose_good": float((eps < gamma).float().mean())}
