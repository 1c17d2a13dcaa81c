"""register_many's per-scan front end, measured: ``register_clouds`` on raw scans (each call downsamples and
describes both) vs on :func:`qreg3d.frontend.clouds.prepare_cloud` scans, alternated in one process on redkitchen
pairs; asserts the same pose and confidence bit for bit.  Prints the front end's and the call's seconds.

    python benchmarks/multiway_prepared.py [--repeats 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from multiway import SCENES, load_scene

from qreg3d import register_clouds
from qreg3d.core import kernels
from qreg3d.frontend.clouds import prepare_cloud

__all__ = ["main"]

PAIRS = [(0, 1), (1, 2), (2, 5), (3, 4)]  # frag0-4, frag4-5, frag5-21, frag6-7


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    kernels.warmup()
    voxel = SCENES["redkitchen"]
    names, clouds, _ = load_scene("redkitchen")
    start = time.perf_counter()
    prepared = [prepare_cloud(c, voxel) for c in clouds]
    print(f"prepare_cloud, {len(clouds)} scans: {time.perf_counter() - start:.1f} s")
    front = {"raw": [], "prepared": []}
    for i, j in PAIRS:
        for _ in range(args.repeats):
            a = register_clouds(clouds[j], clouds[i], voxel_size=voxel)
            b = register_clouds(prepared[j], prepared[i], voxel_size=voxel)
            assert a.transformation.tobytes() == b.transformation.tobytes() and a.confidence == b.confidence
            front["raw"].append(a.timings["features"])
            front["prepared"].append(b.timings["features"])
            print(f"{names[i]}-{names[j]}: front end {a.timings['features']:.2f} s raw, {b.timings['features']:.2f} s "
                  f"prepared; register_clouds {a.timings['total']:.2f} s vs {b.timings['total']:.2f} s", flush=True)
    print(f"median front end per edge: raw {np.median(front['raw']):.2f} s, prepared "
          f"{np.median(front['prepared']):.2f} s (same poses bit for bit)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
