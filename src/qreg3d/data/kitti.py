"""KITTI odometry: Velodyne scans, poses, calibration, the standard test pairs and GeoTransformer metadata.

Conventions (see ``shared/data/README.md``):

* a poses file holds one 3x4 row-major pose per line (12 numbers; a 13-number variant has a leading
  timestamp, as in ``poses_kitti_gt``). P_k maps camera-0 coordinates of frame k into the camera-0 frame
  of frame 0.
* ``Tr`` (calib.txt ``Tr:`` line) maps Velodyne into camera-0 coordinates.
* The transform mapping scan j (source) into scan i's Velodyne frame (target) is
  ``T(j -> i) = inv(Tr) @ inv(P_i) @ P_j @ Tr``.

Every loader yields :class:`~qreg3d.data.pairs.BenchPair` with ``source`` = scan j, ``target`` = scan i.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..checks import one_of, string
from .files import (first_dir, first_file, layout_loader, load_cloud, read_metadata, resolve_voxel,
                    warn_skipped)
from .io import PointCloudIOError, read_text, small_array
from .pairs import BenchPair

__all__ = ["read_kitti_poses", "read_kitti_calib", "relative_transform", "select_test_pairs",
           "load_kitti_scans", "load_kitti_odometry", "load_kitti_metadata", "read_kitti_metadata", "load_kitti",
           "detect_layout", "LAYOUTS", "TEST_SEQUENCES", "DEFAULT_VOXEL"]

DEFAULT_VOXEL = 0.3
TEST_SEQUENCES = (8, 9, 10)
# FCGF drops this test pair (its GT is wrong); the GeoTransformer / Predator test lists do too.
FCGF_EXCLUDED = {(8, 15, 58)}


def read_kitti_poses(path) -> np.ndarray:
    """KITTI poses file -> (N, 4, 4) float64. 12 numbers per line, or 13 with a leading timestamp."""
    path = Path(path)
    rows = [ln.split() for ln in read_text(path).splitlines() if ln.strip() and not ln.startswith("#")]
    if not rows:
        raise PointCloudIOError(f"{path}: empty poses file")
    ncols = len(rows[0])
    if ncols not in (12, 13) or any(len(r) != ncols for r in rows):
        raise PointCloudIOError(f"{path}: expected 12 (or 13 with a timestamp) numbers on every line")
    try:
        vals = np.array(rows, dtype=np.float64)[:, ncols - 12:]
    except ValueError:
        raise PointCloudIOError(f"{path}: non-numeric value in poses file") from None
    poses = np.tile(np.eye(4), (len(vals), 1, 1))
    poses[:, :3, :] = vals.reshape(-1, 3, 4)
    return poses


def read_kitti_calib(path, key: str = "Tr") -> np.ndarray:
    """Velodyne -> camera-0 transform (4, 4) from a KITTI ``calib.txt`` (``Tr:`` line; ``Tr_velo_to_cam:`` is
    accepted too) or a file holding only that line (``calib_00_Tr.txt``) or just its 12 numbers."""
    path = Path(path)
    lines = [ln.strip() for ln in read_text(path).splitlines() if ln.strip()]
    vals = None
    for ln in lines:
        name, sep, rest = ln.partition(":")
        if sep and name.strip() in (key, "Tr_velo_to_cam", "Tr_velo_cam"):
            vals = rest.split()
            break
    if vals is None and len(lines) == 1 and ":" not in lines[0]:
        vals = lines[0].split()
    if vals is None:
        raise PointCloudIOError(f"{path}: no '{key}:' line")
    try:
        arr = np.array(vals, dtype=np.float64)
    except ValueError:
        raise PointCloudIOError(f"{path}: non-numeric value in '{key}:' line") from None
    if arr.size != 12:
        raise PointCloudIOError(f"{path}: '{key}:' line has {arr.size} numbers, expected 12")
    T = np.eye(4)
    T[:3, :] = arr.reshape(3, 4)
    return T


def relative_transform(P_i, P_j, Tr) -> np.ndarray:
    """(4, 4) mapping Velodyne scan j into scan i: inv(Tr) @ inv(P_i) @ P_j @ Tr."""
    P_i, P_j, Tr = (np.asarray(a, dtype=np.float64) for a in (P_i, P_j, Tr))
    return np.linalg.inv(Tr) @ np.linalg.inv(P_i) @ P_j @ Tr


def select_test_pairs(poses, min_distance: float = 10.0, rule: str = "fcgf", window: int = 100):
    """Frame pairs (i, j), i < j, of the standard KITTI registration protocol, from camera positions.

    rule "fcgf" (default) is what FCGF's ``KITTIPairDataset`` code does, and it reproduces the GeoTransformer /
    Predator test list (``geotransformer_metadata/test.pkl``) exactly, apart from the one excluded pair
    (8, 15, 58). Start at frame 0. Look for the first frame k in ``[cur, cur + window)`` whose distance from cur
    is > min_distance. Pair cur with k - 1, the last frame *before* the 10 m mark, so pairs are a bit under 10 m
    apart (8.8-9.9 m on seq 08). Then continue from k.
    If no frame in the window is that far, go on from cur + 1.

    rule "strict" is the literal wording "frames at least 10 m apart": pair cur with the first frame j whose
    distance is >= min_distance, then chain on from j (consecutive chosen frames). If none is found within
    the window, try cur + 1.

    poses: (N, 4, 4) or (N, 3, 4) camera poses (only the translations are used).
    """
    pos = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    n, pairs, cur = len(pos), [], 0
    one_of("rule", rule, ("fcgf", "strict"))
    while cur < n:
        d = np.linalg.norm(pos[cur:cur + window] - pos[cur], axis=1)
        far = np.flatnonzero(d > min_distance if rule == "fcgf" else d >= min_distance)
        if len(far) == 0:
            cur += 1
            continue
        if rule == "fcgf":
            nxt = cur + int(far[0]) - 1
            pairs.append((cur, nxt))
            cur = nxt + 1
        else:
            nxt = cur + int(far[0])
            pairs.append((cur, nxt))
            cur = nxt
    return pairs


def _pair(seq, i, j, src, tgt, T, info) -> BenchPair:
    info = {"seq": int(seq), "frames": (int(i), int(j)), "distance": float(np.linalg.norm(T[:3, 3])), **info}
    return BenchPair("kitti", f"{int(seq):02d}", f"{int(seq):02d}/{int(i)}-{int(j)}", src, tgt, T, info)


def load_kitti_scans(root, *, voxel_size=None, limit=None, pairs=((0, 1), (0, 3), (1, 3)), poses=None,
                     calib=None) -> list[BenchPair]:
    """A folder of sequence-00 scans ``<frame>.bin`` with their own ``poses.txt`` and calibration, e.g. the three
    real scans of ``shared/data/kitti/seq00_scans`` (frames 0, 1, 3).

    root: the ``kitti`` folder or ``seq00_scans`` itself. GT from ``seq00_scans/poses.txt`` (the README shows the
    official GT is off by decimetres for these first frames) and ``calib_00_Tr.txt``; pairs (i, j) map scan j
    into scan i.
    """
    root = Path(root)
    scans = root / "seq00_scans" if (root / "seq00_scans").is_dir() else root
    poses_path = first_file(poses, scans / "poses.txt")
    calib_path = first_file(calib, scans / "calib.txt", scans.parent / "calib_00_Tr.txt", scans / "calib_00_Tr.txt")
    if poses_path is None or calib_path is None:
        raise PointCloudIOError(f"{scans}: needs poses.txt and calib.txt / ../calib_00_Tr.txt")
    P, Tr = read_kitti_poses(poses_path), read_kitti_calib(calib_path)
    voxel = resolve_voxel(voxel_size, DEFAULT_VOXEL)
    cache, out = {}, []
    for i, j in pairs[:limit]:
        for k in (i, j):
            if k not in cache:
                cache[k] = load_cloud(scans / f"{k:06d}.bin", voxel)
        out.append(_pair(0, i, j, cache[j], cache[i], relative_transform(P[i], P[j], Tr),
                         {"poses": str(poses_path.name)}))
    return out


def _seq_dir(root: Path, seq: int) -> Path:
    return first_dir(root / "sequences" / f"{seq:02d}", root / "dataset" / "sequences" / f"{seq:02d}",
                     root / f"{seq:02d}") or root / "sequences" / f"{seq:02d}"


def _poses_file(root: Path, seq: int, seq_dir: Path, poses_dir=None):
    name = f"{seq:02d}.txt"
    cands = [Path(poses_dir) / name] if poses_dir is not None else []
    cands += [root / "poses" / name, root / "dataset" / "poses" / name, root / "poses_kitti_gt" / name,
              seq_dir / "poses.txt"]
    return first_file(*cands)


def load_kitti_odometry(root, *, sequences=TEST_SEQUENCES, voxel_size=None, limit=None, rule="fcgf",
                        min_distance=10.0, poses_dir=None, calib=None) -> list[BenchPair]:
    """KITTI odometry layout: ``<root>/sequences/<seq>/velodyne/<frame>.bin`` + ``calib.txt``, poses in
    ``<root>/poses/<seq>.txt`` (or ``poses_dir``; 12- or 13-column). Pairs chosen by :func:`select_test_pairs`.

    The FCGF pair (8, 15, 58) is dropped. GT is computed from the poses and is *not* ICP-refined, unlike
    FCGF / GeoTransformer's stored transforms. Missing scans are skipped with one warning giving the count.
    """
    root, voxel = Path(root), resolve_voxel(voxel_size, DEFAULT_VOXEL)
    out, missing, total = [], 0, 0
    for seq in sequences:
        sdir = _seq_dir(root, int(seq))
        ppath = _poses_file(root, int(seq), sdir, poses_dir)
        cpath = first_file(calib, sdir / "calib.txt", root / f"calib_{int(seq):02d}_Tr.txt")
        if ppath is None or cpath is None:
            continue
        P, Tr = read_kitti_poses(ppath), read_kitti_calib(cpath)
        cache = {}
        for i, j in select_test_pairs(P, min_distance, rule):
            if limit is not None and len(out) >= limit:
                break
            if rule == "fcgf" and (int(seq), i, j) in FCGF_EXCLUDED:
                continue
            total += 1
            files = {k: first_file(sdir / "velodyne" / f"{k:06d}.bin", sdir / f"{k:06d}.bin") for k in (i, j)}
            if any(f is None for f in files.values()):
                missing += 1
                continue
            for k, f in files.items():
                if k not in cache:
                    cache[k] = load_cloud(f, voxel)
            out.append(_pair(seq, i, j, cache[j], cache[i], relative_transform(P[i], P[j], Tr), {"rule": rule}))
            cache = {k: v for k, v in cache.items() if k >= j}  # pairs move forward: free older scans
    warn_skipped(missing, total, root, "KITTI pairs whose scan files are missing")
    return out


def _metadata_file(root: Path, split: str):
    return first_file(root / "metadata" / f"{split}.pkl", root / "geotransformer_metadata" / f"{split}.pkl",
                       root / f"{split}.pkl")


def read_kitti_metadata(path) -> list[dict]:
    """GeoTransformer KITTI metadata pickle -> list of dicts seq_id, frame0, frame1 (int), pcd0, pcd1 (str),
    transform ((4, 4) float64, frame1 into frame0). Pickled content is restricted to numpy arrays and plain
    data (:mod:`qreg3d.data.safe_pickle`); a malformed entry raises PointCloudIOError naming it."""
    def parse(meta, rows):
        if not isinstance(meta, (list, tuple)):
            raise TypeError(f"expected a list of dicts, got {type(meta).__name__}")
        for r in meta:
            T = small_array(r["transform"], (4, 4))
            rows.append({"seq_id": int(r["seq_id"]), "frame0": int(r["frame0"]), "frame1": int(r["frame1"]),
                         "pcd0": string(r["pcd0"], "pcd0"), "pcd1": string(r["pcd1"], "pcd1"), "transform": T})

    return read_metadata(Path(path), parse)


def load_kitti_metadata(root, *, split="test", voxel_size=None, limit=None, metadata=None) -> list[BenchPair]:
    """GeoTransformer layout: ``<root>/metadata/<split>.pkl`` (list of dicts seq_id, frame0, frame1, transform,
    pcd0, pcd1; ``transform`` maps frame1 (source) into frame0 (target)) and the clouds at ``<root>/<pcd>`` or
    ``<root>/data/<pcd>`` (.npy, .bin, ...). Pairs with missing clouds are skipped with one warning.
    """
    root = Path(root)
    path = Path(metadata) if metadata is not None else _metadata_file(root, split)
    if path is None or not path.is_file():
        raise PointCloudIOError(f"{root}: no metadata/{split}.pkl")
    rows = read_kitti_metadata(path)
    voxel, cache, out, missing, seen = resolve_voxel(voxel_size, DEFAULT_VOXEL), {}, [], 0, 0

    def find(rel):
        return first_file(root / rel, root / "data" / rel)

    for r in rows:
        if limit is not None and len(out) >= limit:
            break
        seen += 1
        tgt, src = find(r["pcd0"]), find(r["pcd1"])
        if tgt is None or src is None:
            missing += 1
            continue
        for f in (tgt, src):
            if f not in cache:
                cache[f] = load_cloud(f, voxel)
        out.append(_pair(r["seq_id"], r["frame0"], r["frame1"], cache[src], cache[tgt], r["transform"],
                         {"split": split}))
    warn_skipped(missing, seen, path, "KITTI pairs whose cloud files are missing")
    return out


LAYOUTS = {"scans": load_kitti_scans, "metadata": load_kitti_metadata, "odometry": load_kitti_odometry}
_LAYOUT_ALIASES = {"samples": "scans"}  # the name before the rename (docs/data.md)


def detect_layout(root) -> str:
    """"scans" (seq00_scans, or scans next to their poses.txt), "metadata" (metadata/test.pkl with at least one
    cloud folder) or "odometry"."""
    root = Path(root)
    if (root / "seq00_scans").is_dir() or ((root / "poses.txt").is_file() and (root / "000000.bin").is_file()):
        return "scans"
    meta = _metadata_file(root, "test")
    if meta is not None and ((root / "downsampled").is_dir() or (root / "data").is_dir()):
        return "metadata"
    return "odometry"


def load_kitti(root, *, voxel_size=None, limit=None, seed=0, layout="auto", **options) -> list[BenchPair]:
    """KITTI pairs from whichever layout ``root`` holds (:func:`detect_layout`).

    voxel_size: None = 0.3 m, 0 = keep every point.  seed: unused.  layout: "auto" or a key of :data:`LAYOUTS`
    ("samples" is accepted for "scans").  options go to the layout's loader.
    """
    del seed
    if root is None:
        raise ValueError("KITTI needs a root folder")
    load = layout_loader(root, layout, LAYOUTS, detect_layout, _LAYOUT_ALIASES)
    return load(root, voxel_size=voxel_size, limit=limit, **options)
