"""The README is a front page whose numbers cannot drift: its tables are generated from the committed results
(benchmarks/readme_tables.py), every other number in its prose is a setting checked here against the code, and
its Python quick start runs."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
sys.path.insert(0, str(ROOT / "benchmarks"))
import readme_tables  # noqa: E402


def _prose(text: str) -> str:
    """README text without fenced code, indented command blocks, inline code and generated blocks."""
    text = readme_tables.BLOCK.sub("", text)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = "\n".join(line for line in text.splitlines() if not line.startswith("    "))
    text = re.sub(r"`[^`]*`", "", text)
    return re.sub(r"\([^)]*\.md\)|\[[^\]]*\]\([^)]*\)", "", text)  # links


def _settings() -> dict[str, bool]:
    """Each number the prose may state, with the check that the code still says it."""
    from qreg3d.api import THRESHOLD_SPACINGS
    from qreg3d.core.confidence import RELIABLE_CONFIDENCE
    from qreg3d.lab.metrics import PROTOCOLS

    kitti, pair = PROTOCOLS["kitti"], _kitti_pair()  # the KITTI rule: RRE < 5 deg and RTE < 2 m
    ok_kitti = bool(kitti(_pose(4.9, 1.9), pair)["success"] and not kitti(_pose(5.1, 0.0), pair)["success"]
                    and not kitti(_pose(0.0, 2.1), pair)["success"])
    return {
        "2024": True,  # the paper's year
        "9": True, "10": True,  # the paper's equation numbers of the pose RMSE and loss
        "4x4": True,  # the transform's shape
        "0.9": RELIABLE_CONFIDENCE == 0.9,
        "5 x": THRESHOLD_SPACINGS == 5.0,
        "2 m": ok_kitti,
        "0.2 m": _rmse_rule(0.2),
        "5 mm": True,  # KISS-Matcher's own refusal (docs/peers.md); not a number of ours
        "2-core": True,  # the machine the tables were made on
        "2": _usage_status() == 2,  # "Wrong options exit with status 2"
        "3": _not_reliable_status() == 3,  # "--require-reliable ... exits with status 3"
        "5 deg": ok_kitti and _default_tolerance() == (5.0, 2.0),  # the KITTI rule and the default tolerance
        "2 x": _default_tolerance()[1] == 2.0,
        "6x6": True,  # the information / covariance shape
        **{v: True for v in _cold_start()},  # the cold start, as benchmarks/peers_speed.py printed it
    }


def _cold_start() -> list[str]:
    """The cold start's first-register wall and process CPU seconds in benchmarks/results_peers_speed.md."""
    text = (ROOT / "benchmarks" / "results_peers_speed.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| cold (empty cache) |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    return [cells[2].removesuffix(" s"), cells[4].removesuffix(" s")]


def _not_reliable_status() -> int:
    from qreg3d.cli import NOT_RELIABLE_STATUS

    return NOT_RELIABLE_STATUS


def _default_tolerance() -> tuple[float, float]:
    """(degrees, translation in inlier thresholds) of the default tolerance."""
    from qreg3d.core.verdict import default_tolerance

    deg, trans = default_tolerance(1.0)
    return float(deg), float(trans)


def _usage_status() -> int:
    from qreg3d.cli import main

    try:
        return main(["register", "a.ply", "b.ply", "--voxel-size", "-1"])
    except SystemExit as e:
        return int(e.code)


def _pose(rot_deg: float, trans: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0, 0, np.radians(rot_deg)]).as_matrix()
    T[0, 3] = trans
    return T


def _kitti_pair():
    from qreg3d.data.pairs import BenchPair

    pts = np.random.default_rng(0).uniform(-10, 10, (100, 3))
    return BenchPair("kitti", "00", "x", pts, pts, np.eye(4))


def _rmse_rule(threshold: float) -> bool:
    from qreg3d.data.pairs import BenchPair
    from qreg3d.lab.metrics import PROTOCOLS

    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    pair = BenchPair("3dmatch-all", "s", "x", pts, pts, np.eye(4))
    near, far = _pose(0, threshold * 0.9), _pose(0, threshold * 1.1)
    rule = PROTOCOLS["3dmatch-rmse"]
    return bool(rule(near, pair)["success"]) and not bool(rule(far, pair)["success"])


def test_readme_is_a_front_page():
    lines = README.splitlines()
    assert len(lines) <= 160, f"README has {len(lines)} lines (at most 160)"
    first = next(i for i, line in enumerate(lines) if "qreg3d.register" in line)
    assert first < 40, f"the first register example is at line {first + 1}"


def test_generated_tables_match_the_results_files():
    assert readme_tables.generate(README) == README, "run python benchmarks/readme_tables.py"
    assert readme_tables.BLOCK.search(README), "the README has no generated table"


def test_every_number_in_the_prose_is_a_checked_setting():
    settings = _settings()
    prose = _prose(README)
    prose = re.sub(r"\b3D(?:Match|LoMatch|V)?\b", "", prose)  # names, not numbers
    found = re.findall(r"\b\d[\d.,]*(?:[- ](?:x\b|deg\b|m\b|mm\b|core\b)|x\d+)?", prose)
    unknown = sorted({n.strip() for n in found} - set(settings))
    assert not unknown, f"numbers in the README prose that no test checks: {unknown}"
    wrong = sorted(k for k, ok in settings.items() if k in prose and not ok)
    assert not wrong, f"README settings the code no longer has: {wrong}"


@pytest.mark.open3d
def test_the_python_quick_start_runs(tmp_path, monkeypatch):
    pytest.importorskip("open3d", reason="the quick start's FPFH needs the open3d extra")
    from qreg3d.data.io import write_points
    from qreg3d.data.synthetic import scan_pairs

    pair = scan_pairs(1, "room", seed=0)[0]
    write_points(tmp_path / "scan_a.ply", pair.source)
    write_points(tmp_path / "scan_b.ply", pair.target)
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    namespace: dict = {}
    exec(blocks[0], namespace)  # reads the two files, registers, prints
    res = namespace["res"]
    assert res.transformation.shape == (4, 4)
    from qreg3d.geometry import rotation_error_deg

    assert rotation_error_deg(res.transformation[:3, :3], pair.transformation[:3, :3]) < 5
    # the correspondence block, with matches of the same pair
    import qreg3d
    from qreg3d.data.synthetic import correspondences_from_ground_truth

    corr, _ = correspondences_from_ground_truth(pair.source, pair.target, pair.transformation, 500, 0.2, seed=0)
    ns = {"qreg3d": qreg3d, "source": pair.source, "target": pair.target, "correspondences": corr,
          "p": pair.source[corr[:, 0]], "q": pair.target[corr[:, 1]], "s": np.ones(len(corr))}
    exec(blocks[1], ns)
    assert ns["res"].transformation.shape == (4, 4)
