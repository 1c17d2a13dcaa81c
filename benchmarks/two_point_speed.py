"""qreg at low inlier ratios (the two-point step), this tree against another source tree in the same run (issue 21).

    python benchmarks/two_point_speed.py --baseline ../baseline/src [--pairs 19] [--repeat 2]

``--baseline``: the ``src`` folder of the commit to compare with (e.g. ``git archive PARENT | tar -x -C DIR``).
Inputs: K = 5000 GT + random outlier matches (seed = pair index, as benchmarks/real_pairs.py) at ``--ratios`` on
the shared 3DMatch pairs (2.5 cm, threshold 7.5 cm).  Each tree runs in its own fresh process (numba's import and
cache load done before the timings), the two alternating ``--repeat`` times; per registration the fastest process
CPU time and wall time; RR: rotation error < 15 deg and translation error < 0.3 m.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from _common import markdown_table

_WORKER = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, {bench!r})
from _common import require_data, rotation_error_deg
import qreg3d
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs
pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:{pairs}]
first = True
for ratio in {ratios!r}:
    for i, pr in enumerate(pairs):
        c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, ratio, seed=i,
                                                 match_radius=0.025)
        kw = dict(correspondences=(pr.source[c[:, 0]], pr.target[c[:, 1]]), method="qreg", inlier_threshold=0.075,
                  seed=i)
        if first:
            qreg3d.register(pr.source, pr.target, **kw)  # imports and JIT cache load, outside the timings
            first = False
        c0, w0 = time.process_time(), time.perf_counter()
        T = qreg3d.register(pr.source, pr.target, **kw).transformation
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        ok = bool(rotation_error_deg(T[:3, :3], pr.transformation[:3, :3]) < 15
                  and np.linalg.norm(T[:3, 3] - pr.transformation[:3, 3]) < 0.3)
        print(json.dumps(dict(ratio=ratio, pair=pr.name, cpu=cpu, wall=wall, ok=ok)), flush=True)
"""


def run_tree(src, pairs, ratios):
    code = _WORKER.format(bench=str(Path(__file__).parent), pairs=pairs, ratios=tuple(ratios))
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=src), capture_output=True,
                         text=True, check=True)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="src folder of the tree to compare with")
    ap.add_argument("--pairs", type=int, default=19)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--ratios", default="0.003,0.002")
    args = ap.parse_args()
    ratios = [float(r) for r in args.ratios.split(",")]
    trees = {"baseline": str(Path(args.baseline).resolve()), "this tree": str(Path(__file__).parents[1] / "src")}
    best = {}
    for _ in range(args.repeat):
        for label, src in trees.items():
            for r in run_tree(src, args.pairs, ratios):
                b = best.setdefault((label, r["ratio"], r["pair"]), dict(cpu=np.inf, wall=np.inf, ok=r["ok"]))
                b["cpu"], b["wall"] = min(b["cpu"], r["cpu"]), min(b["wall"], r["wall"])
        print(f"repeat done: {len(best)} records", file=sys.stderr)
    rows = []
    for ratio in ratios:
        for label in trees:
            recs = [v for (lb, ra, _), v in best.items() if lb == label and ra == ratio]
            rows.append([f"{100 * ratio:g} %", label, len(recs), f"{np.median([r['cpu'] for r in recs]):.2f} s",
                         f"{max(r['cpu'] for r in recs):.2f} s", f"{np.median([r['wall'] for r in recs]):.2f} s",
                         f"{100 * np.mean([r['ok'] for r in recs]):.1f} %"])
    print(markdown_table(["inliers", "tree", "pairs", "median CPU per pair", "max CPU", "median wall", "RR"], rows))


if __name__ == "__main__":
    main()
