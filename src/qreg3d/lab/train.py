"""Train the learned matcher of :mod:`qreg3d.frontend.learned` (Q-REG*, paper section 3.3).

    python -m qreg3d.lab.train --config configs/matcher_base.json --steps 5 --out /tmp/x
    python -m qreg3d.lab.train --config configs/matcher_qreg.json --seed 1 --out runs/qreg-s1 [--resume]

Config: :class:`TrainConfig` (with :class:`ModelConfig`, :class:`DataConfig`); a JSON file gives any subset of
its keys, unknown keys are refused by name.  See configs/matcher_base.json (lambda_pose = 0: matching +
confidence loss only) and configs/matcher_qreg.json (lambda_pose > 0: + L_pose through the differentiable Q-REG solver).

Data: synthetic room scan pairs (``qreg3d.data.synthetic.scan_pairs``, seeded) + the real 3DMatch pairs of
``data.real_root`` except the held-out pairs (any pair with a fragment in ``data.holdout_fragments``,
default 21 and 34: 9 of the 19 pairs, never trained on; validation and the benchmark use them).

Outputs in --out: ``last.pt`` (model, optimizer, step, RNG states; ``--resume`` continues from it),
``model.pt`` (float32 state_dict + config only, small), ``log.jsonl`` (one line per logged step / validation).
Both .pt files hold only tensors and plain data (a JSON-able config, the numpy RNG state as a dict of ints)
and are read back with ``torch.load(weights_only=True)``; the preprocessing cache is one ``.npz`` of plain
arrays (``allow_pickle=False``): no file this module reads can run code (docs/file-safety.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..data.io import ENTRY_ERRORS, PointCloudIOError, one_line
from ..data.safe_pickle import load_torch
from ..geometry import transform_points
from ..frontend.learned import (DEFAULT_FPFH_SCALES, MAX_MATCHES, Geometry, Matcher, geometry, match, matcher_losses,
                      pose_loss_term)
from ..preprocess import voxel_downsample

@dataclass
class ModelConfig:
    """The network (:class:`qreg3d.frontend.learned.Matcher` arguments): neighbours per patch, widths, FPFH radii (in
    keypoint voxels)."""

    k: int = 32
    hidden: int = 64
    dim: int = 32
    fpfh_scales: list = field(default_factory=lambda: list(DEFAULT_FPFH_SCALES))


@dataclass
class DataConfig:
    """Training pairs: ``synthetic_room`` seeded synthetic room scans (overlaps drawn from ``synthetic_overlaps``),
    the real 3DMatch pairs of ``real_root`` (None: :func:`default_real_root`) when ``real``, except those with a
    fragment in ``holdout_fragments``, and ``fragment_views`` self-supervised pairs cut from each training
    fragment (:func:`fragment_views`, seeded by ``views_seed``)."""

    synthetic_room: int = 12
    synthetic_seed: int = 1000
    synthetic_overlaps: list = field(default_factory=lambda: [0.3, 0.9])
    fragment_views: int = 0
    views_seed: int = 0
    real_root: str | None = None
    real: bool = True
    holdout_fragments: list = field(default_factory=lambda: [21, 34])


@dataclass
class TrainConfig:
    """Everything a training run depends on; a JSON config (configs/*.json) gives any subset of these keys
    (``model`` and ``data`` as objects of their own keys), unknown keys are refused by name.

    Optimisation: ``steps`` Adam steps at ``lr`` (``weight_decay``, gradient norm clipped to ``grad_clip``).
    Geometry: keypoints at ``voxel_size`` (m), local surfaces in clouds at ``dense_voxel``.  Sampling per step:
    ``num_source`` source keypoints, ``num_target`` target keypoints; a pair is positive within
    ``positive_radius`` keypoint voxels under GT.  Losses: matching + ``conf_weight`` x confidence, plus
    ``lambda_pose`` x L_pose (paper section 3.3) from step ``pose_start`` on ``pose_num`` matches, quadrics of
    ``pose_k`` neighbours, robust scale ``gamma`` (m), ``pose_kind`` "l1", among the "confident" matches or
    the "correct" ones (``pose_on``).  Logging: every ``log_every`` steps, checkpoint every ``save_every``,
    validation (``val_pairs`` held-out pairs, ``val_method``) every ``val_every`` steps (0: never).
    ``threads``: torch threads.  ``cache_dir``: preprocessed training pairs (None: no cache).
    """

    name: str = "matcher"
    seed: int = 0
    steps: int = 600
    lr: float = 2e-3
    weight_decay: float = 0.0
    grad_clip: float = 5.0
    voxel_size: float = 0.05
    dense_voxel: float = 0.025
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    num_source: int = 512
    num_target: int = 768
    positive_radius: float = 1.5
    conf_weight: float = 1.0
    lambda_pose: float = 0.0
    pose_start: int = 0
    pose_num: int = 128
    pose_k: int = 32
    gamma: float = 0.2
    pose_kind: str = "l1"
    pose_on: str = "confident"
    log_every: int = 25
    save_every: int = 100
    val_every: int = 0
    val_pairs: int = 0
    val_method: str = "qreg"
    threads: int = 1
    cache_dir: str | None = None

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> "TrainConfig":
        """The config of a JSON object; ValueError naming an unknown key or a value of the wrong type."""
        return _from_dict(cls, data, where)


_NESTED = {"model": ModelConfig, "data": DataConfig}


def _from_dict(cls, data, where: str):
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; known keys: {', '.join(fields)}")
    values = {}
    for key, value in data.items():
        if key in _NESTED and cls is TrainConfig:
            values[key] = _from_dict(_NESTED[key], value, f"{where}.{key}")
            continue
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if not _type_ok(value, default):
            want = "a string or null" if default is None else type(default).__name__
            raise ValueError(f"{where}.{key}: expected {want}, got {type(value).__name__} {value!r}")
        values[key] = value
    return cls(**values)


def _type_ok(value, default) -> bool:
    """Whether a JSON ``value`` may replace ``default``: same type (an int for a float; null or a string for an
    optional path); a bool is never a number."""
    if default is None:
        return value is None or isinstance(value, str)
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))


THRESHOLD = 0.075  # inlier threshold of the registration (3 x the 2.5 cm dense voxel, benchmarks/real_pairs.py)


def default_real_root() -> Path:
    """$QREG3D_DATA/3dmatch, else shared/data/3dmatch beside the checkout (or beside the working directory)."""
    import os

    if "QREG3D_DATA" in os.environ:
        return Path(os.environ["QREG3D_DATA"]) / "3dmatch"
    for base in (Path(__file__).resolve().parents[3], Path.cwd().resolve().parent):
        if (base / "shared" / "data" / "3dmatch").exists():
            return base / "shared" / "data" / "3dmatch"
    return Path.cwd().resolve().parent / "shared" / "data" / "3dmatch"


def load_config(path=None, **overrides) -> TrainConfig:
    """The defaults, updated by the JSON file ``path`` (any subset of :class:`TrainConfig`'s keys) and by the
    ``overrides`` that are not None (e.g. ``seed=``, ``steps=`` from the command line)."""
    cfg = TrainConfig() if path is None else TrainConfig.from_dict(json.loads(Path(path).read_text()), str(path))
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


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
    from ..data.threedmatch import load_fragment_pairs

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
    from ..data.synthetic import scan_pairs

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


# ----------------------------------------------------------------------------- evaluation
def evaluate(model, pairs, voxel=0.05, dense_voxel=0.025, methods=("qreg",), seed=0, max_matches=MAX_MATCHES,
             mutual=False, use_scores=True, return_rows=False):
    """IR / FMR / RR (+ RRE, RTE, RMSE) of a matcher on real pairs (objects with name, source, target,
    transformation), one registration per method in ``methods`` (``qreg3d.register`` names).

    model: a :class:`~qreg3d.frontend.learned.Matcher` (matched by :func:`~qreg3d.frontend.learned.match` with ``mutual`` and
    ``max_matches``), or any callable ``(src_kp (N, 3), tgt_kp (M, 3), voxel) -> (corr (K, 2), scores (K,))``
    (e.g. FPFH, for a reference row).  Registration as ``register_clouds``: matches of the ``voxel``
    keypoints given as coordinates, local surfaces in the ``dense_voxel`` clouds, inlier threshold 7.5 cm,
    the confidences passed as ``scores`` (support weights) unless ``use_scores`` is False (plain inlier counts,
    as the paper's inference);
    RR: RMSE of the GT correspondences (dense source points with a GT neighbour within 3.75 cm) < 0.2 m.

    Each registration is the benchmark harness' (:func:`qreg3d.lab.bench.register_pair`, scored by its
    "3dmatch-rmse" protocol): the same call and the same rule as ``qreg3d bench --dataset 3dmatch-all``; the
    matcher, a live model, is the one part no bench configuration can name (docs/bench.md).
    """
    from .bench import parse_method_spec, register_pair
    from ..data.pairs import BenchPair
    from .metrics import PROTOCOLS, inlier_ratio

    if isinstance(model, Matcher):
        model.eval()
        net = model

        def model(a, b, v):
            return match(net, a, b, v, mutual=mutual, max_matches=max_matches)
    rows = []
    for i, pr in enumerate(pairs):
        src, tgt = voxel_downsample(pr.source, voxel), voxel_downsample(pr.target, voxel)
        corr, scores = model(src, tgt, voxel)
        p, q = src[corr[:, 0]], tgt[corr[:, 1]]
        T = pr.transformation
        dense = BenchPair("3dmatch-all", pr.name.rsplit("/", 1)[0], pr.name, voxel_downsample(pr.source, dense_voxel),
                          voxel_downsample(pr.target, dense_voxel), T)
        row = {"name": pr.name, "matches": len(corr), "ir": inlier_ratio(p, q, T, 0.1)}
        for m in methods:  # fewer than 3 matches: register_pair's failure, the identity
            Te, _, _, seconds = register_pair(dense, p, q, scores if use_scores else None, parse_method_spec(m),
                                              THRESHOLD, seed + i, superpoint=0.3)
            e = PROTOCOLS["3dmatch-rmse"](Te, dense)
            row[m] = {"rre": e["rre"], "rte": e["rte"], "rmse": e["rmse"], "time": seconds, "ok": e["success"]}
        rows.append(row)
    from .metrics import feature_match_recall

    summary = {"ir": float(np.mean([r["ir"] for r in rows])),
               "fmr": feature_match_recall([r["ir"] for r in rows])}
    for m in methods:
        summary[f"rr_{m}"] = float(np.mean([r[m]["ok"] for r in rows]))
    return (summary, rows) if return_rows else summary


# ----------------------------------------------------------------------------- training
def plain_config(cfg) -> dict:
    """The config (a :class:`TrainConfig`) as JSON data (str / int / float / bool / None / list / dict): what a
    checkpoint stores, so that it loads with ``torch.load(weights_only=True)``; TypeError for anything else."""
    return json.loads(json.dumps(dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg))


def export(model, cfg, path):
    """Small file: float32 state_dict + config."""
    sd = {k: v.detach().to("cpu", torch.float32).clone() for k, v in model.state_dict().items()}
    torch.save({"state_dict": sd, "config": plain_config(cfg)}, path)


def resume_from(path, model, opt, rng) -> int:
    """Restore model, optimizer and RNG states from a ``last.pt`` (``torch.load(weights_only=True)``);
    returns its step. PointCloudIOError (UnsafeFileError for a file that asks to run code) naming the file."""
    ck = load_torch(path, "qreg3d training checkpoint")
    try:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
        return int(ck["step"])
    except ENTRY_ERRORS + (RuntimeError,) as e:
        raise PointCloudIOError(f"{path}: not a qreg3d training checkpoint ({one_line(e)})") from None


def train(cfg, out_dir, resume=False, log=print):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = Matcher(**dataclasses.asdict(cfg.model))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step = 0
    last = out / "last.pt"
    if resume and last.exists():
        step = resume_from(last, model, opt, rng)
        log(f"resumed from {last} at step {step}")
    t0 = time.perf_counter()
    data = load_training_data(cfg, log)
    val = []
    if cfg.val_every and cfg.val_pairs:
        val = real_pairs(cfg.data.real_root, cfg.data.holdout_fragments, True,
                         cfg.dense_voxel)[: cfg.val_pairs]
    log(f"{len(data)} training pairs, {len(val)} validation pairs, data {time.perf_counter() - t0:.1f} s")
    logf = open(out / "log.jsonl", "a")

    def save():
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                    "config": plain_config(cfg), "numpy_rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state()}, last)

    try:
        from tqdm import tqdm  # the torch extra installs it; without it: log lines only
        bar = tqdm(total=cfg.steps, initial=step, file=sys.stderr, desc=cfg.name, dynamic_ncols=True)
        write = bar.write if log is print else log  # log lines above the bar, not through it
    except ImportError:
        bar, write = None, log
    t_train, acc = time.perf_counter(), {}
    while step < cfg.steps:
        model.train()
        pr = data[rng.integers(len(data))]
        si, ti, pos = pr.sample(rng, cfg.num_source, cfg.num_target)
        fs, ft = model.describe(pr.gs, si), model.describe(pr.gt, ti)
        tgt_pts = torch.as_tensor(pr.gt.points[ti], dtype=fs.dtype)
        o = model.match(fs, ft, tgt_pts)
        pos_t = torch.as_tensor(pos)
        correct = pos_t[torch.arange(len(si)), o["j"]]
        losses = matcher_losses(o, pos_t, correct)
        loss = losses["match"] + cfg.conf_weight * losses["conf"]
        stats = {"match": losses["match"].item(), "conf": losses["conf"].item(), "acc": float(correct.float().mean())}
        if cfg.lambda_pose > 0 and step >= cfg.pose_start:
            ev = pr.gs.points[si[pr.has_pos[si]]]
            if len(ev) >= 3:
                lp = pose_loss_term(o, torch.as_tensor(pr.gs.points[si]), torch.as_tensor(pr.dense_s),
                                    torch.as_tensor(pr.dense_t), pr.T, ev, num=cfg.pose_num, k=cfg.pose_k,
                                    gamma=cfg.gamma, kind=cfg.pose_kind,
                                    among=correct if cfg.pose_on == "correct" else None)
                loss = loss + cfg.lambda_pose * lp["pose"]
                stats.update(pose=lp["pose"].item(), pose_good=lp["pose_good"])
        opt.zero_grad()
        loss.backward()
        for prm in model.parameters():  # a degenerate patch may leave a non-finite gradient: drop it
            if prm.grad is not None:
                torch.nan_to_num_(prm.grad, nan=0.0, posinf=0.0, neginf=0.0)
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        step += 1
        for k, v in stats.items():
            acc.setdefault(k, []).append(v)
        if bar is not None:
            bar.update(1)
        if step % cfg.log_every == 0 or step == cfg.steps:
            rec = {"step": step, "time": round(time.perf_counter() - t_train, 1),
                   **{k: round(float(np.mean(v)), 4) for k, v in acc.items()}}
            acc = {}
            write(json.dumps(rec))
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
        if val and step % cfg.val_every == 0:
            s = evaluate(model, val, cfg.voxel_size, cfg.dense_voxel, (cfg.val_method,))
            rec = {"step": step, "val": s}
            write(json.dumps(rec))
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
        if step % cfg.save_every == 0 or step == cfg.steps:
            save()
    if bar is not None:
        bar.close()
    logf.close()
    export(model, cfg, out / "model.pt")
    log(f"done: step {step}, training {time.perf_counter() - t_train:.1f} s, wrote {out / 'model.pt'}")
    return model


def main(argv=None):
    ap = argparse.ArgumentParser(description="train the learned matcher (Q-REG*)", epilog="""examples:
  python -m qreg3d.lab.train --config configs/matcher_base.json --steps 5 --out /tmp/try
  python -m qreg3d.lab.train --config configs/matcher_qreg.json --seed 1 --out runs/qreg-s1 --resume""",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, help="JSON config (default: built-in defaults)")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None, help="override the config's steps")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    args = ap.parse_args(argv)
    try:
        train(load_config(args.config, seed=args.seed, steps=args.steps), args.out, resume=args.resume)
    except (PointCloudIOError, ValueError) as e:  # a bad or unsafe --resume checkpoint: one line, exit 2 (as the CLI)
        print(f"qreg3d train: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["DataConfig", "ModelConfig", "PairData", "THRESHOLD", "TrainConfig", "build_training_data",
           "cache_arrays", "default_real_root", "evaluate", "export", "fragment_views", "load_config",
           "load_training_data", "main", "pairs_from_cache", "plain_config", "real_pairs", "resume_from", "train"]
