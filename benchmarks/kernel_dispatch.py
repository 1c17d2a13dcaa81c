"""The part-2 kernels of issue 21 on and off in one process: the same inputs registered with the compiled kernels
and with their numpy references dispatched instead (docs/speed.md, "Issue 21, part 2").

    python benchmarks/kernel_dispatch.py [--pairs 2] [--repeat 3]

Inputs: peers_speed.py's (a) K = 5000 at 5 %, (b) FPFH 5 cm and (c) LiDAR FPFH cases, plus K = 5000 at 0.2 %
(the two-point step) on the first 3DMatch pair.  Per case, the fastest of ``--repeat`` interleaved runs: process
CPU ms of the whole ``register`` call (a loaded machine inflates wall time, not CPU), the LO / trust / two-point
stages' wall ms, and the largest change of any entry of the 4x4 pose.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import peers_speed
from _common import markdown_table, require_data

import qreg3d
from qreg3d.core import kernels, refine, scoring, surface
from qreg3d.data.synthetic import correspondences_from_ground_truth
from qreg3d.data.threedmatch import load_fragment_pairs

COMPILED = {name: getattr(kernels, name) for name in ("point_to_plane_step", "pca_normals", "pose_residuals",
                                                      "anchored_refinement")}


def _reference_residuals(R, t, p, q, _memo={}):
    if _memo.get("key") != (id(p), id(q)):  # built once per set of matches, as _refit_shrinking did
        _memo.update(key=(id(p), id(q)), f=scoring.PoseResiduals(p, q))
    return _memo["f"](R, t)


REFERENCE = {
    "point_to_plane_step": refine.point_to_plane_step,
    "pca_normals": lambda cloud, idx: np.asarray(surface.pca_frames(cloud[idx], None).normals),
    "pose_residuals": _reference_residuals,
    "anchored_refinement": lambda R, a, p, q, n_p, n_q, tau, w, angles, _cos: refine.anchored_refinement(
        R, a, p, q, n_p, n_q, tau, w, angles),
}


def cases(num_pairs):
    for setting, _, name, kw, _ in peers_speed.cases(num_pairs):
        if "voxel" not in kw:
            yield setting, name, kw
    pr = load_fragment_pairs(require_data("3dmatch"), voxel_size=0.025)[0]
    c, _ = correspondences_from_ground_truth(pr.source, pr.target, pr.transformation, 5000, 0.002, seed=0,
                                             match_radius=0.025)
    yield "K=5000, 0.2 %", pr.name, dict(source=pr.source, target=pr.target, correspondences=c, seed=0,
                                         inlier_threshold=0.075)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2, help="3DMatch pairs (LiDAR: all shared scans)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows, warm = [], False
    for setting, name, kw in cases(args.pairs):
        if not warm:
            qreg3d.register(**kw)  # numba's import and cache load, outside every timing
            warm = True
        best, pose = {}, {}
        for _ in range(args.repeat):
            for compiled in (False, True):
                for fn, impl in (COMPILED if compiled else REFERENCE).items():
                    setattr(kernels, fn, impl)
                c0 = time.process_time()
                res = qreg3d.register(**kw)
                cpu = time.process_time() - c0
                b = best.setdefault(compiled, {})
                for k, v in dict(res.timings, cpu=cpu).items():
                    b[k] = min(b.get(k, np.inf), 1000 * v)
                pose[compiled] = res.transformation
        a, b = best[False], best[True]
        cell = lambda k: f"{a[k]:.0f} -> {b[k]:.0f}" if k in a and k in b else "-"  # noqa: E731
        rows.append([setting, name, cell("cpu"), cell("local_optimisation"), cell("trust"), cell("two_point"),
                     f"{np.abs(pose[False] - pose[True]).max():.1e}"])
    print(markdown_table(["setting", "pair", "CPU ms reference -> kernels", "LO ms", "trust ms", "two-point ms",
                          "max pose change"], rows))


if __name__ == "__main__":
    main()
