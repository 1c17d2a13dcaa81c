"""Metrics and benchmark protocols: hand-computed values and the real 3DMatch benchmark files."""

import numpy as np
import pytest

from qreg3d.data.pairs import BenchPair
from qreg3d.lab.metrics import (PROTOCOLS, consecutive_pair, correspondence_rmse, feature_match_recall, gt_info_rmse,
                            inlier_ratio, modified_chamfer_distance, pose_errors, rotation_error, summarize,
                            translation_error, valid_pairs)


def rz(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rt(R=np.eye(3), t=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def redwood_error(trans, info):
    """Independent transcription of Redwood's Matlab mrComputeTransformationError (Aerospace dcm2quat)."""
    D = trans[:3, :3]
    w = 0.5 * np.sqrt(1 + np.trace(D))
    q = -np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / (4 * w)
    er = np.r_[trans[:3, 3], -q]
    return er @ info @ er / info[0, 0]


def read_gt_info(path):
    rows = [line.split() for line in open(path) if line.strip()]
    return {(int(rows[b][0]), int(rows[b][1])): np.array(rows[b + 1:b + 7], float) for b in range(0, len(rows), 7)}


T_GT = rt(rz(30) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), (0.5, -1.0, 2.0))


# ------------------------------------------------------------------ RRE / RTE / RMSE
def test_rre_rte_rmse_hand_computed():
    assert rotation_error(rz(90), np.eye(3)) == pytest.approx(90.0)
    assert rotation_error(rz(-170), rz(170)) == pytest.approx(20.0)
    assert translation_error([1, 2, 3], [1, 5, 7]) == pytest.approx(5.0)
    pts = np.array([[1.0, 0, 0], [0, 2.0, 0]])
    # Rz(90): (1,0,0) -> (0,1,0) moves sqrt(2); (0,2,0) -> (-2,0,0) moves sqrt(8): RMSE = sqrt((2 + 8) / 2)
    assert correspondence_rmse(rt(rz(90)), np.eye(4), pts) == pytest.approx(np.sqrt(5.0))
    e = pose_errors(rt(t=(0.3, 0, 0.4)), np.eye(4), pts)
    assert e == pytest.approx({"rre": 0.0, "rte": 0.5, "rmse": 0.5})


# ------------------------------------------------------------------ gt.info RMSE
def test_gt_info_rmse_pure_translation():
    info = np.diag([4.0, 4.0, 4.0, 9.0, 9.0, 9.0])
    info[:3, :3] += np.array([[0, 1, 0], [1, 0, 2], [0, 2, 0]])  # anisotropic translation block
    d = np.array([0.1, -0.2, 0.05])
    expected = np.sqrt(d @ info[:3, :3] @ d / 4.0)
    # T_gt with identity rotation: T_est = T_gt with translation + d gives dT = [I | d]
    T_gt = rt(t=(1.0, 2.0, 3.0))
    assert gt_info_rmse(rt(t=T_gt[:3, 3] + d), T_gt, info) == pytest.approx(expected)
    # general T_gt: the error is measured in the source frame, dT = inv(T_gt) T_est = [I | d] for T_est = T_gt [I | d]
    assert gt_info_rmse(T_GT @ rt(t=d), T_GT, info) == pytest.approx(expected)
    # real gt.info matrices have info[:3, :3] = N I, so then a target-side offset d gives |d|
    iso = np.diag([5.0] * 3 + [20.0] * 3)
    assert gt_info_rmse(rt(T_GT[:3, :3], T_GT[:3, 3] + d), T_GT, iso) == pytest.approx(np.linalg.norm(d))
    assert gt_info_rmse(T_GT, T_GT, info) == pytest.approx(0.0, abs=1e-12)


def test_gt_info_rmse_small_rotation_and_sign_convention():
    theta = 4.0
    s = np.sin(np.radians(theta) / 2)  # quaternion of Rz(theta): (cos(theta/2), 0, 0, sin(theta/2))
    info = np.diag([2.0, 2.0, 2.0, 3.0, 5.0, 7.0])
    assert gt_info_rmse(T_GT @ rt(rz(theta)), T_GT, info) == pytest.approx(np.sqrt(7.0 * s * s / 2.0))
    # cross term t_x * q_z fixes the sign of the rotational part: x = [a, 0, 0, 0, 0, +s]
    info[0, 5] = info[5, 0] = 1.5
    a = 0.03
    dT = rt(rz(theta), (a, 0, 0))
    expected = np.sqrt((2 * a * a + 7 * s * s + 2 * 1.5 * a * s) / 2.0)
    assert gt_info_rmse(T_GT @ dT, T_GT, info) == pytest.approx(expected)
    dT_neg = rt(rz(-theta), (a, 0, 0))
    assert gt_info_rmse(T_GT @ dT_neg, T_GT, info) == pytest.approx(np.sqrt((2 * a * a + 7 * s * s - 3 * a * s) / 2))
    # agrees with the Matlab original on random poses and a random SPD info matrix
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)
    from scipy.spatial.transform import Rotation
    for _ in range(5):
        T_est = rt(Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix(), rng.normal(size=3) * 0.2) @ T_GT
        trans = np.linalg.inv(T_GT) @ T_est
        assert gt_info_rmse(T_est, T_GT, info) ** 2 == pytest.approx(redwood_error(trans, info))


# ------------------------------------------------------------------ protocols
def plane_pair(**info):
    g = np.linspace(0, 1, 11)
    src = np.c_[np.meshgrid(g, g)[0].ravel(), np.meshgrid(g, g)[1].ravel(), np.zeros(121)]
    tgt = src @ T_GT[:3, :3].T + T_GT[:3, 3]
    return BenchPair("synthetic", "s", "plane", src, tgt, T_GT, dict(info))


def test_3dmatch_rmse_boundary():
    pair = plane_pair()
    assert PROTOCOLS["3dmatch-rmse"](T_GT, pair) == pytest.approx(
        {"rre": 0.0, "rte": 0.0, "rmse": 0.0, "success": True}, abs=1e-9)
    for d, ok in ((0.199, True), (0.201, False)):
        r = PROTOCOLS["3dmatch-rmse"](rt(T_GT[:3, :3], T_GT[:3, 3] + [0, d, 0]), pair)
        assert r["rmse"] == pytest.approx(d) and r["rte"] == pytest.approx(d) and r["success"] is ok
    # only GT correspondences count: drop half the target, the rotation error is measured on the overlap only
    half = BenchPair("synthetic", "s", "half", pair.source, pair.target[pair.source[:, 0] <= 0.5], T_GT, {})
    r = PROTOCOLS["3dmatch-rmse"](T_GT @ rt(rz(10)), half)
    ov = pair.source[pair.source[:, 0] <= 0.5]
    assert r["rmse"] == pytest.approx(correspondence_rmse(T_GT @ rt(rz(10)), T_GT, ov))
    assert r["rmse"] < correspondence_rmse(T_GT @ rt(rz(10)), T_GT, pair.source)


def test_3dmatch_info_boundary():
    info = np.diag([100.0] * 3 + [50.0] * 3)
    pair = plane_pair(gt_info=info)
    for d, ok in ((0.1999, True), (0.2001, False)):
        r = PROTOCOLS["3dmatch-info"](T_GT @ rt(t=(d, 0, 0)), pair)
        assert r["info_rmse"] == pytest.approx(d) and r["success"] is ok
        assert set(r) == {"rre", "rte", "rmse", "info_rmse", "success"}
    with pytest.raises(KeyError, match="gt_info"):
        PROTOCOLS["3dmatch-info"](T_GT, plane_pair())


@pytest.mark.parametrize("name, max_rre, max_rte", [("robust-indoor", 15, 0.3), ("robust-kitti", 5, 0.6),
                                                    ("kitti", 5, 2.0)])
def test_rre_rte_protocol_boundaries(name, max_rre, max_rte):
    pair, f = plane_pair(), PROTOCOLS[name]
    move = lambda deg, d: rt(rz(deg) @ T_GT[:3, :3], T_GT[:3, 3] + [d, 0, 0])  # noqa: E731
    assert f(move(max_rre - 0.01, max_rte - 0.001), pair)["success"] is True
    assert f(move(max_rre + 0.01, 0.0), pair)["success"] is False
    assert f(move(0.0, max_rte + 0.001), pair)["success"] is False
    r = f(move(max_rre - 0.01, 0.0), pair)
    assert r["rre"] == pytest.approx(max_rre - 0.01) and r["rte"] == pytest.approx(0.0)


# ------------------------------------------------------------------ Chamfer / ModelNet
def test_modified_chamfer_hand_computed():
    P_raw = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    Q_raw = P_raw.copy()  # T_gt = I
    P, Q = P_raw[:2], P_raw[1:]
    # exact estimate: every point lies on the other raw set
    assert modified_chamfer_distance(np.eye(4), P, Q, P_raw, Q_raw) == 0.0
    # estimate off by 0.5 along x: P -> (0.5, 1.5): NN dists in Q_raw 0.5, 0.5;
    # P_raw -> (0.5, 1.5, 2.5); Q = (1, 2): NN dists 0.5, 0.5
    T = rt(t=(0.5, 0, 0))
    assert modified_chamfer_distance(T, P, Q, P_raw, Q_raw) == pytest.approx(0.25 + 0.25)
    assert modified_chamfer_distance(T, P, Q, P_raw, Q_raw, squared=False) == pytest.approx(0.5 + 0.5)
    # asymmetric: off by 0.2 along y: each NN distance 0.2 -> 0.04 + 0.04 squared, 0.2 + 0.2 plain
    T = rt(t=(0, 0.2, 0))
    assert modified_chamfer_distance(T, P, Q, P_raw, Q_raw) == pytest.approx(0.08)
    assert modified_chamfer_distance(T, P, Q, P_raw, Q_raw, squared=False) == pytest.approx(0.4)


def test_modelnet_protocol():
    rng = np.random.default_rng(1)
    raw = rng.uniform(-1, 1, (200, 3))
    tgt_raw = raw @ T_GT[:3, :3].T + T_GT[:3, 3]
    pair = BenchPair("modelnet", "airplane", "m0", raw[:120], tgt_raw[60:], T_GT,
                     {"source_raw": raw, "target_raw": tgt_raw})
    r = PROTOCOLS["modelnet"](T_GT, pair)
    assert r["success"] is None and r["chamfer_squared"] is True and r["chamfer"] == pytest.approx(0.0, abs=1e-20)
    T_est = rt(t=T_GT[:3, 3] + [0.05, 0, 0]) @ rt(T_GT[:3, :3])
    r2 = PROTOCOLS["modelnet"](T_est, pair, squared=False)
    assert r2["chamfer_squared"] is False and 0 < r2["chamfer"] <= 0.1 + 1e-12
    assert r2["rte"] == pytest.approx(0.05)
    # source_raw may be derived from the RPM-Net single clean cloud: P_raw = inv(T_gt) Q_raw
    derived = BenchPair("modelnet", "airplane", "m0", pair.source, pair.target, T_GT, {"target_raw": tgt_raw})
    assert PROTOCOLS["modelnet"](T_est, derived)["chamfer"] == pytest.approx(PROTOCOLS["modelnet"](T_est, pair)["chamfer"])


# ------------------------------------------------------------------ IR / FMR
def test_inlier_ratio_and_fmr():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    q = p @ T_GT[:3, :3].T + T_GT[:3, 3] + np.array([[0, 0, 0.05], [0, 0, 0.099], [0, 0, 0.101], [0, 0, 1]])
    assert inlier_ratio(p, q, T_GT) == pytest.approx(0.5)
    assert inlier_ratio(p, q, T_GT, radius=0.2) == pytest.approx(0.75)
    assert inlier_ratio(np.zeros((0, 3)), np.zeros((0, 3)), T_GT) == 0.0
    assert feature_match_recall([0.01, 0.06, 0.2, 0.04]) == pytest.approx(0.5)
    assert feature_match_recall([0.05]) == 0.0  # strictly above tau2 (FCGF / Predator code)
    assert feature_match_recall([0.3, 0.1], tau2=0.2) == pytest.approx(0.5)


# ------------------------------------------------------------------ summaries
ROWS = [  # scene A: 3 pairs, all successful; scene B: 1 failure
    {"scene": "A", "rre": 1.0, "rte": 0.01, "rmse": 0.05, "success": True, "time": 1.0, "ir": 0.5},
    {"scene": "A", "rre": 2.0, "rte": 0.02, "rmse": 0.06, "success": True, "time": 2.0, "ir": 0.04},
    {"scene": "A", "rre": 6.0, "rte": 0.09, "rmse": 0.10, "success": True, "time": 3.0, "ir": 0.3},
    {"scene": "B", "rre": 90.0, "rte": 2.00, "rmse": 1.00, "success": False, "time": 10.0, "ir": 0.01},
]


def test_summarize_plain_vs_per_scene():
    s = summarize(ROWS, "3dmatch-rmse")
    assert s["per_scene"] is False and s["rr"] == pytest.approx(75.0) and s["n_pairs"] == 4
    assert s["rre"] == pytest.approx(2.0) and s["rte"] == pytest.approx(0.02)  # medians of successful pairs
    assert s["mean_rre"] == pytest.approx(99 / 4) and s["mean_rte"] == pytest.approx(2.12 / 4)
    assert s["mean_rmse"] == pytest.approx(1.21 / 4) and s["median_time"] == pytest.approx(2.5)
    assert s["mean_ir"] == pytest.approx(100 * 0.85 / 4) and s["fmr"] == pytest.approx(50.0)
    p = summarize(ROWS, "3dmatch-info")  # per scene by default: (100 + 0) / 2
    assert p["per_scene"] is True and p["rr"] == pytest.approx(50.0) and p["n_scenes"] == 2
    assert p["rre"] == pytest.approx(2.0)  # scene B has no success: skipped
    assert p["mean_ir"] == pytest.approx(100 * (0.84 / 3 + 0.01) / 2) and p["fmr"] == pytest.approx(100 * (2 / 3) / 2)
    assert summarize(ROWS, "3dmatch-info", per_scene=False)["rr"] == pytest.approx(75.0)
    k = summarize(ROWS, "kitti")
    assert k["rr"] == pytest.approx(75.0) and k["rre"] == pytest.approx(3.0) and k["rte"] == pytest.approx(0.04)


def test_summarize_modelnet_has_no_rr():
    rows = [{"scene": "a", "rre": 1.0, "rte": 0.1, "chamfer": 0.01, "chamfer_squared": True, "success": None},
            {"scene": "a", "rre": 3.0, "rte": 0.3, "chamfer": 0.03, "chamfer_squared": True, "success": None}]
    s = summarize(rows, "modelnet")
    assert s["rr"] is None and s["rre"] == pytest.approx(2.0) and s["mean_chamfer"] == pytest.approx(0.02)
    assert "fmr" not in s and "median_time" not in s


# ------------------------------------------------------------------ valid pairs and real benchmark files
def test_consecutive_and_valid_pairs():
    assert consecutive_pair(3, 4) and not consecutive_pair(3, 5)
    assert valid_pairs([(0, 1), (0, 2), (5, 6), (5, 21)]) == [(0, 2), (5, 21)]
    a = BenchPair("3dmatch", "s", "0-1", np.zeros((1, 3)), np.zeros((1, 3)), np.eye(4), {"frag_ids": (0, 1)})
    b = BenchPair("3dmatch", "s", "0-4", np.zeros((1, 3)), np.zeros((1, 3)), np.eye(4), {"frag_ids": (0, 4)})
    c = BenchPair("kitti", "8", "x", np.zeros((1, 3)), np.zeros((1, 3)), np.eye(4), {})
    assert valid_pairs([a, b, c]) == [b, c]


@pytest.mark.parametrize("bench, n_valid, n_all", [("3DMatch", 1279, 1623), ("3DLoMatch", 1726, 1781)])
def test_valid_pair_counts_on_benchmark_files(shared_data, bench, n_valid, n_all):
    from qreg3d.data.threedmatch import read_gt_log

    logs = sorted((shared_data / "3dmatch" / "benchmarks" / bench).glob("*/gt.log"))
    assert len(logs) == 8
    keys = [k for f in logs for k in read_gt_log(f)]
    assert len(keys) == n_all and len(valid_pairs(keys)) == n_valid


def _load_pth(path):  # legacy torch.save pickle of a numpy array (see shared/data/README.md), read safely
    from qreg3d.data.io import read_points

    return read_points(path)


def test_gt_info_rmse_tracks_correspondence_rmse_on_real_pair(shared_data):
    """redkitchen (0, 5): the official approximation is of the order of the true GT-correspondence RMSE."""
    from qreg3d.data.threedmatch import read_gt_log

    root = shared_data / "3dmatch"
    bench = root / "benchmarks" / "3DMatch" / "7-scenes-redkitchen"
    frag = root / "regtr_demo" / "7-scenes-redkitchen"
    T_gt = read_gt_log(bench / "gt.log")[(0, 5)]
    info = read_gt_info(bench / "gt.info")[(0, 5)]
    pair = BenchPair("3dmatch", "7-scenes-redkitchen", "0-5", _load_pth(frag / "cloud_bin_5.pth"),
                     _load_pth(frag / "cloud_bin_0.pth"), T_gt, {"gt_info": info})
    r = PROTOCOLS["3dmatch-info"](T_gt, pair)
    assert r["success"] and r["info_rmse"] == pytest.approx(0.0, abs=1e-6) and r["rmse"] == pytest.approx(0, abs=1e-9)
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(0)
    for _ in range(5):
        D = rt(Rotation.from_rotvec(rng.normal(size=3) * 0.03).as_matrix(), rng.normal(size=3) * 0.03)
        r = PROTOCOLS["3dmatch-info"](T_gt @ D, pair)
        assert 0.3 * r["rmse"] < r["info_rmse"] < 1.2 * r["rmse"], r
