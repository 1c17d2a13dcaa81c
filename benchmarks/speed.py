"""Speed of ``qreg`` against the starting commit, with the registration recall kept (docs/speed.md).

    python benchmarks/speed.py [--pairs N] [--repeat 3] [--sizes 5000,20000,50000,100000] [--baseline ../baseline/src]

One run, same inputs for every code version: the parent builds the inputs (the shared 3DMatch / 3DLoMatch pairs
at 2.5 cm; K = 5000 GT + random-outlier correspondences at 5, 2, 1, 0.5, 0.3, 0.2 % inliers, seed = pair index,
as benchmarks/real_pairs.py; FPFH 5 cm mutual matches; inlier threshold 7.5 cm) and saves them to a temporary
.npz; each code version runs in its own persistent subprocess (``--worker``; the baseline with
``PYTHONPATH=<baseline src>``) and the versions register each case in turn, so their timings see the same
machine load (the CPU is shared: compare ratios from one run).  Printed:

1. registration recall (GT-correspondence RMSE < 0.2 m) per setting for the new ``qreg`` (sequential scoring),
   the new ``qreg`` with ``scoring="exhaustive"`` and the baseline, and how many poses moved against the baseline
   (max rotation / translation change);
2. median ms per stage at K = 5000 (5 %) and on FPFH (fastest of ``--repeat`` interleaved runs), new vs
   baseline, with the total in wall clock and in process CPU time (less sensitive to other jobs);
3. time and peak memory (ru_maxrss of a fresh subprocess per K) for K = 5k ... 100k at 5 % on one pair;
4. bit-identity of the new poses across repeated runs and across 1 and 2 BLAS threads (every case);
5. raw scans -> pose against KISS-Matcher, and the learned front end;
6. the targets of issue 9, with the quadric fits (+ neighbourhood queries) timed alone beside them: a part of
   every registration that no option skips, so a bound on what any ratio of this design can reach.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
THRESHOLD = 0.075  # 3 x the 2.5 cm voxel, as benchmarks/real_pairs.py
RATIOS = (0.05, 0.02, 0.01, 0.005, 0.003, 0.002)
STAGES = ("surfaces", "hypotheses", "scoring", "local_optimisation", "two_point", "runner_up", "trust", "total")
PEERS = ("open3d-ransac-50k", "kiss-matcher")  # same cases, same register() call and trust step (docs/peers.md)
RAW = (  # label, bench dataset, data folder, feature voxel: raw scans -> pose, as benchmarks/peers.py
    ("3DMatch raw fragments, 5 cm", "3dmatch-all", "3dmatch", 0.05),
    ("KITTI raw scans, 0.3 m", "kitti", "kitti", 0.3))


# ----------------------------------------------------------------------------------------------------- worker
def worker(inputs: str, options: str):
    """Serve registrations of the cases of ``inputs`` with the qreg3d on sys.path: read a case index per line on
    stdin, answer one JSON line (pose, stage timings, wall and CPU seconds, peak RSS) on stdout."""
    import qreg3d

    opts = json.loads(options)
    method = opts.pop("method", "qreg")  # a peer runs through the same register() call (trust included)
    data = np.load(inputs, allow_pickle=False)
    for line in sys.stdin:
        i = int(line)
        src, tgt = data[f"src{data['cloud'][i]}"], data[f"tgt{data['cloud'][i]}"]
        t0, c0 = time.perf_counter(), time.process_time()
        res = qreg3d.register(src, tgt, (data[f"p{i}"], data[f"q{i}"]), method=method, inlier_threshold=THRESHOLD,
                              seed=int(data["seed"][i]), **opts)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(json.dumps({"pose": res.transformation.tolist(), "stages": res.timings, "wall": wall, "cpu": cpu,
                          "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}), flush=True)


class Workers:
    """One persistent worker subprocess per code version; ``run(i)`` registers case i with each of them in turn, so
    every version sees the same machine load (the CPU is shared with other jobs)."""

    def __init__(self, inputs, versions):
        self.names, self.procs = list(versions), []
        for name, (src_path, options, threads) in versions.items():
            env = dict(os.environ)
            if src_path:
                env["PYTHONPATH"] = str(src_path)
            if threads:
                env.update(OMP_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS=str(threads),
                           MKL_NUM_THREADS=str(threads))
            self.procs.append(subprocess.Popen([sys.executable, __file__, "--worker", str(inputs), "--options",
                                                json.dumps(options or {})], env=env, stdin=subprocess.PIPE,
                                               stdout=subprocess.PIPE, text=True))

    def run(self, i):
        out = {}
        for name, proc in zip(self.names, self.procs):
            proc.stdin.write(f"{i}\n")
            proc.stdin.flush()
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"worker {name!r} died on case {i}")
            out[name] = json.loads(line)
        return out

    def close(self):
        for proc in self.procs:
            proc.stdin.close()
            proc.wait()


# ----------------------------------------------------------------------------------------------------- inputs
def build_inputs(path, pairs, settings, K=5000):
    """Save cases (pair, setting) to ``path``; returns [(setting label, pair index)] per case."""
    import qreg3d
    from qreg3d.data.synthetic import correspondences_from_ground_truth

    arrays, cases, cloud, seed = {}, [], [], []
    for j, pr in enumerate(pairs):
        arrays[f"src{j}"], arrays[f"tgt{j}"] = pr.source, pr.target
    for label, ratio in settings:
        for j, pr in enumerate(pairs):
            if ratio is None:
                src, tgt, c, _ = qreg3d.frontend.fpfh_correspondences(pr.source, pr.target, 0.05)
                p, q = src[c[:, 0]], tgt[c[:, 1]]
            else:
                c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, K, ratio,
                                                         seed=j, match_radius=0.025)
                p, q = pr.source[c[:, 0]], pr.target[c[:, 1]]
            i = len(cases)
            arrays[f"p{i}"], arrays[f"q{i}"] = p, q
            cases.append((label, j))
            cloud.append(j)
            seed.append(j)
    np.savez(path, names=np.array([f"{lab}|{pairs[j].name}" for lab, j in cases]), cloud=np.array(cloud),
             seed=np.array(seed), **arrays)
    return cases


def floor_times(inputs, case_ids, repeat: int, k: int = 50) -> dict:
    """Seconds per case of the two parts of a ``qreg`` registration that no option skips, timed alone (fastest of
    ``repeat``): the k-neighbourhood queries of the distinct matched points of both sides (``qreg3d.core.surface.
    neighbourhoods`` in the kd-trees ``register`` builds) and the quadric fits and frames there
    (``fit_local_quadrics`` + ``local_frames``: the array-API code the torch solver shares, section 3.1).
    Returns {"queries": [s], "fits": [s]} in the order of ``case_ids``."""
    from scipy.spatial import cKDTree

    from qreg3d.estimators.qreg import FIT_CHUNK
    from qreg3d.core.surface import fit_local_quadrics, local_frames, neighbourhoods, unique_rows

    data = np.load(inputs, allow_pickle=False)
    out = {"queries": [], "fits": []}
    for i in case_ids:
        clouds = data[f"src{data['cloud'][i]}"], data[f"tgt{data['cloud'][i]}"]
        best = {"queries": np.inf, "fits": np.inf}
        for _ in range(repeat):
            spent = {"queries": 0.0, "fits": 0.0}
            for cloud, centres in zip(clouds, (data[f"p{i}"], data[f"q{i}"])):
                tree = cKDTree(cloud, balanced_tree=False, compact_nodes=False)  # as api.register
                centres = centres[unique_rows(centres)[0]]
                t0 = time.perf_counter()
                idx = neighbourhoods(cloud, centres, k, tree)[0]
                spent["queries"] += time.perf_counter() - t0
                patches = cloud[idx]
                t0 = time.perf_counter()
                for a in range(0, len(centres), FIT_CHUNK):  # as qreg.correspondence_frames
                    local_frames(fit_local_quadrics(patches[a:a + FIT_CHUNK], centres[a:a + FIT_CHUNK]))
                spent["fits"] += time.perf_counter() - t0
            best = {key: min(best[key], spent[key]) for key in best}
        for key in out:
            out[key].append(best[key])
    return out


def recall(poses, cases, pairs, overlap):
    from qreg3d.lab.metrics import pose_errors

    return np.array([pose_errors(T, pairs[j].transformation, overlap[j])["rmse"] < 0.2
                     for T, (_, j) in zip(poses, cases)])


def moved(a, b):
    """(number of poses not bit-identical, max rotation change deg, max translation change m)."""
    from qreg3d.geometry import rotation_error_deg

    diff = [i for i in range(len(a)) if not np.array_equal(a[i], b[i])]
    if not diff:
        return 0, 0.0, 0.0
    rot = max(float(rotation_error_deg(a[i][:3, :3], b[i][:3, :3])) for i in diff)
    return len(diff), rot, max(float(np.linalg.norm(a[i][:3, 3] - b[i][:3, 3])) for i in diff)


def table(header, rows):
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs")
    ap.add_argument("--sizes", default="5000,20000,50000,100000")
    ap.add_argument("--baseline", default=str(Path(__file__).resolve().parents[2] / "baseline" / "src"),
                    help="src folder of the previous qreg3d (default: ../baseline/src)")
    ap.add_argument("--baseline-sizes", default="5000,20000", help="K values also run with the baseline")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per case at 5 %% and FPFH (fastest kept)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--options", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker, args.options)

    sys.path.insert(0, str(HERE))
    from _common import require_data
    from qreg3d.data.threedmatch import load_fragment_pairs
    from qreg3d.geometry import overlap_mask

    pairs = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[:args.pairs]
    overlap = [pr.source[overlap_mask(pr.source, pr.target, pr.transformation, 0.0375)] for pr in pairs]
    settings = [(f"gt {100 * r:g}%", r) for r in RATIOS] + [("fpfh", None)]
    base = Path(args.baseline)
    print(f"{len(pairs)} pairs of shared/data/3dmatch (2.5 cm), inlier threshold {100 * THRESHOLD:g} cm, "
          f"baseline: {base}; {os.cpu_count()} CPUs (shared: compare ratios within this run)\n")
    NEW, EXH, OLD = "qreg (new, sequential scoring)", "qreg (new, scoring=exhaustive)", "qreg (baseline)"
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "inputs.npz"
        cases = build_inputs(inputs, pairs, settings)
        versions = {NEW: (None, None, None), EXH: (None, {"scoring": "exhaustive"}, None), OLD: (base, None, None),
                    "new, 1 BLAS thread": (None, None, 1), "new, 2 BLAS threads": (None, None, 2),
                    **{peer: (None, {"method": peer}, None) for peer in PEERS}}
        workers = Workers(inputs, versions)
        timed_cases = [i for i, (c, _) in enumerate(cases) if c in ("gt 5%", "fpfh")]
        res = {i: workers.run(i) for i in range(len(cases))}  # every case once: recall, poses, threads
        best = {i: dict(res[i]) for i in timed_cases}
        for _ in range(args.repeat - 1):  # timed cases again, interleaved: keep each version's fastest run
            for i in timed_cases:
                for name, r in workers.run(i).items():
                    if r["wall"] < best[i][name]["wall"]:
                        best[i][name] = r
                    if name not in PEERS and r["pose"] != res[i][name]["pose"]:  # Open3D: not bit-reproducible
                        raise RuntimeError(f"{name}: case {i} gave two different poses")
        workers.close()
        floor = floor_times(inputs, timed_cases, args.repeat)
    poses = {name: np.array([res[i][name]["pose"] for i in range(len(cases))]) for name in versions}

    # 1. recall and moved poses
    labels = [lab for lab, _ in settings]
    runs = (NEW, EXH, OLD)
    rr = {name: recall(poses[name], cases, pairs, overlap) for name in runs + PEERS}
    rows = []
    for lab in labels:
        sel = [i for i, (c, _) in enumerate(cases) if c == lab]
        row = [lab, len(sel)] + [f"{100 * rr[name][sel].mean():.1f}" for name in runs + PEERS]
        for name in (NEW, EXH):
            n, rot, tr = moved(poses[name][sel], poses[OLD][sel])
            row.append(f"{n} ({rot:.2g} deg, {100 * tr:.2g} cm)")
        rows.append(row)
    print("## Registration recall (%) and poses moved against the baseline (max change)\n")
    print(table(["setting", "pairs"] + [f"RR {n}" for n in runs + PEERS] + ["moved: sequential", "moved: exhaustive"],
                rows))
    lost = [cases[i] for i in range(len(cases)) if rr[OLD][i] and not rr[NEW][i]]
    print(f"\npairs registered by the baseline but not by the new qreg: "
          f"{', '.join(f'{c} {pairs[j].name}' for c, j in lost) or 'none'}")

    # 2. per-stage medians
    targets = {}  # input -> code -> median wall seconds (total, and the trust step all methods share)
    print(f"\n## Median ms per stage (wall clock; versions interleaved case by case, fastest of {args.repeat})\n")
    rows = []
    for lab in ("gt 5%", "fpfh"):
        sel = [i for i in timed_cases if cases[i][0] == lab]
        med = lambda name, key: 1000 * np.median([best[i][name][key] for i in sel])  # noqa: E731
        for name in runs + PEERS:
            # a stage a case skipped (qreg's gated two-point step) counts 0 there; one a code lacks: nan
            skipped = lambda s: 0.0 if name in runs[:2] and s == "two_point" else np.nan  # noqa: E731
            rows.append([lab, name] + [f"{1000 * np.median([best[i][name]['stages'].get(s, skipped(s)) for i in sel]):.1f}"
                                       for s in STAGES[:-1]] + [f"{med(name, 'wall'):.1f}", f"{med(name, 'cpu'):.1f}"])
            targets.setdefault(lab, {})[name] = {"wall": med(name, "wall") / 1000, "trust": np.median(
                [best[i][name]["stages"].get("trust", 0.0) for i in sel])}
        rows.append([lab, "**baseline / new (median total)**"] + [""] * (len(STAGES) - 1)
                    + [f"{med(OLD, 'wall') / med(NEW, 'wall'):.2f}x", f"{med(OLD, 'cpu') / med(NEW, 'cpu'):.2f}x"])
    print(table(["input", "code"] + list(STAGES[:-1]) + ["total (wall)", "total (CPU)"], rows))
    floor_ms = {lab: {key: 1000 * np.median([v for i, v in zip(timed_cases, floor[key]) if cases[i][0] == lab])
                      for key in floor} for lab in ("gt 5%", "fpfh")}
    print(f"\nTimed alone, same cases (fastest of {args.repeat}), median ms: "
          + "; ".join(f"{lab}: neighbourhood queries {v['queries']:.1f}, quadric fits + frames {v['fits']:.1f}"
                      for lab, v in floor_ms.items()))

    # 4. determinism
    a, b = poses["new, 1 BLAS thread"], poses["new, 2 BLAS threads"]
    print("\n## Bit-identity of the new poses (every case above)\n")
    print(f"- repeated runs of the same process: identical on every timed case ({args.repeat} runs each)")
    print(f"- OMP/OPENBLAS_NUM_THREADS=1 vs 2 (separate processes): {len(cases) - moved(a, b)[0]} of {len(cases)} "
          f"identical; default threads vs 1: {len(cases) - moved(poses[NEW], a)[0]} of {len(cases)}")

    # 3. scaling in K
    print("\n## Time and peak memory against K (5 % inliers, pair 0, a fresh subprocess per K and code)\n")
    pr, rows = pairs[0], []
    for K in map(int, args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            inputs = Path(tmp) / "inputs.npz"
            cs = build_inputs(inputs, [pr], [("gt 5%", 0.05)], K=K)
            vs = {"new": (None, None, None)}
            if str(K) in args.baseline_sizes.split(","):
                vs["baseline"] = (base, None, None)
            w = Workers(inputs, vs)
            out = w.run(0)
            w.close()
        for name, r in out.items():
            ok = recall(np.array([r["pose"]]), cs, [pr], overlap[:1])[0]
            rows.append([K, name, f"{1000 * r['wall']:.0f}", f"{1000 * r['cpu']:.0f}"]
                        + [f"{1000 * r['stages'].get(s, np.nan):.0f}" for s in ("surfaces", "scoring",
                                                                               "local_optimisation", "trust")]
                        + [f"{r['rss_mb']:.0f}", "yes" if ok else "no"])
    print(table(["K", "code", "total ms (wall)", "CPU ms", "surfaces", "scoring", "LO", "trust", "peak RSS MB",
                 "registered"], rows))
    new = {int(r[0]): (float(r[2]), float(r[3])) for r in rows if r[1] == "new"}
    if 5000 in new:
        print("\n" + ", ".join(f"K={k}: {v[0] / new[5000][0]:.1f}x (CPU {v[1] / new[5000][1]:.1f}x) the time of K=5000"
                               for k, v in new.items() if k != 5000))
    rss = {int(r[0]): float(r[8]) for r in rows if r[1] == "new"}

    # 5. raw scans -> pose
    raw = raw_scans(args.pairs, args.repeat)

    # 6. the targets, from the numbers above
    print("\n## Against the targets of issue 9 (this run)\n")
    gt, fp = targets.get("gt 5%", {}), targets.get("fpfh", {})
    o3d = PEERS[0]
    ratio = lambda a, b: a / b if b else float("nan")  # noqa: E731
    out = [
        ["K = 5000, 5 %: qreg / Open3D RANSAC-50K (whole register call)", "<= 0.15",
         f"{ratio(gt[NEW]['wall'], gt[o3d]['wall']):.2f}"],
        ["K = 5000, 5 %: the same without the trust step both share", "",
         f"{ratio(gt[NEW]['wall'] - gt[NEW]['trust'], gt[o3d]['wall'] - gt[o3d]['trust']):.2f}"],
        ["K = 5000, 5 %: the quadric fits alone / Open3D RANSAC-50K", "",
         f"{ratio(floor_ms['gt 5%']['fits'] / 1000, gt[o3d]['wall']):.2f}"],
        ["FPFH: qreg / Open3D RANSAC-50K", "<= 0.1", f"{ratio(fp[NEW]['wall'], fp[o3d]['wall']):.2f}"],
        ["FPFH: the quadric fits alone / Open3D RANSAC-50K", "",
         f"{ratio(floor_ms['fpfh']['fits'] / 1000, fp[o3d]['wall']):.2f}"],
        ["FPFH: baseline / new qreg", ">= 3", f"{ratio(fp[OLD]['wall'], fp[NEW]['wall']):.2f}"],
        ["FPFH: baseline / (the neighbourhood queries + quadric fits alone)", "",
         f"{ratio(fp[OLD]['wall'], (floor_ms['fpfh']['fits'] + floor_ms['fpfh']['queries']) / 1000):.2f}"],
    ]
    for label, (t_new, t_kiss, rr_new, rr_kiss, *desc) in raw["ratios"].items():
        out.append([f"{label}: register_clouds / KISS-Matcher (RR {rr_new:.1f} vs {rr_kiss:.1f} %)", "<= 1",
                    f"{ratio(t_new, t_kiss):.2f}"])
        if desc:
            out.append([f"{label}: the FPFH descriptors alone / KISS-Matcher", "", f"{ratio(desc[0], t_kiss):.2f}"])
    if raw.get("learned") is not None:
        out.append(["learned front end, s per 3DMatch pair (median)", "<= 0.7", f"{raw['learned']:.2f}"])
    if 5000 in new and 50000 in new:
        out.append(["K = 50 000 / K = 5000 time", "<= 12", f"{new[50000][0] / new[5000][0]:.1f}"])
    if 100000 in rss:
        out.append(["K = 100 000 peak RSS, GB", "< 2", f"{rss[100000] / 1024:.2f}"])
    print(table(["target", "wanted", "measured"], out))


def raw_scans(limit, repeat: int = 1):
    """Section 5: ``register_clouds`` and KISS-Matcher's ``estimate`` on the same raw scans and voxel (the bench's
    ``--correspondences raw``, methods interleaved pair by pair, as benchmarks/peers.py), and the learned front end
    (``features="learned"``) on the 3DMatch pairs.  The bench runs ``repeat`` times; each method's time per pair is
    its fastest (registration recall from the first run: qreg is deterministic; KISS-Matcher's raw pipeline is not
    bit-reproducible, docs/peers.md, so its RR may move by a pair between runs).  Prints the table;
    returns the ratios for section 6."""
    import qreg3d
    from _common import require_data
    from qreg3d.lab.bench import DEFAULT_PROTOCOL, BenchConfig, _loader, benchmark
    from qreg3d.frontend import (MAX_KEYPOINTS, MIN_FEATURE_POINTS, ORIENT_VOXELS, feature_points, fpfh,
                                 keypoint_subset)
    from qreg3d.lab.metrics import PROTOCOLS

    print(f"\n## Raw scans -> pose (bench --correspondences raw, the clouds as stored, methods interleaved per pair, "
          f"fastest of {repeat})\n")
    rows, ratios, learned = [], {}, None
    for label, dataset, folder, voxel in RAW:
        root = str(require_data(folder))
        fastest, rr = {}, {}
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as out:
                cfg = BenchConfig(dataset=dataset, root=root, methods=["qreg", "kiss-matcher"],
                                  correspondences="raw", voxel_size=0, feature_voxel=voxel, limit=limit, pictures=0,
                                  out=out)
                res = benchmark(cfg, echo=False)
            for m in ("qreg", "kiss-matcher"):
                rr.setdefault(m, (res.summaries[m]["rr"], res.summaries[m]["n_pairs"]))
                times = [r["time"] for r in res.records[m]]
                fastest[m] = times if m not in fastest else list(map(min, fastest[m], times))
        med = {m: float(np.median(fastest[m])) for m in fastest}
        for m in ("qreg", "kiss-matcher"):
            rows.append([label, m, rr[m][1], f"{rr[m][0]:.1f}", f"{1000 * med[m]:.0f}"])
        ratios[label] = (med["qreg"], med["kiss-matcher"], rr["qreg"][0], rr["kiss-matcher"][0])
        if dataset == "3dmatch-all":
            pairs = _loader(dataset)(root, voxel_size=0, limit=limit)
            # Open3D's normals + FPFH alone, as register_clouds computes them (keypoints, cap, oriented normals):
            # the part of the raw-scan time that stays whatever the estimator does
            desc = []
            for pr in pairs:
                fastest_desc = np.inf
                for _ in range(repeat):
                    src, tgt = feature_points(pr.source, pr.target, voxel, MIN_FEATURE_POINTS, "FPFH")
                    t0 = time.perf_counter()
                    for c in (src, tgt):
                        fpfh(c, voxel, orient_radius=ORIENT_VOXELS * voxel,
                             indices=keypoint_subset(len(c), MAX_KEYPOINTS))
                    fastest_desc = min(fastest_desc, time.perf_counter() - t0)
                desc.append(fastest_desc)
            ratios[label] += (float(np.median(desc)),)
            rows.append([label, "qreg: its FPFH descriptors alone (normals, orientation, FPFH)", len(desc), "-",
                         f"{1000 * np.median(desc):.0f}"])
            times, ok = None, []
            for _ in range(repeat):
                run = []
                for pr in pairs:
                    t0 = time.perf_counter()
                    r = qreg3d.register_clouds(pr.source, pr.target, voxel_size=voxel, features="learned",
                                               inlier_threshold=THRESHOLD)
                    run.append(time.perf_counter() - t0)
                    if times is None:
                        ok.append(bool(PROTOCOLS[DEFAULT_PROTOCOL[dataset]](r.transformation, pr)["success"]))
                times = run if times is None else list(map(min, times, run))
            learned = float(np.median(times))
            rows.append([label, "qreg, features=learned", len(times), f"{100 * np.mean(ok):.1f}",
                         f"{1000 * learned:.0f}"])
    print(table(["input", "method", "pairs", "RR %", "time ms (median)"], rows))
    return {"ratios": ratios, "learned": learned}


if __name__ == "__main__":
    main()
