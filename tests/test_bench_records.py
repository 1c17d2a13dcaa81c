"""Benchmark records survive what a user or a machine does to a run: Ctrl-C (real SIGINT), SIGKILL, a full disk,
and records edited or corrupted on disk (each named and re-run, the others kept, success recomputed).

benchmarks/bench_signals.py runs the 20 SIGINT + 20 SIGKILL campaign; here one of each (real signals, real
processes)."""
import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import qreg3d
import qreg3d.lab.bench as bench
from qreg3d.lab import records
from qreg3d.lab.bench import BenchConfig, run

ARGS = ["--dataset", "synthetic-objects", "--methods", "q", "--num-correspondences", "400", "--limit", "4",
        "--pictures", "0"]


def config(out, **kw):
    base = dict(dataset="synthetic-objects", root=None, methods=["q"], num_correspondences=400, limit=4,
                out=str(out), pictures=0)
    base.update(kw)
    return BenchConfig(**base)


def poses(out) -> dict:
    """{record file: its pose} under ``out``: what an interrupted-then-resumed run must reproduce."""
    return {p.name: json.loads(p.read_text())["transformation"] for p in sorted(Path(out).glob("pairs/*/*.json"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    run(config(out))
    return out


def _start(out):
    env = dict(os.environ, PYTHONPATH=str(Path(qreg3d.__file__).parents[1]))
    return subprocess.Popen([sys.executable, "-m", "qreg3d", "bench", *ARGS, "--out", str(out)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_records(out, proc, n=1, timeout=120):
    end = time.time() + timeout
    while time.time() < end and proc.poll() is None:
        if len(list(Path(out).glob("pairs/*/*.json"))) >= n:
            return
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_real_signal_then_resume_equals_an_uninterrupted_run(tmp_path, reference, sig):
    out = tmp_path / "out"
    proc = _start(out)
    _wait_for_records(out, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    if sig == signal.SIGINT:
        assert proc.returncode in (0, 130), err[-2000:]  # 0: it had finished already
        assert "Traceback" not in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not list(out.glob("pairs/*/*.part")) and not list(out.glob("pairs/*/.*.part"))
    for p in out.glob("pairs/*/*.json"):  # every record on disk is whole
        json.loads(p.read_text())
    run(config(out))
    assert poses(out) == poses(reference)


@pytest.mark.parametrize("content, why", [
    ("", "unreadable"), ("{}", "lacks"), ("[]", "holds a JSON list"), ("null", "holds a JSON NoneType"),
    ("{\"pair\": ", "unreadable"),
])
def test_a_corrupt_record_is_named_and_rerun(tmp_path, reference, capsys, content, why):
    out = tmp_path / "out"
    run(config(out))
    victim = sorted(out.glob("pairs/q/*.json"))[1]
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("pairs/q/*.json") if p != victim}
    victim.write_text(content)
    run(config(out))
    err = capsys.readouterr().err
    assert f"{victim}: {why}" in err and "re-running it" in err
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # the others were kept, not recomputed
    assert poses(out) == poses(reference)


def test_another_pairs_record_and_a_nan_pose_are_rerun(tmp_path, reference, capsys):
    out = tmp_path / "out"
    run(config(out))
    a, b = sorted(out.glob("pairs/q/*.json"))[:2]
    a.write_text(b.read_text())  # another pair's record under this pair's name
    rec = json.loads(b.read_text())
    rec["transformation"][0][0] = float("nan")
    b.write_text(json.dumps(rec))
    run(config(out))
    err = capsys.readouterr().err
    assert f"{a}: is the record of" in err and f"{b}: has no finite 4x4 transformation" in err
    assert poses(out) == poses(reference)


def test_a_flipped_success_is_recomputed_from_the_pose(tmp_path, reference):
    out = tmp_path / "out"
    first = run(config(out))
    for p in out.glob("pairs/q/*.json"):
        rec = json.loads(p.read_text())
        rec["success"] = not rec["success"]
        p.write_text(json.dumps(rec))
    assert run(config(out))["q"]["rr"] == first["q"]["rr"]


def test_a_full_disk_leaves_no_partial_record(tmp_path, monkeypatch, reference):
    """ENOSPC on the 3rd record: one-line OSError naming it, no 0-byte or temp file, and the resume completes."""
    out = tmp_path / "out"
    real, calls = os.fsync, []

    def full(fd):
        calls.append(fd)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    monkeypatch.setattr(records.os, "fsync", full)
    with pytest.raises(OSError, match=r"cannot write .*\.json \(No space left on device\)"):
        run(config(out))
    monkeypatch.undo()
    assert all(p.stat().st_size > 0 for p in out.rglob("*.json"))
    assert not list(out.rglob("*.part"))
    run(config(out))
    assert poses(out) == poses(reference)


def test_cli_names_the_full_disk_in_one_line(tmp_path, monkeypatch, capsys):
    from qreg3d.cli import main

    def full(path, text):
        raise OSError(errno.ENOSPC, f"cannot write {path} (No space left on device)")

    monkeypatch.setattr(records, "atomic_write", full)
    assert main(["bench", *ARGS, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("qreg3d bench: error: [Errno 28] cannot write") and "Traceback" not in "".join(err)


def test_atomic_write_replaces_whole_files(tmp_path):
    p = tmp_path / "r.json"
    records.atomic_write(p, "old")
    records.atomic_write(p, b"new")
    assert p.read_text() == "new" and [x.name for x in tmp_path.iterdir()] == ["r.json"]


@pytest.fixture
def small_disk(tmp_path):
    """A real 1 MiB tmpfs mounted at tmp_path / "disk" (root and mount(8) needed; skipped with the reason else)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a real full disk needs root and mount(8) (the patched-fsync test above covers the logic)")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True,
                         text=True)
    if res.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or res.returncode})")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def _fill(disk, leave: int):
    """Fill ``disk`` up to ``leave`` free bytes; returns the filler file."""
    st = os.statvfs(disk)
    filler = disk / "filler"
    filler.write_bytes(b"\0" * max(st.f_bavail * st.f_frsize - leave, 0))
    return filler


def test_a_real_full_disk_then_a_resume(small_disk, reference):
    """A tmpfs with room for config.json, run.json and about 2 of the 4 records (4 KiB pages): the CLI exits 2 with
    one line naming the file; every record on the disk is whole; once space is freed the resume equals the
    uninterrupted run."""
    out = small_disk / "out"
    filler = _fill(small_disk, 5 * 4096)
    env = dict(os.environ, PYTHONPATH=str(Path(qreg3d.__file__).parents[1]))
    res = subprocess.run([sys.executable, "-m", "qreg3d.cli", "bench", *ARGS, "--out", str(out)], env=env,
                         capture_output=True, text=True, timeout=300)
    error = re.search(r"qreg3d bench: error: (.*)$", res.stderr, re.M)  # after the progress line's text
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert error and "No space left on device" in error[1] and str(out) in error[1], res.stderr[-2000:]
    written = list(out.glob("pairs/*/*.json"))
    assert len(written) < 4 and not list(out.rglob("*.part"))
    for p in out.rglob("*.json"):
        assert p.stat().st_size > 0
        json.loads(p.read_text())
    filler.unlink()
    run(config(out))
    assert poses(out) == poses(reference)


def test_ctrl_c_during_start_up_exits_130_in_one_line(tmp_path):
    """SIGINT while the command still imports numpy / scipy (seconds here): status 130, one line, no traceback."""
    out = tmp_path / "out"
    proc = _start(out)
    time.sleep(0.3)  # past the interpreter's own start-up (~50 ms), well inside the imports
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert [ln for ln in err.splitlines() if ln.strip()] == ["qreg3d: interrupted"]
    assert not out.exists()


def test_ctrl_c_inside_a_command_is_one_line_and_status_130(tmp_path, monkeypatch, capsys):
    from qreg3d.cli import main

    def interrupted(cfg):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench, "run", interrupted)
    assert main(["bench", *ARGS, "--out", str(tmp_path / "out")]) == 130
    assert capsys.readouterr().err.strip() == "qreg3d bench: interrupted"


@pytest.mark.parametrize("stage, status", [("thread joins and the command's atexit handlers", 130),
                                           ("the rest of the interpreter's finalization", 0)])
def test_ctrl_c_while_the_interpreter_shuts_down(tmp_path, stage, status):
    """After the command: 130 in one line while its atexit handlers run; then ignored (Python's finalization would
    reset the handler and the signal would kill the process, status -2)."""
    late = stage.startswith("the rest")
    code = ("import atexit, sys, time\n"
            + ("atexit.register(time.sleep, 2)\n" if late else "")
            + "from qreg3d._start import quit_on_interrupt, run\nquit_on_interrupt()\n"
            + "def command():\n" + ("    return 0\n" if late else "    atexit.register(time.sleep, 2)\n    return 0\n")
            + "print('done', flush=True)\nsys.exit(run(command))\n")
    env = dict(os.environ, PYTHONPATH=str(Path(qreg3d.__file__).parents[1]))
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stdout.readline() == "done\n"
    time.sleep(1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status and "Traceback" not in err, err
    assert err.strip() == ("qreg3d: interrupted" if status else "")
