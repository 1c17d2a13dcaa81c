"""``build_parser``: every subcommand, its options, and the examples its ``--help`` ends with."""
from __future__ import annotations

import argparse

from ..checks import NEIGHBOURS, NON_NEGATIVE_INT, NUM_CORRESPONDENCES, POSITIVE, POSITIVE_INT, RATIO
from ..estimators import cli_methods
from ..viewer import MAX_POINTS as VIEW_MAX_POINTS  # viser itself is imported only by the command
from .commands import (NOT_RELIABLE_STATUS, _Parser, _add_address, _bench, _demo, _existing_file,
                       _max_keypoints, _method, _methods, _output_file, _output_folder, _register, _train, _view,
                       add_config_options, version)
from .many import REGISTER_MANY_EXAMPLES, _add_register_many

__all__ = ["EXAMPLES", "build_parser"]

EXAMPLES = {  # the epilog of each subcommand's --help (kiss-icp tools/cmd.py style)
    "demo": """examples:
  qreg3d demo                                   # 3 synthetic room pairs, 5 % true matches
  qreg3d demo --kind objects --pairs 5 --inlier-ratio 0.02 --method ransac-50k --out demo_out
  qreg3d demo --num-correspondences 5000 --inlier-ratio 0.01   # K = 5000 matches, 1 % of them true""",
    "register": """examples:
  qreg3d register s.ply t.ply -c matches.npy -o T.txt --json result.json
  qreg3d register s.ply t.ply -c matches.txt --scores conf.npy -m q --threshold 0.075 --neighbours 30
  qreg3d register s.ply t.ply --voxel-size 0.05              # FPFH matches computed here (Open3D)
  qreg3d register s.ply t.ply --voxel-size 0.05 --features learned --checkpoint runs/qreg-s0/model.pt""",
    "bench": """examples:
  qreg3d bench --dataset synthetic-objects --limit 5 --methods qreg,ransac-1k --out bench_out
  qreg3d bench --dataset 3dlomatch --root ../shared/data/3dmatch --methods qreg,q,ransac-50k \\
               --inlier-ratio 0.01 --workers 2 --out bench_lo
  qreg3d bench --dataset 3dmatch-all --root ../shared/data/3dmatch --num-correspondences 5000 \\
               --inlier-ratio 0.02 --methods "qreg;q;lgr;open3d-ransac:iterations=1000" --out bench_real
  qreg3d bench --dataset 3dmatch-all --root ../shared/data/3dmatch --correspondences fpfh --no-use-scores \\
               --methods qreg,qreg:lo_steps=2,sc2pcr --out bench_fpfh
  qreg3d bench --dataset 3dlomatch --root ../shared/data/3dmatch --executor dask --workers 2 --out bench_dask
  qreg3d bench ... --executor dask --scheduler tcp://HOST:8786       # a running Dask cluster (docs/cluster.md)
  qreg3d bench --dataset geotransformer-output --root FEATURE_DIR/3DMatch --methods qreg,file --out tab1
  qreg3d bench --dataset 3dlomatch --root ../shared/data/3dmatch --methods qreg --view 0   # one pair in the browser

Methods: NAME or NAME:key=value,... (the estimator's options, e.g. ransac:iterations=1000); the spec string is
the method's label in the tables and under OUT/pairs/.  Separate specs by ';' (or by ',' where unambiguous).
Rerunning into the same --out resumes (also with more --methods or a larger --limit); OUT/config.json records
the settings the results depend on, and a rerun with other settings is refused (use another --out, or --fresh).
OUT/run.json holds the whole configuration of the last run, OUT/stages.md the median time per estimator stage.""",
    "train": """examples:
  qreg3d train --config configs/matcher_base.json --steps 5 --out /tmp/try
  qreg3d train --config configs/matcher_qreg.json --seed 1 --out runs/qreg-s1 --resume""",
    "methods": """examples:
  qreg3d methods                                # name, one line on it, and what the CLI cannot give it
  qreg3d bench --dataset synthetic-indoor --methods "ransac:iterations=1000;qreg" --limit 3""",
}


# ---- qreg3d view (browser viewer, src/qreg3d/viewer.py) -------------------------------------------------

EXAMPLES["view"] = f"""examples:
  qreg3d view s.ply t.ply -c matches.npy                 # register with qreg, then serve http://127.0.0.1:8080
  qreg3d view s.ply t.ply --voxel-size 0.05 --method ransac-50k --port 8090   # FPFH matches (Open3D)
  qreg3d view s.ply t.ply --transformation T.txt [-c matches.npy]            # show a given pose
  qreg3d view --poses poses.txt          # the scans of a register-many poses file, merged, one colour per scan

On a remote machine: ssh -L 8080:localhost:8080 HOST, then open http://localhost:8080 here.
Clouds are subsampled to {VIEW_MAX_POINTS} points each for the browser (docs/viewer.md).  Ctrl-C stops the server."""


EXAMPLES["register-many"] = REGISTER_MANY_EXAMPLES


def _add_view(command, method_help) -> None:
    v = command("view", "register SOURCE to TARGET (or take a pose) and show it in the browser (needs viser)")
    v.add_argument("source", nargs="?", help=".ply .pcd .npy .npz .xyz .txt .bin (KITTI) .pth")
    v.add_argument("target", nargs="?")
    v.add_argument("--poses", type=_existing_file, default=None, help="instead of SOURCE TARGET: a register-many "
                   "poses file; shows its scans merged, coloured per scan")
    v.add_argument("--correspondences", "-c", help=".npy/.npz/.txt: (K, 2) indices or (K, 6) coordinates")
    v.add_argument("--voxel-size", type=POSITIVE, help="instead of -c: FPFH matches at this voxel size (Open3D)")
    v.add_argument("--method", "-m", type=_method, default="qreg", help=method_help)
    v.add_argument("--transformation", "-T", type=_existing_file, default=None,
                   help="show this 4x4 source->target pose (text or .npy) instead of registering")
    _add_address(v, "")
    v.set_defaults(run=_view)
# ---- end of qreg3d view ---------------------------------------------------------------------------------


# ---- qreg3d register-many (multiway.register_many) -------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    from ..lab.bench import BenchConfig, dataset_names

    ap = _Parser(prog="qreg3d", description="Robust point cloud registration with Q-REG.")
    ap.add_argument("--version", action="version", version=f"qreg3d {version()}")
    sub = ap.add_subparsers(dest="command", required=True)

    def command(name, help, **kw):
        return sub.add_parser(name, help=help, description=help, epilog=EXAMPLES.get(name),
                              formatter_class=argparse.RawDescriptionHelpFormatter, **kw)

    method_help = f"estimator (default: qreg): {', '.join(cli_methods())}; see qreg3d methods"

    d = command("demo", "register built-in synthetic scan pairs and print a table")
    d.add_argument("--pairs", type=POSITIVE_INT, default=3, help="number of scan pairs (default: 3)")
    d.add_argument("--kind", default="room", choices=["room", "objects"])
    d.add_argument("--num-correspondences", type=NUM_CORRESPONDENCES, default=2000,
                   help="correspondences per pair, K (default: 2000)")
    d.add_argument("--K", dest="num_correspondences", type=NUM_CORRESPONDENCES, help=argparse.SUPPRESS)  # old name
    d.add_argument("--inlier-ratio", type=RATIO, default=0.05, help="share of true matches, in (0, 1] "
                   "(default: 0.05)")
    d.add_argument("--method", "-m", type=_method, default="qreg", help=method_help)
    d.add_argument("--seed", type=NON_NEGATIVE_INT, default=0)
    d.add_argument("--out", type=_output_folder, default="qreg3d_demo", help="folder for the picture")
    d.set_defaults(run=_demo)

    r = command("register", "register SOURCE to TARGET from a correspondences file, or from the clouds alone")
    r.add_argument("source", help=".ply .pcd .npy .npz .xyz .txt .bin (KITTI) .pth")
    r.add_argument("target")
    r.add_argument("--correspondences", "-c", help=".npy/.npz/.txt: (K, 2) indices or (K, 6) coordinates")
    r.add_argument("--scores", help="with -c: optional (K,) match confidences (.npy or text)")
    r.add_argument("--voxel-size", type=POSITIVE, help="instead of -c: FPFH matches at this voxel size "
                   "(needs Open3D)")
    r.add_argument("--features", default=None, choices=["fpfh", "learned"],
                   help="with --voxel-size: FPFH (Open3D, the default) or the learned matcher (torch)")
    r.add_argument("--checkpoint", default=None, help="with --features learned: a trained model.pt (default: the "
                   "committed checkpoints/matcher_qreg.pt)")
    r.add_argument("--max-keypoints", type=_max_keypoints, default="auto", help="with --voxel-size: keypoints "
                   "described and matched per cloud at most: auto (default: FPFH 5000, learned 2500, chosen by "
                   "benchmarks/keypoint_cap.py), all, or a number")
    r.add_argument("--method", "-m", type=_method, default="qreg", help=method_help)
    r.add_argument("--threshold", type=POSITIVE, default=None, help="inlier threshold (default: 5 x median point "
                   "spacing)")
    r.add_argument("--neighbours", type=NEIGHBOURS, default=50, help="neighbours per local quadric fit, >= 9 "
                   "(default: 50)")
    r.add_argument("--k", dest="neighbours", type=NEIGHBOURS, help=argparse.SUPPRESS)  # the old name
    r.add_argument("--seed", type=NON_NEGATIVE_INT, default=0)
    r.add_argument("--output", "-o", type=_output_file, help="write the 4x4 source->target matrix here "
                   "(default: stdout)")
    r.add_argument("--json", type=_output_file, help="write inliers, fitness and timings as JSON here")
    r.add_argument("--tolerance", type=POSITIVE, nargs=2, metavar=("DEG", "DIST"), default=None,
                   help="the pose counts as right within DEG degrees and DIST (cloud units) for the confidence "
                   "(default: 5 deg, 2 x the inlier threshold)")
    r.add_argument("--require-reliable", action="store_true", help=f"exit with status {NOT_RELIABLE_STATUS} "
                   "(after writing the pose) when it is not reliable, saying why (docs/trust.md)")
    r.set_defaults(run=_register)

    b = command("bench", "benchmark estimators on a dataset: tables, per-stage times, per-pair JSON, CDF plots")
    b.epilog += "\n\ndatasets: " + ", ".join(dataset_names())
    add_config_options(b, BenchConfig)  # the options are BenchConfig's fields (help, bounds: its metadata)
    b.add_argument("--view", metavar="PAIR", default=None, help="instead of the benchmark: register one pair (its "
                   "name in the per-pair records, or its index) with the first method and show it in the browser "
                   "(qreg3d view; needs viser)")
    _add_address(b, "with --view: ")
    b.set_defaults(run=_bench)

    t = command("train", "train the learned matcher (needs torch==2.13.0)")
    t.add_argument("--config", type=_existing_file, default=None, help="JSON config (default: built-in defaults)")
    t.add_argument("--seed", type=NON_NEGATIVE_INT, default=None, help="override the config's seed")
    t.add_argument("--steps", type=POSITIVE_INT, default=None, help="override the config's steps")
    t.add_argument("--out", type=_output_folder, required=True, help="output folder")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.set_defaults(run=_train)

    m = command("methods", "list the registered estimators, one line each")
    m.set_defaults(run=_methods)
    _add_view(command, method_help)  # qreg3d view (block above build_parser)
    _add_register_many(command)  # qreg3d register-many (block above build_parser)
    return ap


# The library's errors name its Python keywords; on the command line the same problem names the option.
