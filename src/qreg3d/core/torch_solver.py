"""The batched, differentiable Q-REG solver and pose loss in PyTorch, for end-to-end training (paper section 3.3,
"End-to-End Training"; eq. 9-10).  Named ``torch_solver`` so that ``from qreg3d import ...`` never shadows torch.

This module only wires the array-API code of :mod:`qreg3d.core.surface`, :mod:`qreg3d.core.hypotheses` with torch
tensors, so the numpy inference path and this training path are the same math: neighbourhoods are found
once on detached float64 copies (the paper fits "only once, prior to the loss calculation"), the quadric
fit (eq. 4-7), the local frames (eq. 8) and the one-point poses (section 3.2) then run on the tensors, so
gradients reach the point coordinates (e.g. a matcher's soft target points).  The one torch-specific piece
is :func:`stable_eigh`, an eigen-decomposition with a damped backward.

Poses map source -> target: ``x -> R x + t``.  Use float64 for the fit: the normal equations of a 50-point
patch have condition numbers ~1e10 (docs/design.md, "Quadric normalisation"), so float32 frames are
noisy and exactly planar patches may give non-finite fits; ``fit_dtype=torch.float64`` runs the fit in
float64 for float32 inputs.  The core package never imports this module.
"""
from __future__ import annotations

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from ..checks import one_of
from .hypotheses import PROPER_SIGNS, hypotheses_from_frames
from .surface import Frames, fit_local_quadrics, local_frames, neighbourhoods

__all__ = ["stable_eigh", "one_point_poses", "pose_rmse", "pose_loss"]


class _StableEigh(torch.autograd.Function):
    @staticmethod
    def forward(ctx, P, eps):
        L, V = torch.linalg.eigh(P)
        ctx.save_for_backward(L, V)
        ctx.eps = eps
        return L, V

    @staticmethod
    def backward(ctx, gL, gV):
        L, V = ctx.saved_tensors
        Vt = V.mT
        d = L[..., None, :] - L[..., :, None]  # d_ij = l_j - l_i
        F = d / (d * d + ctx.eps**2)  # Lorentzian-damped 1 / (l_j - l_i); exactly 0 on the diagonal
        inner = F * (Vt @ gV) + torch.diag_embed(gL)
        gP = V @ inner @ Vt
        return 0.5 * (gP + gP.mT), None  # symmetric: P only enters through its symmetric part


def stable_eigh(P, eps: float = 1e-6):
    """``torch.linalg.eigh`` of symmetric matrices with gradients that stay finite at degeneracy.

    Forward: exactly ``torch.linalg.eigh`` (ascending eigenvalues L (..., n), eigenvectors V (..., n, n)
    as columns).  Backward: the usual ``dP = V (diag(gL) + F o (V^T gV)) V^T``, symmetrised, with the
    eigenvalue-gap factors ``1 / (l_j - l_i)`` replaced by the Lorentzian ``F_ij = (l_j - l_i) /
    ((l_j - l_i)^2 + eps^2)`` (``F_ii = 0``).

    Trade-off: for gaps ``|l_j - l_i| >> eps`` the gradient is exact up to a relative error
    ``eps^2 / gap^2``; at gap = eps it is halved; for gaps << eps the eigenvector gradient within the
    near-degenerate pair is suppressed (``F ~ gap / eps^2 -> 0``), i.e. the rotation *inside* a
    (near-)degenerate eigenspace, which is ill defined there, receives no gradient.  |F| <= 1/(2 eps), so
    gradients are bounded by ~|gV| / (2 eps) and are 0 (not NaN) at exact degeneracy (identity,
    diag(0, 0, 1)).  Eigenvalue gradients are undamped.  ``eps`` is absolute, in units of the
    eigenvalues (trace-normalised quadric spectra are O(1), see :mod:`qreg3d.core.surface`).
    Q-REG drops patches whose relative gap is below 1e-3 (section 3.2), far above eps = 1e-6, so on the
    patches it uses the damping changes gradients by < 1e-6 relative.

    Args: P (..., n, n) symmetric, float32/float64, any device.  Returns (L, V) as ``torch.linalg.eigh``.
    """
    return _StableEigh.apply(P, eps)


def _numpy64(x):
    return x.detach().to("cpu", torch.float64).numpy()


def _frames(cloud, centres, k, dtype):
    """Frames of the patches around ``centres`` (B, K, 3) in ``cloud`` (B, N, 3); flattened to B*K."""
    B, K = centres.shape[:2]
    idx = np.stack([neighbourhoods(_numpy64(cloud[b]), _numpy64(centres[b]), k)[0] for b in range(B)])
    idx = torch.as_tensor(idx, device=cloud.device)  # (B, K, k): fixed, not differentiated
    patches = cloud[torch.arange(B, device=cloud.device)[:, None, None], idx].reshape(B * K, k, 3)
    quadrics = fit_local_quadrics(patches.to(dtype), centres.reshape(B * K, 3).to(dtype))  # eq. 4-7
    return local_frames(quadrics, eigh=stable_eigh)  # eq. 8, differentiable eigh


def one_point_poses(source, target, p, q, k: int = 50, signs=PROPER_SIGNS, fit_dtype=None,
                    return_frames: bool = False):
    """One rigid pose per correspondence and sign pattern (section 3.2), differentiable in all points.

    Args:
        source: (N, 3) or (B, N, 3) source cloud.  target: (M, 3) or (B, M, 3) target cloud.
        p: (K, 3) or (B, K, 3) source points of the correspondences (usually points of ``source``).
        q: (K, 3) or (B, K, 3) target points (may be soft, e.g. softmax-weighted averages of ``target``).
            All four: torch tensors of one float dtype on one device (CPU or CUDA).  Lists of pairs of
            differing sizes are accepted too (one result per pair, in a list).
        k: neighbourhood size (paper: 50).  Neighbourhoods are kNN on detached float64 copies.
        signs: (S, 3) sign patterns (default: the four proper ones, ``PROPER_SIGNS``).
        fit_dtype: dtype of the quadric fit and frames (None: the inputs'; float64 recommended).
        return_frames: also return the source and target :class:`~qreg3d.core.surface.Frames` (fields with
            leading shape (K,) or (B, K)); e.g. ``frames.gap > 1e-3`` masks degenerate patches.
    Returns:
        R ([B,] K*S, 3, 3), t ([B,] K*S, 3) in the inputs' dtype, with ``x -> R x + t`` mapping source to
        target and ``R p + t = q`` exactly for its own correspondence; corr (K*S,) int64 numpy,
        the correspondence of each hypothesis (correspondence-major, as ``hypotheses_from_frames``).
    """
    if isinstance(source, (list, tuple)):
        return [one_point_poses(*pair, k=k, signs=signs, fit_dtype=fit_dtype, return_frames=return_frames)
                for pair in zip(source, target, p, q)]
    batched = p.ndim == 3
    if not batched:
        source, target, p, q = source[None], target[None], p[None], q[None]
    B, K = p.shape[:2]
    dtype = p.dtype if fit_dtype is None else fit_dtype
    # The array-API code creates a few constants (eye) without a device: make it the inputs' device.
    with torch.device(p.device):
        fp, fq = _frames(source, p, k, dtype), _frames(target, q, k, dtype)
        S = torch.as_tensor(np.asarray(signs), dtype=dtype, device=p.device)
        R, t, corr = hypotheses_from_frames(p.reshape(B * K, 3).to(dtype), q.reshape(B * K, 3).to(dtype),
                                            fp.axes, fq.axes, S)
    n = S.shape[0]
    lead = (B,) if batched else ()
    R, t = R.to(p.dtype).reshape(*lead, K * n, 3, 3), t.to(p.dtype).reshape(*lead, K * n, 3)
    out = (R, t, corr[: K * n])
    if return_frames:
        shape = lambda a: a.reshape(*lead, K, *a.shape[1:])  # noqa: E731
        out += tuple(Frames(*(shape(getattr(f, n_)) for n_ in ("eigenvalues", "axes", "normals", "gap")))
                     for f in (fp, fq))
    return out


def _chunk_mse(R, t, p, q, w):
    r = torch.matmul(p, R.mT) + t[:, None, :] - q  # (h, K, 3): R p_i + t - q_i
    return (r * r).sum(-1) @ w  # (h,)


def pose_rmse(R, t, p, q, weights=None, chunk: int | None = None):
    """Eq. 9: RMSE of every hypothesis over all correspondences,
    ``eps(T) = sqrt(sum_i w_i |R p_i + t - q_i|^2 / sum_i w_i)`` (unweighted: ``w_i = 1``, eq. 9 as printed).

    Args:
        R (H, 3, 3), t (H, 3): poses source -> target.  p, q: (K, 3) correspondences.
        weights: optional (K,) non-negative (differentiable, e.g. match scores).
        chunk: hypotheses per chunk (default: ~4M residual entries); each chunk is recomputed in the
            backward pass (activation checkpointing), so memory stays O(chunk * K) with gradients too.
    Returns:
        (H,) in the inputs' dtype; differentiable in R, t, p, q, weights.  Where the RMSE is exactly 0 its
        gradient (undefined: sqrt at 0) is set to 0 instead of NaN.
    """
    K = p.shape[0]
    w = torch.ones(K, dtype=p.dtype, device=p.device) if weights is None else weights.to(p.dtype)
    w = w / w.sum()
    chunk = chunk or max(1, (1 << 22) // (3 * K))
    grad = torch.is_grad_enabled() and any(x.requires_grad for x in (R, t, p, q, w))
    parts = [checkpoint(_chunk_mse, R[s:s + chunk], t[s:s + chunk], p, q, w, use_reentrant=False) if grad
             else _chunk_mse(R[s:s + chunk], t[s:s + chunk], p, q, w) for s in range(0, R.shape[0], chunk)]
    mse = torch.cat(parts) if parts else torch.zeros(0, dtype=p.dtype, device=p.device)
    return torch.sqrt(mse.clamp_min(torch.finfo(mse.dtype).tiny))


def pose_loss(scores, eps, gamma: float, kind: str = "l1", detach_target: bool = False):
    """Eq. 10, the pose-induced score loss, as its evident intent.

    As printed, ``L_pose = sum_C (1 - min(eps(T_pq), gamma) / gamma - s)`` is linear in the score s (so
    it is unbounded below as s grows) and, for the poses, minimised by making every eps >= gamma.  We read
    it as regressing each score onto the pose quality ``s* = 1 - min(eps, gamma) / gamma`` in [0, 1]
    (1: perfect pose, 0: RMSE >= gamma):

        "l1":  mean |s - s*|,   "l2": mean (s - s*)^2,
        "bce": mean -(s* log s + (1 - s*) log(1 - s)), s probabilities in (0, 1) (logs clamped at -100).

    Args:
        scores: (H,) predicted scores s, one per pose.  With the four sign patterns a correspondence has S
            poses: repeat its score (``scores.repeat_interleave(S)``) or use its best pose
            (``eps.reshape(K, S).amin(-1)``).
        eps: (H,) RMSE of each pose (:func:`pose_rmse`).  gamma: threshold > 0, in the units of the points.
        detach_target: True: s* is a constant target (gradients reach the scores only); False: gradients
            also flow through eps into the poses and the points (e.g. the matcher's soft coordinates).
    Returns: scalar loss.
    """
    one_of("pose loss kind", kind, ("l1", "l2", "bce"))
    target = 1 - torch.clamp(eps, max=gamma) / gamma
    if detach_target:
        target = target.detach()
    if kind == "l1":
        return (scores - target).abs().mean()
    if kind == "l2":
        return ((scores - target) ** 2).mean()
    log_s, log_1s = torch.log(scores).clamp_min(-100), torch.log1p(-scores).clamp_min(-100)  # "bce"
    return -(target * log_s + (1 - target) * log_1s).mean()
