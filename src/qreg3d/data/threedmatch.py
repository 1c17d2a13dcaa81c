"""3DMatch / 3DLoMatch: benchmark ``gt.log`` files and the real fragment pairs of ``shared/data/3dmatch``.

Convention (3DMatch ``gt.log``): the matrix of entry ``i j n`` maps fragment j (source) into the frame
of fragment i (target).
"""
from __future__ import annotations

import dataclasses

import csv
import re
from pathlib import Path

import numpy as np

from ..checks import one_of, string
from .files import (CloudCache, first_file, layout_loader, read_matrix_blocks, read_metadata, resolve_voxel,
                    warn_skipped)
from .io import PointCloudIOError, read_text, small_array
from .pairs import BenchPair

__all__ = ["load_3dmatch_all", "read_gt_log", "read_gt_info", "read_gt_overlap", "read_3dmatch_metadata", "load_fragment_pairs",
           "load_pairs_csv", "load_metadata_pairs", "load_original_pairs", "detect_layout", "load_3dmatch",
           "load_3dlomatch", "BENCHMARKS", "DEFAULT_VOXEL", "LAYOUTS"]

DEFAULT_VOXEL = 0.025
BENCHMARKS = ("3DMatch", "3DLoMatch")
_FRAG_EXTS = (".ply", ".pth", ".npy", ".npz", ".pcd")
_FRAG_RE = re.compile(r"cloud_bin_(\d+)")


def _frag_ids(tok) -> tuple[int, int]:
    return int(tok[0]), int(tok[1])


def read_gt_log(path) -> dict[tuple[int, int], np.ndarray]:
    """Parse a Redwood/3DMatch ``gt.log``: {(i, j): T_ij (4, 4) float64 mapping j into i}.

    Blocks of 5 lines: header ``i j n``, then the 4x4 matrix (:func:`~qreg3d.data.files.read_matrix_blocks`)."""
    return read_matrix_blocks(Path(path), 4, _frag_ids)


def read_gt_info(path) -> dict[tuple[int, int], np.ndarray]:
    """Parse a Redwood/3DMatch ``gt.info``: {(i, j): (6, 6) float64 information matrix of the pair}.

    Same block format as ``gt.log`` (header line ``i j n``), with a 6x6 matrix: blocks of 7 lines.
    """
    return read_matrix_blocks(Path(path), 6, _frag_ids)


def load_fragment_pairs(root, voxel_size: float | None = 0.025, benchmark: str | None = None) -> list[BenchPair]:
    """The pairs indexed by ``root/pairs.csv`` (``root`` = ``shared/data/3dmatch``), GT from ``gt.log``.

    Args:
        root: folder holding pairs.csv, the fragment files and ``benchmarks/``.
        voxel_size: voxel downsampling of both fragments (Predator / GeoTransformer use 2.5 cm); None keeps all.
        benchmark: keep only pairs of "3DMatch" or "3DLoMatch".
    Returns:
        BenchPairs (source = fragment j, target = fragment i, transformation j -> i), name "<scene>/<i>-<j>",
        dataset the (first) benchmark in lower case, info ``frag_ids`` (i, j), ``benchmark`` (pairs.csv's, e.g.
        "3DMatch+3DLoMatch"), ``overlap`` (pairs.csv, at 3.75 cm under GT) and ``consecutive`` (j == i + 1).
        Fragments shared by several pairs are loaded once (the same array).
    """
    root = Path(root)
    index = root / "pairs.csv"
    if not index.is_file():
        raise PointCloudIOError(f"{index}: no such file (expected the 3DMatch pairs index)")
    with open(index) as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    load, logs, pairs = CloudCache(voxel_size), {}, []
    for r in rows:
        if benchmark is not None and benchmark not in r["benchmark"].split("+"):
            continue
        bench = r["benchmark"].split("+")[0]
        log = root / "benchmarks" / bench / r["scene"] / "gt.log"
        if log not in logs:
            logs[log] = read_gt_log(log)
        gt = logs[log]
        i, j = int(r["target_id_i"]), int(r["source_id_j"])
        info = {"frag_ids": (i, j), "benchmark": r["benchmark"], "overlap": float(r["overlap_gt_3.75cm"]),
                "consecutive": j == i + 1}
        pairs.append(BenchPair((benchmark or bench).lower(), r["scene"], f"{r['scene']}/{i}-{j}",
                               load(root / r["source_file"]), load(root / r["target_file"]), gt[(i, j)], info))
    return pairs


# ----------------------------------------------------------------------------- benchmark loaders
# Everything below yields :class:`~qreg3d.data.pairs.BenchPair` (source = fragment j, target = fragment i,
# transformation maps j into i) for the three layouts a 3DMatch / 3DLoMatch root may hold.

def read_gt_overlap(path) -> dict[tuple[int, int], float]:
    """Parse a ``gt_overlap.log`` (lines ``i,j,overlap``): {(i, j): overlap}."""
    path = Path(path)
    out = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        tok = line.replace(",", " ").split()
        if not tok or tok[0].startswith("#"):
            continue
        try:
            out[(int(tok[0]), int(tok[1]))] = float(tok[2])
        except (ValueError, IndexError):
            raise PointCloudIOError(f"{path}: malformed line {n}") from None
    return out


def _norm_benchmark(benchmark: str) -> str:
    names = {b.lower(): b for b in BENCHMARKS}  # any case
    return names[one_of("benchmark", benchmark.lower(), list(names))]


def _bench_dirs(root: Path, benchmark: str, scene: str, benchmarks=None):
    """Candidate folders holding gt.log / gt.info of one scene."""
    bases = [Path(benchmarks)] if benchmarks is not None else []
    bases += [root / "benchmarks", root / "metadata" / "benchmarks", root.parent / "benchmarks"]
    dirs = []
    for b in bases:
        dirs += [b / benchmark / scene, b / scene]
    dirs += [root / f"{scene}-evaluation", root / scene]
    return dirs


def _attach_gt_info(info: dict, infos: dict, root: Path, benchmark: str, scene: str) -> dict:
    """Adds ``info["gt_info"]`` from the scene's gt.info where one is found (files read once, kept in infos)."""
    path = first_file(*(d / "gt.info" for d in _bench_dirs(root, benchmark, scene)))
    if path is not None and path not in infos:
        infos[path] = read_gt_info(path)
    if path is not None and info["frag_ids"] in infos[path]:
        info["gt_info"] = infos[path][info["frag_ids"]]
    return info


def load_pairs_csv(root, *, benchmark="3DMatch", voxel_size=None, limit=None) -> list[BenchPair]:
    """The pairs a ``pairs.csv`` index lists (the ``shared/data/3dmatch`` layout, via :func:`load_fragment_pairs`).

    Attaches ``info["gt_info"]`` from ``benchmarks/<benchmark>/<scene>/gt.info``, ``info["overlap"]``
    (pairs.csv, 3.75 cm), ``info["frag_ids"]``, ``info["consecutive"]`` and ``info["benchmark"]``.
    voxel_size: None = 0.025 m, 0 = keep every point.
    """
    root, benchmark = Path(root), _norm_benchmark(benchmark)
    frags = load_fragment_pairs(root, voxel_size=resolve_voxel(voxel_size, DEFAULT_VOXEL), benchmark=benchmark)
    infos, out = {}, []
    for fp in frags[:limit]:
        info = _attach_gt_info({**fp.info, "benchmark": benchmark}, infos, root, benchmark, fp.scene)
        out.append(BenchPair(benchmark.lower(), fp.scene, fp.name, fp.source, fp.target,
                             np.array(fp.transformation, dtype=np.float64), info))
    return out


def read_3dmatch_metadata(path) -> list[dict]:
    """GeoTransformer list-of-dicts or Predator dict-of-lists metadata pickle -> list of uniform dicts
    {scene, i, j, target (rel path), source (rel path), T (4, 4) source -> target, overlap (or None)}.
    Restricted unpickling and one named error per malformed entry (:func:`~qreg3d.data.files.read_metadata`)."""
    path = Path(path)

    def frag_id(p):
        m = _FRAG_RE.search(str(p))
        return int(m.group(1)) if m else -1

    def T_of(rot, trans):
        T = np.eye(4)
        T[:3, :3] = small_array(rot, (3, 3))
        T[:3, 3] = small_array(trans, (3,))
        return T

    def parse(meta, rows):
        if isinstance(meta, dict) and "src" in meta:  # Predator: dict of lists, rot/trans map src into tgt
            for k in range(len(meta["src"])):
                src, tgt = string(meta["src"][k], "src"), string(meta["tgt"][k], "tgt")
                rows.append(dict(scene=Path(src).parent.name, i=frag_id(tgt), j=frag_id(src), target=tgt,
                                 source=src, T=T_of(meta["rot"][k], meta["trans"][k]),
                                 overlap=float(meta["overlap"][k]) if "overlap" in meta else None))
        elif isinstance(meta, (list, tuple)):  # GeoTransformer: rotation/translation map pcd1 (src) into pcd0 (ref)
            for d in meta:
                rows.append(dict(scene=string(d["scene_name"], "scene_name"), i=int(d["frag_id0"]),
                                 j=int(d["frag_id1"]), target=string(d["pcd0"], "pcd0"),
                                 source=string(d["pcd1"], "pcd1"),
                                 T=T_of(d["rotation"], d["translation"]),
                                 overlap=float(d["overlap"]) if "overlap" in d else None))
        else:
            raise TypeError(f"unrecognised metadata {type(meta).__name__} (expected a list of dicts or "
                            "Predator's dict of lists)")

    return read_metadata(path, parse)


def load_metadata_pairs(root, *, benchmark="3DMatch", voxel_size=None, limit=None, metadata=None) -> list[BenchPair]:
    """Predator / GeoTransformer layout: ``<root>/metadata/<benchmark>.pkl`` plus fragment files.

    Fragments are looked up at ``<root>/<pcd path>`` and ``<root>/data/<pcd path>`` (GeoTransformer keeps them
    under ``data/``); .pth legacy torch pickles, .npy, .ply ... (anything :func:`read_points` reads). Pairs whose
    files are missing are skipped, with one warning giving the count. ``gt.info`` is attached where a
    ``benchmarks/<benchmark>/<scene>/gt.info`` is found (under ``<root>``, ``<root>/metadata`` or next to root).
    """
    root, benchmark = Path(root), _norm_benchmark(benchmark)
    path = Path(metadata) if metadata is not None else first_file(
        root / "metadata" / f"{benchmark}.pkl", root / f"{benchmark}.pkl",
        root / "configs" / "indoor" / f"{benchmark}.pkl")
    if path is None or not path.is_file():
        raise PointCloudIOError(f"{root}: no metadata/{benchmark}.pkl")
    rows = read_3dmatch_metadata(path)
    load, infos, out, missing, seen = CloudCache(resolve_voxel(voxel_size, DEFAULT_VOXEL)), {}, [], 0, 0
    for r in rows:
        if limit is not None and len(out) >= limit:
            break
        seen += 1
        src = first_file(root / r["source"], root / "data" / r["source"])
        tgt = first_file(root / r["target"], root / "data" / r["target"])
        if src is None or tgt is None:
            missing += 1
            continue
        scene, i, j = r["scene"], r["i"], r["j"]
        info = {"frag_ids": (i, j), "benchmark": benchmark, "consecutive": j == i + 1}
        if r["overlap"] is not None:
            info["overlap"] = r["overlap"]
        info = _attach_gt_info(info, infos, root, benchmark, scene)
        out.append(BenchPair(benchmark.lower(), scene, f"{scene}/{i}-{j}", load(src), load(tgt), r["T"], info))
    warn_skipped(missing, seen, path)
    return out


def load_original_pairs(root, *, benchmark="3DMatch", voxel_size=None, limit=None, benchmarks=None) -> list[BenchPair]:
    """Original 3DMatch benchmark layout: ``<root>/<scene>/cloud_bin_<i>.ply`` and, per scene, ``gt.log`` + ``gt.info``.

    gt files are searched in ``<benchmarks>/<benchmark>/<scene>/``, ``<benchmarks>/<scene>/`` (``benchmarks``
    defaults to ``<root>/benchmarks``), ``<root>/<scene>-evaluation/`` (the original release) and
    ``<root>/<scene>/``. Attaches ``info["gt_info"]`` (6x6), ``info["consecutive"]`` (j == i + 1),
    ``info["frag_ids"]`` and, where ``gt_overlap.log`` exists, ``info["overlap"]``. Pairs with a missing
    fragment file are skipped with one warning giving the count.
    """
    root, benchmark = Path(root), _norm_benchmark(benchmark)
    if not root.is_dir():
        raise PointCloudIOError(f"{root}: no such folder")
    load, out, missing, total = CloudCache(resolve_voxel(voxel_size, DEFAULT_VOXEL)), [], 0, 0
    scene_dirs = sorted(d for d in root.iterdir() if d.is_dir() and any(d.glob("cloud_bin_*")))
    fragment = lambda d, k: first_file(*(d / f"cloud_bin_{k}{ext}" for ext in _FRAG_EXTS))  # noqa: E731
    for scene_dir in scene_dirs:
        scene = scene_dir.name
        log = first_file(*(d / "gt.log" for d in _bench_dirs(root, benchmark, scene, benchmarks)))
        if log is None:
            continue
        gt = read_gt_log(log)
        ipath, opath = first_file(log.parent / "gt.info"), first_file(log.parent / "gt_overlap.log")
        gt_info = read_gt_info(ipath) if ipath is not None else {}
        overlaps = read_gt_overlap(opath) if opath is not None else {}
        for (i, j), T in gt.items():
            if limit is not None and len(out) >= limit:
                break
            total += 1
            src, tgt = fragment(scene_dir, j), fragment(scene_dir, i)
            if src is None or tgt is None:
                missing += 1
                continue
            info = {"frag_ids": (i, j), "benchmark": benchmark, "consecutive": j == i + 1}
            if (i, j) in gt_info:
                info["gt_info"] = gt_info[(i, j)]
            if (i, j) in overlaps:
                info["overlap"] = overlaps[(i, j)]
            out.append(BenchPair(benchmark.lower(), scene, f"{scene}/{i}-{j}", load(src), load(tgt), T, info))
    warn_skipped(missing, total, root)
    return out


LAYOUTS = {"pairs-csv": load_pairs_csv, "metadata": load_metadata_pairs, "original": load_original_pairs}
_LAYOUT_ALIASES = {"samples": "pairs-csv"}  # the name before the rename (docs/data.md)


def detect_layout(root) -> str:
    """"pairs-csv" (a pairs.csv index), "metadata" (metadata/*.pkl, Predator / GeoTransformer) or "original"."""
    root = Path(root)
    if (root / "pairs.csv").is_file():
        return "pairs-csv"
    if any((root / "metadata").glob("*.pkl")) or any(root.glob("3D*Match.pkl")):
        return "metadata"
    return "original"


def load_3dmatch(root, *, benchmark="3DMatch", voxel_size=None, limit=None, seed=0, layout="auto",
                 **options) -> list[BenchPair]:
    """3DMatch / 3DLoMatch pairs from whichever layout ``root`` holds (see :func:`detect_layout`).

    Args:
        root: the dataset folder.  benchmark: "3DMatch" or "3DLoMatch".
        voxel_size: downsampling voxel, None = 0.025 m (Predator / GeoTransformer), 0 = keep every point.
        limit: at most this many pairs.  seed: unused (the benchmark is fixed).
        layout: "auto" or a key of :data:`LAYOUTS` ("pairs-csv", "metadata", "original"; "samples" is accepted
            for "pairs-csv"); options go to the layout's loader (``metadata=`` pkl path, ``benchmarks=`` gt folder).
    """
    del seed
    if root is None:
        raise ValueError("3DMatch needs a root folder")
    load = layout_loader(root, layout, LAYOUTS, detect_layout, _LAYOUT_ALIASES)
    return load(root, benchmark=benchmark, voxel_size=voxel_size, limit=limit, **options)


def load_3dlomatch(root, *, voxel_size=None, limit=None, seed=0, **options) -> list[BenchPair]:
    """:func:`load_3dmatch` with benchmark "3DLoMatch"."""
    return load_3dmatch(root, benchmark="3DLoMatch", voxel_size=voxel_size, limit=limit, seed=seed, **options)


def load_3dmatch_all(root, *, voxel_size=None, limit=None, seed=0):
    """Every pair of ``root/pairs.csv`` (shared/data/3dmatch: 3DMatch and 3DLoMatch pairs, in that file's order,
    so pair ``i`` gets seed ``i`` as in benchmarks/real_pairs.py), fragments voxel-downsampled to 2.5 cm
    (Predator / GeoTransformer) -> BenchPairs (source = fragment j, target = fragment i, T maps j into i)."""
    voxel = 0.025 if voxel_size is None else (voxel_size or None)  # 0: the fragments as stored
    pairs = load_fragment_pairs(root, voxel_size=voxel)[:limit]
    return [dataclasses.replace(p, dataset="3dmatch-all") for p in pairs]
