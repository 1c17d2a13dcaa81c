"""How should ``qreg3d bench --executor dask`` get a pair to its worker?  Prints, per pair, what each way costs:

* in-task: the pair travels inside its task (``client.submit(f, pair)``), what qreg3d does;
* scatter: ``client.scatter(pair)`` first, then a task on the future;
* by index: each worker runs the dataset loader itself, once, and picks its pairs (needs the data on every worker):
  the cost is the loader's time (measured in the client);
* compute: what the per-pair work itself takes (``bench.run_pair``, one method).

Usage: python benchmarks/dask_shipping.py [--dataset 3dlomatch] [--root $QREG3D_DATA/3dmatch] [--method qreg]
                                          [--workers 2]
"""
from __future__ import annotations

import argparse
import os
import pickle
import statistics
import tempfile
import time
from pathlib import Path


def _size(pair) -> int:
    return len(pickle.dumps(pair, protocol=5))


def _touch(pair) -> int:  # the task of the shipping measurements: use the arrays, return little
    return len(pair.source) + len(pair.target)


def _per_pair(client, fn, args_list) -> float:
    t0 = time.perf_counter()
    futures = [client.submit(fn, *args, pure=False) for args in args_list]
    client.gather(futures)
    return (time.perf_counter() - t0) / len(args_list)


def main() -> None:
    data = Path(os.environ.get("QREG3D_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="3dlomatch")
    ap.add_argument("--root", default=str(data / "3dmatch"))
    ap.add_argument("--method", default="qreg")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from qreg3d.lab.bench import BenchConfig, _loader, run_pair

    t0 = time.perf_counter()
    pairs = _loader(args.dataset)(args.root)
    load_s = time.perf_counter() - t0
    sizes = [_size(p) for p in pairs]
    with tempfile.TemporaryDirectory() as tmp:
        cfg = BenchConfig(dataset=args.dataset, root=args.root, methods=[args.method], out=tmp, pictures=0)
        compute = []
        for i, pr in enumerate(pairs[:3]):
            t0 = time.perf_counter()
            run_pair(cfg, "3dmatch-rmse", pr, i)
            compute.append(time.perf_counter() - t0)
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as client:
        _per_pair(client, _touch, [(p,) for p in pairs])  # warm every worker up (imports), not timed
        in_task, scatter = [], []
        for _ in range(3):  # alternate the two ways; the median of 3 rounds
            in_task.append(_per_pair(client, _touch, [(p,) for p in pairs]))
            t0 = time.perf_counter()
            scattered = [client.scatter(p) for p in pairs]
            scatter.append((time.perf_counter() - t0) / len(pairs)
                           + _per_pair(client, _touch, [(f,) for f in scattered]))
            del scattered
        in_task, scatter = statistics.median(in_task), statistics.median(scatter)
    print(f"{args.dataset} at {args.root}: {len(pairs)} pairs, {args.workers} workers; pickled pair "
          f"{statistics.median(sizes) / 1e6:.2f} MB median ({max(sizes) / 1e6:.2f} MB max)\n")
    print("| way | ms per pair |\n|---|---|")
    print(f"| in-task (qreg3d) | {1000 * in_task:.1f} |")
    print(f"| scatter, then task | {1000 * scatter:.1f} |")
    print(f"| by index: the loader, once per worker (all pairs) | {1000 * load_s:.1f} per worker |")
    print(f"| compute: run_pair, {args.method}, median of {len(compute)} | {1000 * statistics.median(compute):.1f} |")


if __name__ == "__main__":
    main()
