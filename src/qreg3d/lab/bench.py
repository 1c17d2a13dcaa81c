"""``qreg3d bench``: run estimators over a dataset and write the paper-shaped tables, per-stage times, per-pair
JSON, CDF plots and before/after pictures.

How it is organised (docs/bench.md):

* :class:`BenchConfig` is the whole configuration; its field metadata (help, bounds, flag) is also the
  command line (``qreg3d.cli`` generates ``qreg3d bench``'s options from it).
* :func:`run_pair` ``(cfg, protocol, pair, index) -> {label: record}`` is the per-pair work, a pure function of
  its arguments (every random choice is seeded by ``index``), called from one place (:func:`map_pairs`), so an
  executor can map it; results do not depend on the worker count.
* :func:`benchmark` loads the pairs, maps :func:`run_pair`, summarises (:func:`qreg3d.lab.metrics.summarize`) and
  writes the outputs; :func:`run` returns the summaries only.

Methods are ``name`` or ``name:key=value,...`` (:func:`parse_method_spec`; values parsed by the estimator's
``Options`` field types); the label of a method in every table and file is the spec string.  Resumable (the
per-pair JSON files are the state), Ctrl-C safe.  ``OUT/config.json`` records the settings the per-pair records
depend on; a rerun under other settings is refused rather than mixing results of two configurations.
``OUT/run.json`` records the whole configuration of the last run (methods and workers included).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import shutil
import sys
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import api
from . import metrics
from . import records as rec_io
from ..checks import NON_NEGATIVE, NON_NEGATIVE_INT, NUM_CORRESPONDENCES, POSITIVE, POSITIVE_INT, RATIO
from ..estimators import check_method, get_estimator, methods, required_options

__all__ = ["BenchConfig", "BenchResult", "MethodSpec", "benchmark", "parse_method_spec", "run", "run_pair",
           "split_methods", "used_with", "view_pair"]

DEFAULT_PROTOCOL = {"3dmatch": "3dmatch-info", "3dlomatch": "3dmatch-info", "3dmatch-all": "3dmatch-rmse",
                    "kitti": "kitti", "modelnet": "modelnet", "modellonet": "modelnet", "synthetic-lidar": "kitti"}
FEATURE_VOXEL = {"3dmatch": 0.05, "3dlomatch": 0.05, "3dmatch-all": 0.05, "kitti": 0.6,  # FPFH voxels
                 "synthetic-lidar": 0.6}
# The shared-pairs benchmark (benchmarks/real_pairs.py): one 7.5 cm threshold (3 x the 2.5 cm voxel, 1.5 x the
# 5 cm FPFH voxel) for every method, and true matches = GT nearest neighbour within one 2.5 cm voxel.
DEFAULT_THRESHOLD = {"3dmatch-all": 0.075}
DEFAULT_MATCH_RADIUS = {"3dmatch-all": 0.025}
HARNESS_OPTIONS = ("groups",)  # estimator options the harness computes per pair (lgr's patch ids)
CORRESPONDENCE_MODES = ("gt-outliers", "fpfh", "raw")


def _opt(default=dataclasses.MISSING, help="", *, bounds=None, flag=None, aliases=(), only_with=None, resume=True,
         kind=None, cli_default=None):
    """A BenchConfig field (no ``default``: required) with what the command line needs: help text, allowed range
    (:class:`~qreg3d.checks.Bounds`), flag (default ``--field-name``) and hidden aliases, the correspondence mode
    it belongs to (``only_with``), whether a rerun under a different value may resume (``resume`` False: the
    value changes no per-pair record), ``kind`` (how the CLI parses it) and the CLI's default text."""
    meta = {"help": help, "bounds": bounds, "flag": flag, "aliases": tuple(aliases), "only_with": only_with,
            "resume": resume, "kind": kind, "cli_default": cli_default}
    return field(default=default, metadata=meta)


def dataset_names() -> list[str]:
    """Names ``qreg3d bench --dataset`` accepts: qreg3d.data.DATASETS and the harness' own (3dmatch-all)."""
    from ..data import DATASETS

    return sorted({*DATASETS, *BENCH_DATASETS})


@dataclass
class BenchConfig:
    """Everything one ``qreg3d bench`` run depends on; each field is also a command-line option."""

    dataset: str = _opt(help="dataset name (see the list below)", kind="dataset")
    root: str | None = _opt(help="dataset folder (not needed for synthetic suites)")
    methods: list[str] = _opt(help="estimators: NAME or NAME:key=value,... (options of the estimator, see "
                                   "qreg3d methods); separated by ',' or ';' (default: qreg,q)",
                              resume=False, kind="methods", cli_default="qreg,q")
    correspondences: str = _opt("gt-outliers", "gt-outliers (ground truth + random outliers), fpfh (Open3D, "
                                "mutual), raw (each method's whole pipeline from the clouds: register_clouds, or "
                                "the peer's own, e.g. KISS-Matcher's estimate), or a folder of <pair>.npz/.npy/.txt "
                                "files (default: gt-outliers)")
    protocol: str | None = _opt(None, help="metric protocol: " + ", ".join(sorted(metrics.PROTOCOLS))
                                + " (default: the dataset's)")
    out: str = _opt("bench_out", "output folder (default: bench_out)", resume=False, kind="output-folder")
    workers: int = _opt(1, "pairs run in parallel processes (default: 1)", bounds=POSITIVE_INT, resume=False)
    limit: int | None = _opt(None, help="at most this many pairs", bounds=POSITIVE_INT, resume=False)
    num_correspondences: int = _opt(5000, "gt-outliers: correspondences per pair (default: 5000)",
                                    bounds=NUM_CORRESPONDENCES, aliases=("--K",), only_with="gt-outliers")
    inlier_ratio: float = _opt(0.05, "gt-outliers: share of true matches, in (0, 1] (default: 0.05)", bounds=RATIO,
                               only_with="gt-outliers")
    match_radius: float | None = _opt(None, help="gt-outliers: a true match pairs a source point with its GT nearest "
                                      "target point within this distance (default: 2.5 cm on 3dmatch-all, "
                                      "else 1.5 x the target's median spacing)", bounds=POSITIVE,
                                      only_with="gt-outliers")
    voxel_size: float | None = _opt(None, help="downsampling of the clouds (default: the dataset's; 0: keep every "
                                    "point)", bounds=NON_NEGATIVE)
    feature_voxel: float | None = _opt(None, help="fpfh, raw: voxel size of the features (default: the dataset's, "
                                       "5 cm on 3DMatch)", bounds=POSITIVE, only_with=("fpfh", "raw"))
    use_scores: bool = _opt(True, "fpfh: give the match scores to the estimators (default: yes)",
                            only_with="fpfh")
    threshold: float | None = _opt(None, help="inlier threshold of every method (default: 7.5 cm on 3dmatch-all, "
                                   "else the estimators' rule)", bounds=POSITIVE)
    superpoint: float = _opt(0.3, "lgr: patch id of a match = the voxel of this size holding its source point "
                             "(GeoTransformer-like superpoints; default: 0.3)", bounds=POSITIVE)
    pictures: int = _opt(2, "before/after pictures of the first N pairs (default: 2)", bounds=NON_NEGATIVE_INT,
                         resume=False)
    fresh: bool = _opt(False, "delete what an earlier run left in --out (any configuration) and start again",
                       resume=False)
    # --- executor options (qreg3d.lab.executors, docs/cluster.md)
    executor: str = _opt("local", "where the pairs run: local (this machine, --workers processes) or dask "
                         "(a Dask cluster: a local one of --workers processes, or --scheduler's; default: local)",
                         resume=False)
    scheduler: str | None = _opt(None, "dask: address of a running Dask scheduler, e.g. tcp://host:8786 "
                                 "(default: start a local cluster)", resume=False)
    # --- end executor options


OUTPUTS = ("config.json", "run.json", "table.md", "table.csv", "stages.md", "cdf.png", "pairs", "pictures")


def used_with(f: dataclasses.Field, mode: str) -> bool:
    """Whether BenchConfig field ``f`` matters under correspondence mode ``mode`` (its ``only_with`` metadata: None,
    one mode or a tuple of modes; a folder of correspondence files counts as its own mode)."""
    only = f.metadata["only_with"]
    return only is None or mode in ((only,) if isinstance(only, str) else only)


def resume_ignores() -> frozenset:
    """Fields that change no per-pair record: a rerun that differs only in these resumes (more methods, pairs)."""
    return frozenset(f.name for f in dataclasses.fields(BenchConfig) if not f.metadata["resume"])


# ----------------------------------------------------------------------------- method specs
@dataclass(frozen=True)
class MethodSpec:
    """One method of a run: ``label`` (the spec string, used in tables and file names), the registered
    estimator ``name`` and its ``options`` (keyword arguments of ``qreg3d.register``)."""

    label: str
    name: str
    options: dict


def split_methods(text: str) -> list[str]:
    """``"qreg,open3d-ransac:iterations=1000,confidence=0.99;q"`` -> the spec strings.  Specs are separated by
    ';', or by ',' where the next item is not a ``key=value`` of the spec before it."""
    if ";" in text:
        return [s.strip() for s in text.split(";") if s.strip()]
    out = []
    for item in (s.strip() for s in text.split(",")):
        if out and "=" in item and ":" not in item and ":" in out[-1]:
            out[-1] += "," + item
        elif item:
            out.append(item)
    return out


def _field_types(options_cls) -> dict:
    try:
        hints = typing.get_type_hints(options_cls)
    except Exception:  # noqa: BLE001 - an annotation that cannot be resolved: fall back to the default's type
        hints = {}
    out = {}
    for f in dataclasses.fields(options_cls):
        t = hints.get(f.name, f.type)
        if not isinstance(t, type) and typing.get_origin(t) is None and f.default is not dataclasses.MISSING:
            t = type(f.default)
        out[f.name] = t
    return out


def _parse_value(text: str, kind, what: str):
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if args:  # a union such as int | None
        if text.lower() == "none" and type(None) in typing.get_args(kind):
            return None
        for a in args:
            try:
                return _parse_value(text, a, what)
            except ValueError:
                pass
        raise ValueError(f"{what}: cannot read {text!r} as {' or '.join(a.__name__ for a in args)}")
    if kind is bool:
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{what}: expected true or false, got {text!r}")
    if kind in (int, float, str):
        try:
            return kind(text)
        except ValueError:
            raise ValueError(f"{what}: expected {'an integer' if kind is int else 'a number'}, "
                             f"got {text!r}") from None
    raise ValueError(f"{what}: an option of type {getattr(kind, '__name__', kind)} cannot be given in a "
                     f"method spec (Python API only)")


def parse_method_spec(spec: str) -> MethodSpec:
    """``"name"`` or ``"name:key=value,key=value"`` -> :class:`MethodSpec`.

    Values are parsed by the type of the estimator's ``Options`` field (int, float, bool, str); ValueError naming
    the spec and the option for an unknown method or option, a malformed item, a value of the wrong type, an
    option the harness gives itself (lgr's ``groups``), or a method needing options the harness cannot give."""
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if name not in methods():
        check_method(name)  # raises: unknown method, with the list of names
    need = [o for o in required_options(name) if o not in HARNESS_OPTIONS]
    if need:
        check_method(name)  # raises: needs options only the Python API can give
    types = _field_types(get_estimator(name).Options)
    options = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = (s.strip() for s in item.partition("="))
        where = f"method {spec!r}"
        if not eq or not key:
            raise ValueError(f"{where}: expected key=value, got {item!r}")
        if key not in types:
            raise ValueError(f"{where}: {name!r} has no option {key!r}; its options are: {', '.join(types)}")
        if key in HARNESS_OPTIONS:
            raise ValueError(f"{where}: option {key!r} is computed by the harness per pair (see --superpoint)")
        if key in options:
            raise ValueError(f"{where}: option {key!r} given twice")
        options[key] = _parse_value(value, types[key], f"{where}, option {key}")
    return MethodSpec(spec.strip(), name, options)


# ----------------------------------------------------------------------------- datasets of the harness
def load_3dmatch_all(root, *, voxel_size=None, limit=None, seed=0):
    """Every pair of ``root/pairs.csv`` (shared/data/3dmatch: 3DMatch and 3DLoMatch pairs, in that file's order,
    so pair ``i`` gets seed ``i`` as in benchmarks/real_pairs.py), fragments voxel-downsampled to 2.5 cm
    (Predator / GeoTransformer) -> BenchPairs (source = fragment j, target = fragment i, T maps j into i)."""
    from ..data.threedmatch import load_fragment_pairs

    voxel = 0.025 if voxel_size is None else (voxel_size or None)  # 0: the fragments as stored
    pairs = load_fragment_pairs(root, voxel_size=voxel)[:limit]
    return [dataclasses.replace(p, dataset="3dmatch-all") for p in pairs]


BENCH_DATASETS = {"3dmatch-all": load_3dmatch_all}  # beside qreg3d.data.DATASETS


def _loader(name):
    from ..data import DATASETS

    return BENCH_DATASETS.get(name) or DATASETS[name]


# ----------------------------------------------------------------------------- per-pair work
def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def make_correspondences(cfg: BenchConfig, pair, index: int):
    """(source_points (K, 3), target_points (K, 3), scores (K,) or None) for one pair."""
    if cfg.correspondences == "gt-outliers" and "correspondences" in pair.info:  # the dataset's own matches
        p, q = pair.info["correspondences"]  # e.g. geotransformer-output: GeoTransformer's (K, 3) coordinates
        return p, q, pair.info.get("scores")
    if cfg.correspondences == "gt-outliers":
        from ..data.synthetic import correspondences_from_ground_truth

        radius = cfg.match_radius or DEFAULT_MATCH_RADIUS.get(cfg.dataset)
        c, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation,
                                                 cfg.num_correspondences, cfg.inlier_ratio, seed=index,
                                                 match_radius=radius)
        return pair.source[c[:, 0]], pair.target[c[:, 1]], None
    if cfg.correspondences == "fpfh":
        from ..frontend.clouds import fpfh_correspondences

        src, tgt, c, scores = fpfh_correspondences(pair.source, pair.target, feature_voxel(cfg, pair))
        return src[c[:, 0]], tgt[c[:, 1]], scores if cfg.use_scores else None
    from ..data.io import read_correspondences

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


# ----------------------------------------------------------------------------- the run
@dataclass
class BenchResult:
    """What :func:`benchmark` returns: the protocol used, the pairs' names (in run order), the per-pair records
    ({label: [record per pair]}) and the summaries ({label: :func:`qreg3d.lab.metrics.summarize` dict})."""

    protocol: str
    pairs: list
    records: dict
    summaries: dict


def _progress(done, total, pair_name, records, labels, start):
    ok = {m: sum(1 for r in records[m] if r.get("success")) for m in labels}
    rr = " ".join(f"{m} {100 * ok[m] / max(1, len(records[m])):.0f}%" for m in labels)
    eta = (time.perf_counter() - start) / max(done, 1) * (total - done)
    sys.stderr.write(f"\r[{done}/{total}] {pair_name[:40]:40s} RR: {rr}  eta {eta:.0f}s ")
    sys.stderr.flush()


def map_pairs(cfg: BenchConfig, protocol: str, pairs):
    """Yield (pair, {label: record}) as pairs finish: :func:`run_pair` over the pairs, by ``cfg.executor``
    (:func:`qreg3d.lab.executors.map_pairs`).  The one place the per-pair work is called."""
    from .executors import map_pairs as execute

    for i, recs in execute(run_pair, pending_methods, cfg, protocol, pairs):
        yield pairs[i], recs


def pending_methods(cfg: BenchConfig, pair) -> list[str]:
    """The method specs of ``cfg.methods`` with no record for ``pair`` yet (the resume unit)."""
    return [m for m in cfg.methods if _saved_record(cfg, parse_method_spec(m).label, pair, warn=False) is None]


def run(cfg: BenchConfig) -> dict:
    """Run the benchmark; returns {label: summary}.  Writes everything under ``cfg.out``."""
    return benchmark(cfg).summaries


def benchmark(cfg: BenchConfig, echo: bool = True) -> BenchResult:
    """Run the benchmark, write the outputs under ``cfg.out`` (``echo``: also print the tables) and return
    everything (:class:`BenchResult`).  KeyboardInterrupt after writing the tables of the pairs done so far."""
    protocol = cfg.protocol or DEFAULT_PROTOCOL.get(cfg.dataset, "3dmatch-rmse")
    check_config(cfg, protocol)
    if cfg.root is not None and not Path(cfg.root).exists():
        raise ValueError(f"--root {cfg.root}: no such folder")
    settings = result_config(cfg, protocol)
    check_resume(cfg, settings)
    kwargs = {"limit": cfg.limit}
    if cfg.voxel_size is not None:
        kwargs["voxel_size"] = cfg.voxel_size
    pairs = _loader(cfg.dataset)(cfg.root, **kwargs)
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
        rec_io.atomic_write(out / "config.json", json.dumps(settings, indent=1, sort_keys=True) + "\n")
    rec_io.atomic_write(out / "run.json", json.dumps(run_config(cfg, protocol), indent=1) + "\n")
    labels = [parse_method_spec(m).label for m in cfg.methods]
    with rec_io.StopAtBoundary() as stop:  # Ctrl-C: finish the pair in progress, write the tables, then stop
        return _run_and_write(cfg, protocol, pairs, labels, stop, echo)


def _run_and_write(cfg, protocol, pairs, labels, stop, echo) -> BenchResult:
    """The loop over the pairs (stopping at a pair boundary when ``stop.requested``) and the outputs."""
    recs_by = {m: [] for m in labels}
    start, done, interrupted = time.perf_counter(), 0, False
    try:
        for pr, recs in map_pairs(cfg, protocol, pairs):
            for m, rec in recs.items():
                recs_by[m].append(rec)
            done += 1
            _progress(done, len(pairs), pr.name, recs_by, labels, start)
            if stop.requested:
                break
    except KeyboardInterrupt:  # a second Ctrl-C (or one outside the main thread): the records are on disk
        interrupted = True
    interrupted = interrupted or (stop.requested and done < len(pairs))
    if interrupted:
        sys.stderr.write("\ninterrupted: writing tables for the pairs done so far; rerun to resume\n")
    sys.stderr.write("\n")
    order = {p.name: k for k, p in enumerate(pairs)}  # pairs finish in any order: back to pair order
    records = {m: sorted(recs, key=lambda r: order[r["pair"]]) for m, recs in recs_by.items()}
    summaries = {m: metrics.summarize(records[m], protocol) for m in labels if records[m]}
    write_tables(cfg, protocol, summaries, echo)
    write_stage_table(cfg, records, echo)
    write_plots(cfg, records, pairs)
    from .report import write_report  # OUT/report.html (report engineer's hook; docs/report.md)

    write_report(cfg.out, protocol, records, pairs, cfg.pictures)
    if interrupted:
        raise KeyboardInterrupt
    finished = {r["pair"] for recs in records.values() for r in recs}
    return BenchResult(protocol, [p.name for p in pairs if p.name in finished], records, summaries)


def view_pair(cfg: BenchConfig, name: str) -> dict:
    """``qreg3d bench ... --view NAME``: what the browser viewer shows for one pair of the dataset, registered by
    the first method of ``cfg.methods`` on exactly the correspondences the benchmark gives it (same seed,
    threshold and options).  ``name``: the pair's name (as in the per-pair records) or its index in the dataset.
    Returns the keyword arguments of :func:`qreg3d.viewer.serve` (``result``, ``source``, ``target``,
    ``correspondences``, and ``inlier_threshold`` for raw scans); the CLI serves them (the lab does not import
    the viewer)."""
    protocol = cfg.protocol or DEFAULT_PROTOCOL.get(cfg.dataset, "3dmatch-rmse")
    check_config(cfg, protocol)
    kwargs = {} if cfg.voxel_size is None else {"voxel_size": cfg.voxel_size}
    pairs = _loader(cfg.dataset)(cfg.root, **kwargs)
    names = [p.name for p in pairs]
    index = names.index(name) if name in names else (int(name) if name.isdigit() and int(name) < len(pairs) else None)
    if index is None:
        shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
        raise ValueError(f"--view {name}: no such pair in {cfg.dataset!r} ({len(pairs)} pairs: {shown}; or give an "
                         f"index 0..{len(pairs) - 1})")
    pair, spec = pairs[index], parse_method_spec(cfg.methods[0])
    threshold = inlier_threshold(cfg)
    if cfg.correspondences == "raw":  # the method's own front end: the pose, no match lines
        T, err, _, _ = register_raw_pair(pair, spec, feature_voxel(cfg, pair), threshold, index)
        if err:
            raise ValueError(f"--view {name}: {spec.label}: {err}")
        return {"result": T, "source": pair.source, "target": pair.target, "correspondences": None,
                "inlier_threshold": threshold}
    p, q, scores = make_correspondences(cfg, pair, index)
    res = register_matches(pair, p, q, scores, spec, threshold, index, cfg.superpoint)
    errors = metrics.PROTOCOLS[protocol](res.transformation, pair)
    sys.stderr.write(f"{pair.name}: {spec.label}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else
                                                              f"{k} {v}" for k, v in errors.items()) + "\n")
    return {"result": res, "source": pair.source, "target": pair.target, "correspondences": (p, q)}


def check_config(cfg: BenchConfig, protocol: str | None = None) -> None:
    """ValueError naming the first impossible setting (before any work: such runs would only record failures)."""
    if cfg.dataset not in dataset_names():
        raise ValueError(f"unknown dataset {cfg.dataset!r}; available: {', '.join(dataset_names())}")
    protocol = protocol or cfg.protocol
    if protocol is not None and protocol not in metrics.PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; available: {', '.join(sorted(metrics.PROTOCOLS))}")
    if isinstance(cfg.methods, str) or not cfg.methods:
        raise ValueError(f"methods: expected a non-empty list of method specs, got {cfg.methods!r} "
                         f"(qreg3d.lab.bench.split_methods splits a 'qreg,q' string)")
    labels = [parse_method_spec(m).label for m in cfg.methods]  # a typo, a bad option, an impossible method
    twice = sorted({m for m in labels if labels.count(m) > 1})
    if twice:
        raise ValueError(f"methods: {', '.join(twice)} given more than once")
    for f in dataclasses.fields(cfg):
        if f.metadata["bounds"] is not None and getattr(cfg, f.name) is not None:
            f.metadata["bounds"].check(f.name, getattr(cfg, f.name))
    if cfg.correspondences not in CORRESPONDENCE_MODES and not Path(cfg.correspondences).is_dir():
        raise ValueError(f"correspondences {cfg.correspondences!r}: not 'fpfh', 'gt-outliers', 'raw' or an "
                         f"existing folder")
    from .executors import check_executor

    check_executor(cfg.executor, cfg.scheduler, cfg.workers)
    if Path(cfg.out).exists() and not Path(cfg.out).is_dir():
        raise ValueError(f"out {cfg.out}: is a file, not a folder")


def result_config(cfg: BenchConfig, protocol: str) -> dict:
    """The settings the per-pair records depend on (what OUT/config.json holds), JSON-normalised: the fields
    that matter for resuming, less those the correspondence mode does not use."""
    ignore = resume_ignores()
    conf = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
            if f.name not in ignore and used_with(f, cfg.correspondences)}
    conf["protocol"] = protocol
    if cfg.root is not None:
        conf["root"] = str(Path(cfg.root).resolve())
    if cfg.correspondences not in CORRESPONDENCE_MODES:
        conf["correspondences"] = str(Path(cfg.correspondences).resolve())
    return json.loads(json.dumps(conf))


def run_config(cfg: BenchConfig, protocol: str) -> dict:
    """The whole configuration of a run (OUT/run.json): every field, the protocol used, the qreg3d version, and
    the dataset defaults that stood in for fields left None (``dataset_defaults``)."""
    from .._version import __version__

    defaults = {"threshold": DEFAULT_THRESHOLD.get(cfg.dataset), "match_radius": DEFAULT_MATCH_RADIUS.get(cfg.dataset),
                "feature_voxel": FEATURE_VOXEL.get(cfg.dataset)}
    used = {k: v for k, v in defaults.items() if getattr(cfg, k) is None and v is not None
            and k in result_config(cfg, protocol)}
    return json.loads(json.dumps({**dataclasses.asdict(cfg), "protocol": protocol, "dataset_defaults": used,
                                  "qreg3d": __version__}))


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


# ----------------------------------------------------------------------------- outputs
COLUMNS = [("RR %", "rr", 1), ("RRE deg", "rre", 1), ("RTE cm", "rte", 100), ("mean RRE", "mean_rre", 1),
           ("mean RTE cm", "mean_rte", 100), ("mean RMSE cm", "mean_rmse", 100), ("mean CD", "mean_chamfer", 1),
           ("IR %", "mean_ir", 1), ("FMR %", "fmr", 1), ("time ms", "median_time", 1000), ("pairs", "n_pairs", 1)]


def _fmt(v, scale):
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    return str(v) if isinstance(v, (int, np.integer)) else f"{v * scale:.2f}"


def markdown_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(out + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def write_tables(cfg, protocol, summaries, echo=True):
    """table.md and table.csv shaped like the paper's tables (columns that no method has are left out)."""
    out = Path(cfg.out)
    cols = [c for c in COLUMNS if any(s.get(c[1]) is not None for s in summaries.values())]
    header = ["method"] + [c[0] for c in cols]
    rows = [[m] + [_fmt(s.get(key), scale) for _, key, scale in cols] for m, s in summaries.items()]
    stat = next(iter(summaries.values())).get("rre_stat", "") if summaries else ""
    md = f"{cfg.dataset}, correspondences: {cfg.correspondences}, protocol: {protocol} (RRE/RTE: {stat})\n\n" \
         + markdown_table(header, rows)
    rec_io.atomic_write(out / "table.md", md + "\n")
    text = io.StringIO(newline="")
    csv.writer(text).writerows([header] + rows)
    rec_io.atomic_write(out / "table.csv", text.getvalue())
    if echo:
        print(md)


def stage_times(records) -> dict:
    """{label: {stage: median seconds}} over the pairs' ``timings`` (the estimator's stages, ``total``
    included), stages in the order they first appear."""
    out = {}
    for label, recs in records.items():
        stages = {}
        for r in recs:
            for s, v in (r.get("timings") or {}).items():
                stages.setdefault(s, []).append(v)
        out[label] = {s: float(np.median(v)) for s, v in stages.items()}
    return out


def write_stage_table(cfg, records, echo=True):
    """stages.md: median ms per estimator stage and method (from each result's ``timings``)."""
    rows = [[m, s, f"{1000 * v:.1f}"] for m, st in stage_times(records).items() for s, v in st.items()]
    md = "median time per estimator stage (ms, over pairs)\n\n" + markdown_table(["method", "stage", "median ms"], rows)
    rec_io.atomic_write(Path(cfg.out) / "stages.md", md + "\n")
    if echo:
        print("\n" + md)


def write_plots(cfg, records, pairs):
    if not any(records.values()):
        return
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
