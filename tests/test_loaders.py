"""Benchmark dataset loaders: the real files in shared/data (skipped where absent) and tiny files written here
in every supported layout."""
import inspect
import pickle

import numpy as np
import pytest
from helpers import data_path
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from qreg3d.data import DATASETS, BenchPair, write_points
from qreg3d.data import kitti, modelnet, stanford, threedmatch
from qreg3d.data.safe_pickle import load_pickle
from qreg3d.geometry import transform_points

need = data_path  # DATA / parts, or skip the test


def apply(T, p):
    return transform_points(T, p)


def nn(T, src, tgt):
    return cKDTree(tgt).query(apply(T, src), workers=-1)[0]


def rot_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def rigid(rng, angle_deg, trans):
    """Rotation by angle_deg about a random axis, then translation trans."""
    axis = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = trans
    return T


def blob(rng, n=400, scale=1.0):
    """Non-degenerate random surface-ish cloud."""
    xy = rng.uniform(-1, 1, (n, 2))
    z = 0.3 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1]) + 0.2 * xy[:, 0] ** 2
    return scale * np.c_[xy, z]


def check_pair(p: BenchPair):
    assert isinstance(p, BenchPair)
    assert p.source.ndim == 2 and p.source.shape[1] == 3 and p.source.dtype == np.float64
    assert p.target.ndim == 2 and p.target.shape[1] == 3 and len(p.source) and len(p.target)
    T = p.transformation
    assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-3)  # 3DMatch gt.log: up to 5e-4 off


# ----------------------------------------------------------------------------- registry

def test_registry_uniform_signature():
    assert set(DATASETS) == {"3dmatch", "3dlomatch", "3dmatch-all", "kitti", "modelnet", "modellonet", "bunny",
                             "synthetic-indoor", "synthetic-indoor-lo", "synthetic-lidar", "synthetic-objects",
                             "geotransformer-output"}
    for name, fn in DATASETS.items():
        params = inspect.signature(fn).parameters
        assert list(params)[0] == "root", name
        for kw, default in (("voxel_size", None), ("limit", None), ("seed", 0)):
            assert params[kw].kind is inspect.Parameter.KEYWORD_ONLY and params[kw].default == default, (name, kw)


# ----------------------------------------------------------------------------- 3DMatch (real)

@pytest.fixture(scope="module")
def shared_3dmatch():
    root = need("3dmatch", "pairs.csv").parent
    return {b: DATASETS[b](root) for b in ("3dmatch", "3dlomatch")}


@pytest.mark.real_data
def test_3dmatch_shared_pairs_gt_consistent(shared_3dmatch):
    pairs = shared_3dmatch["3dmatch"]
    assert len(pairs) == 12 and len(shared_3dmatch["3dlomatch"]) == 8
    for p in pairs + shared_3dmatch["3dlomatch"]:
        check_pair(p)
        src = p.source[::4]
        d_gt, d_id = nn(p.transformation, src, p.target), nn(np.eye(4), src, p.target)
        close = d_gt < 0.075  # overlapping source points
        assert close.mean() > 0.1, p.name
        assert np.median(d_gt[close]) < 0.03, p.name  # 2.5 cm voxels: aligned to about one spacing
        assert (d_gt < 0.025).mean() > (d_id < 0.025).mean(), p.name  # GT beats identity (README check)
        gi = p.info["gt_info"]
        assert gi.shape == (6, 6) and np.allclose(gi, gi.T) and np.all(np.linalg.eigvalsh(gi) > -1e-6)
        i, j = p.info["frag_ids"]
        assert p.name == f"{p.scene}/{i}-{j}" and p.info["consecutive"] == (j == i + 1)
    assert {p.dataset for p in pairs} == {"3dmatch"}
    assert "7-scenes-redkitchen/21-34" in {p.name for p in shared_3dmatch["3dlomatch"]}


@pytest.mark.real_data
def test_3dmatch_metadata_pkl_agrees_with_gt_log():
    root = need("3dmatch", "metadata", "3DMatch.pkl").parents[1]
    rows = threedmatch.read_3dmatch_metadata(root / "metadata" / "3DMatch.pkl")
    log = threedmatch.read_gt_log(root / "benchmarks" / "3DMatch" / "7-scenes-redkitchen" / "gt.log")
    info = threedmatch.read_gt_info(root / "benchmarks" / "3DMatch" / "7-scenes-redkitchen" / "gt.info")
    assert set(info) == set(log)
    kitchen = [r for r in rows if r["scene"] == "7-scenes-redkitchen"]
    assert len(kitchen) == len(log)
    for r in kitchen:
        assert np.abs(r["T"] - log[(r["i"], r["j"])]).max() < 2e-3
    # shared root has no fragments in the metadata layout: every pair is skipped, with one warning
    with pytest.warns(RuntimeWarning, match=r"skipped 1623 of 1623"):
        assert threedmatch.load_3dmatch(root, layout="metadata") == []


# ----------------------------------------------------------------------------- 3DMatch (written layouts)

def _write_legacy_pth(path, arr):
    with open(path, "wb") as f:
        for obj in (0x1950A86A20F9469CFC6C, 1001, {"protocol_version": 1001}, arr):
            pickle.dump(obj, f, protocol=2)


def _fragments(rng, n=3):
    world = blob(rng, 600)
    poses = [rigid(rng, 20 * k, rng.uniform(-0.3, 0.3, 3)) for k in range(n)]
    return world, poses, [apply(np.linalg.inv(P), world) for P in poses]


def test_3dmatch_predator_layout(tmp_path):
    rng = np.random.default_rng(0)
    _, poses, frags = _fragments(rng)
    scene = tmp_path / "data" / "test" / "sceneA"
    scene.mkdir(parents=True)
    np.save(scene / "cloud_bin_0.npy", frags[0])
    _write_legacy_pth(scene / "cloud_bin_1.pth", frags[1])
    meta = []
    for i, j, f0, f1 in ((0, 1, "cloud_bin_0.npy", "cloud_bin_1.pth"), (0, 2, "cloud_bin_0.npy", "cloud_bin_2.npy"),
                         (1, 0, "cloud_bin_1.pth", "cloud_bin_0.npy")):
        T = np.linalg.inv(poses[i]) @ poses[j]
        meta.append(dict(scene_name="sceneA", frag_id0=i, frag_id1=j, pcd0=f"test/sceneA/{f0}",
                         pcd1=f"test/sceneA/{f1}", rotation=T[:3, :3], translation=T[:3, 3], overlap=0.9))
    (tmp_path / "metadata").mkdir()
    with open(tmp_path / "metadata" / "3DMatch.pkl", "wb") as f:
        pickle.dump(meta, f)
    assert threedmatch.detect_layout(tmp_path) == "metadata"
    with pytest.warns(RuntimeWarning, match=r"skipped 1 of 3"):
        pairs = DATASETS["3dmatch"](tmp_path, voxel_size=0)
    assert [p.name for p in pairs] == ["sceneA/0-1", "sceneA/1-0"]
    for p in pairs:
        check_pair(p)
        assert np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-9  # same points, exact GT
        assert p.info["overlap"] == 0.9 and p.info["frag_ids"] in ((0, 1), (1, 0))
    assert pairs[0].info["consecutive"] and not pairs[1].info["consecutive"]
    assert len(DATASETS["3dmatch"](tmp_path, limit=1)) == 1  # stops before the missing pair: no warning
    assert DATASETS["3dlomatch"](tmp_path, layout="original") == []  # no cloud_bin scene folders in root
    # Predator's own dict-of-lists metadata: rot / trans map src into tgt
    T = np.linalg.inv(poses[0]) @ poses[1]
    pred = {"src": ["test/sceneA/cloud_bin_1.pth"], "tgt": ["test/sceneA/cloud_bin_0.npy"],
            "rot": [T[:3, :3]], "trans": [T[:3, 3:]], "overlap": [0.5]}
    with open(tmp_path / "metadata" / "3DLoMatch.pkl", "wb") as f:
        pickle.dump(pred, f)
    (p,) = DATASETS["3dlomatch"](tmp_path, voxel_size=0)
    assert p.dataset == "3dlomatch" and p.name == "sceneA/0-1" and p.info["overlap"] == 0.5
    assert np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-9


def _write_blocks(path, blocks, n):
    with open(path, "w") as f:
        for (i, j), M in blocks.items():
            f.write(f"{i}\t {j}\t {n}\n")
            for row in M:
                f.write(" ".join(f"{v:.10e}" for v in row) + "\n")


def test_3dmatch_original_layout(tmp_path):
    rng = np.random.default_rng(1)
    _, poses, frags = _fragments(rng)
    scene = tmp_path / "sceneB"
    scene.mkdir()
    for k, f in enumerate(frags):
        write_points(scene / f"cloud_bin_{k}.ply", f)
    gt = {(0, 1): None, (0, 2): None, (1, 2): None, (1, 5): None}  # fragment 5 is missing
    gt = {(i, j): (np.linalg.inv(poses[i]) @ poses[j] if j < 3 else np.eye(4)) for i, j in gt}
    info = {k: np.diag(np.arange(1.0, 7.0)) * (k[0] + k[1]) for k in gt}
    bench = tmp_path / "benchmarks" / "3DMatch" / "sceneB"
    bench.mkdir(parents=True)
    _write_blocks(bench / "gt.log", gt, 6)
    _write_blocks(bench / "gt.info", info, 6)
    (bench / "gt_overlap.log").write_text("0,1,0.8\n0,2,0.4\n1,2,0.6\n")
    assert threedmatch.detect_layout(tmp_path) == "original"
    with pytest.warns(RuntimeWarning, match=r"skipped 1 of 4"):
        pairs = DATASETS["3dmatch"](tmp_path, voxel_size=0)
    assert [p.name for p in pairs] == ["sceneB/0-1", "sceneB/0-2", "sceneB/1-2"]
    for p in pairs:
        check_pair(p)
        i, j = p.info["frag_ids"]
        assert np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-5  # float32 PLY
        assert np.allclose(p.info["gt_info"], info[(i, j)])
        assert p.info["consecutive"] == (j == i + 1)
    assert [p.info["overlap"] for p in pairs] == [0.8, 0.4, 0.6]
    # default voxel 2.5 cm reduces the clouds
    with pytest.warns(RuntimeWarning):
        assert len(DATASETS["3dmatch"](tmp_path)[0].source) < len(frags[1])


# ----------------------------------------------------------------------------- KITTI (real)

@pytest.mark.real_data
def test_kitti_shared_scans_gt_aligns():
    root = need("kitti", "seq00_scans", "poses.txt").parents[1]
    pairs = DATASETS["kitti"](root)
    assert [p.info["frames"] for p in pairs] == [(0, 1), (0, 3), (1, 3)]
    ref = {}
    lines = [ln for ln in (root / "seq00_scans" / "pairs_gt.txt").read_text().splitlines() if not ln.startswith("#")]
    for b in range(0, len(lines), 5):
        i, j, src = lines[b].split()
        ref[(int(i), int(j), src)] = np.loadtxt(lines[b + 1:b + 5])
    for p in pairs:
        check_pair(p)
        i, j = p.info["frames"]
        assert np.abs(p.transformation - ref[(i, j, "seq00_scans/poses.txt")]).max() < 1e-6
        d_gt, d_id = nn(p.transformation, p.source, p.target), nn(np.eye(4), p.source, p.target)
        assert (d_gt < 0.3).mean() > 0.75 and (d_gt < 0.3).mean() > (d_id < 0.3).mean() + 0.2
        assert np.median(d_gt) < 0.2
        assert len(p.source) < 60000  # 0.3 m voxels


@pytest.mark.real_data
def test_kitti_13_column_poses_and_test_pairs():
    root = need("kitti", "poses_kitti_gt", "08.txt").parents[1]
    P = kitti.read_kitti_poses(root / "poses_kitti_gt" / "08.txt")
    assert P.shape == (4071, 4, 4) and np.allclose(P[0], np.eye(4), atol=1e-6)
    assert len(kitti.read_kitti_poses(root / "poses_kitti_gt" / "00.txt")) == 4541
    strict = kitti.select_test_pairs(P, rule="strict")
    d = np.array([np.linalg.norm(P[i][:3, 3] - P[j][:3, 3]) for i, j in strict])
    assert len(strict) > 250 and d.min() >= 10.0 and d.max() < 15.0
    assert all(a[1] == b[0] for a, b in zip(strict, strict[1:]))  # chained: consecutive chosen frames
    for i, j in strict[:50]:  # j is the first frame at >= 10 m
        assert np.all(np.linalg.norm(P[i + 1:j, :3, 3] - P[i, :3, 3], axis=1) < 10.0)
    # the FCGF code's rule reproduces GeoTransformer's test list for seq 08 (one pair is dropped there)
    fcgf = kitti.select_test_pairs(P, rule="fcgf")
    (meta,) = load_pickle(need("kitti", "geotransformer_metadata", "test.pkl"))  # never pickle.load
    ref = [(int(m["frame1"]), int(m["frame0"])) for m in meta if m["seq_id"] == 8]
    assert [pr for pr in fcgf if (8, *pr) not in kitti.FCGF_EXCLUDED] == ref
    df = np.array([np.linalg.norm(P[i][:3, 3] - P[j][:3, 3]) for i, j in fcgf])
    assert df.max() <= 10.0 and df.min() > 8.0


@pytest.mark.real_data
def test_kitti_metadata_transforms_match_poses():
    root = need("kitti", "geotransformer_metadata", "test.pkl").parents[1]
    Tr = kitti.read_kitti_calib(root / "calib_00_Tr.txt")
    (meta,) = load_pickle(root / "geotransformer_metadata" / "test.pkl")
    P = {s: kitti.read_kitti_poses(root / "poses_kitti_gt" / f"{s:02d}.txt") for s in (8, 9, 10)}
    rot, tr = [], []
    for m in meta:
        D = np.linalg.inv(kitti.relative_transform(P[m["seq_id"]][m["frame0"]], P[m["seq_id"]][m["frame1"]], Tr)) \
            @ m["transform"]
        rot.append(rot_deg(D[:3, :3]))
        tr.append(np.linalg.norm(D[:3, 3]))
    assert np.median(rot) < 0.5 and np.median(tr) < 0.3


# ----------------------------------------------------------------------------- KITTI (written layouts)

_CALIB = ("P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0\n"
          "Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 "
          "-7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 "
          "9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01\n")


def _kitti_sequence(tmp_path, rng, n=40, seq=8, write_frames=None, timestamps=False):
    """A straight drive along camera z (1.5 m / frame, slight yaw) through a static world."""
    sdir = tmp_path / "sequences" / f"{seq:02d}"
    (sdir / "velodyne").mkdir(parents=True)
    (sdir / "calib.txt").write_text(_CALIB)
    Tr = kitti.read_kitti_calib(sdir / "calib.txt")
    poses = []
    for k in range(n):
        P = np.eye(4)
        P[:3, :3] = Rotation.from_euler("y", 0.3 * k, degrees=True).as_matrix()
        P[:3, 3] = (0.05 * k, 0.0, 1.5 * k)
        poses.append(P)
    (tmp_path / "poses").mkdir()
    rows = np.array([P[:3].ravel() for P in poses])
    if timestamps:
        rows = np.c_[0.1 * np.arange(n), rows]
    np.savetxt(tmp_path / "poses" / f"{seq:02d}.txt", rows, fmt="%.9e")
    world_velo0 = rng.uniform([-30, -30, -2], [80, 30, 5], (3000, 3))  # world in the frame-0 Velodyne frame
    world_cam = apply(Tr, world_velo0)
    for k in (range(n) if write_frames is None else write_frames):
        local = apply(np.linalg.inv(Tr) @ np.linalg.inv(poses[k]), world_cam)
        write_points(sdir / "velodyne" / f"{k:06d}.bin", local)
    return poses, Tr


def test_kitti_odometry_layout(tmp_path):
    rng = np.random.default_rng(2)
    _kitti_sequence(tmp_path, rng, write_frames=range(0, 30))
    assert kitti.detect_layout(tmp_path) == "odometry"
    with pytest.warns(RuntimeWarning, match="skipped"):
        pairs = DATASETS["kitti"](tmp_path, voxel_size=0)
    assert [p.info["frames"] for p in pairs] == [(0, 6), (7, 13), (14, 20), (21, 27)]  # fcgf: last frame < 10 m
    for p in pairs:
        check_pair(p)
        assert p.scene == "08" and np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-3
    strict = kitti.load_kitti_odometry(tmp_path, rule="strict", voxel_size=0, limit=3)
    assert [p.info["frames"] for p in strict] == [(0, 7), (7, 14), (14, 21)]


def test_kitti_13_column_written(tmp_path):
    rng = np.random.default_rng(3)
    poses, _ = _kitti_sequence(tmp_path, rng, n=20, timestamps=True)
    P = kitti.read_kitti_poses(tmp_path / "poses" / "08.txt")
    assert np.allclose(P, poses, atol=1e-7)
    (p,) = DATASETS["kitti"](tmp_path, limit=1)
    assert p.info["frames"] == (0, 6) and len(p.source) < 3000  # 0.3 m default voxel


def test_kitti_geotransformer_layout(tmp_path):
    rng = np.random.default_rng(4)
    a, b = blob(rng, 500, 10.0), None
    T = rigid(rng, 5, (-9.0, 0.2, 0.1))
    b = apply(np.linalg.inv(T), a)  # frame1 cloud; T maps frame1 into frame0
    (tmp_path / "downsampled" / "08").mkdir(parents=True)
    np.save(tmp_path / "downsampled" / "08" / "000014.npy", a)
    np.save(tmp_path / "downsampled" / "08" / "000000.npy", b)
    meta = [dict(seq_id=8, frame0=14, frame1=0, transform=T, pcd0="downsampled/08/000014.npy",
                 pcd1="downsampled/08/000000.npy"),
            dict(seq_id=8, frame0=78, frame1=59, transform=T, pcd0="downsampled/08/000078.npy",
                 pcd1="downsampled/08/000059.npy")]
    (tmp_path / "metadata").mkdir()
    with open(tmp_path / "metadata" / "test.pkl", "wb") as f:
        pickle.dump(meta, f)
    assert kitti.detect_layout(tmp_path) == "metadata"
    with pytest.warns(RuntimeWarning, match=r"skipped 1 of 2"):
        (p,) = DATASETS["kitti"](tmp_path, voxel_size=0)
    assert p.name == "08/14-0" and np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-9


@pytest.mark.real_data
def test_kitti_calib_formats(tmp_path):
    (tmp_path / "a.txt").write_text(_CALIB)
    (tmp_path / "b.txt").write_text(_CALIB.splitlines()[1] + "\n")
    (tmp_path / "c.txt").write_text(_CALIB.splitlines()[1][4:] + "\n")
    Ts = [kitti.read_kitti_calib(tmp_path / f"{k}.txt") for k in "abc"]
    assert all(np.array_equal(T, Ts[0]) for T in Ts) and abs(Ts[0][0, 1] + 0.9999672484946) < 1e-12
    p = need("kitti", "calib_00_Tr.txt")
    assert np.allclose(kitti.read_kitti_calib(p), Ts[0])


# ----------------------------------------------------------------------------- ModelNet

def _check_modelnet_pair(p, keep):
    check_pair(p)
    T, info = p.transformation, p.info
    assert rot_deg(T[:3, :3]) <= 45.0 + 1e-9 and np.all(np.abs(T[:3, 3]) <= 0.5)
    assert info["source_raw"].shape == info["target_raw"].shape == (1024, 3)
    assert np.abs(apply(T, info["source_raw"]) - info["target_raw"]).max() < 1e-9
    n = int(np.ceil(keep * 1024))
    assert len(p.source) == len(p.target) == n
    # every cropped, noisy point lies within the noise clip of a clean point (in the right frame)
    assert cKDTree(info["target_raw"]).query(p.target)[0].max() <= 0.05 * np.sqrt(3) + 1e-9
    assert cKDTree(info["source_raw"]).query(p.source)[0].max() <= 0.05 * np.sqrt(3) + 1e-9
    # two independent crops of the same 1024 points overlap in at least (2 keep - 1) of them
    d = nn(T, p.source, p.target)
    assert 0.5 * (2 * keep - 1) / keep <= (d < 0.03).mean() < 1.0


@pytest.mark.real_data
def test_modelnet_shared_shapes():
    root = need("modelnet40", "airplane").parent
    with pytest.warns(RuntimeWarning, match="missing"):  # the split list names 50 shapes, 3 are present
        pairs = DATASETS["modelnet"](root)
    assert [p.name for p in pairs] == ["airplane_0627", "airplane_0628", "airplane_0629"]
    for p in pairs:
        _check_modelnet_pair(p, 0.7)
        assert p.info["source_normals"].shape == p.source.shape
    with pytest.warns(RuntimeWarning):
        again = DATASETS["modelnet"](root, limit=2)
        other = DATASETS["modelnet"](root, limit=1, seed=1)
        lo = DATASETS["modellonet"](root, limit=1)
    for a, b in zip(pairs, again):
        assert np.array_equal(a.source, b.source) and np.array_equal(a.transformation, b.transformation)
    assert not np.allclose(other[0].transformation, pairs[0].transformation)
    _check_modelnet_pair(lo[0], 0.5)
    assert lo[0].dataset == "modellonet"
    assert "lamp" not in modelnet.asymmetric_categories(root) and len(modelnet.asymmetric_categories(root)) == 32


def test_modelnet_rotation_bounds_over_many_seeds():
    rng = np.random.default_rng(5)
    shape = rng.normal(size=(3000, 3))
    angles = []
    for s in range(200):
        pair = modelnet.make_modelnet_pair(shape, seed=s)
        angles.append(pair.info["rotation_deg"])
        assert np.all(np.abs(pair.transformation[:3, 3]) <= 0.5)
    assert max(angles) <= 45.0 and max(angles) > 40.0 and min(angles) < 5.0


def test_modelnet_written_txt_and_categories(tmp_path):
    rng = np.random.default_rng(6)
    for cat in ("chair", "vase"):
        (tmp_path / cat).mkdir()
        for k in range(2):
            pts = rng.normal(size=(2000, 3))
            nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
            np.savetxt(tmp_path / cat / f"{cat}_{k + 1:04d}.txt", np.c_[pts, nrm], fmt="%.6f", delimiter=",")
    pairs = DATASETS["modelnet"](tmp_path)  # no split file: every shape present; vase is symmetric -> excluded
    assert [p.name for p in pairs] == ["chair_0001", "chair_0002"] and {p.scene for p in pairs} == {"chair"}
    (tmp_path / "modelnet40_test.txt").write_text("chair_0002\nvase_0001\n")
    (p,) = DATASETS["modelnet"](tmp_path)
    assert p.name == "chair_0002"
    _check_modelnet_pair(p, 0.7)


def test_modelnet_written_h5(tmp_path):
    h5py = pytest.importorskip("h5py", reason="h5py not installed (optional extra qreg3d[modelnet])")
    rng = np.random.default_rng(7)
    data = rng.normal(size=(3, 2048, 3)).astype(np.float32)
    with h5py.File(tmp_path / "ply_data_test0.h5", "w") as f:
        f["data"] = data
        f["label"] = np.array([[0], [5], [2]], dtype=np.uint8)  # airplane, bottle (symmetric), bed
        f["normal"] = data / np.linalg.norm(data, axis=2, keepdims=True)
    pairs = DATASETS["modelnet"](tmp_path)
    assert [p.scene for p in pairs] == ["airplane", "bed"]
    for p in pairs:
        _check_modelnet_pair(p, 0.7)


def test_modelnet_h5_without_h5py_gives_clear_error(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **k):
        if name == "h5py":
            raise ImportError("no h5py")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    (tmp_path / "ply_data_test0.h5").write_bytes(b"")
    with pytest.raises(ImportError, match=r"qreg3d\[modelnet\]"):
        DATASETS["modelnet"](tmp_path)


# ----------------------------------------------------------------------------- Stanford bunny

@pytest.mark.real_data
def test_bunny_conf_matches_poses_4x4_and_aligns():
    root = need("stanford_bunny", "bun.conf").parent
    conf = stanford.read_conf(root / "bun.conf")
    ref = stanford.read_poses_4x4(root / "poses_4x4.txt")
    for name, M in ref.items():
        assert np.abs(conf[f"{name}.ply"] - M).max() < 1e-6
    pairs = DATASETS["bunny"](root)
    names = [p.name for p in pairs]
    assert "bun045-bun000" in names and "bun180-bun000" not in names  # opposite sides are skipped
    for p in pairs:
        check_pair(p)
        si, sj = p.info["scans"]
        assert np.allclose(p.transformation, np.linalg.inv(conf[si + ".ply"]) @ conf[sj + ".ply"])
        d_gt, d_id = nn(p.transformation, p.source, p.target), nn(np.eye(4), p.source, p.target)
        assert (d_gt < 0.003).mean() > 0.3 and (d_gt < 0.003).mean() > 3 * (d_id < 0.003).mean()
    p045 = pairs[names.index("bun045-bun000")]
    assert p045.info["overlap"] > 0.8 and abs(rot_deg(p045.transformation[:3, :3]) - 34) < 2


def test_bunny_written_conf(tmp_path):
    rng = np.random.default_rng(8)
    world = blob(rng, 800, 0.05)
    lines = ["camera 0 0 0 0 0 0 1"]
    Ms = {}
    for k, name in enumerate(["a.ply", "b.ply", "c.ply"]):
        M = rigid(rng, 15 * k, rng.uniform(-0.01, 0.01, 3))
        Ms[name] = M
        q = Rotation.from_matrix(M[:3, :3].T).as_quat()  # conf stores the conjugate of the pose rotation
        lines.append(f"bmesh {name} {' '.join(f'{v:.12g}' for v in M[:3, 3])} {' '.join(f'{v:.12g}' for v in q)}")
        if name != "c.ply":  # c is listed but absent
            write_points(tmp_path / name, apply(np.linalg.inv(M), world))
    (tmp_path / "bun.conf").write_text("\n".join(lines) + "\n")
    conf = stanford.read_conf(tmp_path / "bun.conf")
    assert all(np.allclose(conf[n], Ms[n], atol=1e-9) for n in Ms)
    (p,) = DATASETS["bunny"](tmp_path, voxel_size=0)
    assert p.name == "b-a" and np.abs(apply(p.transformation, p.source) - p.target).max() < 1e-6


# ----------------------------------------------------------------------------- synthetic suites

@pytest.mark.parametrize("name, lo, hi", [("synthetic-indoor", 0.3, 0.95), ("synthetic-indoor-lo", 0.1, 0.3),
                                          ("synthetic-objects", 0.25, 0.9)])
def test_synthetic_suites_deterministic_overlap(name, lo, hi):
    a = DATASETS[name](None, limit=2)
    b = DATASETS[name](None, limit=1)  # same pairs again, and independent of limit
    assert len(a) == 2 and len(b) == 1
    for x, y in zip(a, b):
        check_pair(x)
        assert x.dataset == name and x.name == y.name
        assert np.array_equal(x.source, y.source) and np.array_equal(x.transformation, y.transformation)
    for x in a:
        assert lo <= x.info["overlap"] <= hi
        d = nn(x.transformation, x.source, x.target)
        assert abs((d < 2 * x.info["voxel_size"]).mean() - x.info["overlap"]) < 1e-9
    assert a[0].info["requested_overlap"] != a[1].info["requested_overlap"]
    if name == "synthetic-objects":  # another seed, other pairs (cheapest suite)
        c = DATASETS[name](None, limit=1, seed=1)
        assert not np.array_equal(c[0].transformation, a[0].transformation)


def test_synthetic_lidar():
    a = DATASETS["synthetic-lidar"](None, limit=1)
    b = DATASETS["synthetic-lidar"](None, limit=1)
    (p,) = a
    check_pair(p)
    assert np.array_equal(p.source, b[0].source) and np.array_equal(p.transformation, b[0].transformation)
    assert 2.0 <= np.linalg.norm(p.transformation[:3, 3]) <= 7.0 and rot_deg(p.transformation[:3, :3]) < 6.0
    assert p.info["beams"] in (32, 64) and 0.2 <= p.info["az_step_deg"] <= 0.4
    assert p.info["overlap"] > 0.5
    d_gt, d_id = nn(p.transformation, p.source, p.target), nn(np.eye(4), p.source, p.target)
    assert (d_gt < 0.6).mean() > (d_id < 0.6).mean() + 0.1
    # a real street: ground near z = -1.73 m (sensor height) and vertical structure above it
    z = p.target[:, 2]
    assert np.mean(np.abs(z + 1.73) < 0.15) > 0.1 and np.mean(z > 0.0) > 0.05
    assert 1000 < len(p.source) < 60000


# ----------------------------------------------------------------------------- shared plumbing (data/files.py)

def test_files_helpers(tmp_path):
    from qreg3d.data.files import first_file, read_matrix_blocks, resolve_voxel, warn_skipped

    assert resolve_voxel(None, 0.3) == 0.3 and resolve_voxel(0, 0.3) is None and resolve_voxel(0.05, 0.3) == 0.05
    (tmp_path / "b.txt").write_text("x")
    assert first_file(None, tmp_path / "a.txt", tmp_path, tmp_path / "b.txt") == tmp_path / "b.txt"
    assert first_file(tmp_path / "a.txt") is None
    f = tmp_path / "gt.log"
    f.write_text("0 1 2\n" + "1 0 0 0\n" * 4 + "\n0 2 2\n" + "0 1 0 0\n" * 4)
    blocks = read_matrix_blocks(f, 4, lambda t: (int(t[0]), int(t[1])))
    assert list(blocks) == [(0, 1), (0, 2)] and blocks[(0, 2)][3, 1] == 1.0
    assert threedmatch.read_gt_log(f).keys() == blocks.keys()
    with pytest.raises(threedmatch.PointCloudIOError, match="malformed block at line 6"):
        read_matrix_blocks(f, 4, lambda t: int(t[5]) if t[0] == "0" and t[1] == "2" else int(t[0]))
    f.write_text("0 1 2\n" + "1 0 0\n" * 4)
    with pytest.raises(threedmatch.PointCloudIOError, match="is not a 4x4 matrix"):
        threedmatch.read_gt_log(f)
    with pytest.warns(RuntimeWarning, match=r"x: skipped 2 of 5 things"):
        warn_skipped(2, 5, "x", "things")


@pytest.mark.real_data
def test_fragment_pairs_are_bench_pairs_and_old_layout_name_works():
    root = need("3dmatch", "pairs.csv").parent
    frags = threedmatch.load_fragment_pairs(root)
    assert all(isinstance(p, BenchPair) for p in frags) and len(frags) == 19
    p = frags[0]
    assert p.overlap == p.info["overlap"] and p.name == f"{p.scene}/{p.info['frag_ids'][0]}-{p.info['frag_ids'][1]}"
    assert threedmatch.detect_layout(root) == "pairs-csv"
    new, old = (threedmatch.load_3dmatch(root, layout=name, limit=2) for name in ("pairs-csv", "samples"))
    assert [a.name for a in new] == [b.name for b in old] and np.array_equal(new[1].source, old[1].source)
    kroot = need("kitti", "seq00_scans").parent
    assert kitti.detect_layout(kroot) == "scans"
    assert [p.name for p in kitti.load_kitti(kroot, layout="samples")] == [p.name for p in kitti.load_kitti(kroot)]
