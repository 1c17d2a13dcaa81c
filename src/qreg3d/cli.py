"""Command line: ``qreg3d demo``, ``qreg3d register SOURCE TARGET``, ``qreg3d methods``."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import api
from .estimators import methods


def _demo(args) -> int:
    from .data.synthetic import correspondences_from_ground_truth, scan_pairs
    from .metrics import pose_errors

    t0 = time.perf_counter()
    pairs = scan_pairs(args.pairs, args.kind, seed=args.seed)
    print(f"generated {len(pairs)} synthetic '{args.kind}' scan pairs in {time.perf_counter() - t0:.1f} s; "
          f"K={args.K} correspondences, {100 * args.inlier_ratio:g} % true matches, method={args.method}\n")
    header = ["pair", "overlap", "IR %", "RRE deg", "RTE cm", "RMSE cm", "inliers", "surfaces ms", "scoring ms",
              "LO ms", "total ms", "reliable"]
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    results = []
    for i, pair in enumerate(pairs):
        corr, is_in = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, args.K,
                                                        args.inlier_ratio, seed=args.seed + i)
        res = api.register(pair.source, pair.target, corr, method=args.method, seed=args.seed)
        e = pose_errors(res.transformation, pair.transformation, pair.source)
        tm = {k: 1000 * v for k, v in res.timings.items()}
        results.append((pair, res))
        print(" | ".join([pair.name, f"{pair.overlap:.2f}", f"{100 * is_in.mean():.1f}", f"{e['rre']:.2f}",
                          f"{100 * e['rte']:.2f}", f"{100 * e['rmse']:.2f}", str(res.num_inliers),
                          f"{tm.get('surfaces', 0):.0f}", f"{tm.get('scoring', 0):.0f}",
                          f"{tm.get('local_optimisation', 0):.0f}", f"{tm['total']:.0f}", str(res.reliable)]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pair, res = results[len(results) // 2]
    try:
        from .viz import save_before_after

        png = out / "demo_pair.png"
        save_before_after(png, pair.source, pair.target, res.transformation,
                          f"{pair.name}: before / after {args.method}")
        print(f"\nwrote {png}")
    except ImportError as e:
        print(f"\nno picture written: {e}")
    return 0


def _register(args) -> int:
    from .data.io import read_correspondences, read_points

    source, target = read_points(args.source), read_points(args.target)
    common = dict(method=args.method, inlier_threshold=args.threshold, k=args.k, seed=args.seed)
    if args.correspondences is None:
        if args.voxel_size is None:
            raise ValueError("give --correspondences FILE ((K, 2) indices or (K, 6) coordinates), or --voxel-size "
                             "to compute FPFH matches")
        res = api.register_clouds(source, target, voxel_size=args.voxel_size, features=args.features,
                                  checkpoint=args.checkpoint, **common)
        return _write_result(args, res, res.diagnostics["num_matches"])
    c = read_correspondences(args.correspondences)
    corr = (c[:, :3], c[:, 3:]) if c.shape[1] == 6 else c
    scores = None
    if args.scores:
        scores = np.loadtxt(args.scores, dtype=np.float64, ndmin=1) if not args.scores.endswith(".npy") \
            else np.load(args.scores)
    res = api.register(source, target, corr, scores=scores, **common)
    return _write_result(args, res, len(c))


def _write_result(args, res, num_correspondences: int) -> int:
    T = res.transformation
    text = "\n".join(" ".join(f"{v:.17g}" for v in row) for row in T) + "\n"
    if args.output:
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    if args.json:
        Path(args.json).write_text(json.dumps(res.to_dict(), indent=1))
    print(f"{res.method}: {res.num_inliers}/{num_correspondences} inliers "
          f"(fitness {res.fitness:.3f}, rmse {res.inlier_rmse:.4g}, threshold {res.inlier_threshold:.4g}), "
          f"{1000 * res.timings['total']:.0f} ms" + ("" if res.reliable else f"; NOT RELIABLE: {res.message}"),
          file=sys.stderr)
    return 0


def _bench(args) -> int:
    from .bench import BenchConfig, run

    cfg = BenchConfig(dataset=args.dataset, root=args.root, methods=args.methods.split(","),
                      correspondences=args.correspondences, protocol=args.protocol, out=args.out,
                      workers=args.workers, limit=args.limit, K=args.K, inlier_ratio=args.inlier_ratio,
                      voxel_size=args.voxel_size, feature_voxel=args.feature_voxel, threshold=args.threshold)
    try:
        run(cfg)
    except KeyboardInterrupt:
        return 130
    print(f"\nwrote {cfg.out}/table.md, table.csv, cdf.png, pairs/, pictures/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="qreg3d", description="Robust point cloud registration with Q-REG.")
    sub = ap.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="register built-in synthetic scan pairs and print a table")
    d.add_argument("--pairs", type=int, default=3)
    d.add_argument("--kind", default="room", choices=["room", "objects"])
    d.add_argument("--K", type=int, default=2000, help="correspondences per pair")
    d.add_argument("--inlier-ratio", type=float, default=0.05)
    d.add_argument("--method", default="qreg", choices=methods())
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="qreg3d_demo", help="folder for the picture")
    d.set_defaults(run=_demo)

    r = sub.add_parser("register", help="register SOURCE to TARGET from a correspondences file")
    r.add_argument("source", help=".ply .pcd .npy .npz .xyz .txt .bin (KITTI) .pth")
    r.add_argument("target")
    r.add_argument("--correspondences", "-c", help=".npy/.npz/.txt: (K, 2) indices or (K, 6) coordinates")
    r.add_argument("--scores", help="optional (K,) match confidences (.npy or text)")
    r.add_argument("--voxel-size", type=float, help="without --correspondences: FPFH matches at this voxel size "
                   "(needs Open3D)")
    r.add_argument("--features", default="fpfh", choices=["fpfh", "learned"],
                   help="with --voxel-size: FPFH (Open3D) or the learned matcher (torch)")
    r.add_argument("--checkpoint", default=None, help="--features learned: a trained model.pt (default: the "
                   "committed checkpoints/matcher_qreg.pt)")
    r.add_argument("--method", "-m", default="qreg", choices=methods())
    r.add_argument("--threshold", type=float, default=None, help="inlier threshold (default: 5 x median point spacing)")
    r.add_argument("--k", type=int, default=50, help="neighbours per local quadric")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--output", "-o", help="write the 4x4 source->target matrix here (default: stdout)")
    r.add_argument("--json", help="write inliers, fitness and timings as JSON here")
    r.set_defaults(run=_register)

    b = sub.add_parser("bench", help="benchmark estimators on a dataset: tables, per-pair JSON, CDF plots")
    b.add_argument("--dataset", required=True, help="3dmatch, 3dlomatch, kitti, modelnet, modellonet, bunny, "
                   "synthetic-indoor, synthetic-indoor-lo, synthetic-lidar, synthetic-objects")
    b.add_argument("--root", default=None, help="dataset folder (not needed for synthetic suites)")
    b.add_argument("--methods", default="qreg,q", help="comma-separated estimator names")
    b.add_argument("--correspondences", default="gt-outliers", help="fpfh, gt-outliers, or a folder of per-pair files")
    b.add_argument("--protocol", default=None, help="metric protocol (default: the dataset's)")
    b.add_argument("--out", default="bench_out")
    b.add_argument("--workers", type=int, default=1)
    b.add_argument("--limit", type=int, default=None, help="at most this many pairs")
    b.add_argument("--K", type=int, default=5000, help="gt-outliers: correspondences per pair")
    b.add_argument("--inlier-ratio", type=float, default=0.05, help="gt-outliers: share of true matches")
    b.add_argument("--voxel-size", type=float, default=None, help="downsampling of the clouds (dataset default)")
    b.add_argument("--feature-voxel", type=float, default=None, help="fpfh: voxel size of the features")
    b.add_argument("--threshold", type=float, default=None, help="inlier threshold (default rule otherwise)")
    b.set_defaults(run=_bench)

    sub.add_parser("train", help="train the learned matcher (needs torch==2.13.0): qreg3d train --config C --out D")

    m = sub.add_parser("methods", help="list the registered estimators")
    m.set_defaults(run=lambda a: print("\n".join(methods())) or 0)
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # its own parser (qreg3d.train), so that torch is imported only here
        try:
            from .train import main as train_main
        except ImportError as e:
            print(f"qreg3d train: error: needs torch: pip install torch==2.13.0 ({e})", file=sys.stderr)
            return 2
        return train_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, TypeError, OSError, ImportError) as e:  # bad input, files, a missing extra: one line
        print(f"qreg3d {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
