"""Self-similar synthetic scenes: where the surfaces leave a pose free to slide (issue 23).

Each scene is sampled on its surfaces (uniform density, Gaussian noise); a pair is two overlapping windows of it
along the scene's axis (x), the target window moved by a known rigid transform.  Kinds:

* ``corridor``: floor, ceiling and two side walls along x (no end walls): translation along x is free;
* ``road``: ground, two facades and poles every ``pole_spacing`` metres: only the poles pin x, every
  ``pole_spacing`` metres the same way (a rival pose in another basin);
* ``tunnel``: a cylinder along x: x translation and rotation about x are free;
* ``plane``: one plane: two translations and one rotation are free;
* ``walls``: two parallel walls: translation in their plane and rotation about their normal are free;
* ``room``: a closed box (every direction fixed), the reference.

Example:
    >>> from qreg3d.data.scenes_selfsimilar import self_similar_pair
    >>> pr = self_similar_pair("corridor", seed=0, length=20.0)
    >>> pr.source.shape[1], pr.transformation.shape
    (3, (4, 4))
"""
from __future__ import annotations

import numpy as np

from ..checks import one_of
from ..geometry import rotate_translate, rotation_zyx
from .pairs import BenchPair

__all__ = ["SELF_SIMILAR_KINDS", "scene_points", "self_similar_pair"]

SELF_SIMILAR_KINDS = ("corridor", "road", "tunnel", "plane", "walls", "room")


def _rect(rng, n, origin, u, v):
    """n points uniform on the rectangle origin + a u + b v, a, b in [0, 1]."""
    a, b = rng.uniform(size=(2, n, 1))
    return np.asarray(origin) + a * np.asarray(u, dtype=float) + b * np.asarray(v, dtype=float)


def _cylinder(rng, n, centre, axis_len, radius):
    """n points on a cylinder along x from centre[0] over axis_len with the given radius."""
    s, phi = rng.uniform(0, axis_len, n), rng.uniform(0, 2 * np.pi, n)
    return np.c_[centre[0] + s, centre[1] + radius * np.cos(phi), centre[2] + radius * np.sin(phi)]


def scene_points(kind: str, rng, length: float, density: float = 40.0, pole_spacing: float = 8.0) -> np.ndarray:
    """(N, 3) points on the surfaces of a ``kind`` scene (x from 0 to ``length``), ~``density`` points per m^2."""
    one_of("kind", kind, SELF_SIMILAR_KINDS)
    L, w, h = length, 3.0, 2.5
    parts = []

    def rect(origin, u, v):
        area = np.linalg.norm(np.cross(u, v))
        parts.append(_rect(rng, max(int(density * area), 10), origin, u, v))

    if kind in ("corridor", "room"):
        rect((0, 0, 0), (L, 0, 0), (0, w, 0))
        rect((0, 0, h), (L, 0, 0), (0, w, 0))
        rect((0, 0, 0), (L, 0, 0), (0, 0, h))
        rect((0, w, 0), (L, 0, 0), (0, 0, h))
        if kind == "room":
            rect((0, 0, 0), (0, w, 0), (0, 0, h))
            rect((L, 0, 0), (0, w, 0), (0, 0, h))
    elif kind == "road":
        W = 12.0
        rect((0, 0, 0), (L, 0, 0), (0, W, 0))
        rect((0, 0, 0), (L, 0, 0), (0, 0, 8.0))
        rect((0, W, 0), (L, 0, 0), (0, 0, 8.0))
        for x in np.arange(pole_spacing / 2, L, pole_spacing):  # repeated poles at both kerbs
            for y in (1.5, W - 1.5):
                parts.append(_pole(rng, int(density * 2 * np.pi * 0.15 * 5), x, y))
    elif kind == "tunnel":
        parts.append(_cylinder(rng, int(density * 2 * np.pi * 2.5 * L), (0, 0, 0), L, 2.5))
    elif kind == "plane":
        rect((0, 0, 0), (L, 0, 0), (0, L / 2, 0))
    else:  # "walls"
        rect((0, 0, 0), (L, 0, 0), (0, 0, h))
        rect((0, w, 0), (L, 0, 0), (0, 0, h))
    return np.concatenate(parts)


def _pole(rng, n, x, y, radius=0.15, height=5.0):
    """n points on a vertical pole (cylinder along z) at (x, y)."""
    phi, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, height, n)
    return np.c_[x + radius * np.cos(phi), y + radius * np.sin(phi), z]


def self_similar_pair(kind: str, seed: int = 0, *, length: float = 30.0, overlap: float = 0.6,
                      noise: float = 0.01, density: float = 40.0) -> BenchPair:
    """Two overlapping windows of a ``kind`` scene: source x in [0, (1 + overlap) L / 2], target the rest from
    (1 - overlap) L / 2, moved by a random yaw (< 30 deg), small tilt and a few metres; GT source -> target."""
    rng = np.random.default_rng(seed)
    pts = scene_points(kind, rng, length, density)
    a, b = (1 + overlap) * length / 2, (1 - overlap) * length / 2
    src = pts[pts[:, 0] <= a] if kind not in ("room",) else pts
    tgt = pts[pts[:, 0] >= b] if kind not in ("room",) else pts.copy()
    src = src + rng.normal(0, noise, src.shape)
    tgt = tgt + rng.normal(0, noise, tgt.shape)
    R = rotation_zyx(np.radians(rng.uniform(-30, 30)), np.radians(rng.uniform(-3, 3)), np.radians(rng.uniform(-3, 3)))
    t = rng.uniform(-3, 3, 3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return BenchPair(dataset="self-similar", scene=kind, name=f"{kind}-{length:g}m-{seed}", source=src, target=rotate_translate(R, t, tgt),
                     transformation=T, info={"kind": kind, "length": length})
