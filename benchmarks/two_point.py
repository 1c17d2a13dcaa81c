"""Two-point oriented hypotheses (``qreg:two_point=...``, issue 12 item 1) A/B on the shared real pairs.

One bench run per setting, like benchmarks/real_pairs.py (19 3DMatch / 3DLoMatch pairs at 2.5 cm, tau = 7.5 cm,
pair i seeded with i, RR: GT-correspondence RMSE < 0.2 m): GT + random outliers at K = 5000 and the given inlier
ratios, and FPFH 5 cm mutual matches.  Every method gets the same correspondences in one run, so the times of
one setting are comparable (2-core machine shared with other jobs: only within a setting).  Then the pairs each
variant gains or loses against plain ``qreg``, an anchor-count sweep at the lowest ratio (``--sweep``), and a
determinism check (the same registration twice, bit for bit).

    python benchmarks/two_point.py [--ratios 0.005,0.003,0.002] [--methods ...] [--sweep 64,128,256,512]
        [--out benchmarks/results_two_point.md]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from _common import markdown_table, require_data
from real_pairs import HEADER, THRESHOLD, row

from qreg3d import register
from qreg3d.lab.bench import BenchConfig, benchmark, load_3dmatch_all, split_methods
from qreg3d.data.synthetic import correspondences_from_ground_truth

METHODS = "qreg;qreg:two_point=neighbours;qreg:two_point=anchors;qreg:two_point=both"


def run_setting(common, label, options, methods, out):
    cfg = BenchConfig(**common, **options, methods=methods, out=str(out / label.replace(" ", "_").replace("%", "pc")))
    return benchmark(cfg, echo=False)


def changes(res, base, methods):
    """Rows: per method, the pairs it registers that ``base`` does not, and the reverse."""
    recs, rows = res.records, []
    for m in methods:
        if m == base:
            continue
        won = [r["pair"] for r, b in zip(recs[m], recs[base]) if r["success"] and not b["success"]]
        lost = [r["pair"] for r, b in zip(recs[m], recs[base]) if b["success"] and not r["success"]]
        rows.append([m, len(won), ", ".join(won) or "-", len(lost), ", ".join(lost) or "-"])
    return rows


def determinism(root, ratios, spec_options, n_pairs=4):
    """(same, total): registrations whose 4x4 pose is bit-identical in two runs (pairs 0..n-1 x ratios)."""
    pairs, same, total = load_3dmatch_all(root, limit=n_pairs), 0, 0
    for i, pr in enumerate(pairs):
        for r in ratios:
            c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, r, seed=i,
                                                     match_radius=0.025)
            p, q = pr.source[c[:, 0]], pr.target[c[:, 1]]
            a, b = (register(pr.source, pr.target, (p, q), method="qreg", inlier_threshold=THRESHOLD, seed=i,
                             **spec_options).transformation for _ in range(2))
            same, total = same + bool(np.array_equal(a, b)), total + 1
    return same, total


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratios", default="0.005,0.003,0.002", help="inlier ratios of the gt+outliers settings")
    ap.add_argument("--K", type=int, default=5000)
    ap.add_argument("--methods", default=METHODS, help="bench method specs, ';'-separated (first: the baseline)")
    ap.add_argument("--no-fpfh", action="store_true")
    ap.add_argument("--sweep", default="64,128,256,512", help="two_point_anchors values at the lowest ratio ('': none)")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_two_point.md")),
                    help="markdown output (default: benchmarks/results_two_point.md; '': print only)")
    args = ap.parse_args()
    methods, root = split_methods(args.methods), require_data("3dmatch")
    ratios = [float(r) for r in filter(None, args.ratios.split(","))]
    tmp = Path(tempfile.mkdtemp(prefix="two_point_"))
    common = dict(dataset="3dmatch-all", root=str(root), limit=args.pairs, threshold=THRESHOLD,
                  protocol="3dmatch-rmse", pictures=0, fresh=True)
    settings = [(f"gt+outliers {100 * r:g}%", dict(correspondences="gt-outliers", num_correspondences=args.K,
                                                    inlier_ratio=r, match_radius=0.025)) for r in ratios]
    if not args.no_fpfh:
        settings.append(("fpfh 5cm", dict(correspondences="fpfh", feature_voxel=0.05, use_scores=False)))
    rows, change_rows, sweep_rows, n_pairs = [], [], [], 0
    try:
        for label, options in settings:
            res = run_setting(common, label, options, methods, tmp)
            n_pairs = len(res.pairs)
            rows += [row(label, m, s) for m, s in res.summaries.items()]
            change_rows += [[label] + r for r in changes(res, methods[0], methods)]
        if args.sweep and ratios:
            r = min(ratios)
            sweep = [methods[0]] + [f"qreg:two_point=anchors,two_point_anchors={n}" for n in args.sweep.split(",")]
            res = run_setting(common, f"sweep {100 * r:g}%", settings[ratios.index(r)][1], sweep, tmp)
            sweep_rows = [row(f"gt+outliers {100 * r:g}%", m, s) for m, s in res.summaries.items()]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    same, total = determinism(str(root), ratios, {"two_point": "anchors"})
    text = [f"<!-- python benchmarks/two_point.py --ratios {args.ratios} --methods \"{args.methods}\" --sweep "
            f"\"{args.sweep}\" (2-core machine shared with other jobs: compare times within one setting) -->", "",
            f"{n_pairs} real pairs (shared/data/3dmatch), K={args.K} for gt+outliers, inlier threshold "
            f"{100 * THRESHOLD:g} cm, RR: GT-correspondence RMSE < 0.2 m; RRE/RTE medians over registered pairs", "",
            markdown_table(HEADER, rows), "", f"Pairs registered / lost against `{methods[0]}`:", "",
            markdown_table(["correspondences", "method", "gained", "pairs gained", "lost", "pairs lost"], change_rows)]
    if sweep_rows:
        text += ["", "Anchor count (`two_point_anchors`):", "", markdown_table(HEADER, sweep_rows)]
    text += ["", f"Determinism (`qreg:two_point=anchors`, pairs 0-3 x ratios {args.ratios}, each registered twice): "
             f"{same} of {total} poses bit-identical."]
    print("\n".join(text))
    if args.out:
        Path(args.out).write_text("\n".join(text) + "\n")


if __name__ == "__main__":
    main()
