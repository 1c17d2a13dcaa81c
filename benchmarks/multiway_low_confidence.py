"""Redkitchen's fragment 34, edge by edge: is Q-REG's pose of each of its pairs right although it is not
trusted, and does register_many's ICP reach the data's alignment from it?  For each pair (34 -> i, or i -> 34):
Q-REG's confidence and verdict (``register_clouds`` on the prepared scans, as inside an edge), its pose against
rigid GT and against ICP from GT, and ICP (register_many's schedule) from Q-REG's pose against ICP from GT.

    python benchmarks/multiway_low_confidence.py [--scan frag34] [--out benchmarks/results_multiway_low_confidence.md]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import markdown_table, rotation_error_deg
from multiway import SCENES, load_scene

from qreg3d.api import register_clouds
from qreg3d.icp import icp
from qreg3d.multiway import ICP_SCHEDULE, prepare_scan

__all__ = ["main"]


def _off(T, G):
    """'rot deg / trans cm' of T against G."""
    return f"{rotation_error_deg(T[:3, :3], G[:3, :3]):.2f} / {100 * np.linalg.norm(T[:3, 3] - G[:3, 3]):.1f}"


def _icp(source, target, T, voxel):
    """register_many's ICP schedule from T: (pose, fitness)."""
    for f in ICP_SCHEDULE:
        out = icp(source.fine, target.fine, T, max_distance=f * voxel, target_normals=target.normals)
        T = out.transformation
    return T, out.fitness


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scan", default="frag34")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results_multiway_low_confidence.md")))
    args = ap.parse_args(argv)
    voxel = SCENES["redkitchen"]
    names, clouds, gt = load_scene("redkitchen")
    scans = [prepare_scan((c, voxel, {})) for c in clouds]
    k, rows = names.index(args.scan), []
    for i in (i for i in range(len(names)) if i != k):
        a, b = min(i, k), max(i, k)  # edge (a, b): cloud b -> frame of cloud a, as in register_many
        res = register_clouds(scans[b].front, scans[a].front, voxel_size=voxel)
        G = np.linalg.inv(gt[a]) @ gt[b]
        T_gt, fit_gt = _icp(scans[b], scans[a], G, voxel)
        T_q, fit_q = _icp(scans[b], scans[a], res.transformation, voxel)
        rows.append([f"{names[a]}-{names[b]}", f"{res.confidence:.3f}", "yes" if res.reliable else "no",
                     _off(res.transformation, G), _off(res.transformation, T_gt), _off(T_q, T_gt),
                     f"{fit_q:.3f} / {fit_gt:.3f}", res.message.split(":")[0]])
        print(" | ".join(rows[-1]), flush=True)
    text = "\n\n".join([
        f"# {args.scan}'s edges: Q-REG's pose, its confidence, and ICP from it\n\n"
        "Command: `python benchmarks/multiway_low_confidence.py`.  Poses: rot deg / trans cm; GT made rigid "
        "(multiway.rigid); ICP: register_many's schedule (1, 1/2, 1/4 voxel) on the clouds at voxel / 4; fitness "
        "within the last cut-off (1.25 cm).",
        markdown_table(["pair", "Q-REG confidence", "reliable", "Q-REG vs GT", "Q-REG vs ICP from GT",
                        "ICP from Q-REG vs ICP from GT", "fitness from Q-REG / from GT", "verdict"], rows)])
    Path(args.out).write_text(text + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
