"""qreg against its peers on the same matches, in the same run (issue 21): Open3D RANSAC-50K (its tutorial's
recipe, ``method="open3d-ransac-50k"``) and KISS-Matcher's ``prune_and_solve`` (``method="kiss-matcher"``) through
the same ``register`` call (the trust step included for all), and raw scans (``register_clouds`` against
KISS-Matcher's own pipeline); plus the cold / warm start of a fresh process.

    python benchmarks/peers_speed.py [--pairs 8] [--repeat 2] [--out benchmarks/results_peers_speed.md]

Cases: (a) K = 5000 GT + outlier matches at 5 % on the shared 3DMatch pairs (2.5 cm, threshold 7.5 cm), (a') the
same at 0.3 % and 0.2 % (qreg's two-point step);
(b) FPFH matches of those fragments voxelised at 5 cm, Open3D's normal signs, threshold 10 cm (SC2-PCR's protocol);
(c) FPFH keypoint matches (0.3 m voxels) of the shared KITTI scans and the fast_gicp LiDAR pair, surfaces on the
clouds as stored, default threshold; (d) raw scans (3DMatch 5 cm, LiDAR 0.3 m).  Each method's fastest of
``--repeat`` interleaved runs per case, wall clock; RR: rotation error < 15 deg and translation error < 0.3 m
(3DMatch), < 5 deg and 0.6 m (LiDAR).  Last, ``qreg3d register`` from a shell against the same call in-process.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
from _common import markdown_table, require_data, rotation_error_deg

import qreg3d
from qreg3d.data.io import read_points, read_transform
from qreg3d.data.kitti import load_kitti_scans
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.estimators.kiss_matcher import kiss_matcher_register_clouds

METHODS = ("qreg", "open3d-ransac-50k", "kiss-matcher")
LOW_RATIOS = (0.003, 0.002)
LIMITS = {"3dmatch": (15.0, 0.3), "kitti": (5.0, 0.6)}


def cases(num_pairs):
    """(setting, dataset, name, kwargs of register or None for raw, T_gt, raw voxel)."""
    for i, pr in enumerate(load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:num_pairs]):
        c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.05, seed=i,
                                                 match_radius=0.025)
        yield ("(a) K=5000, 5 %", "3dmatch", pr.name, dict(source=pr.source, target=pr.target, seed=i,
               correspondences=(pr.source[c[:, 0]], pr.target[c[:, 1]]), inlier_threshold=0.075), pr.transformation)
        src, tgt, cf, _ = qreg3d.frontend.fpfh_correspondences(pr.source, pr.target, 0.05)
        for ratio in LOW_RATIOS:  # the two-point step (issue 21: <= 0.3 s per pair)
            c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, ratio, seed=i,
                                                     match_radius=0.025)
            yield (f"(a') K=5000, {100 * ratio:g} %", "3dmatch", pr.name, dict(
                source=pr.source, target=pr.target, seed=i, correspondences=(pr.source[c[:, 0]], pr.target[c[:, 1]]),
                inlier_threshold=0.075), pr.transformation)
        yield ("(b) FPFH 5 cm", "3dmatch", pr.name, dict(source=src, target=tgt, seed=i, inlier_threshold=0.10,
               correspondences=(src[cf[:, 0]], tgt[cf[:, 1]])), pr.transformation)
        yield ("(d) raw 3DMatch 5 cm", "3dmatch", pr.name, dict(source=pr.source, target=pr.target, voxel=0.05),
               pr.transformation)
    for i, (name, source, target, T) in enumerate(lidar_scans()):
        src, tgt, cf, _ = qreg3d.frontend.fpfh_correspondences(source, target, 0.3)
        yield ("(c) LiDAR FPFH 0.3 m", "kitti", name, dict(source=source, target=target, seed=i,
               correspondences=(src[cf[:, 0]], tgt[cf[:, 1]])), T)
        yield ("(d) raw LiDAR 0.3 m", "kitti", name, dict(source=source, target=target, voxel=0.3), T)


def lidar_scans():
    """The shared KITTI scans and the fast_gicp outdoor pair, as stored: [(name, source, target, T source->target)]."""
    out = [(pr.name, pr.source, pr.target, pr.transformation) for pr in load_kitti_scans(require_data("kitti"))]
    gicp = require_data("lidar_fast_gicp")
    return out + [("fast_gicp", read_points(gicp / "251371071.pcd"), read_points(gicp / "251370668.pcd"),
                   read_transform(gicp / "relative.txt"))]


def run(method, kw):
    t0 = time.perf_counter()
    if "voxel" in kw:
        if method == "kiss-matcher":
            T = kiss_matcher_register_clouds(kw["source"], kw["target"], kw["voxel"]).transformation
        else:
            T = qreg3d.register_clouds(kw["source"], kw["target"], voxel_size=kw["voxel"], method=method).transformation
    else:
        T = qreg3d.register(method=method, **kw).transformation
    return time.perf_counter() - t0, T


def registered(T, T_gt, dataset):
    max_r, max_t = LIMITS[dataset]
    return bool(rotation_error_deg(T[:3, :3], T_gt[:3, :3]) < max_r and np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < max_t)


_START = ("import time; t0 = time.perf_counter(); import numpy as np, qreg3d; t1 = time.perf_counter(); "
          "rng = np.random.default_rng(0); x = rng.normal(size=(3000, 3)); x[:, 2] = 0.3 * x[:, 0] ** 2; "
          "r = qreg3d.register(x, x + 0.1, np.c_[np.arange(500), np.arange(500)]); "
          "print(t1 - t0, time.perf_counter() - t1, r.timings.get('warmup', 0.0), time.process_time())")


def start_times(cache):
    """(import s, first register s, its warmup s, the process's CPU s) of a fresh process with NUMBA_CACHE_DIR=cache
    (wall clock, but for the CPU time, which the load of a shared machine inflates less)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", _START], env=env, capture_output=True, text=True, check=True)
    return [float(v) for v in out.stdout.split()]


def summary_row(setting, times, ok):
    med = {m: np.median(times[(s, m)]) for s, m in times if s == setting}
    row = [setting, len(times[(setting, "qreg")])]
    for m in METHODS:
        row.append(f"{1000 * med[m]:.0f} ms ({100 * np.mean(ok[(setting, m)]):.0f} %)" if m in med else "-")
        if m != "qreg":
            row.append(f"{med['qreg'] / med[m]:.2f}" if m in med else "-")
    return row


def shell_times(repeat):
    """(in-process s, shell s, shell CPU s): the fastest of ``repeat`` warm ``register`` calls on pair 0 (K = 5000,
    5 %) in this process, and of ``python -m qreg3d register`` on the same clouds and matches (.npy) from a shell."""
    pr = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[0]
    c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.05, seed=0,
                                             match_radius=0.025)
    inside = min(run("qreg", dict(source=pr.source, target=pr.target, correspondences=c, inlier_threshold=0.075,
                                  seed=0))[0] for _ in range(repeat + 1))
    with tempfile.TemporaryDirectory() as tmp:
        paths = [os.path.join(tmp, f"{n}.npy") for n in ("source", "target", "matches")]
        for path, a in zip(paths, (pr.source, pr.target, c)):
            np.save(path, a)
        cmd = [sys.executable, "-m", "qreg3d", "register", paths[0], paths[1], "-c", paths[2], "--threshold",
               "0.075", "--seed", "0", "--output", os.path.join(tmp, "T.txt")]
        shell, shell_cpu = np.inf, np.inf
        for _ in range(repeat + 1):
            t0, c0 = time.perf_counter(), _children_cpu()
            subprocess.run(cmd, check=True, capture_output=True)
            shell, shell_cpu = min(shell, time.perf_counter() - t0), min(shell_cpu, _children_cpu() - c0)
    return inside, shell, shell_cpu


def _children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=8, help="3DMatch pairs (KITTI: all shared scans)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the tables to this markdown file")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        cold, warm = start_times(cache), start_times(cache)
    times, ok = {}, {}
    for setting, dataset, name, kw, T_gt in cases(args.pairs):
        methods = ("qreg", "kiss-matcher") if "voxel" in kw else METHODS
        best, pose = {m: np.inf for m in methods}, {}
        for _ in range(args.repeat):
            for m in methods:
                dt, pose[m] = run(m, kw)
                best[m] = min(best[m], dt)
        for m in methods:
            times.setdefault((setting, m), []).append(best[m])
            ok.setdefault((setting, m), []).append(registered(pose[m], T_gt, dataset))
        print(setting, name, {m: round(1000 * v) for m, v in best.items()}, file=sys.stderr)
    header = ["setting", "pairs", "qreg median (RR)", "Open3D RANSAC-50K", "qreg / Open3D", "KISS-Matcher",
              "qreg / KISS"]
    settings = list(dict.fromkeys(s for s, _ in times))
    table = markdown_table(header, [summary_row(s, times, ok) for s in settings if not s.startswith("(a')")])
    low = markdown_table(header, [summary_row(s, times, ok) for s in settings if s.startswith("(a')")])
    start = markdown_table(["start", "import qreg3d", "first register", "of which warmup (JIT)", "process CPU"],
                           [[label, *(f"{v:.2f} s" for v in vals)] for label, vals in (("cold (empty cache)", cold),
                                                                                       ("warm (cache filled)", warm))])
    inside, shell, shell_cpu = shell_times(args.repeat)
    start += (f"\n\n`qreg3d register` from a shell on 3DMatch pair 0 (K = 5000, 5 %, .npy inputs, warm cache): "
              f"{shell:.2f} s (CPU {shell_cpu:.2f} s) against {inside:.2f} s in-process (+{shell - inside:.2f} s), "
              f"fastest of {args.repeat + 1}.")
    text = table + "\n\nqreg's two-point step (K = 5000 at 0.3 / 0.2 % inliers):\n\n" + low + "\n\n" + start
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(f"`python benchmarks/peers_speed.py --pairs {args.pairs} --repeat {args.repeat}`\n\n" + text + "\n")


if __name__ == "__main__":
    main()
