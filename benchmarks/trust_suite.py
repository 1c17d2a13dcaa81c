"""Does ``reliable`` ever vouch for a wrong pose, and is ``confidence`` calibrated?  (docs/trust.md)

Runs the trust suite (:mod:`qreg3d.lab.trust_suite`: real 3DMatch / 3DLoMatch, KITTI and bunny pairs with FPFH,
GT + outlier and random matches, unrelated pairs, synthetic pairs) with ``qreg``, each case also after moving
both clouds (random rotation + 10 m; random rotation + 1 km and x10 scale), and prints per split and group:
false trust (wrong poses flagged reliable), the share of correct poses flagged reliable, the expected calibration
error, and whether moving the clouds changed ``reliable`` or ``confidence``.

    python benchmarks/trust_suite.py [--fit] [--methods qreg] [--no-moves] [--no-new] [--plot docs/images/trust_calibration.png]

Splits: "tune" (the calibration is fitted on it), "test" (the rest of the suite) and "new" (a second real-pair
suite of the same kind: the shared pairs reversed, other ratios and seeds; :func:`qreg3d.lab.trust_suite.build_cases`).

``--fit`` refits the logistic calibration on the "tune" split, prints the constants for ``qreg3d/confidence.py``
and reports every table with them (one pass: the same numbers as a rerun after pasting them).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _common import DATA, markdown_table

from qreg3d.core import confidence
from qreg3d.lab.trust_suite import build_cases, run_case, similarity

MOVES = {"rot+10m": similarity(1, 10.0), "rot+1km x10": similarity(2, 1000.0, 10.0)}


def features(rows):
    x = np.array([confidence.calibration_features(r["trust_log10_nfa"], r["trust_normal_spread"],
                                                  r["trust_support_spread"], r["trust_close_support_spread"])
                  for r in rows])
    return x, np.array([r["correct"] for r in rows], dtype=float)


def recalibrate(row):
    """Recompute a run_case row's confidence / reliable from its trust evidence with the current
    ``confidence.CALIBRATION`` (as api.register does); rows where the estimator raised a concern stay at 0."""
    if row["message"] and not row["message"].startswith("low confidence"):
        return
    row["confidence"] = confidence.calibrated_confidence(row["trust_log10_nfa"], row["trust_normal_spread"],
                                                         row["trust_support_spread"],
                                                         row["trust_close_support_spread"])
    row["reliable"] = row["confidence"] >= confidence.RELIABLE_CONFIDENCE


def fit_logistic(x, y, l2=1e-3):
    """Maximum-likelihood (lightly L2-regularised) logistic regression y ~ sigmoid(b0 + x @ b)."""
    from scipy.optimize import minimize

    X = np.c_[np.ones(len(x)), x]

    def nll(b):
        z = X @ b
        return np.sum(np.logaddexp(0, z) - y * z) / len(y) + l2 * np.sum(b[1:] ** 2)

    return minimize(nll, np.zeros(X.shape[1]), method="BFGS").x


def ece(conf, correct, bins=10):
    """Expected calibration error over equal-width confidence bins, and the per-bin table."""
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(conf, edges) - 1, 0, bins - 1)
    out, table = 0.0, []
    for b in range(bins):
        m = idx == b
        if m.any():
            out += m.mean() * abs(conf[m].mean() - correct[m].mean())
            table.append((edges[b], edges[b + 1], int(m.sum()), conf[m].mean(), correct[m].mean()))
    return out, table


def summary_rows(rows, key):
    groups = sorted({key(r) for r in rows})
    out = []
    for g in groups + ["all"]:
        rs = [r for r in rows if g == "all" or key(r) == g]
        wrong = [r for r in rs if not r["correct"]]
        right = [r for r in rs if r["correct"]]
        conf = np.array([r["confidence"] for r in rs])
        corr = np.array([r["correct"] for r in rs], dtype=float)
        out.append([g, len(rs), len(right), f"{sum(r['reliable'] for r in wrong)} / {len(wrong)}",
                    f"{100 * np.mean([r['reliable'] for r in right]):.1f}" if right else "-",
                    f"{ece(conf, corr)[0]:.3f}",
                    f"{np.mean([r['confidence'] for r in wrong]):.3f}" if wrong else "-",
                    f"{np.mean([r['confidence'] for r in right]):.3f}" if right else "-"])
    return out


def evidence_table(rows):
    return markdown_table(["case", "confidence", "inliers", "spread (NFA)", "spread support", "close support",
                           "chance", "log10 NFA", "margin", "normal spread"],
                          [[r["name"], f"{r['confidence']:.3f}", r["num_inliers"], r["trust_num_spread"],
                            r["trust_support_spread"], r["trust_close_support_spread"],
                            f"{r['trust_chance_inliers']:.2f}", f"{r['trust_log10_nfa']:.1f}",
                            "-" if r["trust_margin"] is None else f"{r['trust_margin']:.2f}",
                            f"{r['trust_normal_spread']:.2f}"] for r in rows])


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for split, marker in (("tune", "s"), ("test", "o"), ("new", "^")):
        rs = [r for r in rows if r["split"] == split]
        if not rs:
            continue
        conf, corr = np.array([r["confidence"] for r in rs]), np.array([r["correct"] for r in rs], dtype=float)
        e, table = ece(conf, corr)
        axes[0].plot([t[3] for t in table], [t[4] for t in table], marker=marker, label=f"{split} (ECE {e:.3f})")
        axes[1].hist([conf[corr == 1], conf[corr == 0]], bins=20, range=(0, 1), label=[f"{split} correct",
                                                                                         f"{split} wrong"],
                     histtype="step", log=True)
    axes[0].plot([0, 1], [0, 1], "k:", lw=1)
    axes[0].set(xlabel="mean confidence in bin", ylabel="fraction of correct poses", title="reliability diagram")
    axes[0].legend()
    axes[1].axvline(confidence.RELIABLE_CONFIDENCE, color="k", ls="--", lw=1)
    axes[1].set(xlabel="confidence", ylabel="cases", title="confidence of correct and wrong poses")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", action="store_true", help="fit the calibration on the tune split and print it")
    ap.add_argument("--methods", default="qreg")
    ap.add_argument("--no-moves", action="store_true", help="skip the moved / rotated / scaled reruns")
    ap.add_argument("--plot", default=None, help="write the reliability diagram here (PNG)")
    ap.add_argument("--synthetic", type=int, default=3, help="pairs per synthetic suite")
    ap.add_argument("--no-new", action="store_true", help="skip the second real-pair suite (split 'new')")
    args = ap.parse_args()
    t0 = time.perf_counter()
    cases = build_cases(DATA if DATA.is_dir() else None, synthetic=args.synthetic, new_suite=not args.no_new)
    print(f"{len(cases)} cases built in {time.perf_counter() - t0:.0f} s "
          + ", ".join(f"{sum(c.split == s for c in cases)} {s}" for s in ("tune", "test", "new")) + "\n")
    for method in args.methods.split(","):
        rows = [run_case(c, method=method) for c in cases]
        moved = {} if args.no_moves else {label: [run_case(c, method=method, transform=g) for c in cases]
                                          for label, g in MOVES.items()}
        if args.fit:  # fit on the tune split, then report everything with the fitted constants
            b = np.round(fit_logistic(*features([r for r in rows if r["split"] == "tune"])), 3)
            confidence.CALIBRATION = dict(zip(confidence.CALIBRATION, (float(v) for v in b)))
            for r in rows + [r for rs in moved.values() for r in rs]:
                recalibrate(r)
            print(f"fitted on the tune split (paste into qreg3d/confidence.py): CALIBRATION = "
                  f"{confidence.CALIBRATION}\n")
        print(f"## {method}: reliable = confidence >= {confidence.RELIABLE_CONFIDENCE}, "
              f"calibration {confidence.CALIBRATION}\n")
        header = ["split / group", "cases", "correct", "wrong & reliable", "correct & reliable %", "ECE",
                  "mean conf. wrong", "mean conf. correct"]
        print(markdown_table(header, summary_rows(rows, lambda r: r["split"])))
        print()
        print(markdown_table(header, summary_rows(rows, lambda r: f"{r['split']} {r['group']}")))
        print("\nby input: extreme ratios (GT + outliers at 0.2-0.3 %) against the rest\n")
        extreme = lambda r: r["name"].endswith(("/gt-0.3%", "/gt-0.2%"))  # noqa: E731
        print(markdown_table(header, summary_rows(rows, lambda r: "gt 0.2-0.3 %" if extreme(r) else "all other")))
        worst = sorted((r for r in rows if not r["correct"]), key=lambda r: -r["confidence"])[:8]
        print("\nmost confident wrong poses:\n")
        print(evidence_table(worst))
        least = sorted((r for r in rows if r["correct"]), key=lambda r: r["confidence"])[:8]
        print("\nleast confident correct poses:\n")
        print(evidence_table(least))
        print("\nreliability table (all cases):\n")
        conf = np.array([r["confidence"] for r in rows])
        corr = np.array([r["correct"] for r in rows], dtype=float)
        print(markdown_table(["confidence bin", "cases", "mean confidence", "fraction correct"],
                             [[f"{a:.1f}-{b:.1f}", n, f"{c:.3f}", f"{f:.3f}"] for a, b, n, c, f in ece(conf, corr)[1]]))
        if args.plot:
            plot(rows, args.plot)
            print(f"\nwrote {args.plot}")
        if moved:
            print("\nmoving both clouds together (same matches, default threshold):\n")
            move_rows = []
            for label, mv in moved.items():
                flips = sum(a["reliable"] != b["reliable"] for a, b in zip(rows, mv))
                changed = [a["name"] for a, b in zip(rows, mv) if abs(a["confidence"] - b["confidence"]) > 1e-3]
                dconf = max(abs(a["confidence"] - b["confidence"]) for a, b in zip(rows, mv))
                dcorr = sum(a["correct"] != b["correct"] for a, b in zip(rows, mv))
                move_rows.append([label, len(cases), flips, len(changed), f"{dconf:.2g}", dcorr,
                                  sum(b["reliable"] and not b["correct"] for b in mv), ", ".join(changed)])
            print(markdown_table(["move", "cases", "reliable flips", "confidence changed > 1e-3",
                                  "max |confidence change|", "correctness changes", "wrong & reliable",
                                  "changed cases"], move_rows))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
