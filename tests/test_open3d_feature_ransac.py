"""open3d-feature-ransac: Open3D's FPFH feature-matching RANSAC (tutorial recipe) as a raw-scan peer."""
import importlib

import numpy as np
import pytest

import qreg3d
from qreg3d.lab.bench import BenchConfig, benchmark
from qreg3d.data.depth import scan_pair
from qreg3d.estimators import get_estimator
from qreg3d.estimators.open3d_feature_ransac import Open3DFeatureRANSACOptions, open3d_feature_ransac
from qreg3d.geometry import rotation_error

try:  # installed but unloadable (no libusb-1.0) counts as absent, as in test_baselines.py
    importlib.import_module("open3d")
    HAS_OPEN3D = True
except (ImportError, OSError):
    HAS_OPEN3D = False
pytestmark = [pytest.mark.open3d, pytest.mark.skipif(not HAS_OPEN3D, reason="open3d not importable")]


@pytest.fixture(scope="module")
def room():
    """A synthetic depth-scan pair (source -> target known), ~2 cm spacing."""
    return scan_pair("room", overlap=0.6, seed=0)


def test_recovers_the_known_pose(room):
    voxel = 2 * room.info["voxel_size"]
    res = get_estimator("open3d-feature-ransac").register_clouds(room.source, room.target, voxel,
                                                                 Open3DFeatureRANSACOptions(seed=1))
    T, T_gt = res.transformation, room.transformation
    assert T.shape == (4, 4) and T.dtype == np.float64 and res.method == "open3d-feature-ransac"
    assert rotation_error(T[:3, :3], T_gt[:3, :3]) < 3.0 and np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 3 * voxel
    assert res.reliable and res.message == ""
    d = res.diagnostics
    assert d["open3d_fitness"] > 0 and d["open3d_inliers"] >= 3 and d["mutual_filter"] is True
    assert d["threshold"] == pytest.approx(1.5 * voxel) and d["voxel_size"] == voxel
    assert 0 < d["num_source_points"] < len(room.source)
    assert set(res.timings) == {"features", "ransac", "total"}


def test_runs_the_tutorial_recipe(room, monkeypatch):
    """The call Open3D's tutorial makes: mutual filter, 1.5 voxel threshold, point-to-point without scaling, 3
    points, the two checkers, RANSACConvergenceCriteria(100000, 0.999)."""
    import open3d as o3d

    reg, seen = o3d.pipelines.registration, {}
    real = reg.registration_ransac_based_on_feature_matching

    def spy(*args):
        seen["args"] = args
        return real(*args)

    monkeypatch.setattr(reg, "registration_ransac_based_on_feature_matching", spy)
    open3d_feature_ransac(room.source, room.target, 0.05)
    src, tgt, fs, ft, mutual, threshold, estimation, n, checkers, criteria = seen["args"]
    assert mutual is True and threshold == pytest.approx(0.075) and n == 3
    assert isinstance(estimation, reg.TransformationEstimationPointToPoint) and not estimation.with_scaling
    assert [type(c).__name__ for c in checkers] == ["CorrespondenceCheckerBasedOnEdgeLength",
                                                    "CorrespondenceCheckerBasedOnDistance"]
    assert checkers[0].similarity_threshold == pytest.approx(0.9)
    assert checkers[1].distance_threshold == pytest.approx(0.075)
    assert criteria.max_iteration == 100_000 and criteria.confidence == pytest.approx(0.999)
    assert fs.dimension() == 33 and fs.num() == len(src.points) and ft.num() == len(tgt.points)


def test_given_correspondences_run_its_ransac_alone():
    """On given matches: the RANSAC that Open3D runs after its own matching (the correspondence twin)."""
    from helpers import random_rotation, wavy_surface

    rng = np.random.default_rng(4)
    src = wavy_surface(rng, 2000)
    R, t = random_rotation(rng, 40.0), np.array([0.2, 0.1, -0.3])
    corr = np.c_[np.arange(0, 2000, 4), np.arange(0, 2000, 4)]
    corr[300:, 1] = rng.integers(0, 2000, len(corr) - 300)  # 40 % outliers
    res = qreg3d.register(src, src @ R.T + t, corr, method="open3d-feature-ransac", inlier_threshold=0.01)
    assert rotation_error(res.rotation, R) < 1.0 and np.linalg.norm(res.translation - t) < 0.01
    assert res.diagnostics["given_correspondences"] and res.num_hypotheses == 100_000


def test_bad_use_gives_a_clear_error(room):
    for bad in (0, -0.05, float("nan")):
        with pytest.raises(ValueError, match="voxel_size must be a number > 0"):
            open3d_feature_ransac(room.source, room.target, bad)
    with pytest.raises(ValueError, match=r"source: expected shape \(N, 3\)"):
        open3d_feature_ransac(room.source[:, :2], room.target, 0.05)
    with pytest.raises(ValueError, match="iterations must be an integer >= 1"):
        open3d_feature_ransac(room.source, room.target, 0.05, Open3DFeatureRANSACOptions(iterations=0))
    with pytest.raises(ValueError, match=r"source: 1 point\(s\) after 100 voxel downsampling"):
        open3d_feature_ransac(room.source, room.target, 100.0)
    with pytest.raises(TypeError, match="has no option"):
        qreg3d.register(room.source, room.target, np.c_[np.arange(9), np.arange(9)],
                        method="open3d-feature-ransac", ratio=0.9)


def test_bench_raw_runs_its_own_pipeline(tmp_path):
    """``qreg3d bench --correspondences raw`` calls the estimator's register_clouds (options from the spec)."""
    import json

    cfg = BenchConfig(dataset="synthetic-objects", root=None, methods=["open3d-feature-ransac:mutual_filter=0"],
                      correspondences="raw", limit=1, pictures=0, out=str(tmp_path))
    (summary,) = benchmark(cfg, echo=False).summaries.values()
    (record,) = [json.loads(f.read_text()) for f in (tmp_path / "pairs").rglob("*.json")]
    assert summary["n_pairs"] == 1 and record["error"] == "" and record["timings"]["ransac"] > 0
