"""Q-REG*: the learned matcher trained without (A, configs/matcher_base.json) and with (B,
configs/matcher_qreg.json) the pose loss L_pose, on the held-out real 3DMatch pairs (any pair with fragment 21
or 34: 9 of the 19 pairs of shared/data/3dmatch; no view of those fragments is ever trained on).

Matches: learned descriptors of 5 cm keypoints, every source keypoint's best target, the 1000 most confident
kept (qreg3d.frontend.learned.match), given as coordinates; local surfaces in the 2.5 cm clouds; inlier threshold 7.5 cm
(as benchmarks/real_pairs.py; each registration is the bench harness' ``register_pair``, docs/bench.md);
hypotheses scored by plain inlier counts (the paper's inference; ``--weighted``: the
confidences weight the support).  Reference row: the library's FPFH front end (Open3D, 5 cm, mutual matches).
IR: matches within 10 cm under GT; FMR: pairs with IR > 5 %; RR: RMSE of the GT correspondences < 0.2 m;
RRE / RTE: medians over registered pairs; mean RRE / RTE / RMSE over all pairs.  Each number is the mean
+- population standard deviation over the seeds (one checkpoint per seed); "B - A" rows: per-seed differences
(seed s of B minus seed s of A), mean +- std.

    python benchmarks/learned_matcher.py --runs runs   # folders base-s*/, qreg-s*/ (qreg05-s*/, qregc-s*/)
    python benchmarks/learned_matcher.py               # the committed src/qreg3d/checkpoints/*.pt
"""
from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from _common import markdown_table, require_data

from qreg3d.frontend import fpfh, match_features
from qreg3d.frontend.learned import CHECKPOINT_DIR, MAX_MATCHES, load_matcher
from qreg3d.lab.metrics import summarize
from qreg3d.lab.train import evaluate, real_pairs

# (label, checkpoint kind, registration method).  Variants, only where --runs holds KIND-s*/model.pt: "qreg05"
# (configs/matcher_qreg_gamma05.json: gamma = 0.5 m), "qregc" (configs/matcher_qreg_correct.json: L_pose only on
# the matches the ground truth calls correct)
ROWS = [("matcher(A) + ransac-50k", "base", "ransac-50k"), ("matcher(A) + q", "base", "q"),
        ("matcher(A) + qreg", "base", "qreg"), ("matcher(B) + q (QT)", "qreg", "q"),
        ("matcher(B) + qreg (QTL = Q-REG*)", "qreg", "qreg"), ("matcher(B') + q (QT, gamma 0.5 m)", "qreg05", "q"),
        ("matcher(B') + qreg (QTL, gamma 0.5 m)", "qreg05", "qreg"),
        ("matcher(B'') + q (QT, L_pose on correct)", "qregc", "q"),
        ("matcher(B'') + qreg (QTL, L_pose on correct)", "qregc", "qreg")]
KINDS = ("base", "qreg", "qreg05", "qregc")
COLS = ["IR %", "FMR %", "RR %", "RRE deg", "RTE cm", "mean RRE", "mean RTE cm", "mean RMSE cm"]


def checkpoints(runs, kind):
    if runs is None:
        return [p for p in [CHECKPOINT_DIR / f"matcher_{kind}.pt"] if p.exists()]
    return sorted(Path(runs).glob(f"{kind}-s*/model.pt"))


def evaluate_checkpoint(job):
    """(rows of :func:`qreg3d.lab.train.evaluate`) for one checkpoint; a process-pool job."""
    ck, methods, max_matches, pair_limit, use_scores = job
    torch.set_num_threads(1)
    pairs = real_pairs(require_data("3dmatch"), [21, 34], held_out=True)[:pair_limit]
    return evaluate(load_matcher(ck), pairs, methods=methods, max_matches=max_matches, use_scores=use_scores,
                    return_rows=True)[1]


def metrics(rows, method):
    """The per-seed numbers of one method from :func:`qreg3d.lab.train.evaluate` rows: the bench harness' summary
    (:func:`qreg3d.lab.metrics.summarize`, protocol 3dmatch-rmse: RRE / RTE medians over registered pairs)."""
    s = summarize([{**r[method], "success": r[method]["ok"], "ir": r["ir"]} for r in rows], "3dmatch-rmse")
    return {"IR %": s["mean_ir"], "FMR %": s["fmr"], "RR %": s["rr"], "RRE deg": s["rre"], "RTE cm": 100 * s["rte"],
            "mean RRE": s["mean_rre"], "mean RTE cm": 100 * s["mean_rte"], "mean RMSE cm": 100 * s["mean_rmse"]}


def cell(values):
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return "-" if not len(v) else f"{v.mean():.1f} ± {v.std():.1f}" if len(v) > 1 else f"{v.mean():.1f}"


def diff_row(label, a, b):
    """Per-seed differences b - a of IR / FMR / RR (seed i of b against seed i of a); [] without seeds."""
    n = min(len(a), len(b))
    if not n:
        return []
    return [[label, n] + [cell([b[i][c] - a[i][c] for i in range(n)]) if c in ("IR %", "FMR %", "RR %") else ""
                          for c in COLS]]


def fpfh_matcher(src, tgt, voxel):
    return match_features(fpfh(src, voxel), fpfh(tgt, voxel), mutual=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=None, help="folder with base-s*/model.pt and qreg-s*/model.pt")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N held-out pairs")
    ap.add_argument("--workers", type=int, default=2, help="checkpoints evaluated in parallel processes")
    ap.add_argument("--max-matches", type=int, default=MAX_MATCHES)
    ap.add_argument("--weighted", action="store_true", help="the confidences weight each inlier's support; "
                    "default: plain inlier counts (the paper's scoring, and register_clouds' for learned matches)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    pairs = real_pairs(require_data("3dmatch"), [21, 34], held_out=True)[:args.pairs]
    t0 = time.perf_counter()
    _, ref = evaluate(fpfh_matcher, pairs, methods=("qreg",), return_rows=True)
    results, per_pair = {}, {}  # (kind, method) -> per-seed metrics; kind -> per-seed rows
    jobs = [(kind, (ck, sorted({m for _, k, m in ROWS if k == kind}), args.max_matches, args.pairs,
                    args.weighted))
            for kind in KINDS for ck in checkpoints(args.runs, kind)]
    with ProcessPoolExecutor(max(1, args.workers)) as pool:  # results in job order: independent of workers
        for (kind, (_, methods, *_)), rows in zip(jobs, pool.map(evaluate_checkpoint, [j for _, j in jobs])):
            for m in methods:
                results.setdefault((kind, m), []).append(metrics(rows, m))
            per_pair.setdefault(kind, []).append(rows)
    table = [["FPFH (Open3D, mutual) + qreg", "-"] + [cell([metrics(ref, "qreg")[c]]) for c in COLS]]
    for label, kind, m in ROWS:
        ms = results.get((kind, m), [])
        if ms or kind in ("base", "qreg"):
            table.append([label, len(ms)] + [cell([x[c] for x in ms]) for c in COLS])
    for kind, name in (("qreg", "B"), ("qreg05", "B'"), ("qregc", "B''")):
        for m in ("q", "qreg"):
            a, b = results.get(("base", m), []), results.get((kind, m), [])
            table += diff_row(f"{name} - A, with {m}", a, b)
    n_seeds = {k: len(v) for k, v in per_pair.items()}
    print(f"{len(pairs)} held-out real pairs (fragment 21 or 34), top-{args.max_matches} learned matches by "
          f"confidence, registered with {'confidence-weighted support' if args.weighted else 'plain inlier counts'}; seeds {n_seeds}; mean ± std over seeds (population std); {time.perf_counter() - t0:.0f} s\n")
    print(markdown_table(["method", "seeds"] + COLS, table))
    print("\nPer pair: IR % (mean over seeds) and registrations with qreg (of seeds):\n")
    names = [r["name"] for r in ref]
    print(markdown_table(
        ["pair", "IR fpfh", "RR fpfh+qreg"] + [f"IR {k}" for k in per_pair] + [f"RR {k}+qreg" for k in per_pair],
        [[n, f"{100 * ref[i]['ir']:.1f}", int(ref[i]["qreg"]["ok"])]
         + [f"{100 * np.mean([rs[i]['ir'] for rs in per_pair[k]]):.1f}" for k in per_pair]
         + [f"{sum(rs[i]['qreg']['ok'] for rs in per_pair[k])}/{len(per_pair[k])}" for k in per_pair]
         for i, n in enumerate(names)]))


if __name__ == "__main__":
    main()
