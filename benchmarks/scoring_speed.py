"""Speed of the exhaustive scorer (docs/design.md, "Scoring"): row counting of an inlier mask, and
`score_hypotheses` for H hypotheses x K correspondences.

    python benchmarks/scoring_speed.py [--H 20000] [--K 5000]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from qreg3d.core.scoring import score_hypotheses


def best_of(f, n=5):
    f()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1000 * min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--H", type=int, default=20000)
    ap.add_argument("--K", type=int, default=5000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    mask = rng.random((2000, args.K)) < 0.01
    print(f"row counts of a 2000 x {args.K} inlier mask (best of 5):")
    print(f"  np.count_nonzero(axis=1):        {best_of(lambda: np.count_nonzero(mask, axis=1)):.2f} ms")
    print(f"  add.reduce(uint8 view, uint16):  {best_of(lambda: np.add.reduce(mask.view(np.uint8), axis=1, dtype=np.uint16)):.2f} ms")
    p = rng.uniform(-2, 2, (args.K, 3))
    q = p + rng.normal(scale=0.5, size=p.shape)
    R = Rotation.random(args.H, random_state=1).as_matrix()
    t = rng.normal(size=(args.H, 3))
    ms = best_of(lambda: score_hypotheses(R, t, p, q, 0.075), n=3)
    print(f"score_hypotheses, H = {args.H}, K = {args.K}: {ms:.0f} ms (best of 3)")


if __name__ == "__main__":
    main()
