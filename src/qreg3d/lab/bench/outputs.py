"""What a run writes besides the records: table.md / table.csv, stages.md, the plots and report.html."""
from __future__ import annotations

import csv
import io
import sys
from pathlib import Path

import numpy as np

from .. import records as rec_io
from .pairs import _safe

__all__ = ["COLUMNS", "markdown_table", "stage_times", "write_plots", "write_stage_table", "write_tables"]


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


def write_plots(cfg, records, pairs, protocol: str | None = None):
    """``cdf.png`` (the success threshold of ``protocol`` dashed, as in report.html) and the before/after pictures
    of the first ``cfg.pictures`` pairs, titled with RRE / RTE / success as in report.html."""
    if not any(records.values()):
        return
    try:
        from ..report import picture_title, thresholds
        from ..viz import save_before_after, save_cdfs
    except ImportError:
        return
    out = Path(cfg.out)
    try:
        save_cdfs(out / "cdf.png", records, thresholds=thresholds(protocol, pairs) if protocol else None)
        for pr in pairs[: cfg.pictures]:
            for m, recs in records.items():
                rec = next((r for r in recs if r["pair"] == pr.name), None)
                if rec is not None:
                    save_before_after(out / "pictures" / f"{_safe(pr.name)}_{_safe(m)}.png", pr.source, pr.target,
                                      np.array(rec["transformation"]), picture_title(rec))
    except ImportError as e:
        print(f"no plots written: {e}", file=sys.stderr)
