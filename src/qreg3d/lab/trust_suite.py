"""The trust suite: registration cases with known answers on which ``reliable`` and ``confidence`` are checked.

Each case is two clouds, putative matches (as coordinates) and the ground truth, or ``None`` where no correct
pose exists (random matches, a scan against an unrelated object).  Groups: the real 3DMatch / 3DLoMatch pairs of
``shared/data/3dmatch`` (FPFH matches, K = 5000 GT + random outliers at several inlier ratios, random matches),
the KITTI and bunny scans, unrelated pairs, and the built-in synthetic suites.  Split: "tune" (synthetic pairs and
the even-numbered 3DMatch pairs: the calibration is fitted on them) and "test" (the rest, reported).  With
``new_suite`` a second real-pair suite of the same kind is added as split "new" (never used for fitting): every
shared real pair registered the other way round (target onto source), with its own FPFH matches, other inlier
ratios (1 %, 0.25 %) and other random seeds.

``run_case`` registers one case, optionally after moving, rotating and scaling both clouds together, and says
whether the pose is correct.  Used by ``benchmarks/trust_suite.py`` and tests/test_trust.py.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..api import register
from ..geometry import overlap_mask, rotate_translate, rotation_error_deg
from .metrics import correspondence_rmse, translation_error
from ..preprocess import median_spacing

__all__ = ["NEW_RATIOS", "TrustCase", "build_cases", "run_case", "similarity"]

NEW_RATIOS = (0.01, 0.0025)  # inlier ratios of the "new" real-pair suite (other than the main suite's)


@dataclass
class TrustCase:
    """One registration problem of the suite.

    Attributes:
        name: unique id, e.g. "3dmatch/7-scenes-redkitchen/0-4/gt-0.3%".  group: e.g. "3dmatch-gt".
        split: "tune" or "test".  source (N, 3), target (M, 3): clouds.  p, q: (K, 3) matched coordinates.
        transformation: (4, 4) ground truth source -> target, or None when no pose is correct.
        success: ("rmse", metres) on ``eval_points`` or ("rre_rte", degrees, metres).
        eval_points: (n, 3) source points in the overlap (for the RMSE criterion).
    """

    name: str
    group: str
    split: str
    source: np.ndarray
    target: np.ndarray
    p: np.ndarray
    q: np.ndarray
    transformation: np.ndarray | None
    success: tuple = ("rmse", 0.2)
    eval_points: np.ndarray | None = None
    info: dict = field(default_factory=dict)


def similarity(seed: int, shift: float, scale: float = 1.0) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) of ``x -> s R x + t``: a random rotation and a translation of length ``shift``."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    d = rng.normal(size=3)
    return scale, R, shift * d / np.linalg.norm(d)


def _moved(x, g):
    s, R, t = g
    return rotate_translate(R, t, s * x)


def is_correct(case: TrustCase, T: np.ndarray, scale: float = 1.0) -> bool:
    """Whether T (in the case's original frame) meets the case's success criterion."""
    if case.transformation is None:
        return False
    G = case.transformation
    if case.success[0] == "rmse":
        return correspondence_rmse(T, G, case.eval_points) < case.success[1]
    return bool(rotation_error_deg(T[:3, :3], G[:3, :3]) < case.success[1]
                and translation_error(T[:3, 3], G[:3, 3]) < case.success[2])


def run_case(case: TrustCase, *, method: str = "qreg", transform=None) -> dict:
    """Register ``case`` (both clouds first mapped by ``transform`` = (s, R, t) when given) with the default
    threshold; returns the result's trust fields, whether the pose is correct and the result itself."""
    src, tgt, p, q = case.source, case.target, case.p, case.q
    if transform is not None:
        src, tgt, p, q = (_moved(x, transform) for x in (src, tgt, p, q))
    res = register(src, tgt, (p, q), method=method)
    T = res.transformation
    if transform is not None:  # back to the case's frame: T = G^-1 T' G with G = (s R, t)
        s, Rg, tg = transform
        R = Rg.T @ T[:3, :3] @ Rg
        t = Rg.T @ (T[:3, :3] @ tg + T[:3, 3] - tg) / s
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
    return {"name": case.name, "group": case.group, "split": case.split, "correct": is_correct(case, T),
            "confidence": res.confidence, "reliable": res.reliable, "num_inliers": res.num_inliers,
            "K": len(case.p), **{f"trust_{k}": v for k, v in res.diagnostics.get("trust", {}).items()},
            "message": res.message, "transformation": T, "time": res.timings["total"]}


def _random_matches(source, target, K, seed):
    rng = np.random.default_rng(seed)
    return source[rng.integers(len(source), size=K)], target[rng.integers(len(target), size=K)]


def _gt_matches(pair_source, pair_target, T, K, ratio, seed, radius):
    from ..data.correspondences import correspondences_from_ground_truth

    c, _ = correspondences_from_ground_truth(pair_source, pair_target, T, K, ratio, seed=seed, match_radius=radius)
    return pair_source[c[:, 0]], pair_target[c[:, 1]]


def _fpfh_matches(source, target, voxel):
    from ..frontend.matching import fpfh_correspondences

    s, t, c, _ = fpfh_correspondences(source, target, voxel)
    return s[c[:, 0]], t[c[:, 1]]


def _pair_cases(prefix, group_prefix, split, src, tgt, T, *, ratios, K, radius, fpfh_voxel, success, eval_radius,
                seed, random_K=2000, with_fpfh=True):
    ev = src[overlap_mask(src, tgt, T, eval_radius)]
    make = lambda suffix, group, pq, gt=T: TrustCase(  # noqa: E731
        f"{prefix}/{suffix}", f"{group_prefix}-{group}", split, src, tgt, pq[0], pq[1], gt, success, ev)
    out = []
    if with_fpfh and importlib.util.find_spec("open3d") is not None:  # FPFH cases need Open3D
        try:
            out.append(make("fpfh", "fpfh", _fpfh_matches(src, tgt, fpfh_voxel)))
        except ValueError:  # too few points for FPFH (an ImportError here is a bug: it once hid every FPFH case)
            pass
    for r in ratios:
        try:
            out.append(make(f"gt-{100 * r:g}%", "gt", _gt_matches(src, tgt, T, K, r, seed, radius)))
        except ValueError:  # too little overlap for that many true matches
            pass
    out.append(make("random", "random", _random_matches(src, tgt, random_K, seed), None))
    return out


def _synthetic_cases(synthetic, ratios, K, with_fpfh) -> list:
    from ..data import load_synthetic_indoor, load_synthetic_lidar, load_synthetic_objects

    cases = []
    for loader, voxel, succ in ((load_synthetic_indoor, 0.05, ("rmse", 0.2)),
                                (load_synthetic_objects, 0.05, ("rmse", 0.2)),
                                (load_synthetic_lidar, 0.6, ("rre_rte", 5.0, 2.0))):
        for pr in loader(limit=synthetic) if synthetic else []:
            spacing = median_spacing(pr.target)
            cases += _pair_cases(f"{pr.dataset}/{pr.name}", "synthetic", "tune", pr.source, pr.target,
                                 pr.transformation, ratios=ratios[:3], K=min(K, 3000), radius=1.5 * spacing,
                                 fpfh_voxel=voxel, success=succ, eval_radius=1.5 * spacing, seed=len(cases),
                                 with_fpfh=with_fpfh)
    return cases


def _threedmatch_cases(root, real_limit, ratios, K, with_fpfh, new_suite) -> list:
    from ..data.threedmatch import load_fragment_pairs

    cases = []
    pairs = load_fragment_pairs(root / "3dmatch", voxel_size=0.025)[:real_limit]
    for i, pr in enumerate(pairs):
        cases += _pair_cases(f"3dmatch/{pr.name}", "3dmatch", "tune" if i % 2 == 0 else "test", pr.source,
                             pr.target, pr.transformation, ratios=ratios, K=K, radius=0.025, fpfh_voxel=0.05,
                             success=("rmse", 0.2), eval_radius=0.0375, seed=i, with_fpfh=with_fpfh)
        if new_suite:
            cases += _pair_cases(f"new/3dmatch/{pr.name}-reversed", "new-3dmatch", "new", pr.target, pr.source,
                                 np.linalg.inv(pr.transformation), ratios=NEW_RATIOS, K=K, radius=0.025,
                                 fpfh_voxel=0.05, success=("rmse", 0.2), eval_radius=0.0375, seed=1000 + i,
                                 with_fpfh=with_fpfh)
    if (root / "stanford_bunny").is_dir() and with_fpfh and importlib.util.find_spec("open3d") is not None:
        # a fragment against an unrelated object
        from ..data import load_bunny

        bunny = load_bunny(root / "stanford_bunny", limit=1)[0].source
        bunny = (bunny - bunny.mean(0)) * 10.0 + pairs[0].target.mean(0)  # room-sized (~1.5 m)
        for pr in pairs[:4]:
            try:
                pq = _fpfh_matches(pr.source, bunny, 0.05)
            except ValueError:  # too few FPFH matches
                continue
            cases.append(TrustCase(f"unrelated/bunny-vs-{pr.name}", "unrelated", "test", pr.source, bunny,
                                   pq[0], pq[1], None))
    return cases


def _scan_cases(pairs, group, kw, new_kw, seed0, new_suite, with_fpfh) -> list:
    """The cases of real scan pairs (KITTI, the bunny): split "test", and reversed in split "new"."""
    cases = []
    for i, pr in enumerate(pairs):
        cases += _pair_cases(f"{group}/{pr.name}", group, "test", pr.source, pr.target, pr.transformation, seed=0,
                             with_fpfh=with_fpfh, **kw)
        if new_suite:
            cases += _pair_cases(f"new/{group}/{pr.name}-reversed", f"new-{group}", "new", pr.target, pr.source,
                                 np.linalg.inv(pr.transformation), seed=seed0 + i, with_fpfh=with_fpfh,
                                 **dict(kw, **new_kw))
    return cases


def build_cases(data_root=None, *, synthetic: int = 3, real_limit: int | None = None,
                ratios=(0.05, 0.01, 0.003, 0.002), K: int = 5000, with_fpfh: bool = True,
                new_suite: bool = False) -> list[TrustCase]:
    """The suite.  ``data_root``: the shared data folder (None: synthetic cases only); ``synthetic``: pairs
    per synthetic suite; ``real_limit``: at most this many 3DMatch pairs; ``new_suite``: also the reversed
    real pairs (split "new", see the module docstring)."""
    cases = _synthetic_cases(synthetic, ratios, K, with_fpfh)
    if data_root is None:
        return cases
    root = Path(data_root)
    if (root / "3dmatch").is_dir():
        cases += _threedmatch_cases(root, real_limit, ratios, K, with_fpfh, new_suite)
    if real_limit is None and (root / "kitti").is_dir():
        from ..data.kitti import load_kitti_scans

        kw = dict(ratios=ratios[1:], K=K, radius=0.3, fpfh_voxel=0.6, success=("rre_rte", 5.0, 2.0), eval_radius=0.45)
        cases += _scan_cases(load_kitti_scans(root / "kitti"), "kitti", kw, {"ratios": NEW_RATIOS}, 2000,
                             new_suite, with_fpfh)
    if real_limit is None and (root / "stanford_bunny").is_dir():
        from ..data import load_bunny

        kw = dict(ratios=ratios[:2], K=min(K, 2000), radius=0.003, fpfh_voxel=0.004, success=("rmse", 0.0075),
                  eval_radius=0.003)
        cases += _scan_cases(load_bunny(root / "stanford_bunny"), "bunny", kw, {"ratios": NEW_RATIOS[:1]}, 3000,
                             new_suite, with_fpfh)
    return cases
