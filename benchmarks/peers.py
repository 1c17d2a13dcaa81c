"""Raw scans -> pose: qreg's ``register_clouds`` against the peers' own end-to-end pipelines (Open3D's FPFH
feature-matching RANSAC, KISS-Matcher), in one run of the harness per dataset (``qreg3d bench --correspondences
raw``, see docs/bench.md).

    python benchmarks/peers.py [--pairs N] [--methods qreg,open3d-feature-ransac,kiss-matcher]

Each method gets the same clouds and the same voxel: the 19 3DMatch / 3DLoMatch pairs of shared/data/3dmatch with
the fragments as stored (``--voxel-size 0``) at 5 cm, the 3 KITTI pairs of shared/data/kitti (raw Velodyne
scans) at 0.3 m, and the 4 Stanford bunny pairs (scans at the loader's 2 mm) at 4 mm.  qreg:
``qreg3d.register_clouds(source, target, voxel_size=v, seed=i)``; Open3D: its global-registration tutorial at
voxel v (estimators/open3d_feature_ransac.py); KISS-Matcher: ``KISSMatcher(KISSMatcherConfig(v)).estimate(source,
target)`` (its estimator's ``register_clouds``; it refuses voxels below 5 mm, so it fails every bunny pair).  RR:
3DMatch and bunny GT-correspondence RMSE < 0.2 m / 7.5 mm (protocol 3dmatch-rmse); KITTI RRE < 5 deg and
RTE < 2 m (protocol kitti).  Time: median wall time of the whole call.  The same as three commands:

    qreg3d bench --dataset 3dmatch-all --root ../shared/data/3dmatch --voxel-size 0 --correspondences raw \
        --feature-voxel 0.05 --methods qreg,open3d-feature-ransac,kiss-matcher --out bench_raw_3dmatch
    qreg3d bench --dataset kitti --root ../shared/data/kitti --voxel-size 0 --correspondences raw \
        --feature-voxel 0.3 --methods qreg,open3d-feature-ransac,kiss-matcher --out bench_raw_kitti
    qreg3d bench --dataset bunny --root ../shared/data/stanford_bunny --correspondences raw \
        --feature-voxel 0.004 --methods qreg,open3d-feature-ransac,kiss-matcher --out bench_raw_bunny

Peers on given correspondences: ``python benchmarks/real_pairs.py --methods qreg,open3d-ransac-50k,...``;
configuration and why: docs/peers.md.
"""
from __future__ import annotations

import argparse
import tempfile

from _common import markdown_table, require_data

from qreg3d.lab.bench import BenchConfig, benchmark

SETTINGS = (  # label, dataset, data folder, cloud voxel (0: as stored, None: the loader's), feature voxel
    ("3DMatch raw fragments, 5 cm", "3dmatch-all", "3dmatch", 0, 0.05),
    ("KITTI raw scans, 0.3 m", "kitti", "kitti", 0, 0.3),
    ("bunny scans (2 mm), 4 mm", "bunny", "stanford_bunny", None, 0.004),
)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs of each dataset")
    ap.add_argument("--methods", default="qreg,open3d-feature-ransac,kiss-matcher")
    args = ap.parse_args()
    rows = []
    for label, dataset, folder, cloud_voxel, voxel in SETTINGS:
        with tempfile.TemporaryDirectory() as out:
            cfg = BenchConfig(dataset=dataset, root=str(require_data(folder)), methods=args.methods.split(","),
                              correspondences="raw", voxel_size=cloud_voxel, feature_voxel=voxel, limit=args.pairs,
                              pictures=0, out=out)
            res = benchmark(cfg, echo=False)
        for m, s in res.summaries.items():
            f = lambda v, scale=1: "-" if v is None or v != v else f"{scale * v:.2f}"  # noqa: E731
            rows.append([label, m, s["n_pairs"], f"{s['rr']:.1f}", f(s["rre"]), f(s["rte"], 100),
                         f"{1000 * s['median_time']:.0f}"])
    print("Raw scans -> pose (qreg3d bench --correspondences raw), same clouds and voxel for every method; RRE / RTE: "
          "medians (3DMatch, bunny) / means (KITTI) over registered pairs\n")
    print(markdown_table(["input", "method", "pairs", "RR %", "RRE deg", "RTE cm", "time ms (median)"], rows))


if __name__ == "__main__":
    main()
