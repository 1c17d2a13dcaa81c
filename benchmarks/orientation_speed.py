"""``descriptors.orient_normals_by_curvature`` against the previous implementation (the (N, k, 3) offsets summed over
the middle axis), on the keypoint clouds of the shared raw scans: the same signs, and the time (docs/speed-frontend.md).

    python benchmarks/orientation_speed.py

Clouds: both clouds of the 19 3DMatch pairs at 5 cm (radius 3 voxels, ``register_clouds``; 6 voxels, the learned
matcher's inputs), the 3 KITTI pairs at 0.3 m (3 voxels) and the 4 bunny pairs at 4 mm (3 and 6 voxels), normals
from Open3D as ``descriptors.fpfh`` estimates them.  Times: sums over the clouds, fastest of 3.
"""
from __future__ import annotations

import time

import numpy as np
from _common import markdown_table, require_data
from scipy.spatial import cKDTree

from qreg3d.data import DATASETS
from qreg3d.data.threedmatch import load_fragment_pairs
from qreg3d.frontend.descriptors import feature_points, orient_normals_by_curvature


def previous(points, normals, radius, max_neighbours=128):
    """The implementation before session 6: sign of the summed (N, k, 3) offsets."""
    d, idx = cKDTree(points).query(points, k=min(max_neighbours, len(points)), distance_upper_bound=radius,
                                   workers=-1)
    found = np.isfinite(d)
    offsets = np.where(found[..., None], points[np.minimum(idx, len(points) - 1)] - points[:, None], 0.0)
    side = np.einsum("ij,ij->i", offsets.sum(1), normals)
    return normals * np.where(side < 0, -1.0, 1.0)[:, None]


def open3d_normals(points, voxel):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    return np.asarray(pcd.normals)


def fastest(fn, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main():
    sets = [("3DMatch fragments, 5 cm", load_fragment_pairs(require_data("3dmatch"), voxel_size=None), 0.05, (3, 6)),
            ("KITTI scans, 0.3 m", DATASETS["kitti"](require_data("kitti"), voxel_size=0), 0.3, (3,)),
            ("bunny scans, 4 mm", DATASETS["bunny"](require_data("stanford_bunny")), 0.004, (3, 6))]
    rows = []
    for label, pairs, voxel, radii in sets:
        clouds = [c for p in pairs for c in feature_points(p.source, p.target, voxel, 10, "FPFH")]
        normals = [open3d_normals(c, voxel) for c in clouds]
        for r in radii:
            t_old = t_new = 0.0
            differ = 0
            for c, n in zip(clouds, normals):
                a, old = fastest(lambda: previous(c, n, r * voxel))
                b, new = fastest(lambda: orient_normals_by_curvature(c, n, r * voxel))
                t_old, t_new = t_old + a, t_new + b
                differ += int((old != new).any(axis=1).sum())
            rows.append([label, f"{r} voxels", len(clouds), sum(map(len, clouds)), differ,
                         f"{1000 * t_old / len(clouds):.1f}", f"{1000 * t_new / len(clouds):.1f}",
                         f"{t_old / t_new:.1f}x"])
    print(markdown_table(["clouds", "radius", "clouds", "points", "rows whose sign differs", "previous ms per cloud",
                          "now ms per cloud", "speed-up"], rows))


if __name__ == "__main__":
    main()
