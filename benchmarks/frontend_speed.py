"""Front-end speed of ``register_clouds``: median seconds per stage and registration recall on the shared raw scans,
for the code on the path and (``--baseline SRC``) an older checkout run in a subprocess in the same run.

Pairs: the 19 shared 3DMatch / 3DLoMatch pairs (raw fragments, ``voxel_size=0.05``; FPFH and the learned matcher)
and the 3 shared KITTI pairs (raw scans, ``voxel_size=0.3``; FPFH).  Stages: "front end" and "total" are
``register_clouds``' own timings; the breakdown columns time the front end's pieces again on the same pair
(FPFH: the descriptors of both clouds, then the feature-space matching ``match_features``; learned: the fixed
geometry of both clouds (kNN, normals, point-pair features, FPFH histograms), the network ``describe``, the
dual-softmax ``match``).  RR: 3DMatch, RMSE of the GT correspondences (2.5 cm source points with a GT neighbour
within 3.75 cm) < 0.2 m; KITTI, RRE < 5 deg and RTE < 2 m.  "same matches" / "same poses": pairs whose front-end
matches (coordinates and scores of ``fpfh_correspondences`` / ``learned_correspondences``, bit for bit) / whose
``register_clouds`` pose are identical to the first row's.

    python benchmarks/frontend_speed.py --baseline /work/baseline/src          # old and new, one table, setting
                                                                               # by setting (same machine load)
    python benchmarks/frontend_speed.py --save new.json                        # the code on the path only
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import qreg3d
from qreg3d.lab.metrics import correspondence_rmse, gt_correspondence_mask, rotation_error  # also in the baseline
from qreg3d.preprocess import voxel_downsample


# Not benchmarks/_common.py: this file also runs the baseline checkout, whose package lacks what _common imports.
DATA = Path(os.environ.get("QREG3D_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def require_data(sub: str) -> Path:
    if not (DATA / sub).exists():
        sys.exit(f"{DATA / sub} not found: set QREG3D_DATA to the folder holding the shared data")
    return DATA / sub


def markdown_table(header, rows) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


SETTINGS = ("3dmatch fpfh", "3dmatch learned", "kitti fpfh")


def _pairs(limit, only=SETTINGS):
    from qreg3d.data.kitti import load_kitti
    from qreg3d.data.threedmatch import load_fragment_pairs

    threedmatch = load_fragment_pairs(require_data("3dmatch"), voxel_size=None)[:limit]
    kitti = load_kitti(require_data("kitti"), voxel_size=0)[:limit]
    return [(d, f, v, pairs) for d, f, v, pairs in [("3dmatch", "fpfh", 0.05, threedmatch),
                                                    ("3dmatch", "learned", 0.05, threedmatch),
                                                    ("kitti", "fpfh", 0.3, kitti)] if f"{d} {f}" in only]


def _registered(dataset, T, pr) -> bool:
    T_gt = pr.transformation
    if dataset == "kitti":
        return bool(rotation_error(T[:3, :3], T_gt[:3, :3]) < 5 and np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 2)
    src, tgt = voxel_downsample(pr.source, 0.025), voxel_downsample(pr.target, 0.025)
    return correspondence_rmse(T, T_gt, src[gt_correspondence_mask(src, tgt, T_gt, 0.0375)]) < 0.2


def _breakdown(features, pr, voxel, model):
    """Seconds of the front end's pieces on one pair (the same calls in the old and the new code)."""
    import inspect

    from qreg3d import frontend as feats

    if features == "fpfh":
        (s, t), _ = _timed(feats.feature_points, pr.source, pr.target, voxel, 10, "FPFH")
        # the keypoint cap where this code has one (qreg3d.frontend.MAX_KEYPOINTS)
        cap = getattr(feats, "MAX_KEYPOINTS", None)
        keep = [feats.keypoint_subset(len(c), cap) if cap else None for c in (s, t)]
        (fs, ft), t_desc = _timed(lambda: [feats.fpfh(c, voxel) if k is None else feats.fpfh(c, voxel, indices=k)
                                           for c, k in zip((s, t), keep)])
        _, t_match = _timed(feats.match_features, fs, ft, mutual=True)
        return {"descriptors": t_desc, "matching": t_match}
    import torch

    from qreg3d.frontend.learned import inference

    s, t = feats.feature_points(pr.source, pr.target, voxel, 33, "the learned matcher")
    soft = inspect.signature(model.match).parameters["target_points"].default is not None  # inference needs none
    # the learned keypoint cap where this code has one (qreg3d.frontend.learned.MAX_KEYPOINTS)
    cap = getattr(inference, "MAX_KEYPOINTS", None)
    keep = [feats.keypoint_subset(len(c), cap) if cap else None for c in (s, t)]
    with torch.no_grad():
        (gs, gt), t_geo = _timed(lambda: [model.geometry(c, voxel) if k is None else model.geometry(c, voxel, k)
                                          for c, k in zip((s, t), keep)])
        (fs, ft), t_net = _timed(lambda: (model.describe(gs), model.describe(gt)))
        _, t_match = _timed(model.match, fs, ft, *([torch.as_tensor(t, dtype=fs.dtype)] if soft else []))
    return {"geometry": t_geo, "network": t_net, "matching": t_match}


def _matches_digest(features, pr, voxel, model) -> str:
    """sha1 of the front end's matched coordinates and scores (the functions both the old and the new code have)."""
    import hashlib

    if features == "fpfh":
        from qreg3d.frontend import fpfh_correspondences
        s, t, c, scores = fpfh_correspondences(pr.source, pr.target, voxel)
    else:
        from qreg3d.frontend.learned import learned_correspondences
        s, t, c, scores = learned_correspondences(pr.source, pr.target, voxel, model=model)
    return hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes()
                                 for a in (s[c[:, 0]], t[c[:, 1]], scores))).hexdigest()


def run(limit, only=SETTINGS) -> dict:
    """{setting: {"times": {stage: [s per pair]}, "registered": [bool], "poses": [4x4 lists]}}."""
    model = None
    out = {}
    for dataset, features, voxel, pairs in _pairs(limit, only):
        if features == "learned":
            import torch

            from qreg3d.frontend.learned import load_matcher
            torch.set_num_threads(int(os.environ.get("QREG3D_TORCH_THREADS", torch.get_num_threads())))
            model = load_matcher()
        qreg3d.register_clouds(pairs[0].source, pairs[0].target, voxel_size=voxel, features=features)  # warm-up
        rec = {"times": {}, "registered": [], "poses": [], "matches": []}
        for pr in pairs:
            res = qreg3d.register_clouds(pr.source, pr.target, voxel_size=voxel, features=features)
            stages = {"front end": res.timings["features"], "total": res.timings["total"],
                      **_breakdown(features, pr, voxel, model)}
            for k, v in stages.items():
                rec["times"].setdefault(k, []).append(v)
            rec["matches"].append(_matches_digest(features, pr, voxel, model))
            rec["registered"].append(_registered(dataset, res.transformation, pr))
            rec["poses"].append(res.transformation.tolist())
            print(f"{dataset} {features} {pr.name}: {stages['front end']:.3f} s front end", file=sys.stderr)
        out[f"{dataset} {features} ({voxel:g})"] = rec
    return out


def table(results: dict) -> str:
    """results: {label: run()}; one row per (setting, label)."""
    stages = ["front end", "total", "descriptors", "geometry", "network", "matching"]
    labels = list(results)
    rows = []
    for setting in results[labels[-1]]:
        for label in labels:
            rec = results[label].get(setting)
            if rec is None:
                continue
            ref = results[labels[0]][setting]
            same = [sum(a == b for a, b in zip(rec[key], ref[key])) for key in ("matches", "poses")]
            rows.append([setting, label, len(rec["poses"])]
                        + [f"{statistics.median(rec['times'][s]):.3f}" if s in rec["times"] else "-" for s in stages]
                        + [f"{100 * np.mean(rec['registered']):.1f}"] + [f"{n}/{len(ref['poses'])}" for n in same])
    return markdown_table(["setting", "code", "pairs"] + [f"{s} s" for s in stages]
                          + ["RR %", "same matches", "same poses"], rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="src folder of an older checkout (e.g. /work/baseline/src), run first")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs of each dataset")
    ap.add_argument("--save", help="write this code's results (.json)")
    ap.add_argument("--only", action="append", choices=SETTINGS, help="only this setting (repeatable)")
    args = ap.parse_args()
    only = tuple(args.only or SETTINGS)
    results = {}
    t0 = time.perf_counter()
    if args.baseline:  # setting by setting, the baseline then this checkout: both see the same machine load
        label = f"baseline ({args.baseline})"
        results[label], results["this checkout"] = {}, {}
        env = dict(os.environ, PYTHONPATH=str(Path(args.baseline).resolve()))
        for setting in only:
            old = (Path(args.save).with_suffix(".baseline.json") if args.save  # else scratch, not the work tree
                   else Path(tempfile.gettempdir()) / "frontend_speed.baseline.json")
            cmd = [sys.executable, __file__, "--save", str(old), "--only", setting]
            subprocess.run(cmd + (["--pairs", str(args.pairs)] if args.pairs else []), env=env, check=True)
            results[label].update(json.loads(old.read_text()))
            results["this checkout"].update(run(args.pairs, (setting,)))
    else:
        results["this checkout"] = run(args.pairs, only)
    if args.save:
        Path(args.save).write_text(json.dumps(results["this checkout"]))
    print(f"qreg3d from {Path(qreg3d.__file__).parent}; medians over pairs; {time.perf_counter() - t0:.0f} s\n")
    print(table(results))


if __name__ == "__main__":
    main()
