"""Multiway registration on the shared scenes: ``qreg3d.register_many`` against Open3D's multiway tutorial
pipeline (its own FPFH + RANSAC edges, point-to-plane ICP, ``PoseGraph`` + ``global_optimization``), and the
pose-graph optimiser alone (our edges through Open3D's ``global_optimization`` vs our scipy least squares), in
one run.  Prints markdown tables and writes benchmarks/results_multiway.md.

    python benchmarks/multiway.py [--scenes bunny,redkitchen,kitti] [--out benchmarks/results_multiway.md]

Scenes (shared/data; GT conventions in its README.md): the 4 Stanford bunny scans (voxel 3 mm), the 7 distinct
redkitchen fragments (5 cm; poses from gt.log T_0k, fragment 21 via T_05 T_5,21), KITTI seq 00 scans 0, 1, 3
(0.3 m; the seq00_scans poses).  Errors: of every scan's absolute pose (scan -> frame of scan 0) against GT.
An edge is "correct" when its pose is within 2 deg and 1 voxel (the cycle tolerances of register_many) of the
edge that ICP reaches from GT (the data's own best alignment; GT itself where ICP finds no overlap).
Timings are wall-clock on whatever machine runs it (shared 2-core machines are noisy; compare within a run).
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np
from _common import markdown_table, require_data, rotation_error_deg

from qreg3d.data.io import read_points
from qreg3d.data.kitti import read_kitti_calib, read_kitti_poses
from qreg3d.data.stanford import read_poses_4x4
from qreg3d.data.threedmatch import read_gt_log
from qreg3d.estimators.open3d_feature_ransac import open3d_feature_ransac
from qreg3d.multiway import CYCLE_ROTATION_DEG, CYCLE_VOXELS, register_many

__all__ = ["SCENES", "load_scene", "open3d_multiway", "rigid"]

SCENES = {"bunny": 0.003, "redkitchen": 0.05, "kitti": 0.3}  # scene -> feature voxel


def _bunny():
    root = require_data("stanford_bunny")
    M = read_poses_4x4(root / "poses_4x4.txt")
    names = ["bun000", "bun045", "bun090", "bun180"]
    return names, [read_points(root / f"{n}.ply") for n in names], [np.linalg.inv(M[names[0]]) @ M[n] for n in names]


def _redkitchen():
    root = require_data("3dmatch")
    files = {}
    with open(root / "pairs.csv") as f:
        for r in csv.DictReader(line for line in f if not line.startswith("#")):
            files[int(r["target_id_i"])], files[int(r["source_id_j"])] = r["target_file"], r["source_file"]
    gt = {}
    for bench in ("3DMatch", "3DLoMatch"):
        gt.update(read_gt_log(root / "benchmarks" / bench / "7-scenes-redkitchen" / "gt.log"))
    ids = sorted(files)
    poses = [np.eye(4) if k == 0 else gt[0, k] if (0, k) in gt else gt[0, 5] @ gt[5, k] for k in ids]
    return [f"frag{k}" for k in ids], [read_points(root / files[k]) for k in ids], poses


def _kitti():
    root = require_data("kitti")
    P, Tr = read_kitti_poses(root / "seq00_scans" / "poses.txt"), read_kitti_calib(root / "calib_00_Tr.txt")
    ids = [0, 1, 3]
    poses = [np.linalg.inv(Tr) @ np.linalg.inv(P[ids[0]]) @ P[k] @ Tr for k in ids]
    return [f"scan{k}" for k in ids], [read_points(root / "seq00_scans" / f"{k:06d}.bin") for k in ids], poses


def load_scene(name: str):
    """(scan names, clouds [(N_k, 3)], GT poses [(4, 4) scan k -> frame of scan 0], each a rigid motion)."""
    names, clouds, gt = {"bunny": _bunny, "redkitchen": _redkitchen, "kitti": _kitti}[name]()
    return names, clouds, [rigid(G) for G in gt]


def rigid(T):
    """(4, 4) T with its 3x3 block replaced by the nearest rotation (SVD).  Redkitchen's gt.log blocks are not
    rotations (det 0.99993 for fragment 4 down to 0.99941 for 34): the geodesic "error" of such a block against
    itself is 0.7-2.0 deg, of its nearest rotation against it 0.5-1.4 deg (docs/multiway.md).  Bunny, KITTI:
    changes below 1e-6."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def _pose_errors(poses, gt):
    """[(rotation deg, translation)] per scan; (nan, nan) for an unregistered scan."""
    out = []
    for P, G in zip(poses, gt):
        out.append((np.nan, np.nan) if P is None else
                   (float(rotation_error_deg(P[:3, :3], G[:3, :3])), float(np.linalg.norm(P[:3, 3] - G[:3, 3]))))
    return out


def _edge_correct(T, i, j, reference, voxel) -> bool:
    """Within the cycle tolerances of ``reference[i, j]`` (j -> i): the ICP-from-GT edge, GT where that found
    no overlap (3DMatch's gt.log is itself up to 2 deg off the data's best alignment: the per-scan table)."""
    G = reference[i, j]
    return bool(rotation_error_deg(T[:3, :3], G[:3, :3]) < CYCLE_ROTATION_DEG
                and np.linalg.norm(T[:3, 3] - G[:3, 3]) < CYCLE_VOXELS * voxel)


def _icp_edge(o3d, src, tgt, init, voxel):
    """The multiway tutorial's ``pairwise_registration``: point-to-plane ICP at 15 then 1.5 voxels + information."""
    reg = o3d.pipelines.registration
    coarse = reg.registration_icp(src, tgt, 15 * voxel, init, reg.TransformationEstimationPointToPlane())
    fine = reg.registration_icp(src, tgt, 1.5 * voxel, coarse.transformation,
                                reg.TransformationEstimationPointToPlane())
    info = reg.get_information_matrix_from_point_clouds(src, tgt, 1.5 * voxel, fine.transformation)
    return fine.transformation, info


def _global_optimization(o3d, graph, voxel):
    reg = o3d.pipelines.registration
    option = reg.GlobalOptimizationOption(max_correspondence_distance=1.5 * voxel, edge_prune_threshold=0.25,
                                          reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)


def open3d_multiway(clouds, voxel):
    """Open3D 0.20's multiway tutorial on raw scans: per pair (i < j) its global-registration recipe (FPFH +
    RANSAC, :func:`open3d_feature_ransac`) then ``pairwise_registration`` (ICP on the clouds downsampled at the
    voxel); odometry edges (j = i + 1) certain, the others uncertain; ``global_optimization``.
    Returns (poses [(4, 4) scan -> frame 0], edges {(i, j): T j -> i}, seconds per edge [], optimiser seconds)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    down = []
    for c in clouds:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c)).voxel_down_sample(voxel)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        down.append(pc)
    graph, odometry, edges, seconds = reg.PoseGraph(), np.eye(4), {}, []
    graph.nodes.append(reg.PoseGraphNode(odometry))
    n = len(clouds)
    for j in range(n):  # the tutorial's loop: source j, target i > j; its edges map j into i
        for i in range(j + 1, n):
            start = time.perf_counter()
            init = open3d_feature_ransac(clouds[j], clouds[i], voxel).transformation
            T, info = _icp_edge(o3d, down[j], down[i], init, voxel)
            seconds.append(time.perf_counter() - start)
            edges[i, j] = T
            if i == j + 1:
                odometry = T @ odometry
                graph.nodes.append(reg.PoseGraphNode(np.linalg.inv(odometry)))
            graph.edges.append(reg.PoseGraphEdge(j, i, T, info, uncertain=i != j + 1))
    start = time.perf_counter()
    _global_optimization(o3d, graph, voxel)
    poses = [np.array(node.pose) for node in graph.nodes]
    return poses, {(j, i): np.linalg.inv(T) for (i, j), T in edges.items()}, seconds, time.perf_counter() - start


def gt_icp_map(gt):
    """A ``map_fn`` for register_many whose edges are ICP (the same schedule) started from the GT pose instead
    of Q-REG's: where the data's best alignment is (3DMatch's gt.log is off it by up to 2 deg on redkitchen)."""
    from qreg3d.multiway import ICP_SCHEDULE, Edge, prepare_scan
    from qreg3d.icp import icp

    def run(fn, tasks):
        if fn is prepare_scan:  # each scan's own work, as in register_many
            yield from map(fn, tasks)
            return
        for i, j, source, target, voxel, _ in tasks:
            start, T = time.perf_counter(), np.linalg.inv(gt[i]) @ gt[j]
            for f in ICP_SCHEDULE:
                out = icp(source.fine, target.fine, T, max_distance=f * voxel, target_normals=target.normals)
                T = out.transformation
            ok = out.fitness >= 0.05
            yield Edge(i, j, T, 1.0, out.fitness, out.information, ok, "" if ok else "no overlap",
                       time.perf_counter() - start)
    return run


def icp_side_by_side(clouds, gt, pairs, voxel):
    """ICP alone, ours vs Open3D's ``registration_icp`` (point-to-plane), same fine clouds (voxel / 4), same
    schedule, same start (GT moved by 1 deg and half a voxel).  Rows: pair, ours s, Open3D s, |difference|."""
    import open3d as o3d

    from qreg3d.icp import icp, point_normals, se3_exp
    from qreg3d.multiway import ICP_SCHEDULE
    from qreg3d.preprocess import voxel_downsample

    reg, rows = o3d.pipelines.registration, []
    for i, j in pairs:
        src, tgt = voxel_downsample(clouds[j], voxel / 4), voxel_downsample(clouds[i], voxel / 4)
        start = np.linalg.inv(gt[i]) @ gt[j] @ se3_exp([0.0101, 0.0101, 0.0101, *(np.full(3, voxel / 2 / 3**0.5))])
        t0 = time.perf_counter()
        normals, T = point_normals(tgt), start
        for f in ICP_SCHEDULE:
            T = icp(src, tgt, T, max_distance=f * voxel, target_normals=normals).transformation
        t1 = time.perf_counter()
        ps, pt = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c)) for c in (src, tgt))
        pt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
        U = start
        for f in ICP_SCHEDULE:
            U = reg.registration_icp(ps, pt, f * voxel, U, reg.TransformationEstimationPointToPlane()).transformation
        t2 = time.perf_counter()
        rows.append([f"({i}, {j})", len(src), f"{t1 - t0:.2f}", f"{t2 - t1:.2f}",
                     f"{rotation_error_deg(T[:3, :3], U[:3, :3]):.3f}", f"{np.linalg.norm(T[:3, 3] - U[:3, 3]):.2g}"])
    return rows


def open3d_on_our_edges(result, voxel):
    """The optimiser alone: our kept edges and start poses through Open3D's ``global_optimization``.
    Returns (poses, seconds)."""
    import open3d as o3d

    from qreg3d.posegraph import spanning_poses

    reg = o3d.pipelines.registration
    start_poses = spanning_poses(len(result.poses), result.edges, result.reference)
    graph = reg.PoseGraph()
    for P in start_poses:
        graph.nodes.append(reg.PoseGraphNode(np.eye(4) if P is None else P))
    for e in result.kept_edges:  # ours map j into i: Open3D's edge (source j, target i)
        graph.edges.append(reg.PoseGraphEdge(e.j, e.i, e.transformation, e.information, uncertain=False))
    start = time.perf_counter()
    _global_optimization(o3d, graph, voxel)
    seconds = time.perf_counter() - start
    return [None if P is None else np.array(node.pose) for P, node in zip(start_poses, graph.nodes)], seconds


def _fmt(x, scale=1.0, digits=2):
    return "-" if not np.isfinite(x) else f"{x * scale:.{digits}f}"


def _edge_shares(edges, reference, voxel):
    """(correct kept / correct, wrong rejected / wrong) as "a/b" strings; edges: [(i, j, T, kept)]."""
    ok = [(kept, _edge_correct(T, i, j, reference, voxel)) for i, j, T, kept in edges]
    right, wrong = [k for k, c in ok if c], [k for k, c in ok if not c]
    return f"{sum(right)}/{len(right)}", f"{len(wrong) - sum(wrong)}/{len(wrong)}"


def _row(scene, method, errors, edges, reference, voxel, edge_seconds, total, unit):
    rot, trans = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
    kept, rejected = _edge_shares(edges, reference, voxel)
    missing = int(np.isnan(rot).sum())
    return [scene, method, _fmt(np.nanmax(rot)), _fmt(np.nanmax(trans), *unit), missing, kept, rejected,
            _fmt(float(np.median(edge_seconds))), _fmt(total)]


def run_scene(scene: str):
    """Both pipelines on one scene: (summary rows, per-scan rows, optimiser row)."""
    voxel = SCENES[scene]
    names, clouds, gt = load_scene(scene)
    unit = (1000.0, 2) if scene == "bunny" else (100.0, 1)  # mm for the bunny, cm otherwise
    start = time.perf_counter()
    ours = register_many(clouds, voxel)
    t_ours = time.perf_counter() - start
    err_ours = _pose_errors(ours.poses, gt)
    start = time.perf_counter()
    o3d_poses, o3d_edges, o3d_seconds, _ = open3d_multiway(clouds, voxel)
    t_o3d = time.perf_counter() - start
    err_o3d = _pose_errors(o3d_poses, gt)
    ref = register_many(clouds, voxel, map_fn=gt_icp_map(gt))
    err_ref = _pose_errors(ref.poses, gt)
    reference = {(e.i, e.j): e.transformation if e.kept else np.linalg.inv(gt[e.i]) @ gt[e.j] for e in ref.edges}
    summary = [_row(scene, "qreg3d register_many", err_ours,
                    [(e.i, e.j, e.transformation, e.kept) for e in ours.edges], reference, voxel,
                    [e.seconds for e in ours.edges], t_ours, unit),
               _row(scene, "Open3D multiway tutorial", err_o3d,
                    [(i, j, T, True) for (i, j), T in o3d_edges.items()], reference, voxel, o3d_seconds, t_o3d,
                    unit)]
    summary[0].append(f"{t_ours / t_o3d:.2f}")  # total time over Open3D's, same run
    summary[1].append("1.00")
    per_scan = [[scene, name, _fmt(a[0]), _fmt(a[1], *unit), _fmt(b[0]), _fmt(b[1], *unit), _fmt(c[0]),
                 _fmt(c[1], *unit)] for name, a, b, c in zip(names, err_ours, err_o3d, err_ref)]
    go_poses, t_go = open3d_on_our_edges(ours, voxel)
    err_go = _pose_errors(go_poses, gt)
    worst = [(np.nanmax([e[0] for e in err]), np.nanmax([e[1] for e in err])) for err in (err_ours, err_go)]
    optimiser = [scene, len(ours.kept_edges), _fmt(worst[0][0]), _fmt(worst[0][1], *unit),
                 f"{ours.timings['graph'] * 1000:.1f}", _fmt(worst[1][0]), _fmt(worst[1][1], *unit),
                 f"{t_go * 1000:.1f}"]
    icp_rows = [[scene, *r] for r in icp_side_by_side(clouds, gt, [(e.i, e.j) for e in ours.kept_edges][:3], voxel)]
    return summary, per_scan, optimiser, icp_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated: " + ", ".join(SCENES))
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_multiway.md")))
    args = ap.parse_args(argv)
    summary, per_scan, optimiser, icp_rows = [], [], [], []
    for scene in args.scenes.split(","):
        s, p, o, i = run_scene(scene)
        summary += s
        per_scan += p
        optimiser.append(o)
        icp_rows += i
        print(f"{scene}: done", flush=True)
    text = "\n\n".join([
        "# Multiway registration: qreg3d register_many vs Open3D's multiway tutorial (same run)\n\n"
        "Command: `python benchmarks/multiway.py`.  Errors of each scan's absolute pose (scan -> frame of scan 0) "
        "against GT; translation in mm (bunny) or cm.  Edges: every pair; an edge is correct within 2 deg and 1 "
        "voxel of the ICP-from-GT edge (GT where that finds no overlap).  Open3D's edges all enter its graph (its "
        "line process weighs them).  qreg3d's s / edge leaves out each scan's once-only work (`prepare_scan`: its "
        "front end and ICP cloud), which its total includes; Open3D's edges redo both scans' FPFH each.  Seconds: "
        "wall clock on a shared 2-core machine (noisy).",
        markdown_table(["scene", "pipeline", "max rot err (deg)", "max trans err", "unregistered",
                        "correct edges kept", "wrong edges rejected", "s / edge (median)", "total s",
                        "total / Open3D's"], summary),
        "## Per scan\n\n\"ICP from GT\": the same graph with every edge's ICP started from the GT pose instead of "
        "Q-REG's, i.e. the error of the data's own best alignment against the GT file (nonzero where GT is off).",
        markdown_table(["scene", "scan", "qreg3d rot (deg)", "qreg3d trans", "Open3D rot (deg)", "Open3D trans",
                        "ICP from GT rot (deg)", "ICP from GT trans"], per_scan),
        "## Optimiser alone: qreg3d's kept edges through scipy least_squares vs Open3D global_optimization",
        markdown_table(["scene", "kept edges", "scipy max rot (deg)", "scipy max trans", "scipy ms",
                        "Open3D max rot (deg)", "Open3D max trans", "Open3D ms"], optimiser),
        "## ICP alone: ours (numpy, deterministic) vs Open3D registration_icp, same clouds, schedule and start",
        markdown_table(["scene", "edge", "source points", "ours s", "Open3D s", "rot difference (deg)",
                        "trans difference (scene units)"], icp_rows)])
    print(text)
    Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
