"""The command line, end to end."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

from qreg3d.cli import main
from qreg3d.data.io import write_points


def run(*args):
    return subprocess.run([sys.executable, "-m", "qreg3d.cli", *args], capture_output=True, text=True)


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(30)
    src = wavy_surface(rng, 6000)
    R, t = random_rotation(rng), np.array([1.0, 2.0, -0.5])
    tgt = src @ R.T + t
    corr = np.c_[np.arange(0, 6000, 5), np.arange(0, 6000, 5)]
    corr[200:, 1] = rng.integers(0, 6000, len(corr) - 200)  # 83 % outliers
    write_points(tmp_path / "s.ply", src)
    write_points(tmp_path / "t.pcd", tgt)
    np.save(tmp_path / "c.npy", corr)
    np.savetxt(tmp_path / "c6.txt", np.c_[src[corr[:, 0]], tgt[corr[:, 1]]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return tmp_path, T


def test_register_writes_matrix_and_json(files):
    d, T = files
    out = run("register", str(d / "s.ply"), str(d / "t.pcd"), "-c", str(d / "c.npy"), "-o", str(d / "T.txt"),
              "--json", str(d / "r.json"))
    assert out.returncode == 0, out.stderr
    # a few outliers fall inside the 3-spacing threshold by chance and pull the least-squares refit ~1e-4
    np.testing.assert_allclose(np.loadtxt(d / "T.txt"), T, atol=1e-3)
    r = json.loads((d / "r.json").read_text())
    assert r["method"] == "qreg" and r["num_inliers"] >= 200 and "total" in r["timings"]
    assert len(r["inliers"]) == r["num_inliers"] and r["reliable"]


def test_register_with_coordinate_correspondences_to_stdout(files, capsys):
    d, T = files
    assert main(["register", str(d / "s.ply"), str(d / "t.pcd"), "-c", str(d / "c6.txt"), "-m", "q"]) == 0
    M = np.array([line.split() for line in capsys.readouterr().out.strip().splitlines()], dtype=float)
    np.testing.assert_allclose(M, T, atol=5e-2)


@pytest.mark.parametrize("args, words", [
    (["missing.ply", "t.pcd", "-c", "c.npy"], "missing.ply"),
    (["s.ply", "t.pcd", "-c", "nope.npy"], "nope.npy"),
    (["s.ply", "t.pcd"], "--correspondences"),
    (["s.ply", "t.pcd", "-c", "c.npy", "--threshold", "-1"], "--threshold: must be a number > 0"),
])
def test_register_errors_are_one_clear_line(files, args, words):
    d, _ = files
    args = [str(d / a) if a.endswith((".ply", ".pcd", ".npy")) else a for a in args]
    out = run("register", *args)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and words in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_methods_lists_estimators():
    out = run("methods")
    assert out.returncode == 0 and "qreg" in out.stdout.split()


def test_demo_prints_table_and_writes_png(tmp_path):
    out = run("demo", "--pairs", "1", "--K", "1000", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "RRE deg" in out.stdout and "room-s0" in out.stdout
    assert (tmp_path / "demo_pair.png").stat().st_size > 10000


def test_register_from_raw_scans_with_voxel_size(tmp_path):
    pytest.importorskip("open3d")
    from qreg3d.data.synthetic import scan_pair

    pair = scan_pair("room", overlap=0.7, seed=4)
    write_points(tmp_path / "a.npy", pair.source)
    write_points(tmp_path / "b.npy", pair.target)
    out = run("register", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--voxel-size", "0.05")
    assert out.returncode == 0, out.stderr
    M = np.array([line.split() for line in out.stdout.strip().splitlines()], dtype=float)
    assert np.linalg.norm(M[:3, 3] - pair.transformation[:3, 3]) < 0.1


def test_register_learned_without_torch_names_the_extra(tmp_path, capsys, monkeypatch):
    import sys

    from qreg3d.cli import main
    from qreg3d.data.io import write_points

    pts = wavy_surface(np.random.default_rng(0), 500)
    write_points(tmp_path / "s.npy", pts)
    monkeypatch.setitem(sys.modules, "torch", None)  # as if torch were not installed
    for name in [m for m in sys.modules if m == "qreg3d.frontend.learned" or m.startswith("qreg3d.frontend.learned.")]:
        monkeypatch.delitem(sys.modules, name)  # the package and its modules, as if never imported
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "s.npy"), "--voxel-size", "0.05",
                 "--features", "learned"]) == 2
    assert "needs torch" in capsys.readouterr().err


@pytest.mark.parametrize("flag, expected", [([], "auto"), (["--max-keypoints", "all"], None),
                                            (["--max-keypoints", "300"], 300), (["--max-keypoints", "auto"], "auto")])
def test_register_passes_the_keypoint_cap(tmp_path, monkeypatch, flag, expected):
    from qreg3d import api
    from qreg3d.cli import main

    pts = wavy_surface(np.random.default_rng(0), 500)
    write_points(tmp_path / "s.npy", pts)
    seen = {}

    def fake(source, target, **kw):  # register_clouds without the front end: the arguments are the point
        import dataclasses

        seen.update(kw)
        res = api.register(source, target, np.c_[np.arange(100), np.arange(100)], method="q")
        return dataclasses.replace(res, diagnostics=dict(res.diagnostics, num_matches=100))

    monkeypatch.setattr(api, "register_clouds", fake)
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "s.npy"), "--voxel-size", "0.05", *flag]) == 0
    assert seen["max_keypoints"] == expected
