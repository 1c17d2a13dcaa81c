"""register_clouds' FPFH front end: which normal orientation and score use registers most shared pairs.

    python benchmarks/fpfh_front_end.py [--pairs N] [--part all|orientation|rules]

The 19 3DMatch / 3DLoMatch pairs of shared/data/3dmatch, fragments as stored, FPFH at 5 cm with mutual nearest
neighbours, surfaces at 2.5 cm, qreg (seed = pair index), exactly as ``register_clouds``.  Variants: Open3D's
normal signs (the PointDSC / SC2-PCR setting) or normals oriented by curvature within 3 or 5 voxels
(``descriptors.orient_normals_by_curvature``); FPFH match scores as support weights or plain counts.  RR:
GT-correspondence RMSE < 0.2 m on the 2.5 cm fragments' overlap points (protocol 3dmatch-rmse).  Also prints the
true matches (GT residual < 10 cm) per pair.  The choice it justifies: ``features.ORIENT_VOXELS`` (docs/quality.md).

``--part rules`` (issue 12, item 3): the matching rule and the FPFH voxel of ``register_clouds`` (its defaults
otherwise: curvature-oriented normals, scores as weights, surfaces at voxel / 2), on the pairs and settings of
``python benchmarks/peers.py``: the 19 shared pairs (fragments as stored, threshold 7.5 cm, protocol 3dmatch-rmse)
at 4 / 5 / 6 cm, the 3 KITTI raw scans at 0.3 m (protocol kitti), the 4 bunny pairs (2 mm clouds, protocol
3dmatch-rmse with the bunny's 7.5 mm) at 3 / 4 / 6 mm.  Rules: mutual nearest neighbours (the default),
one-way nearest neighbours, Lowe's ratio test at 0.9 on the one-way matches, mutual + ratio 0.9, and the 2
nearest target descriptors of each source keypoint (top-2) (``features.match_clouds(mutual=, ratio=, top_k=)``
then ``qreg3d.register``: what ``register_clouds`` runs); and, for
reference, mutual matching of FPFH with Open3D's normal signs (``orient_voxels=None``, register_clouds before
``ORIENT_VOXELS``).  Columns:
RR, mean inlier ratio (GT residual < 10 cm / 0.6 m / 8 mm), mean number of matches, median time of the whole
front end + registration.  ``--part all`` (default) prints both parts.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _common import markdown_table, require_data

import qreg3d
from qreg3d.lab.bench import load_3dmatch_all
from qreg3d.data import load_bunny, load_kitti
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.frontend.descriptors import feature_points, fpfh
from qreg3d.frontend import MIN_FEATURE_POINTS, match_clouds, match_features
from qreg3d.geometry import transform_points
from qreg3d.lab.metrics import PROTOCOLS, correspondence_rmse, gt_correspondence_mask
from qreg3d.preprocess import voxel_downsample

VOXEL = 0.05
VARIANTS = {"Open3D signs": None, "curvature, 3 voxels": 3 * VOXEL, "curvature, 5 voxels": 5 * VOXEL}
RULES = {"mutual": {"mutual": True}, "one-way": {"mutual": False}, "ratio 0.9": {"mutual": False, "ratio": 0.9},
         "mutual + ratio 0.9": {"mutual": True, "ratio": 0.9}, "top-2": {"mutual": False, "top_k": 2},
         "mutual, Open3D normal signs": {"mutual": True, "orient_voxels": None}}  # before ORIENT_VOXELS
# label, loader, data folder, loader keywords, protocol, inlier threshold (None: register's rule), voxels, IR radius
RULE_SETTINGS = (
    ("3DMatch raw fragments", load_3dmatch_all, "3dmatch", {"voxel_size": 0}, "3dmatch-rmse", 0.075,
     (0.04, 0.05, 0.06), 0.1),
    ("KITTI raw scans", load_kitti, "kitti", {"voxel_size": 0}, "kitti", None, (0.3,), 0.6),
    ("bunny (2 mm)", load_bunny, "stanford_bunny", {}, "3dmatch-rmse", None, (0.003, 0.004, 0.006), 0.008),
)


def orientation_table(args):
    root = require_data("3dmatch")
    raw = load_fragment_pairs(root, voxel_size=None)[:args.pairs]
    fine = load_fragment_pairs(root, voxel_size=0.025)[:args.pairs]
    ok = {(v, s): [] for v in VARIANTS for s in ("scores", "counts")}
    rows = []
    for i, (pr, f) in enumerate(zip(raw, fine)):
        points = f.source[gt_correspondence_mask(f.source, f.target, f.transformation)]
        src, tgt = feature_points(pr.source, pr.target, VOXEL, MIN_FEATURE_POINTS, "FPFH")
        dense = voxel_downsample(pr.source, VOXEL / 2), voxel_downsample(pr.target, VOXEL / 2)
        row = [pr.name]
        for v, radius in VARIANTS.items():
            corr, scores = match_features(fpfh(src, VOXEL, orient_radius=radius), fpfh(tgt, VOXEL, orient_radius=radius))
            p, q = src[corr[:, 0]], tgt[corr[:, 1]]
            true = int((np.linalg.norm(transform_points(pr.transformation, p) - q, axis=1) < 0.1).sum())
            row.append(f"{true}/{len(p)}")
            for s in ("scores", "counts"):
                res = qreg3d.register(*dense, (p, q), scores=scores if s == "scores" else None, seed=i)
                ok[(v, s)].append(correspondence_rmse(res.transformation, pr.transformation, points) < 0.2)
        rows.append(row)
    print(f"register_clouds' front end on {len(raw)} shared pairs (FPFH 5 cm, mutual, qreg); RR %\n")
    print(markdown_table(["normals", "support", "RR %", "pairs registered"],
                         [[v, s, f"{100 * np.mean(r):.1f}", sum(r)] for (v, s), r in ok.items()]))
    print("\nTrue matches (GT residual < 10 cm) / matches per pair:\n")
    print(markdown_table(["pair"] + list(VARIANTS), rows))


def rules_table(args):
    rows = []
    for label, load, folder, kw, protocol, threshold, voxels, ir_radius in RULE_SETTINGS:
        pairs = load(require_data(folder), limit=args.pairs, **kw)
        for voxel in voxels:
            for rule, options in RULES.items():
                ok, ir, num, seconds = [], [], [], []
                for i, pr in enumerate(pairs):  # pair i seeded with i, as in qreg3d bench
                    t0 = time.perf_counter()
                    m = match_clouds(pr.source, pr.target, voxel, **options)
                    res = qreg3d.register(m.dense_source, m.dense_target, (m.p, m.q), scores=m.scores, seed=i,
                                          inlier_threshold=threshold)
                    seconds.append(time.perf_counter() - t0)
                    ok.append(PROTOCOLS[protocol](res.transformation, pr)["success"])
                    residual = np.linalg.norm(transform_points(pr.transformation, m.p) - m.q, axis=1)
                    ir.append(float(np.mean(residual < ir_radius)))
                    num.append(len(m))
                rows.append([label, f"{1000 * voxel:g} mm" if voxel < 0.01 else f"{100 * voxel:g} cm", rule,
                             f"{sum(ok)}/{len(ok)}", f"{100 * np.mean(ok):.1f}", f"{100 * np.mean(ir):.1f}",
                             f"{np.mean(num):.0f}", f"{1000 * np.median(seconds):.0f}"])
    print("register_clouds' matching rule and FPFH voxel (qreg, scores as weights, surfaces at voxel / 2; "
          "the settings of benchmarks/peers.py)\n")
    print(markdown_table(["input", "FPFH voxel", "matching", "registered", "RR %", "mean IR %", "matches (mean)",
                          "time ms (median)"], rows))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs of each dataset")
    ap.add_argument("--part", choices=("all", "orientation", "rules"), default="all")
    args = ap.parse_args()
    if args.part in ("all", "orientation"):
        orientation_table(args)
    if args.part == "all":
        print()
    if args.part in ("all", "rules"):
        rules_table(args)


if __name__ == "__main__":
    main()
