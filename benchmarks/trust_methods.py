"""``reliable`` for every estimator's pose, outdoors and on self-similar scenes (issue 23, docs/trust.md).

Runs :mod:`qreg3d.lab.trust_methods` (self-similar synthetic scenes, KITTI and fast_gicp FPFH matches, split by
scene into tune / test / held-out) with every method of ``--methods`` through ``qreg3d.register`` and prints, per
split and method: cases, correct (within the result's tolerance, default 5 deg / 2 inlier thresholds), wrong
poses flagged reliable, the share of correct poses reliable, ECE; then the most confident wrong poses, the
reasons given for the correct poses that were not reliable, and the trust step's time against qreg's median.

    python benchmarks/trust_methods.py [--methods qreg,q,...] [--seeds 0,1,2] > benchmarks/results_trust_methods.md
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from contextlib import contextmanager

import numpy as np
from _common import DATA, markdown_table
from trust_suite import ece

from qreg3d.lab.trust_methods import SUITE_METHODS, build_method_cases, run_method_case


def split_method_table(rows):
    out = []
    for split in ("tune", "test", "held-out", "all"):
        for method in dict.fromkeys(r["method"] for r in rows):
            rs = [r for r in rows if r["method"] == method and split in ("all", r["split"])]
            if not rs:
                continue
            right, wrong = [r for r in rs if r["correct"]], [r for r in rs if not r["correct"]]
            conf, corr = np.array([r["confidence"] for r in rs]), np.array([r["correct"] for r in rs], float)
            out.append([split, method, len(rs), len(right), f"{sum(r['reliable'] for r in wrong)} / {len(wrong)}",
                        f"{100 * np.mean([r['reliable'] for r in right]):.1f}" if right else "-",
                        f"{ece(conf, corr)[0]:.3f}"])
    return out


SLIDING = ("corridor", "tunnel", "plane", "walls")  # scenes whose surfaces let every pose slide or turn


def pinned(row) -> str:
    return "sliding scenes" if any(f"self-similar-{k}" == row["group"] for k in SLIDING) else "pinned scenes"


def group_table(rows):
    out = []
    for kind in ("pinned scenes", "sliding scenes"):
        for method in dict.fromkeys(r["method"] for r in rows):
            rs = [r for r in rows if r["method"] == method and pinned(r) == kind]
            right, wrong = [r for r in rs if r["correct"]], [r for r in rs if not r["correct"]]
            out.append([kind, method, len(rs), len(right), f"{sum(r['reliable'] for r in wrong)} / {len(wrong)}",
                        f"{100 * np.mean([r['reliable'] for r in right]):.1f}" if right else "-"])
    return out


@contextmanager
def quiet_stdout():
    """Silence what a peer's C++ code prints on file descriptor 1 (kiss-matcher's noise-bound warnings)."""
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def reason_kind(message: str) -> str:
    for key in ("low confidence", "translation along", "rotation about", "rival pose", "mirror"):
        if key in message:
            return key
    return message[:40] or "-"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=",".join(SUITE_METHODS))
    ap.add_argument("--seeds", default="0,1,2", help="self-similar scene seeds of the tune, test, held-out splits")
    args = ap.parse_args()
    t0 = time.perf_counter()
    cases = build_method_cases(DATA if DATA.is_dir() else None, seeds=tuple(int(s) for s in args.seeds.split(",")))
    print(f"{len(cases)} cases built in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{n} {s}" for s, n in Counter(c.split for c in cases).items()) + "\n")
    rows, skipped = [], []
    for method in args.methods.split(","):
        for c in cases:
            with quiet_stdout():
                r = run_method_case(c, method)
            if r is None or "error" in r:
                skipped.append((method, c.name, "cannot run" if r is None else r["error"]))
                continue
            rows.append(r)
    print(markdown_table(["split", "method", "cases", "correct", "wrong & reliable", "correct & reliable %",
                          "ECE"], split_method_table(rows)))
    print("\nby scene kind (sliding: corridor, tunnel, plane, two walls, never reliable by design; pinned: closed "
          "room, road with poles, KITTI, fast_gicp), all splits:\n")
    print(markdown_table(["scenes", "method", "cases", "correct", "wrong & reliable", "correct & reliable %"],
                         group_table(rows)))
    if skipped:
        print("\nnot run: " + "; ".join(sorted({f"{m} ({why[:60]})" for m, _, why in skipped})))
    print("\nmost confident wrong poses:\n")
    worst = sorted((r for r in rows if not r["correct"]), key=lambda r: -r["confidence"])[:10]
    print(markdown_table(["case", "method", "confidence", "reliable", "message"],
                         [[r["name"], r["method"], f"{r['confidence']:.3f}", r["reliable"], r["message"][:110]]
                          for r in worst]))
    print("\nwhy correct poses were not reliable (first reason), per method:\n")
    reasons = Counter((r["method"], reason_kind(r["message"])) for r in rows if r["correct"] and not r["reliable"])
    print(markdown_table(["method", "reason", "correct poses"], [[m, k, n] for (m, k), n in sorted(reasons.items())]))
    q = [r for r in rows if r["method"] == "qreg"]
    if q:
        share = [r["trust_time"] / r["total_time"] for r in q]
        print(f"\ntrust step, qreg: median {1000 * np.median([r['trust_time'] for r in q]):.0f} ms of a median "
              f"{1000 * np.median([r['total_time'] for r in q]):.0f} ms registration; trust / total per case: "
              f"median {100 * np.median(share):.1f} %, max {100 * np.max(share):.1f} % (shared 2-core machine: noisy)")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
