"""The commands' bodies (``qreg3d demo``, ``register``, ``bench``, ``train``, ``methods``, ``view``) and the
argument types they share, each checked as it is parsed (:class:`qreg3d.checks.Bounds`): an impossible setting
exits with status 2 and one line naming the option, before any work."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .. import api
from ..estimators import check_method, describe, methods, required_options
from ..checks import only_with
from ..frontend.clouds import KEYPOINT_CAP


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
        from .._version import __version__

        return __version__


def _demo(args) -> int:
    from ..data.synthetic import correspondences_from_ground_truth, scan_pairs
    from ..lab.metrics import pose_errors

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
        from ..lab.viz import save_before_after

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
    only_with(", ".join(from_clouds), bool(from_clouds), args.correspondences is None,
              "matches from the clouds (--voxel-size [--features] [--checkpoint]), not with --correspondences/-c "
              "(matches from a file)")
    if args.correspondences is None and args.voxel_size is None:
        raise ValueError("give --correspondences FILE ((K, 2) indices or (K, 6) coordinates), or --voxel-size "
                         "to compute FPFH matches")
    only_with("--scores", args.scores is not None, args.correspondences is not None,
              "--correspondences/-c (the scores of the matches in that file)")
    only_with("--checkpoint", args.checkpoint is not None, args.features == "learned", "--features learned")
    if args.output is not None and args.json is not None and Path(args.output).resolve() == Path(args.json).resolve():
        raise ValueError(f"--output and --json both name {args.output}")


def _register(args) -> int:
    from ..data.io import read_correspondences, read_points, read_scores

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

    from ..lab.bench import BenchConfig, run, used_with

    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(BenchConfig)  # None: the field's default
             if getattr(args, f.name, None) is not None or f.default is dataclasses.MISSING}
    chosen = args.correspondences or BenchConfig.correspondences
    for f in dataclasses.fields(BenchConfig):  # options of one correspondence mode, given with another: an error
        only = f.metadata["only_with"] or ()
        modes = " or ".join((only,) if isinstance(only, str) else only)
        only_with(_flag(f), f.name in given, used_with(f, chosen),
                  f"--correspondences {modes} (would be ignored with --correspondences {chosen})")
    cfg = BenchConfig(**given)
    if args.view is not None:  # one pair in the browser instead of the benchmark
        from ..lab.bench import view_pair
        from ..viewer import _viser, check_address, serve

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
    from ..lab.bench import parse_method_spec, split_methods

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
        from ..lab.train import load_config, train
    except ImportError as e:
        raise ImportError(f"needs torch: pip install torch==2.13.0 ({e})") from None
    train(load_config(args.config, seed=args.seed, steps=args.steps), args.out, resume=args.resume)
    return 0


def _methods(args) -> int:
    from ..lab.bench import HARNESS_OPTIONS  # here: the harness is not needed to start every command (issue 21)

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


def _view(args) -> int:
    from ..data.io import read_correspondences, read_points, read_transform
    from ..viewer import _viser, check_address, prepare, serve

    _viser()  # a missing extra or a bad address fails before any work
    check_address(args.host, args.port, args.allow_remote)
    only_with("SOURCE/TARGET", args.source is not None or args.target is not None, args.poses is None,
              "no --poses (the scans come from the poses file)")
    if args.poses is not None:
        return _view_scans(args)
    if args.source is None or args.target is None:
        raise ValueError("give SOURCE and TARGET, or --poses POSES (a register-many poses file)")
    only_with("--voxel-size", args.voxel_size is not None, args.correspondences is None,
              "FPFH matches computed from the clouds, not with --correspondences/-c (matches from a file): give one")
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
    from ..viewer import PORT, host_name

    parser.add_argument("--host", type=host_name, default="127.0.0.1", help=f"{prefix}address to listen on "
                        "(default: 127.0.0.1, this machine only; others need --allow-remote)")
    parser.add_argument("--port", type=PORT, default=8080, help=f"{prefix}port 0-65535 (default: 8080; the next "
                        "free one if taken; 0: any free port)")
    parser.add_argument("--allow-remote", action="store_true", help=f"{prefix}allow a non-loopback --host such as "
                        "0.0.0.0: anyone who can reach that address sees the clouds")


def _view_scans(args) -> int:
    """qreg3d view --poses: the scans a register-many poses file names, moved by their poses, one colour each."""
    from ..data.io import read_points
    from ..multiway import read_poses
    from ..viewer import serve_scans

    scans = read_poses(args.poses)
    serve_scans([read_points(p) for p, _ in scans], [T for _, T in scans], [p for p, _ in scans],
                host=args.host, port=args.port, block=True)
    return 0


__all__ = ["NOT_RELIABLE_STATUS", "add_config_options", "version"]
