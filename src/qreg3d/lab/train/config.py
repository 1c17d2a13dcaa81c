"""The training configuration: :class:`TrainConfig` (model, data, optimisation), read from JSON and checked field by field."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from ...data.budget import read_json
from ...frontend.learned import DEFAULT_FPFH_SCALES

__all__ = ["DataConfig", "ModelConfig", "THRESHOLD", "TrainConfig", "default_real_root", "load_config"]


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
        why = _value_problem(key, value)
        if why:
            raise ValueError(f"{where}.{key}: {why}, got {str(value)[:60]}")
        values[key] = value
    return cls(**values)


# sizes that allocate (network widths, neighbours, keypoints per step, threads): a hostile config must not ask
# for terabytes; every other integer is a count or a seed in [0, 2**31)
_CAPS = {"k": 1024, "pose_k": 1024, "hidden": 4096, "dim": 4096, "num_source": 10**6, "num_target": 10**6,
         "pose_num": 10**6, "threads": 1024, "synthetic_room": 10**5, "fragment_views": 10**4, "val_pairs": 10**5}
_MAX_LIST = 1000


def _value_problem(key: str, value) -> str | None:
    """Why a JSON value of the right type is still not one a training run can take, or None."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return "expected a finite number"
    if isinstance(value, int) and not 0 <= value <= _CAPS.get(key, 2**31 - 1):
        return f"expected an integer in [0, {_CAPS.get(key, 2**31 - 1)}]"
    if isinstance(value, list):
        if len(value) > _MAX_LIST:
            return f"expected at most {_MAX_LIST} entries"
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            return "expected a list of finite numbers"
    return None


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
    cfg = TrainConfig() if path is None else TrainConfig.from_dict(read_json(path, "training config"), str(path))
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
