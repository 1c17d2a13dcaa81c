"""qreg3d bench --executor dask: a local Dask cluster of 2 workers gives the records of --workers 1 (bit-identical
poses), resumes from the record files, reruns the pairs of a worker that dies and of a task that raised."""
import json
import os
from pathlib import Path

import pytest

import qreg3d.lab.bench as bench
import qreg3d.lab.executors as executors
from qreg3d import cli
from qreg3d.lab.bench import BenchConfig, run
from qreg3d.lab.executors import check_executor, write_outputs

pytest.importorskip("distributed", reason="needs the dask extra: pip install 'qreg3d[dask]'")


def config(out, **kw):
    base = dict(dataset="synthetic-objects", root=None, methods=["q", "ransac-1k"], num_correspondences=600,
                limit=3, out=str(out), pictures=0)
    return BenchConfig(**{**base, **kw})


def records(out, method):
    return {p.name: json.loads(p.read_text()) for p in sorted((Path(out) / "pairs" / method).glob("*.json"))}


def same_records(a, b, methods=("q", "ransac-1k")):
    """Every record equal except the wall-clock fields; poses compared as exact floats."""
    for m in methods:
        ra, rb = records(a, m), records(b, m)
        assert ra.keys() == rb.keys() and len(ra) == 3
        for name in ra:
            x, y = ({k: v for k, v in r.items() if k not in ("time", "timings")} for r in (ra[name], rb[name]))
            assert x["transformation"] == y["transformation"], (m, name)
            assert x == y, (m, name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("one-worker") / "out"
    return out, run(config(out, workers=1))


def test_local_cluster_matches_one_worker_and_resumes(tmp_path, reference, capsys, monkeypatch):
    ref_out, ref = reference
    out = tmp_path / "out"
    environ = dict(os.environ)
    assert cli.main(["bench", "--dataset", "synthetic-objects", "--methods", "q", "--correspondences", "gt-outliers",
                     "--K", "600", "--limit", "3",
                     "--executor", "dask", "--workers", "2", "--out", str(out)]) == 0
    # the local cluster leaves the caller's environment as it was (dask writes OMP_NUM_THREADS=1 etc. into it)
    assert dict(os.environ) == environ
    assert "[3/3]" in capsys.readouterr().err  # progress as pairs finish
    stamps = {p: p.stat().st_mtime_ns for p in (out / "pairs" / "q").glob("*.json")}
    # resume with one more method: q's records are read back, not recomputed; only ransac-1k runs on the cluster,
    # one task in flight at a time (each finished task makes room for the next)
    monkeypatch.setattr(executors, "IN_FLIGHT", 0)
    monkeypatch.setattr(executors, "MIN_IN_FLIGHT", 1)
    got = run(config(out, executor="dask", workers=2))
    assert {p: p.stat().st_mtime_ns for p in (out / "pairs" / "q").glob("*.json")} == stamps
    same_records(ref_out, out)
    for m in ("q", "ransac-1k"):
        assert {k: v for k, v in got[m].items() if k != "median_time"} == \
               {k: v for k, v in ref[m].items() if k != "median_time"}
    assert not list(out.rglob("*.part"))


def test_dead_worker_and_failed_task_are_rerun(tmp_path, reference, monkeypatch):
    """Pair 1's first attempt kills its worker process (os._exit: the nanny restarts it, the scheduler reruns the
    task elsewhere); pair 2's first attempt raises (Dask's retries rerun it).  Marker files make each happen once,
    on whichever worker runs it first."""
    real = bench.run_pair
    dead, failed = tmp_path / "worker-died", tmp_path / "task-failed"

    def crash_once(cfg, protocol, pair, index):
        if index == 1 and not dead.exists():
            dead.touch()
            os._exit(1)
        if index == 2 and not failed.exists():
            failed.touch()
            raise OSError("a transient failure")
        return real(cfg, protocol, pair, index)

    monkeypatch.setattr(bench.loop, "run_pair", crash_once)  # shipped to the workers by value (cloudpickle)
    out = tmp_path / "out"
    environ = dict(os.environ)
    run(config(out, executor="dask", workers=2))
    assert dead.exists() and failed.exists()
    same_records(reference[0], out)
    assert dict(os.environ) == environ  # the restarted worker's settings were not left behind either


def test_bad_executor_options():
    with pytest.raises(ValueError, match="unknown executor 'spark'; available: local, dask"):
        check_executor("spark", None)
    with pytest.raises(ValueError, match="only with executor 'dask'"):
        check_executor("local", "tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="expected an address such as tcp://host:8786"):
        check_executor("dask", "127.0.0.1:8786")
    with pytest.raises(ValueError, match="workers 4: not with scheduler"):
        check_executor("dask", "tcp://127.0.0.1:8786", 4)
    with pytest.raises(ValueError, match="outside the output folder"):
        write_outputs("/tmp/nowhere", {"../escape.json": b"{}"})
