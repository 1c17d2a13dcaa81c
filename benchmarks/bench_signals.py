"""bench under signals (issue 24): N SIGINTs and N SIGKILLs at random moments of a real ``qreg3d bench`` process,
each followed by a resume; counts segfaults, tracebacks, unreadable records and resumed runs whose poses differ
from an uninterrupted run's.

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

ARGS = ["bench", "--dataset", "synthetic-objects", "--methods", "q", "--num-correspondences", "400", "--limit", "6",
        "--pictures", "0"]


def _bench(out, env):
    return subprocess.Popen([sys.executable, "-m", "qreg3d.cli", *ARGS, "--out", str(out)], env=env,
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
        _bench(ref, env).wait()
        full = time.perf_counter() - t
        for sig in (signal.SIGINT, signal.SIGKILL):
            for k in range(args.runs):
                out = Path(tmp) / f"{sig.name}-{k}"
                proc = _bench(out, env)
                time.sleep(rnd.uniform(0.5, full))
                proc.send_signal(sig)
                _, err = proc.communicate()
                c = counts.setdefault(sig.name, dict(segfault=0, traceback=0, bad_record=0, differs=0, rc={}))
                c["segfault"] += proc.returncode == -signal.SIGSEGV
                c["traceback"] += "Traceback" in err
                c["rc"][proc.returncode] = c["rc"].get(proc.returncode, 0) + 1
                for p in out.glob("pairs/*/*.json"):
                    try:
                        json.loads(p.read_text())
                    except ValueError:
                        c["bad_record"] += 1
                resumed = _bench(out, env)
                _, err2 = resumed.communicate()
                c["traceback"] += "Traceback" in err2
                c["differs"] += poses(out) != poses(ref)
    for name, c in counts.items():
        print(f"{name}: {args.runs} runs, exit codes {c['rc']}, segfaults {c['segfault']}, tracebacks "
              f"{c['traceback']}, unreadable records {c['bad_record']}, resumed runs differing {c['differs']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
