"""GeoTransformer's test outputs as a benchmark dataset (``qreg3d bench --dataset geotransformer-output``).

GeoTransformer's ``experiments/*/test.py`` (Qin et al., CVPR 2022; ``Tester.after_test_step``) writes one
``np.savez_compressed`` file per pair at ``<feature_dir>/<benchmark>/<scene>/<ref_frame>_<src_frame>.npz``;
its ``eval.py`` reads them back scene by scene, files sorted by ``(ref_frame, src_frame)``.  Of its keys we use:

===================  ========  ==================================================================
key                  shape     meaning
===================  ========  ==================================================================
ref_points           (M, 3)    reference (target) cloud, GeoTransformer's 2.5 cm level-0 points
src_points           (N, 3)    source cloud
ref_corr_points      (K, 3)    target side of each predicted correspondence
src_corr_points      (K, 3)    source side of each predicted correspondence
corr_scores          (K,)      the correspondences' confidences
transform            (4, 4)    ground truth, source -> reference (``ref = R src + t``)
estimated_transform  (4, 4)    GeoTransformer's own LGR pose, source -> reference
overlap              ()        optional: the pair's overlap as GeoTransformer's dataset states it
===================  ========  ==================================================================

The files are untrusted input: arrays are read with qreg3d's hardened npz reader (``allow_pickle=False``, declared
sizes checked before allocation), and a missing key or a wrong-shaped array is a :class:`GeoTransformerFileError`
naming the file, the key and the expected shape.  The files carry no ``gt.info`` covariances, so the default
protocol is the paper's GT-correspondence RMSE (``3dmatch-rmse``), not ``3dmatch-info`` (see docs/geotransformer.md).
"""
from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from .io import PointCloudIOError, load_array as _load_array
from .pairs import BenchPair

REQUIRED_KEYS = ("ref_points", "src_points", "ref_corr_points", "src_corr_points", "corr_scores", "transform",
                 "estimated_transform")
IR_RADIUS = 0.1  # GeoTransformer's eval.acceptance_radius on 3DMatch / 3DLoMatch (m): the IR / FMR radius
_NAME = re.compile(r"^(\d+)_(\d+)\.npz$")
_KITTI_NAME = re.compile(r"^\d+_\d+_\d+\.npz$")  # GeoTransformer's KITTI test.py: <feature_dir>/<seq>_<src>_<ref>.npz


class GeoTransformerFileError(PointCloudIOError):
    """A GeoTransformer output file lacks a key or holds an array of the wrong shape or type."""


def find_files(root) -> list[tuple[str, int, int, Path]]:
    """``(scene, ref_frame, src_frame, path)`` of every ``<root>/<scene>/<ref>_<src>.npz``, sorted as eval.py does
    (scenes by name, then by the frame numbers).  PointCloudIOError if there are none."""
    root = Path(root)
    if not root.is_dir():
        raise PointCloudIOError(f"{root}: no such folder (expected GeoTransformer's <feature_dir>/<benchmark>)")
    found = []
    for scene in sorted(p for p in root.iterdir() if p.is_dir()):
        for f in scene.iterdir():
            m = _NAME.match(f.name)
            if m and f.is_file():
                found.append((scene.name, int(m[1]), int(m[2]), f))
    if not found:
        flat = [f.name for f in root.glob("*.npz")]
        hint = (" (it holds <seq>_<src>_<ref>.npz files: GeoTransformer's KITTI layout, not supported)"
                if any(_KITTI_NAME.match(f) for f in flat) else
                " (it holds .npz files itself: give the folder above the scene folders)"
                if any(_NAME.match(f) for f in flat) else "")
        raise PointCloudIOError(f"{root}: no <scene>/<ref>_<src>.npz files, i.e. no GeoTransformer test.py output "
                                f"for one benchmark (--root <feature_dir>/3DMatch){hint}")
    return sorted(found, key=lambda s: (s[0], s[1], s[2]))


def _array(path: Path, key: str, shape: tuple, expected: str) -> np.ndarray:
    """Array ``key`` of ``path`` as float64 of ``shape`` (None = any length), else a named error."""
    a = _load_array(path, (key,))
    if a.dtype.kind not in "fiu":
        raise GeoTransformerFileError(f"{path}: key {key!r}: expected real numbers, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        raise GeoTransformerFileError(f"{path}: key {key!r}: expected shape {expected}, got {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise GeoTransformerFileError(f"{path}: key {key!r}: holds NaN or inf")
    return a


def read_output_file(path) -> dict[str, np.ndarray]:
    """The arrays of one GeoTransformer output file (keys of :data:`REQUIRED_KEYS`, plus ``overlap`` when
    present), float64, shapes checked against each other (K from ``ref_corr_points``)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            keys = {n[:-4] for n in z.namelist() if n.endswith(".npy")}
    except (OSError, zipfile.BadZipFile) as e:
        raise PointCloudIOError(f"{path}: not a readable .npz file ({e})") from None
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        raise GeoTransformerFileError(f"{path}: missing key(s) {', '.join(missing)} (GeoTransformer's test.py "
                                      f"writes {', '.join(REQUIRED_KEYS)})")
    out = {"ref_points": _array(path, "ref_points", (None, 3), "(M, 3)"),
           "src_points": _array(path, "src_points", (None, 3), "(N, 3)"),
           "ref_corr_points": _array(path, "ref_corr_points", (None, 3), "(K, 3)")}
    k = len(out["ref_corr_points"])
    out["src_corr_points"] = _array(path, "src_corr_points", (k, 3), f"(K, 3) = ({k}, 3) as ref_corr_points")
    out["corr_scores"] = _array(path, "corr_scores", (k,), f"(K,) = ({k},) as ref_corr_points")
    for key in ("transform", "estimated_transform"):
        out[key] = _array(path, key, (4, 4), "(4, 4)")
    if "overlap" in keys:
        out["overlap"] = _array(path, "overlap", (), "() (a scalar)")
    return out


def load_geotransformer_output(root, *, voxel_size=None, limit=None, seed=0) -> list[BenchPair]:
    """BenchPairs from GeoTransformer's per-pair outputs under ``root`` = ``<feature_dir>/<benchmark>``.

    Each pair: ``source`` = src_points (N, 3), ``target`` = ref_points (M, 3), ``transformation`` = transform
    (source -> target), name ``<scene>/<ref>_<src>``.  ``info`` holds ``correspondences`` =
    (src_corr_points (K, 3), ref_corr_points (K, 3)) and ``scores`` (K,) that bench uses instead of its own, the
    file's pose as ``method_options["file"]["transformation"]`` (method ``file``), ``frag_ids`` = (ref, src),
    ``ir_radius`` (10 cm, GeoTransformer's acceptance radius) and ``overlap`` when the file has it.

    Args:
        voxel_size: None or 0 keeps GeoTransformer's clouds as they are (already 2.5 cm voxels); > 0 voxel-
            downsamples both (the correspondences stay as given).  limit: the first ``limit`` pairs.
        seed: unused (the pairs are fixed), accepted as every loader does.
    """
    files = find_files(root)[:limit]
    pairs = []
    for scene, ref, src, path in files:
        a = read_output_file(path)
        source, target = a["src_points"], a["ref_points"]
        if voxel_size:
            from ..preprocess import voxel_downsample

            source, target = voxel_downsample(source, voxel_size), voxel_downsample(target, voxel_size)
        info = {"correspondences": (a["src_corr_points"], a["ref_corr_points"]), "scores": a["corr_scores"],
                "method_options": {"file": {"transformation": a["estimated_transform"]}},
                "frag_ids": (ref, src), "ir_radius": IR_RADIUS, "source_file": str(path)}
        if "overlap" in a:
            info["overlap"] = float(a["overlap"])
        pairs.append(BenchPair("geotransformer-output", scene, f"{scene}/{ref}_{src}", source, target,
                               a["transform"], info))
    return pairs

__all__ = ["GeoTransformerFileError", "IR_RADIUS", "REQUIRED_KEYS", "find_files", "load_geotransformer_output",
           "read_output_file"]
