"""``OUT/report.html`` of ``qreg3d bench``: one self-contained page (no network: pictures inlined as base64 PNG,
styles inline) with the run's configuration, its tables, the CDF plots with the success threshold marked and
before/after pictures of up to ``MAX_PICTURES`` pair results (fewer if bench's ``--pictures`` says so), failures
first (docs/report.md).

It reads what bench has just written under OUT (run.json or config.json, table.md, stages.md) and is given the
per-pair records and the pairs (their clouds, for the pictures).  Pictures need matplotlib; without it the page
says so and still holds the configuration and tables.
"""
from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from .records import atomic_write

MAX_PICTURES = 6  # per-pair before/after pictures in the report (pair x method results, failures first)
PICTURE_POINTS = 10_000  # points per cloud in a report picture (a 110 dpi PNG of 20k points is ~0.5 MB)
PNG_COLOURS = 128  # palette PNGs: ~0.1 MB a picture instead of ~0.3 MB (a report of 6 stays < 1 MB)

# Success thresholds drawn on the CDFs, in the records' units (m, deg); mirrors qreg3d.lab.metrics.PROTOCOLS
# (tests/test_report.py checks each against the protocol's own success decision).
SUCCESS_THRESHOLDS = {"3dmatch-rmse": {"rmse": 0.2}, "3dmatch-info": {"info_rmse": 0.2},
                      "robust-indoor": {"rre": 15.0, "rte": 0.3}, "robust-kitti": {"rre": 5.0, "rte": 0.6},
                      "kitti": {"rre": 5.0, "rte": 2.0}}

STYLE = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}img{max-width:100%}
.fail{color:#b00}.ok{color:#070}figure{margin:1em 0 2em}figcaption{font-weight:600;margin-bottom:.3em}
code{background:#f5f5f5;padding:0 .2em}"""


def thresholds(protocol: str, pairs=()) -> dict:
    """{metric: success threshold} of ``protocol`` (the loader's ``rmse_threshold`` where it sets one)."""
    out = dict(SUCCESS_THRESHOLDS.get(protocol, {}))
    if protocol == "3dmatch-rmse" and pairs and "rmse_threshold" in pairs[0].info:
        out["rmse"] = float(pairs[0].info["rmse_threshold"])  # e.g. the bunny's 7.5 mm (data/stanford.py)
    return out


def markdown_tables(text: str) -> str:
    """HTML of a text with markdown pipe tables (what bench writes to table.md / stages.md); other lines
    become paragraphs.  Cells are escaped."""
    out, rows = [], []

    def flush():
        if rows:
            head, body = rows[0], [r for r in rows[1:] if not all(set(c) <= set("-: ") for c in r)]
            out.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body)
                       + "</table>")
            rows.clear()

    for line in text.splitlines():
        if line.strip().startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
            continue
        flush()
        if line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    return "\n".join(out)


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def picture_title(rec: dict) -> str:
    """'<pair>: <method>, RRE 1.23 deg, RTE 4.5 cm, success' (FAILURE / no success criterion)."""
    parts = [f"{rec['pair']}: {rec['method']}"]
    if rec.get("rre") is not None:
        parts.append(f"RRE {rec['rre']:.2f} deg")
    if rec.get("rte") is not None:
        parts.append(f"RTE {100 * rec['rte']:.1f} cm")
    ok = rec.get("success")
    parts.append("no success criterion" if ok is None else "success" if ok else "FAILURE")
    return ", ".join(parts)


def pick_pictures(records: dict, limit: int = MAX_PICTURES) -> list[dict]:
    """Up to ``limit`` records to picture: failures first (largest RRE first), then successes, in pair order."""
    recs = [r for rs in records.values() for r in rs]
    failed = sorted((r for r in recs if r.get("success") is False), key=lambda r: -(r.get("rre") or 0.0))
    return (failed + [r for r in recs if r.get("success") is not False])[:limit]


def _config_html(out: Path) -> str:
    for name in ("run.json", "config.json"):
        if (out / name).exists():
            conf = json.loads((out / name).read_text())
            rows = "".join(f"<tr><td>{html.escape(str(k))}</td><td><code>{html.escape(json.dumps(v))}</code></td></tr>"
                           for k, v in sorted(conf.items()))
            return f"<p>From <code>{name}</code>:</p><table><tr><th>setting</th><th>value</th></tr>{rows}</table>"
    return "<p>(no run.json or config.json in the output folder)</p>"


def write_report(out, protocol: str, records: dict, pairs, pictures: int | None = None) -> Path:
    """Write ``out/report.html``; returns its path.

    Args:
        out: bench's output folder (holds run.json/config.json, table.md, stages.md).
        protocol: the metric protocol of the run.  records: {method label: [per-pair record dict]} (bench's).
        pairs: the run's :class:`qreg3d.data.BenchPair` list (clouds for the pictures, by ``pair.name``).
        pictures: bench's ``--pictures`` (pairs pictured per method): the report shows at most
            ``min(MAX_PICTURES, pictures x methods)`` results, failures first (None: ``MAX_PICTURES``).
    """
    out = Path(out)
    max_pictures = MAX_PICTURES if pictures is None else min(MAX_PICTURES, pictures * len(records))
    parts = [f"<h1>qreg3d bench report</h1><p>Output folder <code>{html.escape(str(out))}</code>, protocol "
             f"<code>{html.escape(protocol)}</code>.</p>", "<h2>Configuration</h2>", _config_html(out),
             "<h2>Results</h2>"]
    for name in ("table.md", "stages.md"):
        if (out / name).exists():
            parts.append(markdown_tables((out / name).read_text()))
    try:
        from . import viz

        viz._pyplot()
    except ImportError as e:
        parts.append(f"<p>No plots: {html.escape(str(e))}</p>")
    else:
        limits = thresholds(protocol, pairs)
        buf = io.BytesIO()
        viz.save_cdfs(buf, records, thresholds=limits, colours=PNG_COLOURS)
        note = ", ".join(f"{k} &lt; {v:g}" for k, v in limits.items()) or "none for this protocol"
        parts += ["<h2>Cumulative distributions</h2>", f"<p>Dashed line: success threshold ({note}; m, deg).</p>",
                  _img(buf.getvalue(), "CDF of the errors per method")]
        chosen = pick_pictures(records, max_pictures)
        n = sum(len(r) for r in records.values())
        parts.append(f"<h2>Pairs</h2><p>{len(chosen)} of {n} results pictured (at most {max_pictures}: "
                     f"min({MAX_PICTURES}, --pictures x methods), failures first). Top: before and after, the source coloured by its distance to the target under the "
                     "estimated pose; bottom: a zoom on the overlap (the square), from the top and the side.</p>")
        by_name = {p.name: p for p in pairs}
        for rec in chosen:
            pr = by_name.get(rec["pair"])
            if pr is None:
                continue
            title = picture_title(rec)
            png = viz.before_after_png(pr.source, pr.target, np.array(rec["transformation"]), title, PICTURE_POINTS,
                                       colours=PNG_COLOURS)
            css = "fail" if rec.get("success") is False else "ok"
            parts.append(f'<figure><figcaption class="{css}">{html.escape(title)}</figcaption>'
                         f"{_img(png, title)}</figure>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>qreg3d bench report</title>"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")
    path = out / "report.html"
    atomic_write(path, page)
    return path

__all__ = ["MAX_PICTURES", "PICTURE_POINTS", "PNG_COLOURS", "STYLE", "SUCCESS_THRESHOLDS", "markdown_tables",
           "pick_pictures", "picture_title", "thresholds", "write_report"]
