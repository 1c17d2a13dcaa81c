"""How ``qreg3d bench`` maps its per-pair work over the pairs: in this process, in a local process pool, or on a
Dask cluster (``--executor dask``; docs/cluster.md).

Every executor runs the same function, ``run_pair(cfg, protocol, pair, index) -> {label: record}``, which
seeds every random choice by ``index``: poses do not depend on the executor or the worker count.  The per-pair
record files under ``cfg.out/pairs`` are the resume unit: pairs whose records all exist are read back here,
never shipped; a partly done pair is shipped with only its missing methods.  Results are yielded as pairs
finish (the caller shows progress and puts them back into pair order).

On Dask, a worker runs ``run_pair`` with ``cfg.out`` replaced by a scratch folder of its own and sends the files
it wrote back to the client, which writes them under the real ``cfg.out``: workers need no shared file system
and never write into the client's output folder.  Pairs travel inside their tasks (not ``scatter``-ed): the
scheduler keeps every task's arguments, so a task whose worker dies is rerun elsewhere (Dask reschedules it up
to ``distributed.scheduler.allowed-failures`` times; ``retries`` reruns a task that raised).  Measured in
docs/cluster.md (``python benchmarks/dask_shipping.py``).  Tasks are submitted a few per worker thread at a time,
so the scheduler holds a window of pairs, not the whole dataset.
"""
from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import os
import sys
import tempfile
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path, PurePosixPath

from ..checks import one_of, only_with

EXECUTORS = ("local", "dask")
SCHEDULER_PROTOCOLS = ("tcp://", "tls://", "ws://", "wss://", "ucx://", "inproc://")
RETRIES = 2  # reruns of a task that raised (a worker that dies is handled by the scheduler's allowed-failures)
IN_FLIGHT, MIN_IN_FLIGHT = 4, 8  # tasks queued per worker thread (at least 8): the scheduler holds those only


def check_executor(executor: str, scheduler: str | None, workers: int = 1) -> None:
    """ValueError naming the problem with ``--executor`` / ``--scheduler`` / ``--workers`` (before any work);
    ImportError with the install line where ``executor="dask"`` and dask.distributed is missing."""
    one_of("executor", executor, EXECUTORS)
    only_with(f"scheduler {scheduler!r}", scheduler is not None, executor == "dask",
              "executor 'dask' (--executor dask)")
    if scheduler is not None:
        if not scheduler.startswith(SCHEDULER_PROTOCOLS):
            raise ValueError(f"scheduler {scheduler!r}: expected an address such as tcp://host:8786")
        if workers != 1:
            raise ValueError(f"workers {workers}: not with scheduler {scheduler!r}, whose cluster has its own workers "
                             "(--workers sizes the local cluster that --executor dask starts without --scheduler)")
    if executor == "dask":
        if importlib.util.find_spec("distributed") is None:
            raise ImportError("--executor dask needs dask.distributed: pip install 'qreg3d[dask]'")


def map_pairs(run_pair, pending, cfg, protocol: str, pairs):
    """Yield ``(index, {label: record})`` for every pair, as pairs finish.

    Args:
        run_pair: the per-pair function ``(cfg, protocol, pair, index) -> {label: record}``; it reads records that
            exist under ``cfg.out`` and computes and writes the others.
        pending: ``(cfg, pair) -> [method spec]``, the methods of ``cfg.methods`` without a record for the pair.
        cfg: the bench configuration (a dataclass with ``methods``, ``out``, ``executor``, ``scheduler``,
            ``workers``).  pairs: the BenchPairs, index = position.
    """
    todo = []
    for i, pair in enumerate(pairs):
        if pending(cfg, pair):
            todo.append(i)
        else:  # done in an earlier run: read back, nothing shipped
            yield i, run_pair(cfg, protocol, pair, i)
    if not todo:
        return
    if cfg.executor == "dask":
        yield from _on_dask(run_pair, pending, cfg, protocol, pairs, todo)
    elif cfg.workers > 1:
        with ProcessPoolExecutor(cfg.workers) as pool:  # workers write the records themselves (same disk)
            futures = {pool.submit(run_pair, cfg, protocol, pairs[i], i): i for i in todo}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
    else:
        for i in todo:
            yield i, run_pair(cfg, protocol, pairs[i], i)


# ----------------------------------------------------------------------------- Dask
def _client(cfg):
    """A Client of ``cfg.scheduler``, or of a new LocalCluster of ``cfg.workers`` single-threaded processes."""
    from distributed import Client, LocalCluster

    if cfg.scheduler is not None:
        sys.stderr.write(f"dask: connecting to {cfg.scheduler}\n")
        return Client(cfg.scheduler), None
    cluster = LocalCluster(n_workers=cfg.workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def _restore_environ(before: dict) -> None:
    """Put ``os.environ`` back to ``before`` (keys added since removed, changed ones reset)."""
    for key in set(os.environ) - set(before):
        del os.environ[key]
    os.environ.update(before)


@contextlib.contextmanager
def kept_environ():
    """``os.environ`` as it was on entry, again on exit: a LocalCluster's nannies write their workers' settings
    into it (see :func:`_on_dask`)."""
    before = dict(os.environ)
    try:
        yield
    finally:
        _restore_environ(before)


def _on_dask(run_pair, pending, cfg, protocol, pairs, todo):
    from distributed import as_completed as dask_completed

    # A LocalCluster's nannies live in this process and write their workers' settings (OMP/MKL/OPENBLAS_NUM_THREADS=1,
    # MALLOC_TRIM_THRESHOLD_, PYTHONHASHSEED, ...) into os.environ before each worker (re)start, and leave them
    # there: every process started afterwards would inherit them (a single-threaded BLAS; headless Chromium even
    # draws other colours, tests/test_viewer.py).  The caller's environment is put back when the cluster is up and
    # again when the run ends (a restarted worker writes them again).
    before = dict(os.environ)
    try:
        client, cluster = _client(cfg)
    finally:
        _restore_environ(before)
    run_id, queue, running = uuid.uuid4().hex[:8], iter(todo), dask_completed()
    futures = {}  # the client must hold every future: a dropped one is forgotten by the scheduler

    def submit_more():  # keep IN_FLIGHT tasks per worker thread queued, so the scheduler never holds every pair
        target = max(MIN_IN_FLIGHT, IN_FLIGHT * sum(client.nthreads().values()))
        while len(futures) < target and (i := next(queue, None)) is not None:
            task_cfg = dataclasses.replace(cfg, methods=pending(cfg, pairs[i]))
            fut = client.submit(run_in_scratch, run_pair, task_cfg, protocol, pairs[i], i,
                                key=f"qreg3d-pair-{i}-{run_id}", retries=RETRIES, pure=False)
            futures[fut] = i
            running.add(fut)

    try:
        submit_more()
        for fut in running:
            i = futures.pop(fut)
            write_outputs(cfg.out, fut.result())
            fut.release()  # its result (the files) is no longer needed on the worker
            submit_more()
            yield i, run_pair(cfg, protocol, pairs[i], i)  # reads back what was just written
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        _restore_environ(before)


def run_in_scratch(run_pair, cfg, protocol, pair, index) -> dict[str, bytes]:
    """On a worker: ``run_pair`` with ``cfg.out`` a fresh scratch folder; returns the files it wrote there,
    ``{relative posix path: bytes}``."""
    with tempfile.TemporaryDirectory(prefix="qreg3d-pair-") as tmp:
        run_pair(dataclasses.replace(cfg, out=tmp), protocol, pair, index)
        root = Path(tmp)
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def write_outputs(out, files: dict[str, bytes]) -> None:
    """Write a worker's files under ``out`` (each atomically: a half-written record never looks done)."""
    from .records import atomic_write

    out = Path(out)
    for rel, data in files.items():
        parts = PurePosixPath(rel).parts
        if PurePosixPath(rel).is_absolute() or ".." in parts or not parts:
            raise ValueError(f"a worker returned the output path {rel!r}, outside the output folder")
        path = out.joinpath(*parts)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, data)  # temp file + fsync + rename, as the serial path

__all__ = ["EXECUTORS", "RETRIES", "SCHEDULER_PROTOCOLS", "check_executor", "map_pairs", "run_in_scratch",
           "write_outputs"]
