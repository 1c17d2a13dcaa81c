"""Feature-space nearest neighbours for FPFH matching: cKDTree (the old matcher) against exact BLAS in numpy, raw
faiss-cpu ``IndexFlatL2`` and ``qreg3d.frontend.nearest_neighbours`` (faiss proposes, float64 decides), on the FPFH
descriptors of shared pairs: the first KITTI pair (0.3 m, ~20k x 20k) and the first 3DMatch pair (5 cm, ~5k x 5k).

    python benchmarks/knn_speed.py [--repeats 3]

Prints the median seconds of each and the share of queries whose neighbour (index) and distance (bit for bit)
equal cKDTree's.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial import cKDTree

from qreg3d.data.kitti import load_kitti
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.frontend import feature_points, fpfh, nearest_neighbours


def blas_nearest(a, b, block: int = 256):
    """Exact BLAS nearest neighbours: argmin_j |b_j|^2 / 2 - a . b_j per row block (float64 gemm)."""
    half = 0.5 * np.einsum("ij,ij->i", b, b)
    idx = np.empty(len(a), np.int64)
    for s in range(0, len(a), block):
        idx[s:s + block] = np.argmin(half[None, :] - a[s:s + block] @ b.T, axis=1)
    return np.linalg.norm(a - b[idx], axis=1), idx


def faiss_nearest(a, b):
    import faiss

    index = faiss.IndexFlatL2(b.shape[1])
    index.add(b.astype(np.float32))
    d, j = index.search(a.astype(np.float32), 1)
    return np.sqrt(d[:, 0].astype(np.float64)), j[:, 0].astype(np.int64)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cases = [("kitti 0.3 m", load_kitti(require_data("kitti"), voxel_size=0)[0], 0.3),
             ("3dmatch 5 cm", load_fragment_pairs(require_data("3dmatch"), voxel_size=None)[0], 0.05)]
    rows = []
    for name, pr, voxel in cases:
        s, t = feature_points(pr.source, pr.target, voxel, 10, "FPFH")
        a, b = fpfh(s, voxel), fpfh(t, voxel)
        ref_d, ref_j = cKDTree(b).query(a, workers=-1)
        for label, fn in (("cKDTree", lambda: cKDTree(b).query(a, workers=-1)),
                          ("numpy BLAS float64", lambda: blas_nearest(a, b)),
                          ("faiss IndexFlatL2 (float32)", lambda: faiss_nearest(a, b)),
                          ("nearest_neighbours (faiss + float64 check)", lambda: nearest_neighbours(a, b))):
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                d, j = fn()
                times.append(time.perf_counter() - t0)
            rows.append([name, f"{len(a)} x {len(b)}", label, f"{statistics.median(times):.3f}",
                         f"{100 * np.mean(j == ref_j):.2f}", f"{100 * np.mean(d == ref_d):.2f}"])
    print(markdown_table(["pair", "queries x data", "method", "median s", "same index %", "same distance %"], rows))


if __name__ == "__main__":
    main()
