"""The surfaces stage's parts, timed alone on the same inputs in one run (issue 21): the k-NN choices (scipy
cKDTree with 1 / all workers, pykdtree where installed, and ``neighbourhoods``, the tie-broken query qreg uses) and
the quadric fit + frames (the array-API reference ``fit_local_quadrics`` + ``local_frames`` on the gathered
patches against the fused numba kernel ``core.kernels.quadric_frames``).

    python benchmarks/kernel_speed.py [--repeats 5] [--pairs 4]

Inputs: the distinct source points of K = 5000 GT + outlier matches (5 %) on the shared 3DMatch pairs at 2.5 cm,
and 5000 random points of the shared KITTI scans (0.1 m voxels).  k = 50.  Prints, per input, the fastest of
``--repeats`` in wall and process-CPU ms, and how many rows of each k-NN equal ``neighbourhoods``' sets.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial import cKDTree

from qreg3d.core import kernels
from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods, unique_rows
from qreg3d.data.kitti import load_kitti_scans
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs

K_NN = 50


def fastest(fn, repeats):
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        best_wall, best_cpu = min(best_wall, time.perf_counter() - w), min(best_cpu, time.process_time() - c)
    return out, 1000 * best_wall, 1000 * best_cpu


def inputs(num_pairs):
    for i, pr in enumerate(load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:num_pairs]):
        c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.05, seed=i,
                                                 match_radius=0.025)
        p = pr.source[c[:, 0]]
        yield f"3DMatch {pr.name}", pr.source, p[unique_rows(p)[0]]
    for pr in load_kitti_scans(require_data("kitti"), voxel_size=0.1)[:1]:
        rng = np.random.default_rng(0)
        yield f"KITTI {pr.name}", pr.source, pr.source[rng.choice(len(pr.source), 5000, replace=False)]


def same_sets(a, b):
    return int(np.sum(np.all(np.sort(a, axis=1) == np.sort(b, axis=1), axis=1)))


def measure(cloud, centres, repeats):
    tree = cKDTree(cloud, balanced_tree=False, compact_nodes=False)
    row = {}
    (idx, _), *row["neighbourhoods"] = fastest(lambda: neighbourhoods(cloud, centres, K_NN, tree), repeats)
    for workers in (1, -1):
        (_, i), *row[f"cKDTree w={workers}"] = fastest(lambda: tree.query(centres, K_NN, workers=workers), repeats)
        row[f"cKDTree w={workers}"].append(same_sets(i, idx))
    try:
        from pykdtree.kdtree import KDTree
        ptree = KDTree(cloud)
        (_, i), *row["pykdtree"] = fastest(lambda: ptree.query(centres, k=K_NN), repeats)
        row["pykdtree"].append(same_sets(i.astype(np.int64), idx))
    except ImportError:
        pass
    kernels.warmup()
    _, *row["reference fit + frames"] = fastest(lambda: local_frames(fit_local_quadrics(cloud[idx], centres)), repeats)
    _, *row["numba fused kernel"] = fastest(lambda: kernels.quadric_frames(cloud, idx, centres), repeats)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pairs", type=int, default=4)
    args = ap.parse_args()
    rows = []
    for name, cloud, centres in inputs(args.pairs):
        row = measure(cloud, centres, args.repeats)
        for what, (wall, cpu, *same) in row.items():
            rows.append([name, len(cloud), len(centres), what, f"{wall:.1f}", f"{cpu:.1f}",
                         f"{same[0]} / {len(centres)}" if same else "-"])
        ref, ker = row["reference fit + frames"], row["numba fused kernel"]
        rows.append([name, "", "", "reference / kernel", f"{ref[0] / ker[0]:.2f}x", f"{ref[1] / ker[1]:.2f}x", ""])
    print(markdown_table(["input", "cloud", "centres", "what", "wall ms", "CPU ms", "same sets as neighbourhoods"],
                         rows))


if __name__ == "__main__":
    main()
