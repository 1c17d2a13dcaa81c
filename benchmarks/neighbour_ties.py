"""How often the k-neighbourhoods of matched points depend on where the cloud sits (docs/speed.md, "Invariance").

    python benchmarks/neighbour_ties.py [--pairs N] [--k 50]

For the shared 3DMatch / 3DLoMatch pairs at 2.5 cm and the source side of K = 5000 GT + random-outlier matches at 5 %
(seed = pair index, as benchmarks/speed.py), counts the distinct matched points whose k-neighbourhood (as a set)
differs between the cloud and the same cloud moved (random rotation + 10 m; rotation + 1 km and x10 scale), for a
plain ``cKDTree.query`` and for :func:`qreg3d.core.surface.neighbourhoods` (ties at the k-th place broken by index), and
how many of the points have a tie at the k-th place at all, and whether ``workers=-1`` (the default of
:func:`~qreg3d.core.surface.neighbourhoods`) returns the neighbours of ``workers=1`` in the same order.
"""
from __future__ import annotations

import argparse

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial import cKDTree

from qreg3d.core.surface import TIE_RTOL, neighbourhoods, unique_rows
from qreg3d.lab.trust_suite import similarity

MOVES = {"rot+10m": similarity(1, 10.0), "rot+1km x10": similarity(2, 1000.0, 10.0)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None)
    ap.add_argument("--k", type=int, default=50)
    args = ap.parse_args()
    from qreg3d.data.synthetic import correspondences_from_ground_truth
    from qreg3d.data.threedmatch import load_fragment_pairs

    pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:args.pairs]
    k, total, same_order = args.k, np.zeros(2 + 2 * len(MOVES), dtype=int), True
    for j, pr in enumerate(pairs):
        c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.05, seed=j,
                                                 match_radius=0.025)
        cloud = pr.source
        centres = cloud[c[:, 0]][unique_rows(cloud[c[:, 0]])[0]]
        tree = cKDTree(cloud)
        d, plain = tree.query(centres, k=k + 1)
        same_order &= bool(np.array_equal(plain, tree.query(centres, k=k + 1, workers=-1)[1]))
        row = [len(centres), int((d[:, k] <= d[:, k - 1] * (1 + TIE_RTOL)).sum())]
        ours = neighbourhoods(cloud, centres, k)[0]
        for s, R, t in MOVES.values():
            moved, mc = s * cloud @ R.T + t, s * centres @ R.T + t
            plain_m = cKDTree(moved).query(mc, k=k)[1]
            ours_m = neighbourhoods(moved, mc, k)[0]
            row += [int((np.sort(plain[:, :k], 1) != np.sort(plain_m, 1)).any(1).sum()),
                    int((np.sort(ours, 1) != np.sort(ours_m, 1)).any(1).sum())]
        total += row
    header = ["distinct matched points", f"tied at the {k}-th place"]
    for m in MOVES:
        header += [f"set changed, {m}: cKDTree", f"set changed, {m}: neighbourhoods()"]
    print(f"{len(pairs)} pairs of shared/data/3dmatch (2.5 cm), source side, k = {k}, summed over pairs\n")
    print(markdown_table(header, [total.tolist()]))
    verdict = "same neighbours in the same order on every pair" if same_order else "DIFFERENT on some pair"
    print(f"\ncKDTree.query workers=-1 vs workers=1: {verdict}")


if __name__ == "__main__":
    main()
