"""The per-pair work: correspondences for a pair (GT + outliers, FPFH, a folder, its own), registration by each method spec, and the per-pair JSON records."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ... import api
from .. import metrics
from .. import records as rec_io
from ...estimators import get_estimator, required_options
from .config import BenchConfig, DEFAULT_MATCH_RADIUS, DEFAULT_THRESHOLD, FEATURE_VOXEL
from .specs import MethodSpec, _field_types, parse_method_spec

__all__ = ["feature_voxel", "inlier_threshold", "make_correspondences", "method_options", "register_matches", "register_pair", "register_raw_pair", "run_pair", "superpoint_groups"]


def _loader(name):
    from ...data import DATASETS

    return DATASETS[name]


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def make_correspondences(cfg: BenchConfig, pair, index: int):
    """(source_points (K, 3), target_points (K, 3), scores (K,) or None) for one pair."""
    if cfg.correspondences == "gt-outliers" and "correspondences" in pair.info:  # the dataset's own matches
        p, q = pair.info["correspondences"]  # e.g. geotransformer-output: GeoTransformer's (K, 3) coordinates
        return p, q, pair.info.get("scores")
    if cfg.correspondences == "gt-outliers":
        from ...data.synthetic import correspondences_from_ground_truth

        radius = cfg.match_radius or DEFAULT_MATCH_RADIUS.get(cfg.dataset)
        c, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation,
                                                 cfg.num_correspondences, cfg.inlier_ratio, seed=index,
                                                 match_radius=radius)
        return pair.source[c[:, 0]], pair.target[c[:, 1]], None
    if cfg.correspondences == "fpfh":
        from ...frontend.matching import fpfh_correspondences

        src, tgt, c, scores = fpfh_correspondences(pair.source, pair.target, feature_voxel(cfg, pair))
        return src[c[:, 0]], tgt[c[:, 1]], scores if cfg.use_scores else None
    from ...data.io import read_correspondences

    folder = Path(cfg.correspondences)
    files = [f for f in folder.glob(_safe(pair.name) + ".*")]
    if not files:
        raise FileNotFoundError(f"{folder}: no correspondence file for pair {pair.name!r} "
                                f"(expected {_safe(pair.name)}.npz/.npy/.txt)")
    c = read_correspondences(files[0])
    if c.shape[1] == 6:
        return c[:, :3], c[:, 3:], None
    return pair.source[c[:, 0]], pair.target[c[:, 1]], None


def superpoint_groups(p: np.ndarray, size: float) -> np.ndarray:
    """(K,) int64 patch id of each match: the ``size`` voxel holding its source point p (K, 3).  lgr needs patch
    ids; real matchers (GeoTransformer) give superpoint-match ids, here a fixed voxel grid stands in for them."""
    key = np.floor(p / size).astype(np.int64)
    return np.unique(key, axis=0, return_inverse=True)[1].reshape(-1)


def method_options(pair, spec: MethodSpec) -> dict:
    """The options ``spec`` runs with on ``pair``: what the dataset stores for the method (e.g. ``file``'s pose,
    ``pair.info["method_options"]``), overridden by the spec's own."""
    return {**pair.info.get("method_options", {}).get(spec.name, {}), **spec.options}


def inlier_threshold(cfg: BenchConfig):
    """The threshold every method gets: ``--threshold``, else the dataset's (7.5 cm on 3dmatch-all), else None
    (each estimator's own rule)."""
    return cfg.threshold or DEFAULT_THRESHOLD.get(cfg.dataset)


def feature_voxel(cfg: BenchConfig, pair) -> float:
    """FPFH voxel of ``pair``: ``--feature-voxel``, else the dataset's, else 2 x the source's median spacing."""
    return cfg.feature_voxel or FEATURE_VOXEL.get(cfg.dataset) or 2 * api.median_spacing(pair.source)


def register_matches(pair, p, q, scores, spec: MethodSpec, threshold, seed: int, superpoint: float):
    """``qreg3d.register`` of one method on one pair's matches (lgr's groups computed here) -> RegistrationResult."""
    options = method_options(pair, spec)
    if "groups" in required_options(spec.name):
        options["groups"] = superpoint_groups(p, superpoint)
    return api.register(pair.source, pair.target, (p, q), method=spec.name, scores=scores,
                        inlier_threshold=threshold, seed=seed, **options)


def register_pair(pair, p, q, scores, spec: MethodSpec, threshold, seed: int, superpoint: float):
    """One method on one pair's matches -> (4x4 pose source -> target, error text, result fields, seconds)."""
    t0 = time.perf_counter()
    try:
        res = register_matches(pair, p, q, scores, spec, threshold, seed, superpoint)
        out = res.transformation, "", {"reliable": res.reliable, "num_inliers": res.num_inliers,
                                       "timings": res.timings}
    except (ValueError, ImportError) as e:  # e.g. too few matches: the pair counts as a failure
        out = np.eye(4), str(e), {"reliable": False}
    return (*out, time.perf_counter() - t0)


def register_raw_pair(pair, spec: MethodSpec, voxel: float, threshold, seed: int):
    """``--correspondences raw``: one method on the pair's clouds, front end included -> like :func:`register_pair`.
    An estimator with its own raw-scan pipeline (a ``register_clouds(source, target, voxel, options)`` method, e.g.
    ``kiss-matcher``: KISS-Matcher's ``estimate``) runs it; every other one gets
    :func:`qreg3d.register_clouds` (FPFH at ``voxel``, surfaces at ``voxel / 2``) with that method."""
    estimator = get_estimator(spec.name)
    options = method_options(pair, spec)
    t0 = time.perf_counter()
    try:
        if hasattr(estimator, "register_clouds"):
            if "seed" in _field_types(estimator.Options):  # the pair's seed, as every other method gets
                options = {"seed": seed, **options}
            res = estimator.register_clouds(pair.source, pair.target, voxel, estimator.Options(**options))
        else:
            res = api.register_clouds(pair.source, pair.target, voxel_size=voxel, method=spec.name, seed=seed,
                                      inlier_threshold=threshold, **options)
        out = res.transformation, "", {"reliable": bool(res.reliable), "timings": dict(res.timings),
                                       "num_correspondences": int(res.diagnostics.get("num_matches", 0))}
    except (ValueError, ImportError) as e:
        out = np.eye(4), str(e), {"reliable": False}
    return (*out, time.perf_counter() - t0)


def run_pair(cfg: BenchConfig, protocol: str, pair, index: int) -> dict:
    """All methods on one pair -> {label: per-pair record}; records are also written as JSON (and read back
    instead of recomputed where they exist)."""
    out = {}
    specs = [parse_method_spec(m) for m in cfg.methods]
    for s in specs:  # a record on disk is checked and rescored from its pose; a bad one is named and re-run
        rec = _saved_record(cfg, s.label, pair)
        if rec is not None:
            out[s.label] = rec_io.rescore(rec, metrics.PROTOCOLS[protocol], pair)
    todo = [s for s in specs if s.label not in out]
    if not todo:
        return out
    threshold = inlier_threshold(cfg)
    if cfg.correspondences == "raw":  # each method's whole pipeline from the clouds
        voxel = feature_voxel(cfg, pair)
        for s in todo:
            T, err, extra, seconds = register_raw_pair(pair, s, voxel, threshold, index)
            out[s.label] = _write_record(cfg, protocol, pair, s, T, err, seconds, {"ir": None, **extra})
        return out
    try:
        p, q, scores = make_correspondences(cfg, pair, index)
        ir = metrics.inlier_ratio(p, q, pair.transformation, radius=_ir_radius(cfg, pair))
    except ValueError as e:  # e.g. fewer true matches than requested: every method fails this pair
        p, q, scores, ir, corr_error = np.zeros((0, 3)), np.zeros((0, 3)), None, 0.0, f"correspondences: {e}"
    else:
        corr_error = ""
    for s in todo:
        if corr_error:
            T, err, extra, seconds = np.eye(4), corr_error, {"reliable": False}, 0.0
        else:
            T, err, extra, seconds = register_pair(pair, p, q, scores, s, threshold, index, cfg.superpoint)
        out[s.label] = _write_record(cfg, protocol, pair, s, T, err, seconds,
                                     {"ir": ir, "num_correspondences": len(p), **extra})
    return out


def _write_record(cfg, protocol, pair, spec, T, error, seconds, extra) -> dict:
    """The per-pair record of one method (protocol errors included), written as OUT/pairs/<method>/<pair>.json."""
    rec = {"pair": pair.name, "scene": pair.scene, "method": spec.label, "time": seconds, **extra, "error": error,
           "transformation": T.tolist()}
    rec.update({k: (float(v) if isinstance(v, (np.floating, float)) else v)
                for k, v in metrics.PROTOCOLS[protocol](T, pair).items()})
    path = _record_path(cfg, spec.label, pair)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec_io.atomic_write(path, json.dumps(rec, indent=1, default=float))
    return rec


def _saved_record(cfg, label, pair, warn: bool = True) -> dict | None:
    """The valid record of ``label`` on ``pair`` under ``cfg.out``, or None (absent, or bad: named on stderr)."""
    path = _record_path(cfg, label, pair)
    if not path.exists():
        return None
    rec, why = rec_io.check_record(path, pair.name, label)
    if why is not None and warn:
        sys.stderr.write(f"\n{path}: {why}; re-running it\n")
    return rec


def _ir_radius(cfg, pair):
    # IR/FMR radius: 10 cm on 3DMatch (the paper's supplementary); elsewhere 3 x point spacing
    if "ir_radius" in pair.info:  # the dataset's own (geotransformer-output: its 10 cm acceptance radius)
        return pair.info["ir_radius"]
    return 0.1 if cfg.dataset in ("3dmatch", "3dlomatch", "3dmatch-all") else 3 * api.median_spacing(pair.target)


def _record_path(cfg, label, pair) -> Path:
    return Path(cfg.out) / "pairs" / _safe(label) / f"{_safe(pair.name)}.json"
