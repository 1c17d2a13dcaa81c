"""The keypoint caps of ``register_clouds``: FPFH (``features.MAX_KEYPOINTS``): registration recall, errors and time
per cap on the shared LiDAR scans, each also moved by random rigid motions (the strided keypoint subset follows the
voxel-key order, so a moved cloud gets another subset: the motions test the cap's luck as well as its size), and
on the 3DMatch fragments for the caps that reach them.

    python benchmarks/keypoint_cap.py [--caps 10000,7000,5000,3500] [--motions 6] [--rooms 6]
                                      [--learned-caps none,4000,3000,2500,2000] [--learned-motions 3] [--skip-fpfh]

LiDAR: the 3 KITTI pairs (0.3 m voxel) and the fast_gicp outdoor pair (0.3 m), source moved by ``--motions``
rigid motions (the first: none; the others: a uniform random rotation and up to 10 m, seeded), success by the
paper's KITTI rule (RRE < 5 deg, RTE < 2 m) and the stricter PointDSC one (RTE < 0.6 m).  3DMatch: the 19 shared
pairs as stored at 5 cm, success by the benchmark's RMSE < 0.2 m, only for caps below the largest cloud's count.
Synthetic rooms: the first ``--rooms`` pairs of ``synthetic-indoor`` (~25k points, the bench's FPFH voxel of 2 x the
median spacing, ~4 cm: ~11k centroids per cloud), with ``qreg`` and with ``q`` (no local optimisation), RMSE < 0.2 m.
Times: the whole ``register_clouds`` call (learned: its two steps, ``match_clouds`` + ``register``), median over
cases (the CPU is shared: compare within one run).

``--learned-caps none,4000,3000,2500,2000``: the learned matcher's cap (``qreg3d.frontend.learned.MAX_KEYPOINTS``,
``features="learned"``) on the 19 3DMatch pairs at 5 cm, each source also moved by ``--learned-motions`` - 1 random
rigid motions (the matcher is rotation invariant; the subset is not), and on the first ``--rooms`` rooms of
``synthetic-indoor`` and of ``synthetic-indoor-lo`` (overlap 0.1-0.3) at 5 cm (seeds the matcher never trained on:
its rooms are seeded from 1000).  RR (RMSE < 0.2 m), RR of the 9 held-out
pairs (a fragment 21 or 34: the others trained the matcher), the mean inlier ratio of the matches (10 cm).
``--learned-caps ""`` skips it; ``--skip-fpfh`` runs only it.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial.transform import Rotation

import qreg3d
from qreg3d.data import DATASETS
from qreg3d.data.io import read_points, read_transform
from qreg3d.data.kitti import load_kitti
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.lab.metrics import PROTOCOLS, inlier_ratio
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
            M = random_motion(rng) if m else np.eye(4)
            out.append((f"{name} #{m}", s @ M[:3, :3].T + M[:3, 3], t, T @ np.linalg.inv(M)))
    return out


def random_motion(rng) -> np.ndarray:
    """(4, 4) rigid motion: a uniform random rotation and a translation of up to 10 m per axis (seeded ``rng``)."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = Rotation.random(random_state=rng).as_matrix(), rng.uniform(-10, 10, 3)
    return M


def errors(T, T_gt):
    dR = T[:3, :3].T @ T_gt[:3, :3]
    rre = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return rre, float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def moved(pair, motions: int, rng):
    """``pair`` and ``motions`` - 1 copies with the source moved by a random rigid motion (GT updated)."""
    out = [pair]
    for _ in range(motions - 1):
        M = random_motion(rng)
        out.append(dataclasses.replace(pair, name=f"{pair.name} (moved)", source=pair.source @ M[:3, :3].T + M[:3, 3],
                                       transformation=pair.transformation @ np.linalg.inv(M)))
    return out


def learned_rows(caps, motions: int, rooms: int):
    """Rows of the learned matcher's cap table (module docstring)."""
    from qreg3d.frontend.learned import load_matcher
    from qreg3d.lab.train import DataConfig, _fragments

    hold = set(DataConfig().holdout_fragments)
    rng = np.random.default_rng(0)
    frag = [m for p in load_fragment_pairs(require_data("3dmatch"), voxel_size=None) for m in moved(p, motions, rng)]
    held = [bool(_fragments(p.name.split(" ")[0]) & hold) for p in frag]  # the training split's own rule
    sets = [(f"3DMatch fragments (5 cm) x {motions} poses", frag),
            ("synthetic rooms (5 cm)", DATASETS["synthetic-indoor"](None, limit=rooms)),
            ("synthetic rooms, overlap 0.1-0.3 (5 cm)", DATASETS["synthetic-indoor-lo"](None, limit=rooms))]
    model = load_matcher(None)
    qreg3d.register_clouds(frag[0].source, frag[0].target, voxel_size=0.05, features="learned", checkpoint=model)
    rows = []
    for cap in caps:
        for label, cases in sets:
            ok, ir, times = [], [], []
            for p in cases:
                # register_clouds' two steps, so that the matches are at hand for the IR (no scores: the
                # learned confidences pick the matches only, as register_clouds does)
                t0 = time.perf_counter()
                m = qreg3d.frontend.match_clouds(p.source, p.target, 0.05, features="learned", checkpoint=model,
                                                 max_keypoints=cap)
                r = qreg3d.register(m.dense_source, m.dense_target, (m.p, m.q), inlier_threshold=0.075)
                times.append(time.perf_counter() - t0)
                ok.append(bool(PROTOCOLS["3dmatch-rmse"](r.transformation, p)["success"]))
                ir.append(inlier_ratio(m.p, m.q, p.transformation, 0.1))
            failed = sorted({p.name.split(" ")[0] for p, o in zip(cases, ok) if not o})
            rr_held = (f"{100 * np.mean([o for o, h in zip(ok, held) if h]):.1f}" if cases is frag else "-")
            rows.append([label, "none" if cap is None else cap, len(cases), f"{100 * np.mean(ok):.1f}", rr_held,
                         f"{100 * np.mean(ir):.1f}", f"{1000 * np.median(times):.0f}", ", ".join(failed) or "-"])
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--caps", default="10000,7000,5000,3500")
    ap.add_argument("--motions", type=int, default=6)
    ap.add_argument("--rooms", type=int, default=6)
    ap.add_argument("--learned-caps", default="none,4000,3000,2500,2000")
    ap.add_argument("--learned-motions", type=int, default=3)
    ap.add_argument("--skip-fpfh", action="store_true")
    args = ap.parse_args()
    if args.learned_caps:
        caps = [None if c == "none" else int(c) for c in args.learned_caps.split(",")]
        rows = learned_rows(caps, args.learned_motions, args.rooms)
        print("Learned matcher (`features=\"learned\"`), `max_keypoints` per cloud:\n")
        print(markdown_table(["input", "max_keypoints", "cases", "RR %", "RR % held-out pairs", "mean IR %",
                              "median ms", "failed"], rows))
        print()
    if args.skip_fpfh:
        return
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
