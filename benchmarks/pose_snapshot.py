"""Pose snapshot of the shared real pairs: proves a refactor changes no result, bit for bit.

    python benchmarks/pose_snapshot.py --save before.npz          # on the old commit
    python benchmarks/pose_snapshot.py --compare before.npz       # on the new one: exit 1 if any pose differs

Every 3DMatch / 3DLoMatch pair of shared/data (2.5 cm clouds) is registered by each method of ``--methods`` on
K = 5000 GT + random outlier correspondences at 5 % and 0.5 % inliers (``--ratios``) and on FPFH (5 cm, mutual)
matches, and by ``register_clouds`` (FPFH, 5 cm).  ``--compare`` prints, per setting and method, how many results
are bit-identical (pose, confidence, reliable, fitness, inlier RMSE, inlier count, message, the trust evidence both
snapshots have), the largest rotation / translation / confidence difference of the others and how many kept the
same trust and scoring ("same trust").
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from _common import require_data, rotation_error_deg

import qreg3d
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs

THRESHOLD = 0.075


def snapshot(methods, limit, raw, ratios=(0.05, 0.005), fpfh=True):
    pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:limit]
    out = {}
    for i, pr in enumerate(pairs):
        inputs = []
        for ratio in ratios:
            c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, ratio,
                                                     seed=i, match_radius=0.025)
            inputs.append((f"gt{ratio:g}", (pr.source[c[:, 0]], pr.target[c[:, 1]])))
        if fpfh:
            src, tgt, c, _ = qreg3d.frontend.fpfh_correspondences(pr.source, pr.target, 0.05)
            inputs.append(("fpfh", (src[c[:, 0]], tgt[c[:, 1]])))
        for label, corr in inputs:
            for m in methods:
                res = qreg3d.register(pr.source, pr.target, corr, method=m.removesuffix("+icp"),
                                      inlier_threshold=THRESHOLD, seed=i, refine="icp" if m.endswith("+icp") else None)
                out[f"{label}|{m}|{pr.name}"] = res.transformation
                out[f"{label}|{m}|{pr.name}|confidence"] = np.array(res.confidence)
                _trust(out, f"{label}|{m}|{pr.name}", res)
        if raw:
            res = qreg3d.register_clouds(pr.source, pr.target, voxel_size=0.05)
            out[f"register_clouds|qreg|{pr.name}"] = res.transformation
            _trust(out, f"register_clouds|qreg|{pr.name}", res)
        print(f"{i + 1}/{len(pairs)} {pr.name}", file=sys.stderr)
    return out


def _trust(out, key, res):
    """What trust and scoring report beside the pose: (confidence, reliable, fitness, inlier RMSE, inliers) and the
    message, so ``--compare`` also proves a refactor of the trust step changes none of them."""
    out[key + "|trust"] = np.array([res.confidence, res.reliable, res.fitness, res.inlier_rmse, res.num_inliers])
    out[key + "|message"] = np.array(res.message)
    out[key + "|evidence"] = np.array(json.dumps(res.diagnostics.get("trust", {}), sort_keys=True))


def _same_trust(new, old, key) -> bool:
    """Trust arrays, messages and the trust evidence (the entries both snapshots have) bit-identical, or absent
    from both snapshots."""
    same = all((k in new) == (k in old) and (k not in new or np.array_equal(new[k], old[k]))
               for k in (key + "|trust", key + "|message"))
    k = key + "|evidence"
    if k in new and k in old:
        a, b = json.loads(str(new[k])), json.loads(str(old[k]))
        same = same and all(json.dumps(a[n]) == json.dumps(b[n]) for n in set(a) & set(b))  # NaN-safe
    return same


def compare(new, old):
    groups, identical = {}, True
    for key in sorted(set(old) | set(new)):
        if key.endswith(("|confidence", "|trust", "|message", "|evidence")):
            continue
        label, method = key.split("|")[:2]
        g = groups.setdefault((label, method), {"n": 0, "same": 0, "rot": 0.0, "trans": 0.0, "missing": 0,
                                                "conf": 0.0, "trust": 0})
        g["n"] += 1
        if key not in old or key not in new:
            g["missing"] += 1
            identical = False
            continue
        a, b = new[key], old[key]
        ca, cb = new.get(key + "|confidence"), old.get(key + "|confidence")
        if ca is not None and cb is not None:
            g["conf"] = max(g["conf"], abs(float(ca) - float(cb)))
        same_trust = _same_trust(new, old, key)
        g["trust"] += same_trust
        if np.array_equal(a, b) and (ca is None or cb is None or float(ca) == float(cb)) and same_trust:
            g["same"] += 1
            continue
        identical = False
        g["rot"] = max(g["rot"], float(rotation_error_deg(a[:3, :3], b[:3, :3])))
        g["trans"] = max(g["trans"], float(np.linalg.norm(a[:3, 3] - b[:3, 3])))
    print("| input | method | pairs | bit-identical | max ΔR deg | max Δt m | max Δconfidence | same trust "
          "| missing |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (label, method), g in groups.items():
        print(f"| {label} | {method} | {g['n']} | {g['same']} | {g['rot']:.3g} | {g['trans']:.3g} | "
              f"{g['conf']:.3g} | {g['trust']} | {g['missing']} |")
    return identical


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="qreg,q,qreg-pca,rl,sc2pcr,ransac-1k,wk",
                    help="comma-separated; NAME+icp: the method with refine='icp'")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs")
    ap.add_argument("--no-raw", action="store_true", help="skip register_clouds")
    ap.add_argument("--ratios", default="0.05,0.005", help="inlier ratios of the GT + outlier inputs")
    ap.add_argument("--no-fpfh", action="store_true", help="skip the FPFH matches")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", help="write the snapshot (.npz)")
    g.add_argument("--compare", help="compare with a saved snapshot; exit 1 unless every pose is bit-identical")
    args = ap.parse_args()
    snap = snapshot(args.methods.split(","), args.pairs, not args.no_raw,
                    tuple(float(r) for r in args.ratios.split(",")), not args.no_fpfh)
    if args.save:
        np.savez(args.save, **snap)
        print(f"wrote {len(snap)} entries to {args.save}")
        return
    with np.load(args.compare, allow_pickle=False) as f:
        old = {k: f[k] for k in f.files}
    sys.exit(0 if compare(snap, old) else 1)


if __name__ == "__main__":
    main()
