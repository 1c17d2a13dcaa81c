"""OUT/report.html of qreg3d bench: self-contained, parseable, with the tables, CDFs and per-pair pictures."""
import base64
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from qreg3d.lab import metrics, report
from qreg3d.cli import main
from qreg3d.data import BenchPair


class _Page(HTMLParser):
    """Collects tags, table rows and every URL-bearing attribute of a page."""

    def __init__(self):
        super().__init__()
        self.tags, self.rows, self.urls, self.images, self._row = [], [], [], [], None

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        attrs = dict(attrs)
        if tag == "tr":
            self._row = []
        for key in ("src", "href"):
            if key in attrs:
                self.urls.append(attrs[key])
        if tag == "img":
            self.images.append(attrs["src"])

    def handle_endtag(self, tag):
        if tag == "tr" and self._row is not None:
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._row is not None and data.strip():
            self._row.append(data.strip())


def test_bench_writes_a_self_contained_report(tmp_path):
    pytest.importorskip("matplotlib", reason="pictures need matplotlib: pip install 'qreg3d[plot]'")
    out = tmp_path / "out"
    assert main(["bench", "--dataset", "synthetic-indoor", "--limit", "2", "--methods", "qreg,ransac-1k",
                 "--num-correspondences", "600", "--inlier-ratio", "0.05", "--out", str(out)]) == 0
    text = (out / "report.html").read_text()
    page = _Page()
    page.feed(text)
    page.close()
    assert page.tags[:1] == ["html"] and "table" in page.tags and "figure" in page.tags
    firsts = [r[0] for r in page.rows if r]
    assert {"qreg", "ransac-1k"} <= set(firsts)  # the results table's rows
    assert "dataset" in firsts and "num_correspondences" in firsts  # the configuration
    # Every image is an inlined PNG (decodes, PNG magic); nothing points outside the file.
    assert len(page.images) == 1 + 4  # CDFs + 2 pairs x 2 methods (under the cap)
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert all(u.startswith("data:") for u in page.urls)
    assert not re.search(r"(https?:)?//[\w.-]+\.\w+/", re.sub(r"data:[^\"]+", "", text))  # no CDN / remote URL
    # Picture titles carry the errors and the verdict; the CDF states the threshold.
    assert re.search(r"RRE [\d.]+ deg, RTE [\d.]+ cm, (success|FAILURE)", text)
    assert "rmse &lt; 0.2" in text


def test_pictures_are_capped_failures_first():
    recs = {"a": [{"pair": f"p{i}", "method": "a", "success": i % 3 == 0, "rre": float(i)} for i in range(10)],
            "b": [{"pair": "p0", "method": "b", "success": False, "rre": 50.0}]}
    chosen = report.pick_pictures(recs, 4)
    assert len(chosen) == 4 and all(r["success"] is False for r in chosen)
    assert chosen[0]["rre"] == 50.0  # the worst failure first
    assert [r["pair"] for r in report.pick_pictures(recs, 20)][-4:] == ["p0", "p3", "p6", "p9"]  # then successes


def _pair_with_info(n=400, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3))
    # gt.info whose error is |t| for a translation (info[:3, :3] = N I, info[0, 0] = N)
    return BenchPair("test", "s", "p", pts, pts.copy(), np.eye(4), {"gt_info": n * np.eye(6)})


@pytest.mark.parametrize("protocol", sorted(report.SUCCESS_THRESHOLDS))
def test_thresholds_match_the_protocols(protocol):
    """Each drawn threshold is where the protocol's own success decision flips (no drift from metrics.py)."""
    pair = _pair_with_info()
    for key, limit in report.SUCCESS_THRESHOLDS[protocol].items():
        for factor, expect in ((0.98, True), (1.02, False)):
            T = np.eye(4)
            if key == "rre":
                from scipy.spatial.transform import Rotation

                T[:3, :3] = Rotation.from_rotvec(np.radians(factor * limit) * np.array([0, 0, 1.0])).as_matrix()
            else:  # rte, rmse, info_rmse: a translation of that length
                T[0, 3] = factor * limit
            assert metrics.PROTOCOLS[protocol](T, pair)["success"] is expect, (protocol, key, factor)


def test_markdown_tables_escape_and_skip_separators():
    html = report.markdown_tables("caption <b>\n\n| a | b |\n|---|---|\n| 1 | <x> |\n")
    assert "<th>a</th>" in html and "<td>&lt;x&gt;</td>" in html and "---" not in html and "&lt;b&gt;" in html
