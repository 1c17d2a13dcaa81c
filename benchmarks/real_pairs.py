"""Q-REG vs the other estimators on the real 3DMatch / 3DLoMatch pairs of shared/data/3dmatch: a thin call of
the benchmark harness (``qreg3d bench --dataset 3dmatch-all``, docs/bench.md), one bench run per setting.

Fragments voxel-downsampled to 2.5 cm (Predator / GeoTransformer).  Correspondences:
  * gt+outliers: K ground-truth matches (GT nearest neighbour within 2.5 cm) plus random outliers, at
    several inlier ratios (bench: --correspondences gt-outliers --match-radius 0.025);
  * fpfh: Open3D FPFH at 5 cm (PointDSC / SC2-PCR settings), mutual nearest neighbours, given as
    coordinates so that the quadrics use the 2.5 cm clouds (bench: --correspondences fpfh --feature-voxel 0.05).
Registration recall: RMSE of the GT correspondences (source points with a GT neighbour within 3.75 cm)
below 0.2 m (bench protocol 3dmatch-rmse).  Every method gets the same correspondences and the same 7.5 cm
inlier threshold, in one run; pair i is seeded with i.

    python benchmarks/real_pairs.py [--ratios 0.05,0.02,0.01,0.005] [--K 5000] [--methods q,qreg,...] [--pairs N]

Methods are bench method specs: NAME or NAME:key=value,... (e.g. open3d-ransac:iterations=1000), separated by
',' or ';'.  Each setting's bench outputs (per-pair JSON, tables, config.json) go to --out/<setting>
(default: a temporary folder, deleted at the end).
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from _common import require_data

from qreg3d.lab.bench import BenchConfig, benchmark, markdown_table, split_methods, stage_times

THRESHOLD = 0.075  # 3 x the 2.5 cm voxel (1.5 x the 5 cm FPFH voxel), given to every method
HEADER = ["correspondences", "method", "RR %", "RRE deg", "RTE cm", "mean RRE", "mean RTE cm", "mean RMSE cm",
          "time ms (median)"]


def row(label, method, s):
    """The table row of one bench summary ``s`` (RRE / RTE: medians over the registered pairs)."""
    f = lambda v, fmt, scale=1: "-" if v is None or np.isnan(v) else format(scale * v, fmt)  # noqa: E731
    return [label, method, f(s["rr"], ".1f"), f(s["rre"], ".2f"), f(s["rte"], ".1f", 100), f(s["mean_rre"], ".2f"),
            f(s["mean_rte"], ".1f", 100), f(s["mean_rmse"], ".1f", 100), f(s["median_time"], ".0f", 1000)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratios", default="0.05,0.02,0.01,0.005", help="inlier ratios ('' for FPFH only)")
    ap.add_argument("--K", "--num-correspondences", dest="K", type=int, default=5000)
    ap.add_argument("--methods", default="q,qreg,open3d-ransac-1k")
    ap.add_argument("--no-fpfh", action="store_true")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs")
    ap.add_argument("--stages", action="store_true", help="also print median time per estimator stage")
    ap.add_argument("--use-scores", action="store_true", help="pass FPFH match scores to the estimators")
    ap.add_argument("--workers", type=int, default=1, help="pairs run in parallel (results do not change)")
    ap.add_argument("--out", default=None, help="keep the bench outputs here (default: a temporary folder)")
    args = ap.parse_args()
    methods = split_methods(args.methods)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="real_pairs_"))
    common = dict(dataset="3dmatch-all", root=str(require_data("3dmatch")), methods=methods, limit=args.pairs,
                  threshold=THRESHOLD, protocol="3dmatch-rmse", workers=args.workers, pictures=0, fresh=True)
    settings = [(f"gt+outliers {100 * float(r):g}%",
                 dict(correspondences="gt-outliers", num_correspondences=args.K, inlier_ratio=float(r),
                      match_radius=0.025)) for r in filter(None, args.ratios.split(","))]
    if not args.no_fpfh:
        settings.append(("fpfh 5cm", dict(correspondences="fpfh", feature_voxel=0.05, use_scores=args.use_scores)))
    rows, stage_rows, results = [], [], {}
    try:
        for label, options in settings:
            cfg = BenchConfig(**common, **options, out=str(out / label.replace(" ", "_").replace("%", "pc")))
            res = results[label] = benchmark(cfg, echo=False)
            rows += [row(label, m, s) for m, s in res.summaries.items()]
            stage_rows += [[label, m, s, f"{1000 * v:.1f}"] for m, st in stage_times(res.records).items()
                           for s, v in st.items()]
    finally:
        if not args.out:
            shutil.rmtree(out, ignore_errors=True)
    n_pairs = len(next(iter(results.values())).pairs) if results else 0
    print(f"{n_pairs} real pairs (shared/data/3dmatch), K={args.K} for gt+outliers, inlier threshold "
          f"{100 * THRESHOLD:g} cm, RR: GT-correspondence RMSE < 0.2 m; RRE/RTE medians over registered pairs\n")
    print(markdown_table(HEADER, rows))
    if args.stages:
        print("\n" + markdown_table(["correspondences", "method", "stage", "median ms"], stage_rows))
    if "fpfh 5cm" in results:
        fpfh_table(results["fpfh 5cm"], methods)


def fpfh_table(res, methods):
    """Per pair: FPFH matches, true ones (GT residual < 10 cm: the bench IR radius on 3DMatch), which methods
    registered it; then, per method, how many of the pairs with >= 10 true matches it registered."""
    recs = res.records
    first = recs[next(iter(recs))]
    info = [(r["pair"], r["num_correspondences"], int(round(r["ir"] * r["num_correspondences"]))) for r in first]
    print("\nFPFH matches per pair (true: GT residual < 10 cm) and which methods registered it:\n")
    print(markdown_table(["pair", "matches", "true", "IR %"] + methods,
                         [[n, k, t, f"{100 * t / k:.1f}"] + ["x" if recs[m][i]["success"] else "" for m in methods]
                          for i, (n, k, t) in enumerate(info)]))
    enough = [i for i, (_, _, t) in enumerate(info) if t >= 10]
    for m in methods:
        got = sum(bool(recs[m][i]["success"]) for i in enough)
        print(f"{m}: registered {got} of the {len(enough)} pairs with >= 10 true FPFH matches")


if __name__ == "__main__":
    main()
