"""Redkitchen edge by edge: is 3DMatch's gt.log off the data's best alignment, or is register_many's graph error
made somewhere else?  For every fragment pair (j -> i), on the clouds ICP uses (voxel / 4):

* overlap at the GT pose: fitness (share of source points with a target point within ``--radius``) and RMSE of
  those distances;
* ICP started from GT, ours (``qreg3d.icp.icp``) and Open3D's ``registration_icp`` point-to-plane, the schedule
  of register_many (1, 1/2, 1/4 voxel): how far each lands from GT (deg, cm), and the overlap there;
* register_many's own edge (Q-REG + ICP; kept or not) and the relative pose of its solved graph, against GT.

    python benchmarks/multiway_gt_edges.py [--radius 0.0125] [--out benchmarks/results_multiway_gt_edges.md]
"""
from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from _common import markdown_table, require_data, rotation_error_deg
from multiway import SCENES, load_scene
from scipy.spatial import cKDTree

from qreg3d.data.threedmatch import read_gt_log
from qreg3d.geometry import transform_points
from qreg3d.icp import icp, point_normals
from qreg3d.multiway import ICP_SCHEDULE, register_many
from qreg3d.preprocess import voxel_downsample

__all__ = ["main"]


def _overlap(src, tree, T, radius):
    """(fitness, RMSE) of ``src`` moved by T against the target's kd-tree, within ``radius``."""
    d = tree.query(transform_points(T, src), distance_upper_bound=radius, workers=-1)[0]
    d = d[d < radius]
    return len(d) / len(src), float(np.sqrt(np.mean(d**2))) if len(d) else np.nan


def _off(T, G):
    """'rot deg / trans cm' of T against G."""
    return f"{rotation_error_deg(T[:3, :3], G[:3, :3]):.2f} / {100 * np.linalg.norm(T[:3, 3] - G[:3, 3]):.1f}"


def _icps(src, tgt, normals, G, voxel):
    """(ours, Open3D's) ICP from G with register_many's schedule."""
    import open3d as o3d

    reg, T, U = o3d.pipelines.registration, G, G
    for f in ICP_SCHEDULE:
        T = icp(src, tgt, T, max_distance=f * voxel, target_normals=normals).transformation
    ps, pt = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c)) for c in (src, tgt))
    pt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    for f in ICP_SCHEDULE:
        U = reg.registration_icp(ps, pt, f * voxel, U, reg.TransformationEstimationPointToPlane()).transformation
    return T, U


def _cycles(edges, names):
    """Rows (triangle, closure 'deg / cm') of the triangles of ``edges`` {(i, j): (T j -> i, fitness)} whose three
    edges have fitness >= 0.05."""
    ok = {k: T for k, (T, fit) in edges.items() if fit >= 0.05}
    rows = []
    for a, b, c in itertools.combinations(sorted({x for k in ok for x in k}), 3):
        if (a, b) in ok and (b, c) in ok and (a, c) in ok:
            D = np.linalg.solve(ok[a, c], ok[a, b] @ ok[b, c])
            rows.append([f"{names[a]}-{names[b]}-{names[c]}", _off(D, np.eye(4))])
    return rows


def _benchmarks(names):
    """(i, j) -> "3DMatch" / "3DLoMatch" / "both" for the pairs with a gt.log entry, by fragment id."""
    root, out = require_data("3dmatch"), {}
    for bench in ("3DMatch", "3DLoMatch"):
        for key in read_gt_log(root / "benchmarks" / bench / "7-scenes-redkitchen" / "gt.log"):
            out[key] = "both" if key in out else bench
    ids = [int(n[4:]) for n in names]
    return {(a, b): out.get((ids[a], ids[b]), "-") for a, b in itertools.combinations(range(len(ids)), 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius", type=float, default=0.0125, help="overlap radius (default: the finest ICP cut-off)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_multiway_gt_edges.md")))
    args = ap.parse_args(argv)
    voxel = SCENES["redkitchen"]
    names, clouds, gt = load_scene("redkitchen")
    res = register_many(clouds, voxel)
    edges = {(e.i, e.j): e for e in res.edges}
    fine = [voxel_downsample(c, voxel / 4) for c in clouds]
    trees, normals = [cKDTree(f) for f in fine], [point_normals(f) for f in fine]
    rows, from_gt = [], {}
    for (i, j), bench in _benchmarks(names).items():
        G = np.linalg.inv(gt[i]) @ gt[j]
        T, U = _icps(fine[j], fine[i], normals[i], G, voxel)
        fit = [_overlap(fine[j], trees[i], X, args.radius) for X in (G, T)]
        from_gt[i, j] = T, fit[1][0]
        e, P = edges[i, j], res.poses
        graph = "-" if P[i] is None or P[j] is None else np.linalg.solve(P[i], P[j])
        shift = np.linalg.norm(transform_points(T, fine[j]) - transform_points(G, fine[j]), axis=1)
        rows.append([f"{names[i]}-{names[j]}", bench, f"{fit[0][0]:.3f} / {100 * fit[0][1]:.2f}",
                     f"{_off(T, G)} / {100 * np.sqrt(np.mean(shift**2)):.1f}",
                     f"{fit[1][0]:.3f} / {100 * fit[1][1]:.2f}", _off(U, G), _off(T, U),
                     f"{'kept' if e.kept else 'rejected'} {_off(e.transformation, G)}",
                     "-" if isinstance(graph, str) else _off(graph, G),
                     "-" if isinstance(graph, str) else "{:.3f} / {:.2f}".format(
                         *np.multiply(_overlap(fine[j], trees[i], graph, args.radius), (1, 100)))])
    cycles = _cycles(from_gt, names)
    text = "\n\n".join([
        "# Redkitchen edge by edge: ICP from GT, ours and Open3D's, and register_many's edges (same run)\n\n"
        f"Command: `python benchmarks/multiway_gt_edges.py`.  Clouds at voxel / 4 = {voxel / 4:g} m; overlap = "
        f"fitness / RMSE (cm) within {args.radius:g} m; deviations `deg / cm` from the gt.log pose (j -> i; its 3x3 block made a rotation, "
        "`multiway.rigid`).",
        markdown_table(["pair", "gt.log", "overlap at GT", "our ICP from GT (deg / cm / RMS point shift cm)",
                        "overlap there", "Open3D ICP from GT",
                        "ours vs Open3D", "register_many edge", "solved graph (rel.)", "overlap at graph"], rows),
        "## Do the ICP-from-GT edges agree with each other?\n\nEvery triangle of pairs whose ICP from GT finds "
        "overlap there (fitness >= 0.05): the motion `T_ac^-1 T_ab T_bc` around it (the GT edges close exactly: "
        "they come from one pose per fragment).",
        markdown_table(["triangle", "closure (deg / cm)"], cycles)])
    print(text)
    Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
