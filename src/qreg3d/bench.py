"""``qreg3d bench``: run estimators over a dataset and write the paper-shaped tables, per-pair JSON,
CDF plots and before/after pictures.  Resumable (per-pair JSON files are the state), Ctrl-C safe, and
parallel over pairs with results independent of the worker count (every random choice is seeded by
the pair's index).  ``OUT/config.json`` records the settings the per-pair records depend on; a rerun under
other settings is refused rather than mixing results of two configurations."""
from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import api, metrics
from .checks import NON_NEGATIVE_INT, NUM_CORRESPONDENCES, POSITIVE, POSITIVE_INT, RATIO, check_method

DEFAULT_PROTOCOL = {"3dmatch": "3dmatch-info", "3dlomatch": "3dmatch-info", "kitti": "kitti",
                    "modelnet": "modelnet", "modellonet": "modelnet", "synthetic-lidar": "kitti"}
FEATURE_VOXEL = {"3dmatch": 0.05, "3dlomatch": 0.05, "kitti": 0.6, "synthetic-lidar": 0.6}  # FPFH voxels


@dataclass
class BenchConfig:
    dataset: str
    root: str | None
    methods: list[str]
    correspondences: str = "gt-outliers"  # "fpfh", "gt-outliers" or a folder of <pair>.npz/.npy/.txt files
    protocol: str | None = None
    out: str = "bench_out"
    workers: int = 1
    limit: int | None = None
    K: int = 5000
    inlier_ratio: float = 0.05
    voxel_size: float | None = None
    feature_voxel: float | None = None
    threshold: float | None = None
    pictures: int = 2
    fresh: bool = False  # delete what an earlier run left in ``out`` (any configuration) and start again


# Fields that change no per-pair record: a rerun that differs only in these resumes (more methods, more pairs).
# Every other field, present or future, is saved in OUT/config.json and must match to resume.
RESUME_IGNORES = frozenset({"methods", "out", "workers", "limit", "pictures", "fresh"})
OUTPUTS = ("config.json", "table.md", "table.csv", "cdf.png", "pairs", "pictures")  # what --fresh deletes


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def make_correspondences(cfg: BenchConfig, pair, index: int):
    """(source_points (K, 3), target_points (K, 3), scores or None) for one pair."""
    if cfg.correspondences == "gt-outliers":
        from .data.synthetic import correspondences_from_ground_truth

        c, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, cfg.K,
                                                 cfg.inlier_ratio, seed=index)
        return pair.source[c[:, 0]], pair.target[c[:, 1]], None
    if cfg.correspondences == "fpfh":
        from .features import fpfh_correspondences

        voxel = cfg.feature_voxel or FEATURE_VOXEL.get(cfg.dataset) or 2 * api.median_spacing(pair.source)
        src, tgt, c, scores = fpfh_correspondences(pair.source, pair.target, voxel)
        return src[c[:, 0]], tgt[c[:, 1]], scores
    from .data.io import read_correspondences

    folder = Path(cfg.correspondences)
    files = [f for f in folder.glob(_safe(pair.name) + ".*")]
    if not files:
        raise FileNotFoundError(f"{folder}: no correspondence file for pair {pair.name!r} "
                                f"(expected {_safe(pair.name)}.npz/.npy/.txt)")
    c = read_correspondences(files[0])
    if c.shape[1] == 6:
        return c[:, :3], c[:, 3:], None
    return pair.source[c[:, 0]], pair.target[c[:, 1]], None


def run_pair(cfg: BenchConfig, protocol: str, pair, index: int) -> dict:
    """All methods on one pair -> {method: per-pair record}; records are also written as JSON."""
    out = {}
    todo = [m for m in cfg.methods if not _record_path(cfg, m, pair).exists()]
    for m in cfg.methods:
        if m not in todo:
            out[m] = json.loads(_record_path(cfg, m, pair).read_text())
    if not todo:
        return out
    try:
        p, q, scores = make_correspondences(cfg, pair, index)
        ir = metrics.inlier_ratio(p, q, pair.transformation, radius=_ir_radius(cfg, pair))
    except ValueError as e:  # e.g. fewer true matches than requested: every method fails this pair
        p, q, scores, ir, corr_error = np.zeros((0, 3)), np.zeros((0, 3)), None, 0.0, f"correspondences: {e}"
    else:
        corr_error = ""
    for m in todo:
        t0 = time.perf_counter()
        try:
            if corr_error:
                raise ValueError(corr_error)
            res = api.register(pair.source, pair.target, (p, q), method=m, scores=scores,
                               inlier_threshold=cfg.threshold, seed=index)
            T, err = res.transformation, ""
            extra = {"reliable": res.reliable, "num_inliers": res.num_inliers, "timings": res.timings}
        except (ValueError, ImportError) as e:  # e.g. too few matches: the pair counts as a failure
            T, err, extra = np.eye(4), str(e), {"reliable": False}
        rec = {"pair": pair.name, "scene": pair.scene, "method": m, "time": time.perf_counter() - t0,
               "ir": ir, "num_correspondences": len(p), "error": err, "transformation": T.tolist(), **extra}
        rec.update({k: (float(v) if isinstance(v, (np.floating, float)) else v)
                    for k, v in metrics.PROTOCOLS[protocol](T, pair).items()})
        path = _record_path(cfg, m, pair)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec, indent=1, default=float))
        out[m] = rec
    return out


def _ir_radius(cfg, pair):
    # IR/FMR radius: 10 cm on 3DMatch (the paper's supplementary); elsewhere 3 x point spacing
    return 0.1 if cfg.dataset in ("3dmatch", "3dlomatch") else 3 * api.median_spacing(pair.target)


def _record_path(cfg, method, pair) -> Path:
    return Path(cfg.out) / "pairs" / _safe(method) / f"{_safe(pair.name)}.json"


def _progress(done, total, pair_name, records, methods, start):
    ok = {m: sum(1 for r in records[m] if r.get("success")) for m in methods}
    rr = " ".join(f"{m} {100 * ok[m] / max(1, len(records[m])):.0f}%" for m in methods)
    eta = (time.perf_counter() - start) / max(done, 1) * (total - done)
    sys.stderr.write(f"\r[{done}/{total}] {pair_name[:40]:40s} RR: {rr}  eta {eta:.0f}s ")
    sys.stderr.flush()


def run(cfg: BenchConfig) -> dict:
    """Run the benchmark; returns {method: summary}.  Writes everything under ``cfg.out``."""
    from .data import DATASETS

    if cfg.dataset not in DATASETS:
        raise ValueError(f"unknown dataset {cfg.dataset!r}; available: {', '.join(sorted(DATASETS))}")
    protocol = cfg.protocol or DEFAULT_PROTOCOL.get(cfg.dataset, "3dmatch-rmse")
    if protocol not in metrics.PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; available: {', '.join(sorted(metrics.PROTOCOLS))}")
    check_config(cfg)
    if cfg.root is not None and not Path(cfg.root).exists():
        raise ValueError(f"--root {cfg.root}: no such folder")
    settings = result_config(cfg, protocol)
    check_resume(cfg, settings)
    kwargs = {"limit": cfg.limit}
    if cfg.voxel_size is not None:
        kwargs["voxel_size"] = cfg.voxel_size
    pairs = DATASETS[cfg.dataset](cfg.root, **kwargs)
    if protocol == "3dmatch-info":  # the 3DMatch benchmark counts only non-consecutive fragment pairs
        pairs = metrics.valid_pairs(pairs)
    if not pairs:
        raise ValueError(f"dataset {cfg.dataset!r} at {cfg.root}: no pairs found")
    out = Path(cfg.out)
    if cfg.fresh:
        for path in (out / name for name in OUTPUTS):
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "config.json").exists():
        (out / "config.json").write_text(json.dumps(settings, indent=1, sort_keys=True) + "\n")
    records = {m: [] for m in cfg.methods}
    start, done = time.perf_counter(), 0
    interrupted = False
    try:
        if cfg.workers > 1:
            with ProcessPoolExecutor(cfg.workers) as pool:
                futures = [pool.submit(run_pair, cfg, protocol, pr, i) for i, pr in enumerate(pairs)]
                for pr, fut in zip(pairs, futures):
                    for m, rec in fut.result().items():
                        records[m].append(rec)
                    done += 1
                    _progress(done, len(pairs), pr.name, records, cfg.methods, start)
        else:
            for i, pr in enumerate(pairs):
                for m, rec in run_pair(cfg, protocol, pr, i).items():
                    records[m].append(rec)
                done += 1
                _progress(done, len(pairs), pr.name, records, cfg.methods, start)
    except KeyboardInterrupt:  # keep what is done: the per-pair JSON files are already on disk
        interrupted = True
        sys.stderr.write("\ninterrupted: writing tables for the pairs done so far; rerun to resume\n")
    sys.stderr.write("\n")
    summaries = {m: metrics.summarize(records[m], protocol) for m in cfg.methods if records[m]}
    write_tables(cfg, protocol, summaries)
    write_plots(cfg, records, pairs)
    if interrupted:
        raise KeyboardInterrupt
    return summaries


def check_config(cfg: BenchConfig) -> None:
    """ValueError naming the first impossible setting (before any work: such runs would only record failures)."""
    for m in cfg.methods:
        check_method(m)  # a typo, or a method that needs per-pair options bench cannot give
    twice = sorted({m for m in cfg.methods if cfg.methods.count(m) > 1})
    if twice:
        raise ValueError(f"methods: {', '.join(twice)} given more than once")
    for name, bounds in (("K", NUM_CORRESPONDENCES), ("inlier_ratio", RATIO), ("workers", POSITIVE_INT),
                         ("limit", POSITIVE_INT), ("voxel_size", POSITIVE), ("feature_voxel", POSITIVE),
                         ("threshold", POSITIVE), ("pictures", NON_NEGATIVE_INT)):
        if getattr(cfg, name) is not None:
            bounds.check(name, getattr(cfg, name))
    if cfg.correspondences not in ("fpfh", "gt-outliers") and not Path(cfg.correspondences).is_dir():
        raise ValueError(f"correspondences {cfg.correspondences!r}: not 'fpfh', 'gt-outliers' or an existing folder")
    if Path(cfg.out).exists() and not Path(cfg.out).is_dir():
        raise ValueError(f"out {cfg.out}: is a file, not a folder")


def result_config(cfg: BenchConfig, protocol: str) -> dict:
    """The settings the per-pair records depend on (what OUT/config.json holds), JSON-normalised."""
    conf = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in RESUME_IGNORES}
    conf["protocol"] = protocol
    if cfg.root is not None:
        conf["root"] = str(Path(cfg.root).resolve())
    if cfg.correspondences not in ("fpfh", "gt-outliers"):
        conf["correspondences"] = str(Path(cfg.correspondences).resolve())
    if cfg.correspondences != "gt-outliers":  # settings that the other correspondence modes do not use
        del conf["K"], conf["inlier_ratio"]
    if cfg.correspondences != "fpfh":
        del conf["feature_voxel"]
    return json.loads(json.dumps(conf))


def check_resume(cfg: BenchConfig, settings: dict) -> None:
    """ValueError unless ``cfg.out`` is new, or holds results made under the same ``settings``, or ``fresh``."""
    out = Path(cfg.out)
    if cfg.fresh:
        return
    advice = "use another --out, or --fresh to delete them and start again"
    saved_path = out / "config.json"
    if saved_path.exists():
        try:
            saved = json.loads(saved_path.read_text())
        except ValueError:
            saved = None
        if not isinstance(saved, dict):
            raise ValueError(f"{saved_path}: not a JSON object of settings, so the results in {out} cannot be "
                             f"checked before resuming; {advice}")
        missing = "(unset)"
        differ = sorted(k for k in saved.keys() | settings.keys() if saved.get(k, missing) != settings.get(k, missing))
        if differ:
            detail = "; ".join(f"{k}: {saved.get(k, missing)!r} there, {settings.get(k, missing)!r} now"
                               for k in differ)
            raise ValueError(f"{out} holds results of other settings ({detail}), which cannot be resumed: {advice}")
    elif any((out / "pairs").glob("*/*.json")):
        raise ValueError(f"{out}/pairs holds per-pair records but {out} has no config.json (an older qreg3d?), so "
                         f"the settings that made them are unknown; {advice}")


COLUMNS = [("RR %", "rr", 1), ("RRE deg", "rre", 1), ("RTE cm", "rte", 100), ("mean RRE", "mean_rre", 1),
           ("mean RTE cm", "mean_rte", 100), ("mean RMSE cm", "mean_rmse", 100), ("mean CD", "mean_chamfer", 1),
           ("IR %", "mean_ir", 1), ("FMR %", "fmr", 1), ("time ms", "median_time", 1000), ("pairs", "n_pairs", 1)]


def _fmt(v, scale):
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    return str(v) if isinstance(v, (int, np.integer)) else f"{v * scale:.2f}"


def write_tables(cfg, protocol, summaries):
    """table.md and table.csv shaped like the paper's tables (columns that no method has are left out)."""
    out = Path(cfg.out)
    cols = [c for c in COLUMNS if any(s.get(c[1]) is not None for s in summaries.values())]
    header = ["method"] + [c[0] for c in cols]
    rows = [[m] + [_fmt(s.get(key), scale) for _, key, scale in cols] for m, s in summaries.items()]
    stat = next(iter(summaries.values())).get("rre_stat", "") if summaries else ""
    md = [f"{cfg.dataset}, correspondences: {cfg.correspondences}, protocol: {protocol} (RRE/RTE: {stat})\n",
          "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    (out / "table.md").write_text("\n".join(md) + "\n")
    with open(out / "table.csv", "w", newline="") as f:
        csv.writer(f).writerows([header] + rows)
    print("\n".join(md))


def write_plots(cfg, records, pairs):
    try:
        from .viz import save_before_after, save_cdfs
    except ImportError:
        return
    out = Path(cfg.out)
    try:
        save_cdfs(out / "cdf.png", records)
        for pr in pairs[: cfg.pictures]:
            for m, recs in records.items():
                rec = next((r for r in recs if r["pair"] == pr.name), None)
                if rec is not None:
                    save_before_after(out / "pictures" / f"{_safe(pr.name)}_{_safe(m)}.png", pr.source, pr.target,
                                      np.array(rec["transformation"]), f"{pr.name}: {m}")
    except ImportError as e:
        print(f"no plots written: {e}", file=sys.stderr)
