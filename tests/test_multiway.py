"""register_many: a synthetic room scanned while turning (edges computed once, then corrupted on purpose through
``map_fn``), bad input, determinism across thread counts, the fine step (icp, register(refine="icp")), the CLI,
and the real bunny scans (skipped without shared/data)."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("open3d")  # FPFH front end
from qreg3d import register_clouds, register_many  # noqa: E402
from qreg3d.data.synthetic import make_scene, render_scan  # noqa: E402
from qreg3d.geometry import rotation_error_deg  # noqa: E402
from qreg3d.icp import icp, se3_exp  # noqa: E402
from qreg3d.multiway import prepare_scan  # noqa: E402

DATA = Path(os.environ.get("QREG3D_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
VOXEL = 0.08
WRONG = se3_exp([0.3, -0.2, 0.1, 0.4, -0.3, 0.2])  # 21 deg, 0.54 m


def _camera(yaw: float, pitch: float = -0.35) -> np.ndarray:
    """Depth-camera pose (x right, y down, z forward) -> room frame (z up), 1.4 m high, looking down 20 deg."""
    forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.c_[right, np.cross(forward, right), forward], [0.0, 0.0, 1.4]
    return T


@pytest.fixture(scope="module")
def room():
    """5 depth scans of a synthetic room, turning 15 deg per scan; GT poses scan k -> scan 0; all 10 edges."""
    scene = make_scene("room", 0)
    cams = [_camera(np.radians(15 * k)) for k in range(5)]
    clouds = [render_scan(scene, C, np.random.default_rng(k), resolution=(160, 120)) for k, C in enumerate(cams)]
    gt = [np.linalg.inv(cams[0]) @ C for C in cams]
    cache = {}

    def record(fn, tasks):
        if fn is prepare_scan:  # each scan's own work: not an edge
            yield from map(fn, tasks)
            return
        for t in tasks:
            cache[t[0], t[1]] = fn(t)
            yield cache[t[0], t[1]]

    clean = register_many(clouds, VOXEL, map_fn=record)
    return clouds, gt, cache, clean


def _low(e):
    """Edge ``e`` as Q-REG would report it without confidence (its ICP-refined pose kept)."""
    return replace(e, kept=False, trusted=False, confidence=0.1, reason="pairwise: low confidence 0.10 (test)")


def _replay(cache, wrong=(), low=(), motion=None):
    """A map_fn that returns the recorded edges, those in ``wrong`` with a wrong pose (still confident, unless
    also in ``low``): edge (i, j) moved by ``motion[i]``, default WRONG^(i + 1), so that no two wrong edges
    agree on a pose."""
    def run(fn, tasks):
        if fn is prepare_scan:
            yield from map(fn, tasks)
            return
        for t in tasks:
            e = cache[t[0], t[1]]
            bad = np.linalg.matrix_power(WRONG, e.i + 1) if motion is None else motion.get(e.i)
            e = replace(e, transformation=e.transformation @ bad) if (e.i, e.j) in wrong else e
            yield _low(e) if (e.i, e.j) in low else e
    return run


def _max_errors(poses, gt, skip=()):
    rot = max(float(rotation_error_deg(P[:3, :3], G[:3, :3])) for k, (P, G) in enumerate(zip(poses, gt))
              if k not in skip)
    return rot, max(float(np.linalg.norm(P[:3, 3] - G[:3, 3])) for k, (P, G) in enumerate(zip(poses, gt))
                    if k not in skip)


def test_room_clean(room):
    clouds, gt, cache, res = room
    assert res.unregistered == []
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 0.5 and trans < 0.02, (rot, trans)
    model, labels = res.merged(0.05, return_labels=True)
    assert model.shape[1] == 3 and len(model) == len(labels) and set(labels.tolist()) == set(range(5))


@pytest.mark.parametrize("pairs, wrong", [("all", (1, 2)), ("sequential", (1, 2)), ("all", (0, 3))])
def test_one_wrong_edge_is_rejected_and_the_map_unaffected(room, pairs, wrong):
    clouds, gt, cache, clean = room
    res = register_many(clouds, VOXEL, pairs=pairs, map_fn=_replay(cache, {wrong}))
    edge = next(e for e in res.edges if (e.i, e.j) == wrong)
    assert not edge.kept and "inconsistent" in edge.reason
    assert res.unregistered == []
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 0.5 and trans < 0.02, (rot, trans)


def test_every_edge_of_one_scan_wrong_leaves_it_unregistered(room):
    clouds, gt, cache, clean = room
    res = register_many(clouds, VOXEL, map_fn=_replay(cache, {(k, 4) for k in range(4)}))
    assert res.unregistered == [4] and "not connected" in res.messages[4]
    assert all(not e.kept for e in res.edges if 4 in (e.i, e.j))
    rot, trans = _max_errors(res.poses, gt, skip={4})
    assert rot < 0.5 and trans < 0.02
    assert len(res.merged()) == sum(len(c) for c in clouds[:4])


@pytest.mark.parametrize("pairs", ["all", "sequential"])
def test_low_confidence_edges_a_closed_cycle_confirms_are_kept(room, pairs):
    """Every edge of scan 4 without confidence (redkitchen's frag34): triangles of two of them and a trusted
    edge close, so they are admitted; a low-confidence wrong edge closes nothing and stays out."""
    clouds, gt, cache, clean = room
    four = {(k, 4) for k in range(4)}
    res = register_many(clouds, VOXEL, pairs=pairs, map_fn=_replay(cache, {(0, 1)}, four | {(0, 1)}))
    assert res.unregistered == []
    mine = [e for e in res.edges if (e.i, e.j) in four and e.kept]
    assert mine and all("confirmed by the closed cycle" in e.reason for e in mine)
    wrong = next(e for e in res.edges if (e.i, e.j) == (0, 1))
    assert not wrong.kept and wrong.reason.startswith("pairwise: low confidence")
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 0.5 and trans < 0.02, (rot, trans)


def test_low_confidence_wrong_edges_stay_rejected(room):
    """Every edge of scan 4 low-confidence and wrong (each differently): no triangle closes, scan 4 stays
    unregistered and the others are unaffected."""
    clouds, gt, cache, clean = room
    four = {(k, 4) for k in range(4)}
    res = register_many(clouds, VOXEL, map_fn=_replay(cache, four, four))
    assert res.unregistered == [4] and "pairwise: low confidence" in res.messages[4]
    rot, trans = _max_errors(res.poses, gt, skip={4})
    assert rot < 0.5 and trans < 0.02


def test_low_confidence_edges_wrong_alike_are_vetoed_by_trusted_ones(room):
    """Scan 4 placed wrong in the same way (consistently) by its low-confidence edges to scans 2 and 3 (the
    bunny's bun180), its edge to 0 low-confidence and wrong otherwise, only (1, 4) trusted: the triangle of the
    two with the trusted edge (2, 3) closes, but those with two trusted edges through (1, 4) stay open, so
    neither is admitted and the map is unaffected."""
    clouds, gt, cache, clean = room
    low = {(0, 4), (2, 4), (3, 4)}
    res = register_many(clouds, VOXEL, map_fn=_replay(cache, low, low, {0: WRONG @ WRONG, 2: WRONG, 3: WRONG}))
    assert not any(e.kept for e in res.edges if (e.i, e.j) in low)
    assert res.unregistered == []
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 0.5 and trans < 0.02, (rot, trans)


def test_a_scan_that_overlaps_nothing_is_unregistered(room):
    clouds, gt, cache, clean = room
    other = render_scan(make_scene("room", 5), _camera(0.0), np.random.default_rng(9), resolution=(160, 120))
    res = register_many([clouds[0], clouds[1], other], VOXEL)
    assert res.unregistered == [2] and "not connected" in res.messages[2]
    assert res.poses[1] is not None


def test_bad_input_is_named(room):
    clouds = room[0]
    with pytest.raises(ValueError, match=r"register_many: 1 cloud\(s\), too few \(at least 2\)"):
        register_many(clouds[:1], VOXEL)
    with pytest.raises(ValueError, match=r"clouds\[1\]: .* too few"):
        register_many([clouds[0], clouds[1][:50]], VOXEL)
    with pytest.raises(ValueError, match="duplicate"):
        register_many([clouds[0], clouds[1], clouds[0].copy()], VOXEL)
    with pytest.raises(ValueError, match="shape"):
        register_many([clouds[0], np.zeros((10, 2))], VOXEL)
    with pytest.raises(ValueError, match="pairs"):
        register_many(clouds[:2], VOXEL, pairs=[(0, 0)])
    with pytest.raises(ValueError, match="reference"):
        register_many(clouds[:2], VOXEL, reference=2)


_SCRIPT = """
import hashlib, numpy as np, sys
sys.path.insert(0, {tests!r})
from test_multiway import _camera
from qreg3d import register_many
from qreg3d.data.synthetic import make_scene, render_scan
scene = make_scene("room", 0)
clouds = [render_scan(scene, _camera(np.radians(15 * k)), np.random.default_rng(k), resolution=(160, 120))
          for k in range(3)]
res = register_many(clouds, {voxel}, pairs="sequential")
print(hashlib.sha256(np.stack(res.poses).tobytes()).hexdigest())
"""


def test_same_poses_bit_for_bit_across_thread_counts():
    script = _SCRIPT.format(tests=str(Path(__file__).parent), voxel=VOXEL)
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, OMP_NUM_THREADS=threads, OPENBLAS_NUM_THREADS=threads, MKL_NUM_THREADS=threads)
        run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        out.append(run.stdout.split()[-1])
    assert out[0] == out[1]


def test_icp_recovers_a_small_motion_and_refine_option(room):
    clouds, gt, cache, clean = room
    T = np.linalg.inv(gt[1])  # scan 0 -> frame of scan 1 ... as source -> target: scan 1 -> scan 0 is gt[1]
    start = gt[1] @ se3_exp([0.01, -0.01, 0.02, 0.03, -0.02, 0.01])
    res = icp(clouds[1], clouds[0], start, max_distance=0.1)
    assert rotation_error_deg(res.transformation[:3, :3], gt[1][:3, :3]) < 0.3
    assert np.linalg.norm(res.transformation[:3, 3] - gt[1][:3, 3]) < 0.01 and T.shape == (4, 4)
    plain = register_clouds(clouds[1], clouds[0], voxel_size=VOXEL)
    fine = register_clouds(clouds[1], clouds[0], voxel_size=VOXEL, refine="icp")
    assert "icp" in fine.diagnostics and "icp" not in plain.diagnostics
    err = lambda r: np.linalg.norm(r.translation - gt[1][:3, 3])  # noqa: E731
    assert err(fine) < 0.01 and err(fine) <= err(plain) + 1e-3
    with pytest.raises(ValueError, match="refine"):
        register_clouds(clouds[1], clouds[0], voxel_size=VOXEL, refine="gicp")


def test_cli_register_many(room, tmp_path):
    from qreg3d.cli import main
    from qreg3d.data.io import read_points, write_points

    paths = []
    for k, c in enumerate(room[0][:3]):
        paths.append(str(tmp_path / f"s{k}.npy"))
        write_points(paths[-1], c)
    out, model = tmp_path / "poses.txt", tmp_path / "model.ply"
    assert main(["register-many", *paths, "--voxel-size", str(VOXEL), "--pairs", "sequential", "-o", str(out),
                 "--merged", str(model)]) == 0
    text = out.read_text().splitlines()
    assert text[1] == f"0 {paths[0]}" and len(text) == 1 + 3 * 5
    P2 = np.array([[float(v) for v in line.split()] for line in text[12:16]])
    assert np.linalg.norm(P2[:3, 3] - room[1][2][:3, 3]) < 0.02
    assert len(read_points(model)) > 1000
    assert main(["register-many", paths[0], "--voxel-size", "0.1"]) == 2  # one scan: a one-line error


@pytest.mark.skipif(not (DATA / "stanford_bunny").is_dir(), reason="shared/data/stanford_bunny not present")
def test_bunny_four_scans_within_1deg_1mm():
    from qreg3d.data.io import read_points
    from qreg3d.data.stanford import read_poses_4x4

    root = DATA / "stanford_bunny"
    M = read_poses_4x4(root / "poses_4x4.txt")
    names = ["bun000", "bun045", "bun090", "bun180"]
    gt = [np.linalg.inv(M[names[0]]) @ M[n] for n in names]
    clouds = [read_points(root / f"{n}.ply") for n in names]
    # the 4 overlapping pairs (000-180 and 045-180 see opposite sides: the benchmark shows them rejected)
    res = register_many(clouds, 0.003, pairs=[(0, 1), (0, 2), (1, 2), (2, 3)])
    assert res.unregistered == []
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 1.0 and trans < 0.001, (rot, trans)


def test_poses_file_round_trip_and_bad_lines(tmp_path):
    from qreg3d.multiway import read_poses, write_poses

    T = se3_exp([0.1, 0.2, 0.3, 1.0, 2.0, 3.0])
    write_poses(tmp_path / "p.txt", ["a.ply", "b c.ply", "d.ply"], [np.eye(4), T, None])
    back = read_poses(tmp_path / "p.txt")
    assert [n for n, _ in back] == ["a.ply", "b c.ply", "d.ply"] and back[2][1] is None
    np.testing.assert_array_equal(back[1][1], T)  # %.17g: bit for bit
    (tmp_path / "bad.txt").write_text("0 a.ply\n1 2 3 4\n")
    with pytest.raises(ValueError, match="line 1: scan 0 needs 4 rows"):
        read_poses(tmp_path / "bad.txt")
    (tmp_path / "bad2.txt").write_text("3 a.ply unregistered\n")
    with pytest.raises(ValueError, match="expected '0 <scan path>'"):
        read_poses(tmp_path / "bad2.txt")


def test_view_merged_scans_serves_one_cloud_per_registered_scan(room):
    pytest.importorskip("viser")
    from qreg3d.viewer import scan_colours, serve_scans

    res = room[3]
    poses = list(res.poses[:3]) + [None]
    server = serve_scans(room[0][:4], poses, block=False, port=0, verbose=False)
    try:
        assert server.get_port() > 0
    finally:
        server.stop()
    c = scan_colours(4)
    assert c.shape == (4, 3) and len({tuple(x) for x in c}) == 4


@pytest.fixture(scope="module")
def three(room):
    """The first 3 scans, edges (0, 1), (1, 2), in this process with the built-in map."""
    return room[0][:3], register_many(room[0][:3], VOXEL, pairs=[(0, 1), (1, 2)])


def test_process_pool_gives_the_same_poses(three):
    from concurrent.futures import ProcessPoolExecutor

    clouds, here = three
    with ProcessPoolExecutor(2) as pool:
        there = register_many(clouds, VOXEL, pairs=[(0, 1), (1, 2)], map_fn=pool.map)
    assert np.stack(here.poses).tobytes() == np.stack(there.poses).tobytes()


def test_dask_gives_the_same_poses(three):
    distributed = pytest.importorskip("distributed", reason="the dask extra (pip install 'qreg3d[dask]') is absent")
    clouds, here = three
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as c, \
            distributed.Client(c) as client:
        def dask_map(fn, tasks):  # results in task order
            return client.gather(client.map(fn, tasks, pure=False))

        there = register_many(clouds, VOXEL, pairs=[(0, 1), (1, 2)], map_fn=dask_map)
    assert np.stack(here.poses).tobytes() == np.stack(there.poses).tobytes()


def test_cli_progress_bar_over_the_edges_leaves_the_poses_alone(room, tmp_path, capsys):
    from qreg3d.cli import main
    from qreg3d.data.io import write_points

    paths = [str(tmp_path / f"s{k}.npy") for k in range(3)]
    for p, c in zip(paths, room[0][:3]):
        write_points(p, c)
    args = ["register-many", *paths, "--voxel-size", str(VOXEL), "--pairs", "sequential"]
    assert main([*args, "-o", str(tmp_path / "quiet.txt"), "--no-progress"]) == 0
    assert "edge" not in capsys.readouterr().err
    assert main([*args, "-o", str(tmp_path / "bar.txt"), "--progress", "bar", "--workers", "2"]) == 0
    err = capsys.readouterr().err
    if importlib.util.find_spec("tqdm") is not None:
        assert "edges: 100%" in err and "3/3" in err and "scans: 100%" in err, err[-500:]
    else:  # no tqdm: a line per edge instead
        assert "edge 3/3" in err
    assert (tmp_path / "bar.txt").read_text() == (tmp_path / "quiet.txt").read_text()  # %.17g: bit for bit


def test_cli_dask_executor_writes_the_poses_of_the_local_run(room, tmp_path):
    """`register-many --executor dask` (a local cluster of 2 worker processes) writes the poses file of the
    built-in map, byte for byte (%.17g), and leaves the caller's environment as it was."""
    pytest.importorskip("distributed", reason="the dask extra (pip install 'qreg3d[dask]') is absent")
    from qreg3d.cli import main
    from qreg3d.data.io import write_points

    paths = [str(tmp_path / f"s{k}.npy") for k in range(3)]
    for p, c in zip(paths, room[0][:3]):
        write_points(p, c)
    args = ["register-many", *paths, "--voxel-size", str(VOXEL), "--pairs", "sequential", "--no-progress"]
    environ = dict(os.environ)
    assert main([*args, "-o", str(tmp_path / "local.txt")]) == 0
    assert main([*args, "-o", str(tmp_path / "dask.txt"), "--executor", "dask", "--workers", "2"]) == 0
    assert dict(os.environ) == environ
    assert (tmp_path / "dask.txt").read_text() == (tmp_path / "local.txt").read_text()


def test_sequential_adds_loop_closures_near_the_first_solution(room):
    clouds, gt, cache, clean = room
    res = register_many(clouds, VOXEL, pairs="sequential", map_fn=_replay(cache))
    loops = {(e.i, e.j) for e in res.edges} - {(i, j) for i in range(5) for j in (i + 1, i + 2)}
    assert loops and loops <= {(0, 3), (0, 4), (1, 4)}
    assert any(e.kept for e in res.edges if (e.i, e.j) in loops)
    rot, trans = _max_errors(res.poses, gt)
    assert rot < 0.5 and trans < 0.02


def test_prepared_scans_give_the_pose_of_raw_ones_and_must_match_the_settings(room):
    from qreg3d.frontend.clouds import prepare_cloud

    clouds = room[0]
    raw = register_clouds(clouds[1], clouds[0], voxel_size=VOXEL)
    prepared = [prepare_cloud(c, VOXEL) for c in clouds[:2]]
    again = register_clouds(prepared[1], prepared[0], voxel_size=VOXEL)
    assert raw.transformation.tobytes() == again.transformation.tobytes() and raw.confidence == again.confidence
    with pytest.raises(ValueError, match="target: prepared with"):
        register_clouds(clouds[1], prepared[0], voxel_size=2 * VOXEL)
    with pytest.raises(ValueError, match="source: prepared with"):
        register_clouds(prepared[1], clouds[0], voxel_size=VOXEL, orient_voxels=None)
