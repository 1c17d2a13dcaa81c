"""A small learned correspondence network ("Q-REG*" experiments, paper section 3.3).

``Matcher``: keypoints are voxel-downsampled points; each gets a rotation-INVARIANT descriptor from two
branches, concatenated, mapped by a small MLP head and L2-normalised:

- a PointNet over its k = 32 nearest keypoints: point-pair features relative to the keypoint (distance,
  |n_i . d|, the absolute cosines between the keypoint normal n_i, the neighbour normal n_j and the offset
  direction; PCA normals, sign invariant through absolute values; distances in units of the keypoint voxel),
  a shared MLP, max pooled, then a second such layer over the same neighbourhood that also sees the
  neighbours' first-layer features (a two-ring receptive field);
- an MLP over multi-scale FPFH histograms (Open3D; radii ``fpfh_scales`` x voxel, default 3, 5, 8), each
  33-bin histogram scaled to sum 1 per block and square-rooted (Hellinger embedding), computed with normals
  oriented by local curvature (:func:`qreg3d.features.orient_normals_by_curvature`, 6 voxels) so that they
  are rotation invariant.  The histograms reach further (40 cm) than the rings (about 30 cm), which matters
  on partial scans.  Measured on the 9 held-out pairs before any learning (mutual-NN IR): FPFH at 5 voxels
  2.7 %, these three scales 3.1 %, the same with oriented normals 6.0 % (docs/design.md).  Matching head: similarity matrix,
dual-softmax with a learnable temperature, a soft target coordinate per source keypoint (row-softmax-weighted
average of the target keypoints) and a confidence in (0, 1) (calibrated max of the dual-softmax row).

Losses (:func:`matcher_losses`): cross-entropy of the dual-softmax against the ground-truth positives
(target keypoints within 1.5 voxels of the GT-transformed source keypoint; keypoints without a positive are
ignored), a BCE of the confidence against "the argmax match is correct", and optionally the pose loss L_pose
(eq. 9-10) through the differentiable one-point solver of :mod:`qreg3d.torch`.

Inference: :func:`learned_correspondences` (same contract as ``qreg3d.features.fpfh_correspondences``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import nn


CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "matcher_qreg.pt"
NUM_PPF = 5
FPFH_BINS = 33
DEFAULT_FPFH_SCALES = (3.0, 5.0, 8.0)
ORIENT_RADIUS = 6.0  # voxels: normals oriented by curvature within 30 cm at the 5 cm keypoint voxel

__all__ = ["Matcher", "Geometry", "geometry", "point_pair_features", "pca_normals", "matcher_losses",
           "pose_loss_term", "load_matcher", "learned_correspondences", "match"]


# ----------------------------------------------------------------------------- geometry (numpy, fixed)
def pca_normals(points: np.ndarray, k: int = 16, tree: cKDTree | None = None) -> np.ndarray:
    """(N, 3) unit normals: eigenvector of the smallest eigenvalue of each point's k-NN covariance (sign arbitrary)."""
    tree = cKDTree(points) if tree is None else tree
    _, idx = tree.query(points, k=min(k, len(points)))
    patches = points[idx] - points[idx].mean(1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", patches, patches))
    return vecs[:, :, 0]


def point_pair_features(points, normals, idx, unit: float) -> np.ndarray:
    """(N, k, 5) rotation- and normal-sign-invariant features of each point's neighbours idx (N, k).

    Per neighbour j of keypoint i, with d = p_j - p_i, u = d / |d|:
    |d| / unit, |n_i . d| / unit, |n_i . u|, |n_j . u|, |n_i . n_j|.
    """
    d = points[idx] - points[:, None, :]
    dist = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(dist, 1e-12)[..., None]
    ni, nj = normals[:, None, :], normals[idx]
    return np.stack([dist / unit, np.abs((ni * d).sum(-1)) / unit, np.abs((ni * u).sum(-1)),
                     np.abs((nj * u).sum(-1)), np.abs((ni * nj).sum(-1))], axis=-1)


def fpfh_histograms(points: np.ndarray, unit: float, scales=DEFAULT_FPFH_SCALES) -> np.ndarray:
    """(N, 33 * len(scales)) Hellinger-embedded FPFH of ``points`` at radii ``scales`` x ``unit`` (Open3D).

    Each of FPFH's three 11-bin blocks sums to 100 in Open3D: scaled to 1 and square-rooted, so Euclidean
    distances between descriptors are Hellinger distances between the histograms.
    """
    from .features import fpfh

    if not len(scales):
        return np.zeros((len(points), 0))
    h = fpfh(points, unit, feature_radius=[s * unit for s in scales], orient_radius=ORIENT_RADIUS * unit)
    return np.sqrt(np.clip(h, 0, None) / 100.0)


@dataclass
class Geometry:
    """Fixed (non-learned) inputs of one cloud: keypoints (N, 3), neighbour indices (N, k), point-pair
    features (N, k, 5), FPFH histograms (N, 33 * scales)."""

    points: np.ndarray
    idx: np.ndarray
    ppf: np.ndarray
    hist: np.ndarray


def geometry(points: np.ndarray, unit: float, k: int = 32, normal_k: int = 16,
             fpfh_scales=DEFAULT_FPFH_SCALES) -> Geometry:
    """Neighbourhoods (k nearest other keypoints), point-pair features and FPFH of keypoints ``points``."""
    points = np.asarray(points, dtype=np.float64)
    tree = cKDTree(points)
    kk = min(k + 1, len(points))
    _, idx = tree.query(points, k=kk)
    idx = idx[:, 1:]  # drop the point itself
    normals = pca_normals(points, normal_k, tree)
    return Geometry(points, idx.astype(np.int64), point_pair_features(points, normals, idx, unit),
                    fpfh_histograms(points, unit, fpfh_scales))


# ----------------------------------------------------------------------------- network
def _mlp(sizes):
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])  # no activation after the last layer


class Matcher(nn.Module):
    """Rotation-invariant keypoint descriptor + dual-softmax matching head (see the module docstring)."""

    def __init__(self, k: int = 32, hidden: int = 64, dim: int = 32, temperature: float = 0.1,
                 fpfh_scales=DEFAULT_FPFH_SCALES):
        super().__init__()
        self.k, self.hidden, self.dim = k, hidden, dim
        self.fpfh_scales = tuple(float(s) for s in fpfh_scales)
        h1 = hidden // 2  # the first ring runs on every keypoint: kept narrow (CPU training)
        self.mlp1 = _mlp([NUM_PPF, h1, h1])
        self.mlp2 = _mlp([NUM_PPF + h1, hidden, hidden])
        nh = FPFH_BINS * len(self.fpfh_scales)
        self.mlp_hist = _mlp([nh, 2 * hidden, hidden]) if nh else None
        self.head = _mlp([h1 + hidden + (hidden if nh else 0), 2 * hidden, dim])
        # Residual path: a learned linear metric on the histograms, initialised to the identity, so training
        # starts from the FPFH matcher's quality (a random head alone lost to its own input: IR 3.4 % vs 6.0 %
        # after 800 steps, docs/design.md); the learned embedding is mixed in with a learned weight.
        self.hist_proj = nn.Linear(nh, nh, bias=False) if nh else None
        if nh:
            nn.init.eye_(self.hist_proj.weight)
        self.log_mix = nn.Parameter(torch.tensor(math.log(0.5)))
        self.out_dim = dim + nh
        self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature)))
        self.score_a = nn.Parameter(torch.tensor(2.0))  # confidence = sigmoid(a * log(max P) + b)
        self.score_b = nn.Parameter(torch.tensor(2.0))

    def config(self) -> dict:
        return {"k": self.k, "hidden": self.hidden, "dim": self.dim, "fpfh_scales": list(self.fpfh_scales)}

    def geometry(self, points: np.ndarray, unit: float) -> Geometry:
        """The fixed inputs this model reads (:func:`geometry` with its k and FPFH scales)."""
        return geometry(points, unit, self.k, fpfh_scales=self.fpfh_scales)

    def describe(self, geo: Geometry, subset=None) -> torch.Tensor:
        """L2-normalised descriptors (len(subset) or N, out_dim) of the keypoints of ``geo``.

        out_dim = dim (learned embedding) + 33 * len(fpfh_scales) (learned linear metric on the histograms).
        """
        p = next(self.parameters())
        ppf = torch.as_tensor(geo.ppf, dtype=p.dtype, device=p.device)
        idx = torch.as_tensor(geo.idx, device=p.device)
        hist = torch.as_tensor(geo.hist if subset is None else geo.hist[np.asarray(subset)], dtype=p.dtype,
                               device=p.device)
        if subset is not None:  # first ring only where needed: the subset and its neighbours
            subset = np.asarray(subset)
            need, inv = np.unique(np.concatenate([subset, geo.idx[subset].ravel()]), return_inverse=True)
            h1 = F.relu(self.mlp1(ppf[torch.as_tensor(need, device=p.device)])).amax(1)
            inv = torch.as_tensor(inv, device=p.device)
            h1_self, h1_nb = h1[inv[:len(subset)]], h1[inv[len(subset):].reshape(len(subset), -1)]
            ppf = ppf[torch.as_tensor(subset, device=p.device)]
        else:
            h1 = F.relu(self.mlp1(ppf)).amax(1)  # (N, hidden / 2): one ring
            h1_self, h1_nb = h1, h1[idx]
        h2 = F.relu(self.mlp2(torch.cat([ppf, h1_nb], -1))).amax(1)  # two rings
        parts = [h1_self, h2] + ([F.relu(self.mlp_hist(hist))] if self.mlp_hist is not None else [])
        learned = F.normalize(self.head(torch.cat(parts, -1)), dim=-1)
        if self.hist_proj is None:
            return learned
        metric = F.normalize(self.hist_proj(hist), dim=-1)
        return F.normalize(torch.cat([metric, self.log_mix.exp() * learned], -1), dim=-1)

    def match(self, fs: torch.Tensor, ft: torch.Tensor, target_points: torch.Tensor) -> dict:
        """Dual-softmax matching of descriptors fs (N, D) to ft (M, D); target_points (M, 3).

        Returns dict: log_p (N, M) log dual-softmax, soft (N, 3) soft target coordinates, j (N,) argmax target,
        score (N,) confidence in (0, 1).
        """
        sim = fs @ ft.T / self.log_temperature.exp()
        log_row, log_col = F.log_softmax(sim, 1), F.log_softmax(sim, 0)
        log_p = log_row + log_col
        soft = log_row.exp() @ target_points.to(fs.dtype)
        best, j = log_p.max(1)
        score = torch.sigmoid(self.score_a * best + self.score_b)
        return {"log_p": log_p, "soft": soft, "j": j, "score": score}


# ----------------------------------------------------------------------------- losses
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
    :func:`qreg3d.torch.one_point_poses` (float64 fit; the target neighbourhood is the kNN of the soft point in
    the dense target cloud, so gradients reach the soft coordinate); eps of each pose = RMSE over the GT
    correspondences (eval_points, T_gt eval_points) (eq. 9 with exact matches, i.e. the RR metric); the best
    of the 4 signs; degenerate patches (eigen-gap <= 1e-3) get eps = gamma; then
    ``pose_loss(score, eps, gamma)`` with the target not detached.
    """
    from .torch import one_point_poses, pose_loss, pose_rmse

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
    eps = pose_rmse(R, t, ev, ev @ T[:3, :3].T + T[:3, 3]).reshape(n, -1)
    eps = torch.nan_to_num(eps, nan=gamma, posinf=gamma).amin(1)
    ok = (fs.gap > 1e-3) & (ft.gap > 1e-3) & torch.isfinite(eps)
    eps = torch.where(ok, eps, torch.full_like(eps, gamma))
    loss = pose_loss(out["score"][sel].to(torch.float64), eps, gamma, kind=kind)
    return {"pose": loss.to(out["score"].dtype), "pose_ok": float(ok.float().mean()),
            "pose_good": float((eps < gamma).float().mean())}


# ----------------------------------------------------------------------------- inference
def load_matcher(checkpoint=None) -> Matcher:
    """A :class:`Matcher` from a checkpoint (a path; None: the committed ``checkpoints/matcher_qreg.pt``).

    Accepts exported files ({"state_dict", "config"}) and trainer checkpoints ({"model", "config", ...}).
    Loaded with ``torch.load(weights_only=True)``: tensors and plain data only, nothing in the file is run;
    a file that asks for anything else raises :class:`~qreg3d.data.safe_pickle.UnsafeFileError` (a
    ValueError) naming the file and the refused global.
    """
    from .data.safe_pickle import load_torch

    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"matcher checkpoint {path} not found")
    blob = load_torch(path, "qreg3d matcher checkpoint")
    try:
        cfg = blob.get("config", {})
        model_cfg = cfg.get("model", cfg) if isinstance(cfg, dict) else {}
        model = Matcher(**{k: model_cfg[k] for k in ("k", "hidden", "dim", "fpfh_scales") if k in model_cfg})
        model.load_state_dict(blob["state_dict"] if "state_dict" in blob else blob["model"])
    except Exception as e:  # not a torch file, not a matcher, or one of another architecture
        raise ValueError(f"{path}: not a qreg3d matcher checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    return model.eval()


MAX_MATCHES = 1000


@torch.no_grad()
def match(model: Matcher, src: np.ndarray, tgt: np.ndarray, voxel_size: float, *, mutual: bool = False,
          max_matches: int | None = MAX_MATCHES):
    """Match keypoints src (N, 3), tgt (M, 3) (already downsampled at ``voxel_size``).

    Every source keypoint's best target (dual-softmax argmax; ``mutual``: only mutual ones), then the
    ``max_matches`` most confident.  The confidence decides: on the held-out pairs (an 800-step model) top-1000
    by confidence gave IR 11.3 % vs 5.6 % for all mutual matches, top-500 14.2 % (docs/design.md).

    Returns corr (K, 2) int64, scores (K,) float64, sorted by decreasing score; at most ``max_matches``.
    """
    gs, gt = model.geometry(src, voxel_size), model.geometry(tgt, voxel_size)
    fs, ft = model.describe(gs), model.describe(gt)
    out = model.match(fs, ft, torch.as_tensor(tgt, dtype=fs.dtype))
    j = out["j"]
    rows = torch.arange(len(src))
    if mutual:
        i_back = out["log_p"].argmax(0)
        keep = i_back[j] == rows
        rows, j = rows[keep], j[keep]
    score = out["score"][rows]
    order = torch.argsort(score, descending=True)[:max_matches]
    corr = torch.stack([rows[order], j[order]], 1).numpy().astype(np.int64)
    return corr, score[order].numpy().astype(np.float64)


def learned_correspondences(source, target, voxel_size: float, checkpoint=None, *, mutual: bool = False,
                            max_matches: int | None = MAX_MATCHES, model: Matcher | None = None):
    """Voxel-downsample both clouds, describe with the learned matcher and match (:func:`match`: the top
    ``max_matches`` by confidence).

    Args: source (N, 3), target (M, 3) raw clouds; voxel_size: keypoint voxel (5 cm for rooms / 3DMatch);
        checkpoint: path (None: the committed ``checkpoints/matcher_qreg.pt``); model: an already loaded one.
    Returns:
        (src_down (N', 3), tgt_down (M', 3), corr (K, 2) int64 indices into the downsampled clouds,
        scores (K,) in (0, 1)), like :func:`qreg3d.features.fpfh_correspondences`.
    """
    model = load_matcher(checkpoint) if model is None else model
    from .features import feature_points

    src, tgt = feature_points(source, target, voxel_size, 33, "the learned matcher")  # 32 neighbouring keypoints
    corr, scores = match(model, src, tgt, voxel_size, mutual=mutual, max_matches=max_matches)
    return src, tgt, corr, scores
