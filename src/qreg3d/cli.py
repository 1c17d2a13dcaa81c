"""Command line: ``qreg3d demo``, ``register``, ``bench``, ``train``, ``methods`` and ``qreg3d --version``.

Every numeric option is checked as it is parsed (:class:`qreg3d.checks.Bounds`) and output locations before
any work: an impossible setting exits with status 2 and one line naming the option and what it allows.
``qreg3d register --require-reliable`` exits with status ``NOT_RELIABLE_STATUS`` (3) when the pose is not reliable
(the pose is still written), with one line saying why.
"""
from __future__ import annotations

if __name__ == "__main__":  # ``python -m qreg3d.cli``: Ctrl-C during the imports below exits 130 in one line
    from qreg3d._start import quit_on_interrupt

    quit_on_interrupt()

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path


from . import _start, api
from .checks import NEIGHBOURS, NON_NEGATIVE_INT, NUM_CORRESPONDENCES, POSITIVE, POSITIVE_INT, RATIO
from .estimators import check_method, cli_methods, describe, methods, required_options
from .lab.bench import HARNESS_OPTIONS
from .frontend.clouds import KEYPOINT_CAP


def _method(text: str) -> str:
    try:
        return check_method(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _writable(text: str, folder: bool) -> str:
    """``text`` if a file (``folder`` False) or a folder (True, created later with its parents) can be written
    there; argparse error otherwise, so that a bad output path fails before the work, not after it."""
    path = Path(text)
    if folder and path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    if not folder and path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name")
    parent = path if folder else path.parent
    existing = next(p for p in (parent, *parent.parents) if p.exists())
    if existing != parent and not folder:
        raise argparse.ArgumentTypeError(f"cannot write {text}: folder {parent} does not exist (create it first)")
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text}: folder {existing} is not writable")
    return text


def _output_file(text: str) -> str:
    return _writable(text, folder=False)


def _output_folder(text: str) -> str:
    return _writable(text, folder=True)


def _existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return text


def version() -> str:
    """The installed distribution's version, else the package's ``__version__`` (a source checkout)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("qreg3d")
    except PackageNotFoundError:
        from ._version import __version__

        return __version__


def _demo(args) -> int:
    from .data.synthetic import correspondences_from_ground_truth, scan_pairs
    from .lab.metrics import pose_errors

    t0 = time.perf_counter()
    pairs = scan_pairs(args.pairs, args.kind, seed=args.seed)
    print(f"generated {len(pairs)} synthetic '{args.kind}' scan pairs in {time.perf_counter() - t0:.1f} s; "
          f"K={args.num_correspondences} correspondences, {100 * args.inlier_ratio:g} % true matches, "
          f"method={args.method}\n")
    header = ["pair", "overlap", "IR %", "RRE deg", "RTE cm", "RMSE cm", "inliers", "surfaces ms", "scoring ms",
              "LO ms", "total ms", "reliable"]
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    results = []
    for i, pair in enumerate(pairs):
        corr, is_in = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation,
                                                        args.num_correspondences,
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
        from .lab.viz import save_before_after

        png = out / "demo_pair.png"
        save_before_after(png, pair.source, pair.target, res.transformation,
                          f"{pair.name}: before / after {args.method}")
        print(f"\nwrote {png}")
    except ImportError as e:
        print(f"\nno picture written: {e}")
    return 0


def _max_keypoints(text: str):
    """--max-keypoints: "auto" (each front end's cap), "all" (None) or a count (``KEYPOINT_CAP``)."""
    if text in ("auto", "all"):
        return None if text == "all" else "auto"
    try:
        return KEYPOINT_CAP(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'auto', 'all' or {KEYPOINT_CAP.describe()}, got {text!r}") from None


NOT_RELIABLE_STATUS = 3  # register --require-reliable: the pose was written, but it is not reliable


def _reliability_status(args, res) -> int:
    """0, or ``NOT_RELIABLE_STATUS`` with the reasons on stderr when ``--require-reliable`` and the pose is not."""
    if not getattr(args, "require_reliable", False) or res.reliable:
        return 0
    print(f"qreg3d register: not reliable (confidence {res.confidence:.2f} of being within "
          f"{res.tolerance[0]:g} deg / {res.tolerance[1]:.3g}): {res.message}", file=sys.stderr)
    return NOT_RELIABLE_STATUS


def _check_register(args) -> None:
    """Options that contradict each other or would be ignored: ValueError before anything is read."""
    from_clouds = [o for o, v in (("--voxel-size", args.voxel_size), ("--features", args.features),
                                  ("--checkpoint", args.checkpoint)) if v is not None]
    from_clouds += ["--max-keypoints"] if args.max_keypoints != "auto" else []
    if args.correspondences is not None and from_clouds:
        raise ValueError(f"{', '.join(from_clouds)}: not with --correspondences/-c; matches come either from a "
                         "file (-c) or from the clouds (--voxel-size [--features] [--checkpoint]), not both")
    if args.correspondences is None and args.voxel_size is None:
        raise ValueError("give --correspondences FILE ((K, 2) indices or (K, 6) coordinates), or --voxel-size "
                         "to compute FPFH matches")
    if args.scores is not None and args.correspondences is None:
        raise ValueError("--scores: only with --correspondences/-c (the scores of the matches in that file)")
    if args.checkpoint is not None and args.features != "learned":
        raise ValueError("--checkpoint: only with --features learned")
    if args.output is not None and args.json is not None and Path(args.output).resolve() == Path(args.json).resolve():
        raise ValueError(f"--output and --json both name {args.output}")


def _register(args) -> int:
    from .data.io import read_correspondences, read_points, read_scores

    _check_register(args)
    source, target = read_points(args.source), read_points(args.target)
    common = dict(method=args.method, inlier_threshold=args.threshold, k=args.neighbours, seed=args.seed,
                  tolerance=args.tolerance)
    if args.correspondences is None:
        res = api.register_clouds(source, target, voxel_size=args.voxel_size, features=args.features or "fpfh",
                                  checkpoint=args.checkpoint, max_keypoints=args.max_keypoints, **common)
        return _write_result(args, res, res.diagnostics["num_matches"])
    c = read_correspondences(args.correspondences)
    corr = (c[:, :3], c[:, 3:]) if c.shape[1] == 6 else c
    scores = None if not args.scores else read_scores(args.scores)  # the checked readers, like every file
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
    return _reliability_status(args, res)


def _bench(args) -> int:
    import dataclasses

    from .lab.bench import BenchConfig, run, used_with

    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(BenchConfig)  # None: the field's default
             if getattr(args, f.name, None) is not None or f.default is dataclasses.MISSING}
    chosen = args.correspondences or BenchConfig.correspondences
    # options of one correspondence mode, given with another: an error
    wrong = [f for f in dataclasses.fields(BenchConfig) if f.name in given and not used_with(f, chosen)]
    if wrong:
        only = wrong[0].metadata["only_with"]
        modes = " or ".join((only,) if isinstance(only, str) else only)
        raise ValueError(f"{', '.join(_flag(f) for f in wrong)}: only with --correspondences {modes} (would be "
                         f"ignored with --correspondences {chosen})")
    cfg = BenchConfig(**given)
    if args.view is not None:  # one pair in the browser instead of the benchmark
        from .lab.bench import view_pair
        from .viewer import _viser, check_address, serve

        _viser()  # a missing extra or a bad address fails before any work
        check_address(args.host, args.port, args.allow_remote)
        serve(**view_pair(cfg, args.view), host=args.host, port=args.port, allow_remote=args.allow_remote)
        return 0
    run(cfg)  # Ctrl-C: KeyboardInterrupt after the tables of the pairs done so far (main says so, status 130)
    print(f"\nwrote {cfg.out}/config.json, run.json, table.md, table.csv, stages.md, cdf.png, pairs/, pictures/")
    return 0


def _flag(f) -> str:
    """The command-line flag of a :class:`~qreg3d.lab.bench.BenchConfig` field."""
    return f.metadata["flag"] or "--" + f.name.replace("_", "-")


def _bench_methods(text: str) -> list[str]:
    from .lab.bench import parse_method_spec, split_methods

    try:
        labels = [parse_method_spec(s).label for s in split_methods(text)]
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    twice = sorted({n for n in labels if labels.count(n) > 1})
    if twice:
        raise argparse.ArgumentTypeError(f"{', '.join(twice)} given more than once")
    return labels


def add_config_options(parser, config_cls) -> None:
    """One option per field of ``config_cls`` (a dataclass whose fields carry ``help``, ``bounds``, ``flag``,
    ``aliases`` and ``kind`` metadata, as :class:`~qreg3d.lab.bench.BenchConfig`): the options are written once, in
    the dataclass.  Every default is None here, so that the dataclass' own default applies and "given or not"
    stays visible; aliases are accepted but not shown."""
    import dataclasses

    types = {"methods": _bench_methods, "output-folder": _output_folder}
    for f in dataclasses.fields(config_cls):
        meta = f.metadata
        kw = {"dest": f.name, "default": None, "help": meta["help"]}
        if meta["kind"] == "dataset":
            kw["required"] = True
        elif meta["cli_default"] is not None:
            kw["default"] = meta["cli_default"]
        if f.type in ("bool", bool):
            kw["action"] = "store_true" if f.default is False else argparse.BooleanOptionalAction
        else:
            kw["type"] = types.get(meta["kind"]) or meta["bounds"] or str
        parser.add_argument(_flag(f), **kw)
        for alias in meta["aliases"]:
            parser.add_argument(alias, **{**kw, "help": argparse.SUPPRESS, "required": False})


def _train(args) -> int:
    try:  # torch is imported here only
        from .lab.train import load_config, train
    except ImportError as e:
        raise ImportError(f"needs torch: pip install torch==2.13.0 ({e})") from None
    train(load_config(args.config, seed=args.seed, steps=args.steps), args.out, resume=args.resume)
    return 0


def _methods(args) -> int:
    width = max(map(len, methods()))
    for name in methods():
        need = required_options(name)
        note = f" [Python API only: needs {', '.join(o + '=' for o in need)}]" if need else ""
        if need and set(need) <= set(HARNESS_OPTIONS):
            note = note[:-1] + "; qreg3d bench computes it per pair]"
        print(f"{name:<{width}}  {describe(name)}{note}")
    return 0


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, like every other error of the command line."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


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
from .viewer import MAX_POINTS as VIEW_MAX_POINTS  # noqa: E402  (viser itself is imported only by the command)

EXAMPLES["view"] = f"""examples:
  qreg3d view s.ply t.ply -c matches.npy                 # register with qreg, then serve http://127.0.0.1:8080
  qreg3d view s.ply t.ply --voxel-size 0.05 --method ransac-50k --port 8090   # FPFH matches (Open3D)
  qreg3d view s.ply t.ply --transformation T.txt [-c matches.npy]            # show a given pose

On a remote machine: ssh -L 8080:localhost:8080 HOST, then open http://localhost:8080 here.
Clouds are subsampled to {VIEW_MAX_POINTS} points each for the browser (docs/viewer.md).  Ctrl-C stops the server."""


def _view(args) -> int:
    from .data.io import read_correspondences, read_points, read_transform
    from .viewer import _viser, check_address, prepare, serve

    _viser()  # a missing extra or a bad address fails before any work
    check_address(args.host, args.port, args.allow_remote)
    if args.correspondences is not None and args.voxel_size is not None:
        raise ValueError("--correspondences/-c and --voxel-size: give one (matches from a file, or FPFH matches "
                         "computed from the clouds)")
    source, target = read_points(args.source), read_points(args.target)
    corr = None if args.correspondences is None else read_correspondences(args.correspondences)
    pose = None if args.transformation is None else read_transform(args.transformation)
    result, matches = prepare(source, target, correspondences=corr, voxel_size=args.voxel_size,
                              transformation=pose, method=args.method)
    serve(result, source, target, matches, host=args.host, port=args.port, block=True,
          allow_remote=args.allow_remote)
    return 0


def _add_address(parser, prefix: str) -> None:
    """--host / --port / --allow-remote of ``view`` and ``bench --view``, checked at parse time."""
    from .viewer import PORT, host_name

    parser.add_argument("--host", type=host_name, default="127.0.0.1", help=f"{prefix}address to listen on "
                        "(default: 127.0.0.1, this machine only; others need --allow-remote)")
    parser.add_argument("--port", type=PORT, default=8080, help=f"{prefix}port 0-65535 (default: 8080; the next "
                        "free one if taken; 0: any free port)")
    parser.add_argument("--allow-remote", action="store_true", help=f"{prefix}allow a non-loopback --host such as "
                        "0.0.0.0: anyone who can reach that address sees the clouds")


def _add_view(command, method_help) -> None:
    v = command("view", "register SOURCE to TARGET (or take a pose) and show it in the browser (needs viser)")
    v.add_argument("source", help=".ply .pcd .npy .npz .xyz .txt .bin (KITTI) .pth")
    v.add_argument("target")
    v.add_argument("--correspondences", "-c", help=".npy/.npz/.txt: (K, 2) indices or (K, 6) coordinates")
    v.add_argument("--voxel-size", type=POSITIVE, help="instead of -c: FPFH matches at this voxel size (Open3D)")
    v.add_argument("--method", "-m", type=_method, default="qreg", help=method_help)
    v.add_argument("--transformation", "-T", type=_existing_file, default=None,
                   help="show this 4x4 source->target pose (text or .npy) instead of registering")
    _add_address(v, "")
    v.set_defaults(run=_view)
# ---- end of qreg3d view ---------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from .lab.bench import BenchConfig, dataset_names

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
    return ap


# The library's errors name its Python keywords; on the command line the same problem names the option.
_CLI_WORDS = (("voxel_size=", "--voxel-size "), ("max_keypoints", "--max-keypoints"), (" or mutual=False", ""),
              ("inlier_threshold", "--threshold"))


def _cli_words(message: str) -> str:
    for python, option in _CLI_WORDS:
        message = message.replace(python, option)
    return message


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as e:  # --help, --version, or a usage error (already printed in one line)
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    if _start.is_installed():  # run as the qreg3d command: the command sees Ctrl-C as KeyboardInterrupt again
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.run(args)
    except (ValueError, TypeError, OSError, ImportError) as e:  # bad input, files, a missing extra: one line
        print(f"qreg3d {args.command}: error: {_cli_words(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C at any moment of a command: status 130 and one line
        print(f"qreg3d {args.command}: {e.args[0] if e.args else 'interrupted'}", file=sys.stderr)
        return _start.STATUS


if __name__ == "__main__":
    sys.exit(_start.run(main))

__all__ = ["EXAMPLES", "NOT_RELIABLE_STATUS", "add_config_options", "build_parser", "main", "version"]
