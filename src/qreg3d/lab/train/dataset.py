"""Training data: real fragment pairs and synthetic views, their FPFH/geometry inputs, and the on-disk cache (one ``.npz``, loaded with ``allow_pickle=False``)."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ...data.io import one_line
from ...geometry import transform_points
from ...frontend.learned import Geometry, geometry
from ...preprocess import voxel_downsample
from .config import default_real_root

__all__ = ["PairData", "build_training_data", "cache_arrays", "fragment_views", "load_training_data", "pairs_from_cache", "real_pairs"]


# ----------------------------------------------------------------------------- data
class PairData:
    """One registration pair, preprocessed once: keypoint geometry, dense clouds, GT nearest neighbours."""

    FIELDS = ("name", "T", "gs", "gt", "dense_s", "dense_t", "source", "target", "moved", "nn", "radius",
              "has_pos")  # what __init__ sets (the cache stores exactly these)

    def __init__(self, name, source, target, T, voxel, dense_voxel, model_cfg, positive_radius):
        self.name, self.T = name, np.asarray(T, dtype=np.float64)
        src_kp, tgt_kp = voxel_downsample(source, voxel), voxel_downsample(target, voxel)
        kw = {"k": model_cfg.k, "fpfh_scales": model_cfg.fpfh_scales}
        self.gs, self.gt = geometry(src_kp, voxel, **kw), geometry(tgt_kp, voxel, **kw)
        self.dense_s, self.dense_t = voxel_downsample(source, dense_voxel), voxel_downsample(target, dense_voxel)
        self.source, self.target = source, target
        self.moved = transform_points(self.T, src_kp)
        d, self.nn = cKDTree(tgt_kp).query(self.moved)
        self.radius = positive_radius * voxel
        self.has_pos = d < self.radius

    @classmethod
    def from_state(cls, state: dict) -> "PairData":
        """Rebuild from ``vars(pair_data)`` (what the cache stores, as arrays)."""
        if set(state) != set(cls.FIELDS):
            raise ValueError(f"cached pair has fields {sorted(state)}, expected {sorted(cls.FIELDS)}")
        obj = cls.__new__(cls)
        obj.__dict__.update(state)
        return obj

    def sample(self, rng, ns, nt):
        """Source keypoint subset, target subset (GT partners of the sampled sources + random fill)."""
        Ns, Nt = len(self.gs.points), len(self.gt.points)
        si = rng.choice(Ns, size=min(ns, Ns), replace=False)
        partners = np.unique(self.nn[si[self.has_pos[si]]])[:nt]
        rest = np.setdiff1d(np.arange(Nt), partners)
        fill = rng.choice(rest, size=max(0, min(nt, Nt) - len(partners)), replace=False)
        ti = np.concatenate([partners, fill])
        d = np.linalg.norm(self.moved[si][:, None] - self.gt.points[ti][None], axis=-1)
        return si, ti, d < self.radius


def _fragments(name):
    return {int(x) for x in name.rsplit("/", 1)[-1].split("-")}


def real_pairs(root, holdout_fragments, held_out: bool, dense_voxel=0.025):
    """(name, source, target, T) of the real 3DMatch pairs: the held-out ones or the training ones.

    root: the shared 3dmatch folder (None: :func:`default_real_root`); [] where it does not exist.
    """
    from ...data.threedmatch import load_fragment_pairs

    root = default_real_root() if root is None else root
    if not Path(root).exists():
        return []
    hold = set(holdout_fragments)
    return [p for p in load_fragment_pairs(root, voxel_size=dense_voxel)
            if bool(_fragments(p.name) & hold) == held_out]


def fragment_views(name, points, n, rng, overlaps=(0.3, 0.8), noise=0.003):
    """``n`` self-supervised pairs (name, source, target, T) cut from ONE real fragment (N, 3).

    Each pair: a random direction u; the target keeps the points lowest along u, the source the highest,
    overlapping in a slab holding a fraction ``overlap`` ~ U(overlaps) of the points (partial overlap, as
    real pairs); the source is then moved by a random rigid motion (uniform rotation, 1 m translation) and
    both get independent 3 mm Gaussian noise, so keypoints differ between the two (new voxel grid). T maps
    source -> target.  Real geometry (sensor noise, clutter) beyond the few real pairs of the training split.
    """
    from scipy.spatial.transform import Rotation

    out = []
    for i in range(n):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        order = np.argsort(points @ u)
        ov = rng.uniform(*overlaps)
        keep = int(len(points) * (1 + ov) / 2)  # each side keeps (1 + ov) / 2: the two share ov
        tgt, src = points[order[:keep]], points[order[-keep:]]
        R = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
        t = rng.normal(scale=1.0, size=3)
        src = (src - t) @ R  # src_new = R^T (src - t): so T = (R, t) maps it back onto the target frame
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        src = src + rng.normal(scale=noise, size=src.shape)
        tgt = tgt + rng.normal(scale=noise, size=tgt.shape)
        out.append((f"{name}/view{i}", src, tgt, T))
    return out


def _data_key(cfg) -> str:
    """Hash of everything the preprocessed training pairs depend on (not the seed, not the losses)."""
    import hashlib

    keys = {"data": dataclasses.asdict(cfg.data), "voxel_size": cfg.voxel_size, "dense_voxel": cfg.dense_voxel,
            "k": cfg.model.k, "fpfh_scales": cfg.model.fpfh_scales,
            "positive_radius": cfg.positive_radius, "root": str(cfg.data.real_root or default_real_root()),
            "version": 3}
    return hashlib.sha1(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def cache_arrays(data: list[PairData]) -> dict[str, np.ndarray]:
    """The training pairs as plain arrays: ``"<i>/<field>"`` (``"<i>/gs.points"`` for the geometries)."""
    arrays = {"count": np.array(len(data))}
    for i, d in enumerate(data):
        for k, v in vars(d).items():
            if isinstance(v, Geometry):
                # a field left None (Geometry.described: every row described) is not stored; it reads back None
                arrays.update({f"{i}/{k}.{f}": np.asarray(a) for f, a in vars(v).items() if a is not None})
            else:
                arrays[f"{i}/{k}"] = np.asarray(v)
    return arrays


def pairs_from_cache(arrays) -> list[PairData]:
    """Inverse of :func:`cache_arrays` (``arrays``: a mapping such as an open ``np.load`` of the .npz)."""
    states = [{} for _ in range(int(arrays["count"]))]
    for key in arrays.keys():
        if key == "count":
            continue
        i, field = key.split("/", 1)
        value = arrays[key]
        if "." in field:
            name, part = field.split(".", 1)
            states[int(i)].setdefault(name, {})[part] = value
        else:
            states[int(i)][field] = value.item() if value.ndim == 0 else value
    for s in states:
        for name in ("gs", "gt"):
            s[name] = Geometry(**s[name])
    return [PairData.from_state(s) for s in states]


def load_training_data(cfg, log=print) -> list[PairData]:
    """:func:`build_training_data`, cached in ``cfg.cache_dir`` (None: no cache) under a config hash:
    the preprocessing (FPFH at three radii, neighbourhoods, GT neighbours) of 50 pairs takes minutes and is
    the same for every seed and both configurations.

    The cache is one ``.npz`` of plain arrays, read with ``allow_pickle=False`` (the cache folder may be
    writable by others: nothing in it can run code); an unreadable or foreign file is rebuilt."""
    if not cfg.cache_dir:
        return build_training_data(cfg)
    path = Path(cfg.cache_dir).expanduser() / f"train-data-{_data_key(cfg)}.npz"
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                data = pairs_from_cache(z)
            log(f"training data from cache {path}")
            return data
        except Exception as e:  # noqa: BLE001 - an unreadable or foreign cache file: rebuild it
            log(f"ignoring the cache {path} ({one_line(e)}); rebuilding")
    data = build_training_data(cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{np.random.default_rng().integers(1 << 30)}")
    with open(tmp, "wb") as f:
        np.savez(f, **cache_arrays(data))
    tmp.replace(path)  # atomic: two trainings starting together never read half a file
    return data


def build_training_data(cfg) -> list[PairData]:
    from ...data.synthetic import scan_pairs

    d, out = cfg.data, []
    args = (cfg.voxel_size, cfg.dense_voxel, cfg.model, cfg.positive_radius)
    if d.synthetic_room:
        for sp in scan_pairs(d.synthetic_room, "room", overlaps=tuple(d.synthetic_overlaps), seed=d.synthetic_seed):
            out.append(PairData(sp.name, sp.source, sp.target, sp.transformation, *args))
    if d.real:
        train_pairs = real_pairs(d.real_root, d.holdout_fragments, held_out=False, dense_voxel=cfg.dense_voxel)
        for p in train_pairs:
            out.append(PairData(p.name, p.source, p.target, p.transformation, *args))
        if d.fragment_views:  # every fragment of the training split, once (never a held-out one)
            fragments = {}
            for p in train_pairs:
                scene, ids = p.name.rsplit("/", 1)
                i, j = ids.split("-")
                fragments.setdefault(f"{scene}/{i}", p.target)
                fragments.setdefault(f"{scene}/{j}", p.source)
            vrng = np.random.default_rng(d.views_seed)
            for name in sorted(fragments):
                for v in fragment_views(name, fragments[name], d.fragment_views, vrng):
                    out.append(PairData(*v, *args))
    if not out:
        raise RuntimeError("no training pairs (synthetic_room = 0 and no real data found)")
    return out
