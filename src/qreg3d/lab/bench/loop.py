"""The run loop: map :func:`run_pair` over the pairs (executors), resume from the records, summarise; and one pair for the viewer."""
from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ...checks import at_least
from .. import metrics
from .. import records as rec_io
from .config import BenchConfig, DEFAULT_PROTOCOL, OUTPUTS, check_config, check_resume, result_config, run_config
from .outputs import write_plots, write_stage_table, write_tables
from .pairs import _loader, _saved_record, feature_voxel, inlier_threshold, make_correspondences, register_matches, register_raw_pair, run_pair
from .specs import parse_method_spec

__all__ = ["BenchResult", "benchmark", "map_pairs", "pending_methods", "run", "view_pair"]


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
    from ..executors import map_pairs as execute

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
    at_least(f"dataset {cfg.dataset!r} at {cfg.root}", len(pairs), 1, "pairs found")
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
    sys.stderr.write("\n")
    order = {p.name: k for k, p in enumerate(pairs)}  # pairs finish in any order: back to pair order
    records = {m: sorted(recs, key=lambda r: order[r["pair"]]) for m, recs in recs_by.items()}
    summaries = {m: metrics.summarize(records[m], protocol) for m in labels if records[m]}
    write_tables(cfg, protocol, summaries, echo)
    write_stage_table(cfg, records, echo)
    write_plots(cfg, records, pairs, protocol)
    from ..report import write_report  # OUT/report.html (report engineer's hook; docs/report.md)

    write_report(cfg.out, protocol, records, pairs, cfg.pictures)
    if interrupted:  # the CLI prints this one line and exits 130
        raise KeyboardInterrupt(f"interrupted after {done} of {len(pairs)} pairs; the tables hold those, rerun "
                                "to resume")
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
