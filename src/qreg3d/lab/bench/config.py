"""The harness' configuration: :class:`BenchConfig` (its fields are the ``qreg3d bench`` options), the dataset defaults, and the checks of a configuration and of a resumed run's settings."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from .. import metrics
from ...checks import NON_NEGATIVE, NON_NEGATIVE_INT, NUM_CORRESPONDENCES, POSITIVE, POSITIVE_INT, RATIO, one_of
from ...data import DATASETS, DEFAULTS
from .specs import parse_method_spec

__all__ = ["BenchConfig", "CORRESPONDENCE_MODES", "DEFAULT_MATCH_RADIUS", "DEFAULT_PROTOCOL", "DEFAULT_THRESHOLD", "FEATURE_VOXEL", "OUTPUTS", "check_config", "check_resume", "dataset_names", "result_config", "resume_ignores", "run_config", "used_with"]


# The dataset defaults live beside the loaders (qreg3d.data.DEFAULTS); these name-keyed views are the harness'.
DEFAULT_PROTOCOL = {n: d.protocol for n, d in DEFAULTS.items()}
FEATURE_VOXEL = {n: d.feature_voxel for n, d in DEFAULTS.items() if d.feature_voxel}
DEFAULT_THRESHOLD = {n: d.threshold for n, d in DEFAULTS.items() if d.threshold}
DEFAULT_MATCH_RADIUS = {n: d.match_radius for n, d in DEFAULTS.items() if d.match_radius}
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
    """Names ``qreg3d bench --dataset`` accepts: ``qreg3d.data.DATASETS``."""
    return sorted(DATASETS)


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


OUTPUTS = ("config.json", "run.json", "table.md", "table.csv", "stages.md", "cdf.png", "pairs", "pictures")


def used_with(f: dataclasses.Field, mode: str) -> bool:
    """Whether BenchConfig field ``f`` matters under correspondence mode ``mode`` (its ``only_with`` metadata: None,
    one mode or a tuple of modes; a folder of correspondence files counts as its own mode)."""
    only = f.metadata["only_with"]
    return only is None or mode in ((only,) if isinstance(only, str) else only)


def resume_ignores() -> frozenset:
    """Fields that change no per-pair record: a rerun that differs only in these resumes (more methods, pairs)."""
    return frozenset(f.name for f in dataclasses.fields(BenchConfig) if not f.metadata["resume"])


def check_config(cfg: BenchConfig, protocol: str | None = None) -> None:
    """ValueError naming the first impossible setting (before any work: such runs would only record failures)."""
    one_of("dataset", cfg.dataset, dataset_names())
    protocol = protocol or cfg.protocol
    if protocol is not None:
        one_of("protocol", protocol, sorted(metrics.PROTOCOLS))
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
    from ..executors import check_executor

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
    from ..._version import __version__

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
