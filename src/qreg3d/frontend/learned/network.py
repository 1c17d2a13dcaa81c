"""The learned matcher's network: rotation-invariant keypoint descriptors + dual-softmax matching head (torch)."""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .inputs import DEFAULT_FPFH_SCALES, FPFH_BINS, NUM_PPF, Geometry, geometry

__all__ = ["Matcher"]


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

    def geometry(self, points: np.ndarray, unit: float, described=None) -> Geometry:
        """The fixed inputs this model reads (:func:`geometry` with its k and FPFH scales; ``described``: the
        keypoints :meth:`describe` will describe, None: all)."""
        return geometry(points, unit, self.k, fpfh_scales=self.fpfh_scales, described=described)

    def describe(self, geo: Geometry, subset=None) -> torch.Tensor:
        """L2-normalised descriptors (len(subset) or N, out_dim) of the keypoints of ``geo``: ``subset`` (n,)
        int, or the rows ``geo.described`` when the geometry holds only theirs (then no other subset).

        out_dim = dim (learned embedding) + 33 * len(fpfh_scales) (learned linear metric on the histograms).
        """
        if geo.described is not None:
            if subset is not None:
                raise ValueError("this Geometry holds the histograms of its described rows only: describe() them "
                                 "without a subset")
            subset, hist = geo.described, geo.hist
        else:
            hist = geo.hist if subset is None else geo.hist[np.asarray(subset)]
        p = next(self.parameters())
        ppf = torch.as_tensor(geo.ppf, dtype=p.dtype, device=p.device)
        idx = torch.as_tensor(geo.idx, device=p.device)
        hist = torch.as_tensor(hist, dtype=p.dtype, device=p.device)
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

    def match(self, fs: torch.Tensor, ft: torch.Tensor, target_points: torch.Tensor | None = None) -> dict:
        """Dual-softmax matching of descriptors fs (N, D) to ft (M, D); target_points (M, 3).

        Returns dict: log_p (N, M) log dual-softmax, soft (N, 3) soft target coordinates (None without
        ``target_points``: inference needs none, and skipping it saves an (N, M) exp and product), j (N,) argmax
        target, score (N,) confidence in (0, 1).
        """
        sim = fs @ ft.T / self.log_temperature.exp()
        log_row, log_col = F.log_softmax(sim, 1), F.log_softmax(sim, 0)
        log_p = log_row + log_col
        soft = None if target_points is None else log_row.exp() @ target_points.to(fs.dtype)
        best, j = log_p.max(1)
        score = torch.sigmoid(self.score_a * best + self.score_b)
        return {"log_p": log_p, "soft": soft, "j": j, "score": score}
