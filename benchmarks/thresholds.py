"""Registration recall at several inlier thresholds (issue 22): distance-only vs normal-consistent support.

The shared 3DMatch / 3DLoMatch pairs at 2.5 cm (as benchmarks/real_pairs.py: pair i seeded with i, RR:
GT-correspondence RMSE < 0.2 m), correspondences made ONCE per pair and reused at every threshold and method:
K ground-truth matches plus random outliers at each ``--ratios`` (``correspondences_from_ground_truth``, match
radius 2.5 cm) and Open3D FPFH at 5 cm with Open3D's normal signs (as ``qreg3d bench --correspondences fpfh``).
Every method spec then registers them with each ``--thresholds`` inlier threshold; times are per registration,
in the same run (the 2-core machine is shared with other jobs: compare ratios, not absolute times).

    python benchmarks/thresholds.py [--thresholds 0.05,0.075,0.1,0.15] [--ratios 0.05,...,0.002]
        [--methods "qreg:support=distance;qreg"] [--pairs 0,3,5] [--records rec.jsonl] [--out results.md]

``--records``: per-registration JSON lines, appended and reused (a (method, setting, threshold, pair) already
there is not run again), so a long run can be resumed or extended by more methods.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _common import markdown_table, require_data

from qreg3d.core import kernels
from qreg3d.data import load_3dmatch_all
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.frontend.matching import fpfh_correspondences
from qreg3d.lab import metrics
from qreg3d.lab.bench import split_methods
from qreg3d.lab.bench.pairs import register_pair
from qreg3d.lab.bench.specs import parse_method_spec

RATIOS = "0.05,0.02,0.01,0.005,0.003,0.002"
THRESHOLDS = "0.05,0.075,0.1,0.15"
METHODS = "qreg:support=distance;qreg:support=normals"


def settings_of(pair, index, ratios, K, fpfh: bool):
    """{label: (p, q)} correspondences of one pair (source -> target points, (K, 3) each)."""
    out = {}
    for r in ratios:
        c, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, K, r, seed=index,
                                                 match_radius=0.025)
        out[f"gt+outliers {100 * r:g}%"] = pair.source[c[:, 0]], pair.target[c[:, 1]]
    if fpfh:
        src, tgt, c, _ = fpfh_correspondences(pair.source, pair.target, 0.05)
        out["fpfh 5cm"] = src[c[:, 0]], tgt[c[:, 1]]
    return out


def run(args):
    """Registers what ``--records`` lacks; returns every record of this run's (methods, settings, thresholds)."""
    pairs = load_3dmatch_all(str(require_data("3dmatch")))
    index = range(len(pairs)) if args.pairs is None else [int(i) for i in args.pairs.split(",")]
    ratios = [float(r) for r in filter(None, args.ratios.split(","))]
    thresholds = [float(t) for t in args.thresholds.split(",")]
    specs = [parse_method_spec(m) for m in split_methods(args.methods)]
    path = Path(args.records) if args.records else None
    done = {}
    if path is not None and path.exists():
        for line in path.read_text().splitlines():
            r = json.loads(line)
            done[(r["method"], r["setting"], r["threshold"], r["pair"])] = r
    kernels.warmup()  # numba's compile / cache load: not part of the first registration's time
    keep = []
    for i in index:
        pair = pairs[i]
        corr = None
        for tau in thresholds:
            for s in specs:
                labels = [f"gt+outliers {100 * r:g}%" for r in ratios] + ([] if args.no_fpfh else ["fpfh 5cm"])
                for label in labels:
                    key = (s.label, label, tau, pair.name)
                    if key not in done:
                        corr = corr or settings_of(pair, i, ratios, args.K, not args.no_fpfh)
                        p, q = corr[label]
                        T, err, extra, seconds = register_pair(pair, p, q, None, s, tau, i, 0.0)
                        m = metrics.PROTOCOLS["3dmatch-rmse"](T, pair)
                        done[key] = dict(method=s.label, setting=label, threshold=tau, pair=pair.name, index=i,
                                         success=bool(m["success"]), rre=float(m["rre"]), time=seconds,
                                         error=err)
                        if path is not None:
                            with path.open("a") as f:
                                f.write(json.dumps(done[key]) + "\n")
                    keep.append(done[key])
        print(f"pair {i} ({pair.name}) done, {time.strftime('%H:%M:%S')}", flush=True)
    return keep, specs, thresholds


def tables(records, specs, thresholds) -> str:
    """RR per (setting, threshold) and method, the median time ratio to the first method, and the pairs each
    method loses / gains against the first."""
    by = {}
    for r in records:
        by.setdefault((r["setting"], r["threshold"]), {}).setdefault(r["method"], {})[r["pair"]] = r
    labels = [s.label for s in specs]
    header = ["correspondences", "tau cm", "pairs"] + [f"RR % {m}" for m in labels] + [f"median ms {m}" for m in labels]
    header += [f"time / first ({m})" for m in labels[1:]] + [f"lost / gained vs first ({m})" for m in labels[1:]]
    rows = []
    settings = sorted({k[0] for k in by}, key=lambda s: (s.startswith("fpfh"), -float(s.split()[-1][:-1])
                                                         if not s.startswith("fpfh") else 0))
    for setting in settings:
        for tau in thresholds:
            cell = by.get((setting, tau))
            if not cell or any(m not in cell for m in labels):
                continue
            common = set.intersection(*(set(cell[m]) for m in labels))  # pairs every method has run
            cell = {m: {n: r for n, r in cell[m].items() if n in common} for m in labels}
            base = cell[labels[0]]
            rr = [100 * np.mean([r["success"] for r in cell[m].values()]) for m in labels]
            med = [1000 * np.median([r["time"] for r in cell[m].values()]) for m in labels]
            ratio = [np.median([cell[m][n]["time"] / max(base[n]["time"], 1e-9) for n in base]) for m in labels[1:]]
            changes = []
            for m in labels[1:]:
                lost = sum(base[n]["success"] and not cell[m][n]["success"] for n in base)
                won = sum(cell[m][n]["success"] and not base[n]["success"] for n in base)
                changes.append(f"{lost} / {won}")
            rows.append([setting, f"{100 * tau:g}", len(common)] + [f"{v:.1f}" for v in rr] + [f"{v:.0f}" for v in med]
                        + [f"{v:.2f}" for v in ratio] + changes)
    n = len({r["pair"] for r in records})
    return (f"{n} real pairs (shared/data/3dmatch), K per gt+outliers setting as given, RR: GT-correspondence RMSE "
            f"< 0.2 m; time: median per registration, and the median over pairs of each pair's time ratio to the "
            f"first method (2-core machine shared with other jobs)\n\n" + markdown_table(header, rows))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thresholds", default=THRESHOLDS, help="inlier thresholds in metres")
    ap.add_argument("--ratios", default=RATIOS, help="inlier ratios of the gt+outliers settings")
    ap.add_argument("--K", type=int, default=5000)
    ap.add_argument("--methods", default=METHODS, help="bench method specs, ';'-separated (first: the baseline)")
    ap.add_argument("--no-fpfh", action="store_true")
    ap.add_argument("--pairs", default=None, help="comma-separated pair indices (default: all)")
    ap.add_argument("--records", default=None, help="JSON-lines record file, appended and reused")
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args()
    records, specs, thresholds = run(args)
    text = tables(records, specs, thresholds)
    print(text)
    if args.out:
        cmd = "python benchmarks/thresholds.py " + " ".join(
            f"--{k.replace('_', '-')} \"{v}\"" for k, v in vars(args).items() if v not in (None, False) and
            k not in ("out", "records"))
        Path(args.out).write_text(f"<!-- {cmd} -->\n\n{text}\n")


if __name__ == "__main__":
    main()
