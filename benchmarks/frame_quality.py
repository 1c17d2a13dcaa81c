"""Frame-quality diagnostic: how often does ONE true correspondence give a usable pose?

For true correspondences of the real 3DMatch/3DLoMatch pairs (source point and its GT nearest target
point, within one voxel), the rotation error of the correspondence's own 1-point pose, as a function of
k, the eigenvalue-gap tolerance and the sign handling; and the motion prior's rejections of true and
false correspondences.  Prints Markdown tables.

    python benchmarks/frame_quality.py [--per-pair 1000]
"""
from __future__ import annotations

import argparse

import numpy as np
from _common import markdown_table, require_data, rotation_error_deg, true_matches

from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.core.hypotheses import PROPER_SIGNS, hypotheses_from_frames
from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods, orient_axes_by_moments


def side(cloud, centres, k, moments):
    idx, _ = neighbourhoods(cloud, centres, k)
    patches = cloud[idx]
    f = local_frames(fit_local_quadrics(patches, centres))
    axes = orient_axes_by_moments(f.axes, patches, centres) if moments else f.axes
    return f, axes


def one_point_errors(pair, corr, k, signs):
    p, q = pair.source[corr[:, 0]], pair.target[corr[:, 1]]
    fp, ap = side(pair.source, p, k, signs == "moments")
    fq, aq = side(pair.target, q, k, signs == "moments")
    S = PROPER_SIGNS if signs == "enumerate" else PROPER_SIGNS[:1]
    R, _, _ = hypotheses_from_frames(p, q, ap, aq, S)
    err = rotation_error_deg(R, pair.transformation[:3, :3]).reshape(len(p), len(S)).min(axis=1)
    gap = np.minimum(fp.gap, fq.gap)
    spec = np.abs(fp.eigenvalues - fq.eigenvalues).max(axis=1)
    return err, gap, spec


def summary(err):
    if len(err) == 0:
        return ["-"] * 4
    return [f"{100 * np.mean(err < a):.1f}" for a in (5, 10, 20)] + [f"{np.median(err):.1f}"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-pair", type=int, default=1000, help="true correspondences sampled per pair")
    args = ap.parse_args()
    pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)
    corrs = [true_matches(pr.source, pr.target, pr.transformation, 0.025, args.per_pair, seed=i)
             for i, pr in enumerate(pairs)]
    print(f"{len(pairs)} real pairs, {sum(map(len, corrs))} true correspondences (GT NN within 2.5 cm)\n")

    print("## 1-point pose rotation error of true correspondences (enumerate = best of the 4 sign patterns)\n")
    rows, cache = [], {}
    for k in (20, 30, 50, 80):
        for signs in ("enumerate", "moments"):
            res = [one_point_errors(pr, c, k, signs) for pr, c in zip(pairs, corrs)]
            err, gap, spec = (np.concatenate(x) for x in zip(*res))
            cache[(k, signs)] = (err, gap, spec)
            for tol in (0.0, 1e-3, 1e-2, 3e-2):
                keep = gap > tol
                rows.append([k, signs, tol, f"{100 * keep.mean():.1f}"] + summary(err[keep]))
    print(markdown_table(["k", "signs", "gap tol", "kept %", "<5 deg %", "<10 deg %", "<20 deg %", "median deg"],
                         rows))

    print("\n## Motion prior (k=50): share of correspondences rejected by max |spectrum difference| > tol\n")
    err, gap, spec = cache[(50, "enumerate")]
    rng = np.random.default_rng(0)
    false_spec = []
    for pr in pairs:  # random (false) pairs, same clouds
        n = args.per_pair
        c = np.c_[rng.integers(0, len(pr.source), n), rng.integers(0, len(pr.target), n)]
        fp, _ = side(pr.source, pr.source[c[:, 0]], 50, False)
        fq, _ = side(pr.target, pr.target[c[:, 1]], 50, False)
        false_spec.append(np.abs(fp.eigenvalues - fq.eigenvalues).max(axis=1))
    false_spec = np.concatenate(false_spec)
    good = err < 10
    rows = []
    for tol in (0.1, 0.25, 0.5, 1.0, 2.0):
        rows.append([tol, f"{100 * np.mean(spec > tol):.1f}", f"{100 * np.mean(spec[good] > tol):.1f}",
                     f"{100 * np.mean(false_spec > tol):.1f}"])
    print(markdown_table(["tol", "true rejected %", "true with <10 deg pose rejected %", "false rejected %"], rows))


if __name__ == "__main__":
    main()
