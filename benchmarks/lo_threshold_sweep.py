"""Registered pairs (of the 19 real 3DMatch/3DLoMatch pairs) vs inlier threshold and LO start count.

GT matches + random outliers, K = 5000 at a low inlier ratio; RR criterion: GT-correspondence RMSE < 0.2 m.
Used to choose the default threshold rule and ``lo_candidates`` (docs/design.md).

    python benchmarks/lo_threshold_sweep.py [--ratio 0.005] [--thresholds 0.0475,0.06,0.075,0.1] [--starts 1,20]
"""
from __future__ import annotations

import argparse

from _common import markdown_table, require_data

import qreg3d
from qreg3d.data.correspondences import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.lab.metrics import pose_errors


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratio", type=float, default=0.005)
    ap.add_argument("--K", type=int, default=5000)
    ap.add_argument("--thresholds", default="0.0475,0.06,0.075,0.1")
    ap.add_argument("--starts", default="1,20")
    args = ap.parse_args()
    pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)
    corrs = [correspondences_from_ground_truth(p.source, p.target, p.transformation, args.K, args.ratio, seed=i,
                                               match_radius=0.025)[0] for i, p in enumerate(pairs)]
    rows = []
    for starts in map(int, args.starts.split(",")):
        for thr in map(float, args.thresholds.split(",")):
            ok = 0
            for i, (p, c) in enumerate(zip(pairs, corrs)):
                r = qreg3d.register(p.source, p.target, c, inlier_threshold=thr, seed=i, lo_candidates=starts)
                ok += pose_errors(r.transformation, p.transformation, p.source)["rmse"] < 0.2
            rows.append([starts, f"{100 * thr:g}", f"{ok}/{len(pairs)}"])
    print(f"qreg, K={args.K}, inlier ratio {100 * args.ratio:g} %\n")
    print(markdown_table(["LO starts", "threshold cm", "registered"], rows))


if __name__ == "__main__":
    main()
