"""The FPFH keypoint cap of ``register_clouds`` (``features.MAX_KEYPOINTS``): registration recall, errors and time
per cap on the shared LiDAR scans, each also moved by random rigid motions (the strided keypoint subset follows the
voxel-key order, so a moved cloud gets another subset: the motions test the cap's luck as well as its size), and
on the 3DMatch fragments for the caps that reach them.

    python benchmarks/keypoint_cap.py [--caps 10000,7000,5000,3500] [--motions 6] [--rooms 6]

LiDAR: the 3 KITTI pairs (0.3 m voxel) and the fast_gicp outdoor pair (0.3 m), source moved by ``--motions``
rigid motions (the first: none; the others: a uniform random rotation and up to 10 m, seeded), success by the
paper's KITTI rule (RRE < 5 deg, RTE < 2 m) and the stricter PointDSC one (RTE < 0.6 m).  3DMatch: the 19 shared
pairs as stored at 5 cm, success by the benchmark's RMSE < 0.2 m, only for caps below the largest cloud's count.
Synthetic rooms: the first ``--rooms`` pairs of ``synthetic-indoor`` (~25k points, the bench's FPFH voxel of 2 x the
median spacing, ~4 cm: ~11k centroids per cloud), with ``qreg`` and with ``q`` (no local optimisation), RMSE < 0.2 m.
Times: the whole ``register_clouds`` call, median over cases (the CPU is shared: compare within one run).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial.transform import Rotation

import qreg3d
from qreg3d.data import DATASETS
from qreg3d.data.io import read_points, read_transform
from qreg3d.data.kitti import load_kitti
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.metrics import PROTOCOLS
from qreg3d.preprocess import median_spacing, voxel_downsample


def lidar_cases(motions: int):
    """[(name, source (N, 3), target (M, 3), T source -> target)] with each source moved ``motions`` ways."""
    base = [(p.name, p.source, p.target, p.transformation) for p in load_kitti(require_data("kitti"), voxel_size=0)]
    gicp = require_data("lidar_fast_gicp")
    base.append(("fast_gicp", read_points(gicp / "251371071.pcd"), read_points(gicp / "251370668.pcd"),
                 read_transform(gicp / "relative.txt")))
    rng = np.random.default_rng(0)
    out = []
    for name, s, t, T in base:
        for m in range(motions):
            M = np.eye(4)
            if m:
                M[:3, :3], M[:3, 3] = Rotation.random(random_state=rng).as_matrix(), rng.uniform(-10, 10, 3)
            out.append((f"{name} #{m}", s @ M[:3, :3].T + M[:3, 3], t, T @ np.linalg.inv(M)))
    return out


def errors(T, T_gt):
    dR = T[:3, :3].T @ T_gt[:3, :3]
    rre = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return rre, float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--caps", default="10000,7000,5000,3500")
    ap.add_argument("--motions", type=int, default=6)
    ap.add_argument("--rooms", type=int, default=6)
    args = ap.parse_args()
    caps = [int(c) for c in args.caps.split(",")]
    cases = lidar_cases(args.motions)
    frag = load_fragment_pairs(require_data("3dmatch"), voxel_size=None)
    largest = max(len(voxel_downsample(x, 0.05)) for p in frag for x in (p.source, p.target))
    rooms = DATASETS["synthetic-indoor"](None, limit=args.rooms)
    qreg3d.register_clouds(cases[0][1], cases[0][2], voxel_size=0.3)  # warm-up (imports, Open3D, faiss)
    rows = []
    for cap in caps:
        res = {"ok": [], "strict": [], "rre": [], "rte": [], "time": [], "matches": []}
        for name, s, t, T in cases:
            t0 = time.perf_counter()
            r = qreg3d.register_clouds(s, t, voxel_size=0.3, max_keypoints=cap)
            res["time"].append(time.perf_counter() - t0)
            rre, rte = errors(r.transformation, T)
            res["ok"].append(rre < 5 and rte < 2)
            res["strict"].append(rre < 5 and rte < 0.6)
            res["rre"].append(rre)
            res["rte"].append(rte)
            res["matches"].append(r.diagnostics["num_matches"])
        failed = [n for (n, *_), ok in zip(cases, res["ok"]) if not ok]
        rows.append([f"LiDAR (3 KITTI + fast_gicp) x {args.motions} motions", cap, len(cases),
                     f"{100 * np.mean(res['ok']):.1f}", f"{100 * np.mean(res['strict']):.1f}",
                     f"{np.median(res['rre']):.2f}", f"{100 * np.median(res['rte']):.1f}",
                     int(np.median(res["matches"])), f"{1000 * np.median(res['time']):.0f}",
                     ", ".join(failed) or "-"])
        if cap < largest:
            ok, times, matches = [], [], []
            for p in frag:
                t0 = time.perf_counter()
                r = qreg3d.register_clouds(p.source, p.target, voxel_size=0.05, max_keypoints=cap,
                                           inlier_threshold=0.075)
                times.append(time.perf_counter() - t0)
                ok.append(bool(PROTOCOLS["3dmatch-rmse"](r.transformation, p)["success"]))
                matches.append(r.diagnostics["num_matches"])
            rows.append(["3DMatch fragments as stored (5 cm)", cap, len(frag), f"{100 * np.mean(ok):.1f}", "-",
                         "-", "-", int(np.median(matches)), f"{1000 * np.median(times):.0f}", "-"])
        for method in ("qreg", "q"):
            ok, times, matches = [], [], []
            for p in rooms:
                t0 = time.perf_counter()
                r = qreg3d.register_clouds(p.source, p.target, voxel_size=2 * median_spacing(p.source),
                                           method=method, max_keypoints=cap)
                times.append(time.perf_counter() - t0)
                ok.append(bool(PROTOCOLS["3dmatch-rmse"](r.transformation, p)["success"]))
                matches.append(r.diagnostics["num_matches"])
            failed = [p.name for p, o in zip(rooms, ok) if not o]
            rows.append([f"synthetic rooms, {method}", cap, len(rooms), f"{100 * np.mean(ok):.1f}", "-", "-", "-",
                         int(np.median(matches)), f"{1000 * np.median(times):.0f}", ", ".join(failed) or "-"])
    print(f"Largest 3DMatch cloud at 5 cm: {largest} voxel centroids (caps at or above it leave 3DMatch unchanged)\n")
    print(markdown_table(["input", "max_keypoints", "cases", "RR % (5 deg, 2 m)", "RR % (5 deg, 0.6 m)",
                          "median RRE deg", "median RTE cm", "median matches", "median ms", "failed"], rows))


if __name__ == "__main__":
    main()
