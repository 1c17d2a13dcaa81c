"""bench under signals (issue 24): N SIGINTs and N SIGKILLs at random moments of a real ``qreg3d bench`` process,
each followed by a resume; counts segfaults, tracebacks (or a failed resume), unreadable records, records lost
(on disk after the signal, gone or changed after the resume) and resumed runs whose poses differ from an
uninterrupted run's.  The moments are uniform in [0.1 s, the uninterrupted run's time]: start-up (imports, the
dataset) included.

    python benchmarks/bench_signals.py --runs 20        # 20 SIGINT + 20 SIGKILL
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

START = 0.1  # s: the interpreter's own start-up (site, runpy) comes before any code of ours (docs/bench.md)
ARGS = ["bench", "--dataset", "synthetic-objects", "--methods", "q", "--num-correspondences", "400", "--limit", "6",
        "--pictures", "0"]


def _bench(out, env):
    return subprocess.Popen([sys.executable, "-m", "qreg3d", *ARGS, "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def poses(out) -> dict:
    return {p.name: json.loads(p.read_text())["transformation"] for p in sorted(Path(out).glob("pairs/*/*.json"))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1] / "src"))
    rnd, counts = random.Random(args.seed), {}
    with tempfile.TemporaryDirectory() as tmp:
        ref = Path(tmp) / "ref"
        t = time.perf_counter()
        proc = _bench(ref, env)
        while proc.poll() is None and not (ref / "run.json").exists():  # start-up: imports, the dataset
            time.sleep(0.01)
        startup = time.perf_counter() - t
        proc.wait()
        full = time.perf_counter() - t
        print(f"uninterrupted run: {full:.1f} s, of which start-up (until run.json) {startup:.1f} s")
        for sig in (signal.SIGINT, signal.SIGKILL):
            for k in range(args.runs):
                out = Path(tmp) / f"{sig.name}-{k}"
                proc = _bench(out, env)
                when = rnd.uniform(START, full)
                time.sleep(when)
                proc.send_signal(sig)
                _, err = proc.communicate()
                c = counts.setdefault(sig.name, dict(segfault=0, traceback=0, bad_record=0, lost=0, differs=0,
                                                     rc={}, last={}, startup=0))
                c["segfault"] += proc.returncode == -signal.SIGSEGV
                c["traceback"] += "Traceback" in err
                c["rc"][proc.returncode] = c["rc"].get(proc.returncode, 0) + 1
                if proc.returncode not in (0, 130, -signal.SIGKILL):
                    print(f"{sig.name} run {k} at {when:.2f} s: exit status {proc.returncode}; stderr {err[-300:]!r}")
                c["startup"] += when < startup
                last = err.strip().splitlines()[-1].split(";")[0][:40] if err.strip() else "(nothing)"
                c["last"][last] = c["last"].get(last, 0) + 1
                kept = {}
                for p in out.glob("pairs/*/*.json"):
                    try:
                        kept[p] = json.loads(p.read_text())["transformation"]
                    except (ValueError, KeyError, TypeError):
                        c["bad_record"] += 1
                resumed = _bench(out, env)
                _, err2 = resumed.communicate()
                c["traceback"] += "Traceback" in err2 or resumed.returncode != 0
                c["lost"] += sum(not p.exists() or json.loads(p.read_text())["transformation"] != T
                                 for p, T in kept.items())
                c["differs"] += poses(out) != poses(ref)
    for name, c in counts.items():
        print(f"{name}: {args.runs} runs ({c['startup']} during start-up), exit codes {c['rc']}, segfaults "
              f"{c['segfault']}, tracebacks {c['traceback']}, unreadable records {c['bad_record']}, records lost "
              f"{c['lost']}, resumed runs differing {c['differs']}")
        print(f"  last stderr line: {c['last']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
