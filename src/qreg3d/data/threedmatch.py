"""3DMatch / 3DLoMatch: benchmark ``gt.log`` files and the real fragment pairs of ``shared/data/3dmatch``.

Convention (3DMatch ``gt.log``): the matrix of entry ``i j n`` maps fragment j (source) into the frame
of fragment i (target).
"""
from __future__ import annotations

import csv
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..preprocess import voxel_downsample
from .io import ENTRY_ERRORS, PointCloudIOError, one_line, read_points, read_text, small_array
from .pairs import BenchPair
from .safe_pickle import load_pickle


def read_gt_log(path) -> dict[tuple[int, int], np.ndarray]:
    """Parse a Redwood/3DMatch ``gt.log``: {(i, j): T_ij (4, 4) float64 mapping j into i}."""
    path = Path(path)
    rows = [line.split() for line in read_text(path).splitlines() if line.strip()]
    if len(rows) % 5:
        raise PointCloudIOError(f"{path}: expected blocks of 5 lines (header + 4x4), got {len(rows)} lines")
    out = {}
    for b in range(0, len(rows), 5):
        try:
            i, j = int(rows[b][0]), int(rows[b][1])
            T = np.array(rows[b + 1:b + 5], dtype=np.float64)
        except (ValueError, IndexError):
            raise PointCloudIOError(f"{path}: malformed block at line {b + 1}") from None
        if T.shape != (4, 4):
            raise PointCloudIOError(f"{path}: block at line {b + 1} is not a 4x4 matrix")
        out[(i, j)] = T
    return out


@dataclass
class FragmentPair:
    """A real fragment pair with ground truth.

    Attributes:
        name: e.g. "7-scenes-redkitchen/0-4".  benchmark: "3DMatch", "3DLoMatch" or both joined by "+".
        source, target: (N, 3), (M, 3) float64, voxel-downsampled if requested.
        transformation: (4, 4) maps source into the target frame.
        overlap: overlap at 3.75 cm under GT as given by pairs.csv.
    """

    name: str
    benchmark: str
    source: np.ndarray
    target: np.ndarray
    transformation: np.ndarray
    overlap: float


def load_fragment_pairs(root, voxel_size: float | None = 0.025, benchmark: str | None = None) -> list[FragmentPair]:
    """The pairs indexed by ``root/pairs.csv`` (``root`` = ``shared/data/3dmatch``), GT from ``gt.log``.

    Args:
        root: folder holding pairs.csv, the fragment files and ``benchmarks/``.
        voxel_size: voxel downsampling of both fragments (Predator / GeoTransformer use 2.5 cm); None keeps all.
        benchmark: keep only pairs of "3DMatch" or "3DLoMatch".
    """
    root = Path(root)
    index = root / "pairs.csv"
    if not index.is_file():
        raise PointCloudIOError(f"{index}: no such file (expected the 3DMatch pairs index)")
    with open(index) as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    cache, logs, pairs = {}, {}, []
    load = lambda rel: cache.setdefault(rel, _load(root / rel, voxel_size))  # noqa: E731
    for r in rows:
        if benchmark is not None and benchmark not in r["benchmark"].split("+"):
            continue
        bench = r["benchmark"].split("+")[0]
        log = root / "benchmarks" / bench / r["scene"] / "gt.log"
        gt = logs.setdefault(log, read_gt_log(log))
        i, j = int(r["target_id_i"]), int(r["source_id_j"])
        pairs.append(FragmentPair(name=f"{r['scene']}/{i}-{j}", benchmark=r["benchmark"],
                                  source=load(r["source_file"]), target=load(r["target_file"]),
                                  transformation=gt[(i, j)], overlap=float(r["overlap_gt_3.75cm"])))
    return pairs


def _load(path: Path, voxel_size):
    pts = read_points(path)
    return pts if voxel_size is None else voxel_downsample(pts, voxel_size)


# ----------------------------------------------------------------------------- benchmark loaders
# Everything below yields :class:`~qreg3d.data.pairs.BenchPair` (source = fragment j, target = fragment i,
# transformation maps j into i) for the three layouts a 3DMatch / 3DLoMatch root may hold.

DEFAULT_VOXEL = 0.025
BENCHMARKS = ("3DMatch", "3DLoMatch")
_FRAG_EXTS = (".ply", ".pth", ".npy", ".npz", ".pcd")
_FRAG_RE = re.compile(r"cloud_bin_(\d+)")


def read_gt_info(path) -> dict[tuple[int, int], np.ndarray]:
    """Parse a Redwood/3DMatch ``gt.info``: {(i, j): (6, 6) float64 information matrix of the pair}.

    Same block format as ``gt.log`` (header line ``i j n``), with a 6x6 matrix: blocks of 7 lines.
    """
    path = Path(path)
    rows = [line.split() for line in read_text(path).splitlines() if line.strip()]
    if len(rows) % 7:
        raise PointCloudIOError(f"{path}: expected blocks of 7 lines (header + 6x6), got {len(rows)} lines")
    out = {}
    for b in range(0, len(rows), 7):
        try:
            i, j = int(rows[b][0]), int(rows[b][1])
            M = np.array(rows[b + 1:b + 7], dtype=np.float64)
        except (ValueError, IndexError):
            raise PointCloudIOError(f"{path}: malformed block at line {b + 1}") from None
        if M.shape != (6, 6):
            raise PointCloudIOError(f"{path}: block at line {b + 1} is not a 6x6 matrix")
        out[(i, j)] = M
    return out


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
    for b in BENCHMARKS:
        if benchmark.lower() == b.lower():
            return b
    raise ValueError(f"unknown benchmark {benchmark!r}; expected one of {BENCHMARKS}")


def _voxel(voxel_size, default=DEFAULT_VOXEL):
    """None -> the dataset default; 0 / False -> no downsampling."""
    if voxel_size is None:
        return default
    return float(voxel_size) if voxel_size else None


def _warn_missing(n_missing: int, n_total: int, where, what="fragment files") -> None:
    if n_missing:
        warnings.warn(f"{where}: skipped {n_missing} of {n_total} pairs whose {what} are missing",
                      RuntimeWarning, stacklevel=3)


def _find_bench_file(dirs, name):
    for d in dirs:
        if d is not None and (Path(d) / name).is_file():
            return Path(d) / name
    return None


class _FragmentCache:
    """Loads (and voxel-downsamples) each fragment file once."""

    def __init__(self, voxel_size):
        self.voxel_size, self.cache = voxel_size, {}

    def __call__(self, path: Path) -> np.ndarray:
        key = str(path)
        if key not in self.cache:
            self.cache[key] = _load(path, self.voxel_size)
        return self.cache[key]


def _bench_dirs(root: Path, benchmark: str, scene: str, benchmarks=None):
    """Candidate folders holding gt.log / gt.info of one scene."""
    bases = [Path(benchmarks)] if benchmarks is not None else []
    bases += [root / "benchmarks", root / "metadata" / "benchmarks", root.parent / "benchmarks"]
    dirs = []
    for b in bases:
        dirs += [b / benchmark / scene, b / scene]
    dirs += [root / f"{scene}-evaluation", root / scene]
    return dirs


def load_shared_pairs(root, *, benchmark="3DMatch", voxel_size=None, limit=None) -> list[BenchPair]:
    """The real pairs of ``shared/data/3dmatch`` (``pairs.csv`` via :func:`load_fragment_pairs`).

    Attaches ``info["gt_info"]`` from ``benchmarks/<benchmark>/<scene>/gt.info``, ``info["overlap"]``
    (pairs.csv, 3.75 cm), ``info["frag_ids"]``, ``info["consecutive"]`` and ``info["benchmark"]``.
    """
    root, benchmark = Path(root), _norm_benchmark(benchmark)
    frags = load_fragment_pairs(root, voxel_size=_voxel(voxel_size), benchmark=benchmark)
    infos, out = {}, []
    for fp in frags[:limit]:
        scene, ids = fp.name.rsplit("/", 1)
        i, j = (int(v) for v in ids.split("-"))
        path = _find_bench_file(_bench_dirs(root, benchmark, scene), "gt.info")
        if path is not None and path not in infos:
            infos[path] = read_gt_info(path)
        info = {"frag_ids": (i, j), "benchmark": benchmark, "overlap": fp.overlap, "consecutive": j == i + 1}
        if path is not None and (i, j) in infos[path]:
            info["gt_info"] = infos[path][(i, j)]
        out.append(BenchPair(benchmark.lower(), scene, fp.name, fp.source, fp.target,
                             np.array(fp.transformation, dtype=np.float64), info))
    return out


def _read_metadata(path: Path) -> list[dict]:
    """GeoTransformer list-of-dicts or Predator dict-of-lists metadata -> list of uniform dicts
    {scene, i, j, target (rel path), source (rel path), T (4, 4) source -> target, overlap}."""
    (meta,) = load_pickle(path, 1, "metadata pickle")  # numpy arrays and plain data only

    def frag_id(p):
        m = _FRAG_RE.search(str(p))
        return int(m.group(1)) if m else -1

    def T_of(rot, trans):
        T = np.eye(4)
        T[:3, :3] = small_array(rot, (3, 3))
        T[:3, 3] = small_array(trans, (3,))
        return T

    def text(v):
        if not isinstance(v, str):
            raise TypeError(f"expected a string, got {type(v).__name__}")
        return v

    rows = []
    k = 0
    try:
        if isinstance(meta, dict) and "src" in meta:  # Predator: dict of lists, rot/trans map src into tgt
            for k in range(len(meta["src"])):
                src, tgt = text(meta["src"][k]), text(meta["tgt"][k])
                rows.append(dict(scene=Path(src).parent.name, i=frag_id(tgt), j=frag_id(src), target=tgt,
                                 source=src, T=T_of(meta["rot"][k], meta["trans"][k]),
                                 overlap=float(meta["overlap"][k]) if "overlap" in meta else None))
        elif isinstance(meta, (list, tuple)):  # GeoTransformer: rotation/translation map pcd1 (src) into pcd0 (ref)
            for k, d in enumerate(meta):
                rows.append(dict(scene=text(d["scene_name"]), i=int(d["frag_id0"]), j=int(d["frag_id1"]),
                                 target=text(d["pcd0"]), source=text(d["pcd1"]),
                                 T=T_of(d["rotation"], d["translation"]),
                                 overlap=float(d["overlap"]) if "overlap" in d else None))
        else:
            raise PointCloudIOError(f"{path}: unrecognised metadata (expected a list of dicts or Predator's "
                                    "dict of lists)")
    except ENTRY_ERRORS as e:
        raise PointCloudIOError(f"{path}: malformed metadata entry {k} ({one_line(e, 120)})") from None
    return rows


def _metadata_file(root: Path, benchmark: str):
    for p in (root / "metadata" / f"{benchmark}.pkl", root / f"{benchmark}.pkl",
              root / "configs" / "indoor" / f"{benchmark}.pkl"):
        if p.is_file():
            return p
    return None


def _resolve(root: Path, rel: str):
    for base in (root, root / "data"):
        if (base / rel).is_file():
            return base / rel
    return None


def load_metadata_pairs(root, *, benchmark="3DMatch", voxel_size=None, limit=None, metadata=None) -> list[BenchPair]:
    """Predator / GeoTransformer layout: ``<root>/metadata/<benchmark>.pkl`` plus fragment files.

    Fragments are looked up at ``<root>/<pcd path>`` and ``<root>/data/<pcd path>`` (GeoTransformer keeps them
    under ``data/``); .pth legacy torch pickles, .npy, .ply ... (anything :func:`read_points` reads). Pairs whose
    files are missing are skipped, with one warning giving the count. ``gt.info`` is attached where a
    ``benchmarks/<benchmark>/<scene>/gt.info`` is found (under ``<root>``, ``<root>/metadata`` or next to root).
    """
    root, benchmark = Path(root), _norm_benchmark(benchmark)
    path = Path(metadata) if metadata is not None else _metadata_file(root, benchmark)
    if path is None or not path.is_file():
        raise PointCloudIOError(f"{root}: no metadata/{benchmark}.pkl")
    rows = _read_metadata(path)
    load, infos, out, missing, seen = _FragmentCache(_voxel(voxel_size)), {}, [], 0, 0
    for r in rows:
        if limit is not None and len(out) >= limit:
            break
        seen += 1
        src, tgt = _resolve(root, r["source"]), _resolve(root, r["target"])
        if src is None or tgt is None:
            missing += 1
            continue
        scene, i, j = r["scene"], r["i"], r["j"]
        gpath = _find_bench_file(_bench_dirs(root, benchmark, scene), "gt.info")
        if gpath is not None and gpath not in infos:
            infos[gpath] = read_gt_info(gpath)
        info = {"frag_ids": (i, j), "benchmark": benchmark, "consecutive": j == i + 1}
        if r["overlap"] is not None:
            info["overlap"] = r["overlap"]
        if gpath is not None and (i, j) in infos[gpath]:
            info["gt_info"] = infos[gpath][(i, j)]
        out.append(BenchPair(benchmark.lower(), scene, f"{scene}/{i}-{j}", load(src), load(tgt), r["T"], info))
    _warn_missing(missing, seen, path)
    return out


def _fragment_file(scene_dir: Path, k: int):
    for ext in _FRAG_EXTS:
        p = scene_dir / f"cloud_bin_{k}{ext}"
        if p.is_file():
            return p
    return None


def _scene_dirs(root: Path):
    return sorted(d for d in root.iterdir() if d.is_dir() and any(d.glob("cloud_bin_*")))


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
    load, out, missing, total = _FragmentCache(_voxel(voxel_size)), [], 0, 0
    for scene_dir in _scene_dirs(root):
        scene = scene_dir.name
        dirs = _bench_dirs(root, benchmark, scene, benchmarks)
        log = _find_bench_file(dirs, "gt.log")
        if log is None:
            continue
        gt = read_gt_log(log)
        ipath = _find_bench_file([log.parent], "gt.info")
        opath = _find_bench_file([log.parent], "gt_overlap.log")
        gt_info = read_gt_info(ipath) if ipath is not None else {}
        overlaps = read_gt_overlap(opath) if opath is not None else {}
        for (i, j), T in gt.items():
            if limit is not None and len(out) >= limit:
                break
            total += 1
            src, tgt = _fragment_file(scene_dir, j), _fragment_file(scene_dir, i)
            if src is None or tgt is None:
                missing += 1
                continue
            info = {"frag_ids": (i, j), "benchmark": benchmark, "consecutive": j == i + 1}
            if (i, j) in gt_info:
                info["gt_info"] = gt_info[(i, j)]
            if (i, j) in overlaps:
                info["overlap"] = overlaps[(i, j)]
            out.append(BenchPair(benchmark.lower(), scene, f"{scene}/{i}-{j}", load(src), load(tgt), T, info))
    _warn_missing(missing, total, root)
    return out


def detect_layout(root) -> str:
    """"samples" (pairs.csv), "metadata" (metadata/*.pkl, Predator / GeoTransformer) or "original"."""
    root = Path(root)
    if (root / "pairs.csv").is_file():
        return "samples"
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
        layout: "auto", "samples", "metadata" or "original"; options go to the layout's loader
            (``metadata=`` pkl path, ``benchmarks=`` gt folder).
    """
    del seed
    if root is None:
        raise ValueError("3DMatch needs a root folder")
    layout = detect_layout(root) if layout == "auto" else layout
    loaders = {"samples": load_shared_pairs, "metadata": load_metadata_pairs, "original": load_original_pairs}
    if layout not in loaders:
        raise ValueError(f"unknown layout {layout!r}; expected 'auto' or one of {sorted(loaders)}")
    return loaders[layout](root, benchmark=benchmark, voxel_size=voxel_size, limit=limit, **options)


def load_3dlomatch(root, *, voxel_size=None, limit=None, seed=0, **options) -> list[BenchPair]:
    """:func:`load_3dmatch` with benchmark "3DLoMatch"."""
    return load_3dmatch(root, benchmark="3DLoMatch", voxel_size=voxel_size, limit=limit, seed=seed, **options)
