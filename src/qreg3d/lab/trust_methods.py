"""The trust suite for every estimator's pose, outdoors and on self-similar scenes (issue 23).

Cases (:class:`qreg3d.lab.trust_suite.TrustCase`), split by scene into "tune", "test" and "held-out":

* self-similar synthetic scenes (:mod:`qreg3d.data.scenes_selfsimilar`: corridor, road with repeated poles,
  tunnel, one plane, two parallel walls, a closed room), seeds 0 / 1 / 2 -> tune / test / held-out, each with
  GT + random outlier matches (2 %, K = 2000) and FPFH matches (voxel 0.25 m);
* the shared KITTI scans with FPFH matches at two voxels and keypoint caps (0.6 m / 5000, 1.0 m / 1000):
  00/0-1 tune, 00/0-3 test, 00/1-3 held-out; the fast_gicp pair (voxels 0.3, 0.5 m) held-out; the matches and
  the clouds (downsampled at voxel / 2) are what ``register_clouds`` registers.

A pose is correct when it is within the result's tolerance (``RegistrationResult.tolerance``, default 5 deg and
2 inlier thresholds): rotation error and the displacement of the source centroid, which do not depend on where
the clouds sit.  Used by ``benchmarks/trust_methods.py``.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from ..api import register
from ..geometry import rotation_error_deg
from ..preprocess import median_spacing
from .trust_suite import TrustCase, _fpfh_matches, _gt_matches

__all__ = ["SUITE_METHODS", "build_method_cases", "run_method_case", "within_tolerance"]

SUITE_METHODS = ("qreg", "q", "rl", "ransac-1k", "ransac-50k", "sc2pcr", "wk", "open3d-ransac-50k", "kiss-matcher",
                 "lgr")
SPLITS = ("tune", "test", "held-out")


def _self_similar_cases(kinds, seeds, with_fpfh):
    from ..data.scenes_selfsimilar import self_similar_pair

    out = []
    for split, seed in zip(SPLITS, seeds):
        for kind in kinds:
            pr = self_similar_pair(kind, seed)
            radius = 1.5 * median_spacing(pr.target)
            made = [("gt-2%", lambda: _gt_matches(pr.source, pr.target, pr.transformation, 2000, 0.02, seed, radius))]
            if with_fpfh and importlib.util.find_spec("open3d") is not None:  # FPFH needs Open3D
                made.append(("fpfh", lambda: _fpfh_matches(pr.source, pr.target, 0.25)))
            for suffix, make in made:
                try:
                    p, q = make()
                except ValueError:  # too few points, too little overlap
                    continue
                out.append(TrustCase(f"self-similar/{pr.name}/{suffix}", f"self-similar-{kind}", split, pr.source,
                                     pr.target, p, q, pr.transformation))
    return out


def _fpfh_case(name, group, split, src, tgt, T, voxel, cap):
    """FPFH matches as ``register_clouds`` makes them: the surfaces (and the default threshold) come from the
    clouds downsampled at voxel / 2, not from the raw scans."""
    from ..frontend.clouds import match_clouds

    m = match_clouds(src, tgt, voxel, max_keypoints=cap)
    return TrustCase(name, group, split, m.dense_source, m.dense_target, m.p, m.q, T,
                     info={"voxel": voxel, "cap": cap})


def _lidar_cases(root: Path):
    out = []
    if (root / "kitti").is_dir():
        from ..data.kitti import load_kitti_scans

        for split, pr in zip(SPLITS, load_kitti_scans(root / "kitti")):
            for voxel, cap in ((0.6, 5000), (1.0, 1000)):
                out.append(_fpfh_case(f"kitti/{pr.name}/fpfh-{voxel}-{cap}", "kitti-fpfh", split, pr.source,
                                      pr.target, pr.transformation, voxel, cap))
    gicp = root / "lidar_fast_gicp"
    if gicp.is_dir():
        from ..data.io import read_points, read_transform

        src, tgt = read_points(gicp / "251371071.pcd"), read_points(gicp / "251370668.pcd")
        T = read_transform(gicp / "relative.txt")
        for voxel in (0.3, 0.5):
            out.append(_fpfh_case(f"fast_gicp/fpfh-{voxel}", "fast_gicp-fpfh", "held-out", src, tgt, T, voxel, 5000))
    return out


def build_method_cases(data_root=None, *, kinds=("corridor", "road", "tunnel", "plane", "walls", "room"),
                       seeds=(0, 1, 2), with_fpfh: bool = True) -> list[TrustCase]:
    """The suite; ``data_root`` None: the self-similar synthetic cases only."""
    cases = _self_similar_cases(kinds, seeds, with_fpfh)
    if data_root is not None and with_fpfh and importlib.util.find_spec("open3d") is not None:  # FPFH needs Open3D
        cases += _lidar_cases(Path(data_root))
    return cases


def within_tolerance(case: TrustCase, T: np.ndarray, tolerance) -> bool:
    """Rotation error <= tolerance[0] degrees and the source centroid moved <= tolerance[1] from where the GT puts
    it; False when the case has no correct pose."""
    if case.transformation is None:
        return False
    G, c = case.transformation, case.source.mean(axis=0)
    shift = np.linalg.norm((T[:3, :3] - G[:3, :3]) @ c + T[:3, 3] - G[:3, 3])
    return bool(rotation_error_deg(T[:3, :3], G[:3, :3]) <= tolerance[0] and shift <= tolerance[1])


def run_method_case(case: TrustCase, method: str) -> dict | None:
    """Register ``case`` with ``method`` (default threshold and tolerance); None when the method cannot run on it
    (an extra not installed, or inputs it needs, e.g. lgr's patch groups)."""
    try:
        res = register(case.source, case.target, (case.p, case.q), method=method)
    except (ImportError, ValueError, TypeError) as e:
        return None if ("needs" in str(e) or isinstance(e, ImportError)) else {"error": str(e)}
    return {"name": case.name, "group": case.group, "split": case.split, "method": method,
            "correct": within_tolerance(case, res.transformation, res.tolerance), "confidence": res.confidence,
            "reliable": res.reliable, "message": res.message, "K": len(case.p),
            "inlier_ratio": res.fitness, "trust_time": res.timings["trust"], "total_time": res.timings["total"]}
