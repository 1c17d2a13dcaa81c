"""The trust suite's GT 0.2-0.3 % cases alone, per case, on whatever qreg3d is on PYTHONPATH (docs/trust.md).

A quick check of how ``confidence`` treats the hardest correct poses, small enough to bisect with: it imports only
``build_cases`` / ``run_case`` (from ``qreg3d.lab.trust_suite``, or ``qreg3d.trust_suite`` before 049ca1f), so
it runs on older code too (used on 5011f44, 5cb7267, 93d5cc3, ea99355 and 6365e65).

    python benchmarks/trust_extreme_cases.py [--quick]
    git worktree add /tmp/old <commit>; PYTHONPATH=/tmp/old/src python benchmarks/trust_extreme_cases.py --quick

``--quick``: the 19 3DMatch GT 0.2 % cases only (no FPFH, no synthetic pairs: the 3DMatch cases' seeds are the
pair indices, so they are the same cases as in the full suite); without it the 53 GT 0.2-0.3 % cases of the
tune and test splits (the full suite is built, FPFH included, so the synthetic seeds match).
Prints the group's ECE (10 equal bins, as benchmarks/trust_suite.py) and each case's correctness, confidence,
reliable flag, inliers and message.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from _common import DATA

try:
    from qreg3d.lab.trust_suite import build_cases, run_case
except ImportError:  # before the package's layers (049ca1f)
    from qreg3d.trust_suite import build_cases, run_case


def main():
    quick = "--quick" in sys.argv
    t0 = time.perf_counter()
    if quick:
        cases = build_cases(DATA, synthetic=0, with_fpfh=False, ratios=(0.002,))
        cases = [c for c in cases if c.name.startswith("3dmatch/")]
    else:
        cases = build_cases(DATA, synthetic=3)
    cases = [c for c in cases if c.name.endswith(("/gt-0.3%", "/gt-0.2%"))]
    rows = [run_case(c) for c in cases]
    conf = np.array([r["confidence"] for r in rows])
    corr = np.array([r["correct"] for r in rows], dtype=float)
    bins = np.clip(np.digitize(conf, np.linspace(0, 1, 11)) - 1, 0, 9)
    ece = sum((bins == b).mean() * abs(conf[bins == b].mean() - corr[bins == b].mean())
              for b in range(10) if (bins == b).any())
    right = [r for r in rows if r["correct"]]
    print(f"GT 0.2-0.3 %: {len(rows)} cases, {len(right)} correct, "
          f"{sum(r['reliable'] and not r['correct'] for r in rows)} wrong & reliable, "
          f"{sum(r['reliable'] for r in right)} correct & reliable, ECE {ece:.3f} "
          f"({time.perf_counter() - t0:.0f} s)\n")
    print("| case | correct | confidence | reliable | inliers | message |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {int(r['correct'])} | {r['confidence']:.3f} | {int(r['reliable'])} | "
              f"{r['num_inliers']} | {r['message'] or ''} |")


if __name__ == "__main__":
    main()
