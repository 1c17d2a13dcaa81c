"""``qreg3d register-many``: many scans into one frame (:func:`qreg3d.register_many`), the edges through the
same executors as ``bench``."""
from __future__ import annotations

import sys

import numpy as np

from ..checks import NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT
from .commands import _output_file

__all__ = ["REGISTER_MANY_EXAMPLES"]

REGISTER_MANY_EXAMPLES = """examples:
  qreg3d register-many bun000.ply bun045.ply bun090.ply bun180.ply --voxel-size 0.003 -o poses.txt \\
         --merged bunny.ply
  qreg3d register-many scans/*.bin --voxel-size 0.3 --pairs sequential --workers 2 -o poses.txt
  qreg3d register-many frags/*.ply --voxel-size 0.05 --executor dask --scheduler tcp://HOST:8786 -o poses.txt
  qreg3d view --poses poses.txt                    # the merged model, one colour per scan

Edges: Q-REG on each candidate pair, refined by ICP, kept when reliable and consistent over cycles
(docs/multiway.md).  A scan no kept edge reaches is written 'unregistered'."""


def _edge_map(args):
    """``map_fn`` of register_many for --workers / --executor, showing progress on stderr (:func:`_progress`).
    Every executor hands the results back in task order as they finish, so the poses do not depend on it."""
    from concurrent.futures import ProcessPoolExecutor

    def run(fn, tasks):
        from ..multiway import prepare_scan  # here, not on top: `qreg3d --help` stays light

        what = "scans" if fn is prepare_scan else "edges"
        if args.executor == "dask":
            from contextlib import nullcontext

            from distributed import Client, LocalCluster

            from ..lab.executors import kept_environ

            with kept_environ(), (LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None)
                                  if args.scheduler is None else nullcontext()) as cluster, \
                    Client(args.scheduler or cluster) as client:
                futures = client.map(fn, tasks, pure=False)
                yield from _progress((f.result() for f in futures), len(tasks), what, args.progress)
        elif args.workers > 1:
            with ProcessPoolExecutor(args.workers) as pool:
                yield from _progress(pool.map(fn, tasks), len(tasks), what, args.progress)
        else:
            yield from _progress(map(fn, tasks), len(tasks), what, args.progress)
    return run


def _bar(total: int, what: str, mode: str):
    """A tqdm bar on stderr, or None: --progress none / lines, auto without a terminal on stderr, or no tqdm
    (optional: docs/multiway.md)."""
    if mode in ("none", "lines") or (mode == "auto" and not sys.stderr.isatty()):
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=what, unit=what[:-1], file=sys.stderr, dynamic_ncols=True, leave=True)


def _progress(items, total: int, what: str, mode: str = "auto"):
    """Pass ``items`` (edges or prepared scans, in task order) through, advancing a bar per item (a terminal,
    or --progress bar) or else printing a line per edge (--progress none: nothing)."""
    from ..multiway import Edge

    bar, kept = _bar(total, what, mode), 0
    try:
        for n, e in enumerate(items, 1):
            if isinstance(e, Edge):
                kept += e.kept
                state = "kept" if e.kept else f"rejected: {e.reason[:70]}"
                if bar is not None:
                    bar.set_postfix_str(f"kept {kept}/{n}", refresh=False)
                elif mode != "none":
                    print(f"edge {n}/{total} ({e.i}, {e.j}) {e.seconds:.1f} s {state}", file=sys.stderr, flush=True)
            if bar is not None:
                bar.update()
            yield e
    finally:
        if bar is not None:
            bar.close()


def _register_many(args) -> int:
    from ..data.io import read_points, write_points
    from ..multiway import register_many, write_poses

    from ..lab.executors import check_executor

    check_executor(args.executor, args.scheduler, args.workers)  # before any work
    clouds = [read_points(p) for p in args.scans]
    res = register_many(clouds, args.voxel_size, pairs=args.pairs, reference=args.reference,
                        map_fn=_edge_map(args))
    if args.output:
        write_poses(args.output, args.scans, res.poses, args.reference)
    else:
        for k, (path, T) in enumerate(zip(args.scans, res.poses)):
            print(f"{k} {path}" + (" unregistered" if T is None else "\n" + np.array2string(T, precision=6)))
    for k, why in res.messages.items():
        print(f"scan {k} unregistered: {why}", file=sys.stderr)
    if args.merged:
        write_points(args.merged, res.merged(args.merged_voxel or args.voxel_size / 4))
    return 0


def _add_register_many(command) -> None:
    m = command("register-many", "register many scans into one frame: Q-REG edges + ICP, checked over cycles, "
                "in a pose graph (needs Open3D for FPFH)")
    m.add_argument("scans", nargs="+", help="two or more scans (.ply .pcd .npy .npz .xyz .txt .bin .pth)")
    m.add_argument("--voxel-size", type=POSITIVE, required=True, help="feature voxel (ICP runs at a quarter)")
    m.add_argument("--pairs", choices=["all", "sequential"], default="all", help="candidate edges: every pair "
                   "(default) or i -> i+1, i+2 (long sequences)")
    m.add_argument("--reference", type=NON_NEGATIVE_INT, default=0, help="index of the scan whose frame the poses "
                   "are in (default: 0)")
    m.add_argument("--output", "-o", type=_output_file, help="poses file (default: stdout); qreg3d view --poses "
                   "shows it")
    m.add_argument("--merged", type=_output_file, help="write the merged model here (.ply .pcd .npy ...)")
    m.add_argument("--merged-voxel", type=POSITIVE, default=None, help="voxel of --merged (default: voxel/4)")
    m.add_argument("--workers", type=POSITIVE_INT, default=1, help="edges in parallel processes (default: 1)")
    m.add_argument("--executor", choices=["local", "dask"], default="local")
    m.add_argument("--scheduler", default=None, help="with --executor dask: a scheduler address (tcp://...)")
    m.add_argument("--progress", choices=["auto", "bar", "lines", "none"], default="auto", help="on stderr: a bar "
                   "over the edges (auto: when stderr is a terminal and tqdm is installed), a line per edge "
                   "(auto otherwise), or nothing")
    m.add_argument("--no-progress", "--quiet", dest="progress", action="store_const", const="none",
                   help="same as --progress none")
    m.set_defaults(run=_register_many)
# ---- end of qreg3d register-many ---------------------------------------------------------------------------


