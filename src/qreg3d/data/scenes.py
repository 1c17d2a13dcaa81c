"""Analytic synthetic scenes: lists of primitives (room box seen from inside, boxes, quadrics, tori) in a world
frame with z up, in metres.  ``make_scene`` builds a furnished room or objects on a table; ``street_scene`` a
straight street (ground, facades, parked cars, poles and trees) for the LiDAR generator.  Rendering them is the
job of :mod:`qreg3d.data.depth` (pinhole depth camera) and :mod:`qreg3d.data.lidar` (spinning LiDAR), both via
:func:`qreg3d.data.raycast.cast_rays`.  Only ``np.random.default_rng`` is used: equal seeds give equal scenes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import one_of
from ..geometry import rotation_zyx

__all__ = ["Primitive", "Scene", "SCENE_KINDS", "make_scene", "street_scene"]

SCENE_KINDS = ("objects", "room")


@dataclass(frozen=True)
class Primitive:
    """One analytic surface.

    kind: "room" (axis box seen from inside), "box", "ellipsoid", "cylinder" (capped),
        "hyperboloid" (one sheet, open ends: a vase), "paraboloid" (open bowl), "torus".
    center: (3,) float64 world position of the local origin.
    rotation: (3, 3) float64 local-to-world rotation (local z is the axis of revolution).
    size: kind-specific, metres. room/box: half extents (hx, hy, hz); ellipsoid: semi-axes
        (a, b, c); cylinder: (radius, half_height); hyperboloid: (waist_radius, c, half_height);
        paraboloid: (rim_radius, height), vertex at the origin; torus: (major, minor) radius.
    """
    kind: str
    center: np.ndarray
    rotation: np.ndarray
    size: tuple


Scene = list[Primitive]


# ----------------------------------------------------------------------------- scenes

def _rot(yaw=0.0, tilt=0.0):
    """(3, 3) rotation: tilt about local x, then yaw about world z."""
    cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    return rz @ rx


def _prim(kind, center, size, yaw=0.0, tilt=0.0):
    return Primitive(str(kind), np.asarray(center, dtype=np.float64), _rot(yaw, tilt),
                     tuple(float(s) for s in size))


def _free_spot(rng, taken, radius, sampler, tries=200):
    """Rejection-sample sampler() -> array whose [:2] is an (x, y) with a footprint circle of
    `radius` clear of the `taken` list of (xy, radius); the spot is appended to taken."""
    for _ in range(tries):
        spot = sampler()
        if all(np.hypot(*(spot[:2] - c)) > radius + r + 0.05 for c, r in taken):
            break
    taken.append((spot[:2], radius))
    return spot


def _room_scene(rng):
    hx, hy, hz = rng.uniform(2.0, 3.0), rng.uniform(1.75, 2.5), rng.uniform(1.25, 1.5)
    scene, taken = [_prim("room", (0, 0, hz), (hx, hy, hz))], []

    def wall(depth, radius):
        # (x, y, yaw): `depth` m from a random wall, yaw turns local x towards that wall.
        def pick():
            u, d = rng.uniform(-0.8, 0.8), [hx - depth, depth - hx, hy - depth, depth - hy]
            side = rng.integers(4)
            return np.array([d[side], u * hy, 0.0] if side < 2 else [u * hx, d[side], np.pi / 2])
        return _free_spot(rng, taken, radius, pick)

    def anywhere():
        return rng.uniform([-hx + 0.6, -hy + 0.6], [hx - 0.6, hy - 0.6])

    # Tall furniture against the walls, more than 1 m from where cameras stand.
    for _ in range(2):  # cabinets / sideboards
        h = rng.uniform([0.2, 0.35, 0.4], [0.3, 0.6, 1.0])
        x, y, yaw = wall(h[0] + 0.03, np.hypot(h[0], h[1]))
        scene.append(_prim("box", (x, y, h[2]), h, yaw=yaw))
    r = rng.uniform(0.15, 0.25)  # pillar
    x, y, _ = wall(r + rng.uniform(0.1, 0.3), r)
    scene.append(_prim("cylinder", (x, y, hz), (r, hz)))
    x, y, _ = wall(0.3, 0.22)  # floor lamp: thin stand + ellipsoid shade
    scene += [_prim("cylinder", (x, y, 0.75), (0.02, 0.75)),
              _prim("ellipsoid", (x, y, 1.6), (0.2, 0.2, rng.uniform(0.12, 0.2)))]
    # Low furniture anywhere (below camera height): table with legs, vase and bowl on it.
    tx, ty = _free_spot(rng, taken, 0.75, anywhere)
    yaw, top = rng.uniform(-np.pi, np.pi), rng.uniform([0.45, 0.3], [0.7, 0.45])
    on_table = lambda fx, fy: _rot(yaw)[:2, :2] @ (top * (fx, fy)) + (tx, ty)  # noqa: E731
    scene.append(_prim("box", (tx, ty, 0.74), (*top, 0.02), yaw=yaw))
    for fx, fy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        scene.append(_prim("cylinder", (*on_table(0.9 * fx, 0.85 * fy), 0.36), (0.025, 0.36)))
    scene.append(_prim("hyperboloid", (*on_table(0.5, 0.3), 0.88), (0.05, 0.08, 0.12)))
    scene.append(_prim("paraboloid", (*on_table(-0.4, -0.2), 0.76), (rng.uniform(0.1, 0.15), 0.07)))
    # Curved things on the floor: bin, ring (torus), beanbag (ellipsoid), balls / lying tubes.
    r, h = rng.uniform(0.12, 0.18), rng.uniform(0.18, 0.3)
    scene.append(_prim("cylinder", (*_free_spot(rng, taken, r, anywhere), h), (r, h)))
    big, small = rng.uniform(0.22, 0.32), rng.uniform(0.07, 0.11)
    scene.append(_prim("torus", (*_free_spot(rng, taken, big + small, anywhere), small), (big, small)))
    a = rng.uniform([0.35, 0.3, 0.28], [0.5, 0.45, 0.4])
    scene.append(_prim("ellipsoid", (*_free_spot(rng, taken, a[0], anywhere), 0.7 * a[2]), a,
                       yaw=rng.uniform(-np.pi, np.pi)))
    for _ in range(rng.integers(2, 5)):
        r, h, yaw = rng.uniform(0.08, 0.2), rng.uniform(0.3, 0.5), rng.uniform(-np.pi, np.pi)
        if rng.random() < 0.5:
            scene.append(_prim("ellipsoid", (*_free_spot(rng, taken, r, anywhere), r), (r, r, r)))
        else:
            xy = _free_spot(rng, taken, h, anywhere)
            scene.append(_prim("cylinder", (*xy, r), (r, h), yaw=yaw, tilt=np.pi / 2))
    # Ceiling lamp, well above the camera.
    scene.append(_prim("ellipsoid", (*anywhere(), 2 * hz - 0.45), (0.3, 0.3, 0.12)))
    return scene


def _objects_scene(rng):
    scene = [_prim("box", (0, 0, -0.02), (0.9, 0.6, 0.02))]  # 1.8 x 1.2 m table top
    taken = []
    kinds = ["torus", "ellipsoid", "cylinder"]
    kinds += list(rng.choice(["ellipsoid", "cylinder", "hyperboloid", "paraboloid", "box", "torus"],
                             size=rng.integers(3, 5), replace=False))
    for kind in kinds:
        yaw, u = rng.uniform(-np.pi, np.pi), rng.random()
        if kind == "ellipsoid":
            a = rng.uniform([0.1, 0.07, 0.05], [0.2, 0.14, 0.12])
            foot, z, size, tilt = a[0], 0.8 * a[2], a, 0.0
        elif kind == "cylinder":
            r, h = rng.uniform(0.04, 0.1), rng.uniform(0.06, 0.18)
            lying = u < 0.4
            foot, z, size, tilt = max(r, h) if lying else r, r if lying else h, (r, h), np.pi / 2 * lying
        elif kind == "torus":
            big, small = rng.uniform(0.09, 0.15), rng.uniform(0.025, 0.05)
            standing = u < 0.5
            foot, z, size = big + small, big + small if standing else small, (big, small)
            tilt = np.pi / 2 * standing
        elif kind == "hyperboloid":
            a, c, h = rng.uniform(0.04, 0.07), rng.uniform(0.05, 0.1), rng.uniform(0.08, 0.15)
            foot, z, size, tilt = a * np.sqrt(1 + (h / c) ** 2), h, (a, c, h), 0.0
        elif kind == "paraboloid":
            w = rng.uniform(0.08, 0.15)
            foot, z, size, tilt = w, 0.0, (w, rng.uniform(0.05, 0.1)), 0.0
        else:  # box
            h = rng.uniform(0.04, 0.12, size=3)
            foot, z, size, tilt = np.hypot(h[0], h[1]), h[2], h, 0.0
        xy = _free_spot(rng, taken, foot, lambda: rng.uniform([-0.65, -0.4], [0.65, 0.4]))
        scene.append(_prim(kind, (*xy, z), size, yaw=yaw, tilt=tilt))
    return scene


def make_scene(kind: str, seed: int) -> Scene:
    """Random analytic scene. kind "room": a 4-6 m room with furniture; "objects": curved objects
    on a 1.8 x 1.2 m table top. Returns a list of Primitive (world frame, z up, metres)."""
    one_of("scene kind", kind, sorted(SCENE_KINDS))
    rng = np.random.default_rng(seed)
    return _room_scene(rng) if kind == "room" else _objects_scene(rng)


# ----------------------------------------------------------------------------- LiDAR street

def _p(kind, center, size, yaw=0.0):
    return Primitive(kind, np.asarray(center, dtype=np.float64), rotation_zyx(yaw), tuple(float(s) for s in size))


def street_scene(seed, length=(-60.0, 110.0)):
    """Random straight street along world x (z up, metres): list of synthetic Primitives."""
    rng = np.random.default_rng([int(seed), 7])
    x0, x1 = length
    w = rng.uniform(6.0, 9.0)  # half width, facade to facade / 2 (road + sidewalks)
    scene = [_p("box", ((x0 + x1) / 2, 0.0, -0.1), ((x1 - x0) / 2 + 20, w + 30.0, 0.1))]  # ground
    for side in (-1.0, 1.0):
        x = x0 + rng.uniform(0, 5)
        while x < x1:  # facades with gaps
            L, D, H = rng.uniform(8, 25), rng.uniform(8, 12), rng.uniform(6, 20)
            setback = rng.uniform(0, 1.5)
            scene.append(_p("box", (x + L / 2, side * (w + setback + D / 2), H / 2), (L / 2, D / 2, H / 2),
                            yaw=np.radians(rng.uniform(-3, 3))))
            x += L + rng.uniform(0.0, 6.0)
        x = x0 + rng.uniform(0, 8)
        while x < x1:  # parked cars, some gaps
            if rng.random() < 0.7:
                h = (rng.uniform(1.9, 2.4), rng.uniform(0.85, 1.0), rng.uniform(0.7, 0.85))
                scene.append(_p("box", (x, side * (w - 2.6 + rng.uniform(-0.2, 0.2)), h[2] + 0.15), h,
                                yaw=np.radians(rng.uniform(-6, 6))))
            x += rng.uniform(5.0, 9.0)
        x = x0 + rng.uniform(0, 10)
        while x < x1:  # poles and trees on the sidewalk
            y = side * (w - 0.6)
            if rng.random() < 0.5:
                hh = rng.uniform(3.0, 4.0)
                scene.append(_p("cylinder", (x, y, hh), (rng.uniform(0.08, 0.15), hh)))
            else:
                th = rng.uniform(1.2, 1.8)
                scene.append(_p("cylinder", (x, y, th), (rng.uniform(0.12, 0.25), th)))
                a = rng.uniform([1.2, 1.2, 1.5], [2.2, 2.2, 2.8])
                scene.append(_p("ellipsoid", (x, y, 2 * th + 0.7 * a[2]), a, yaw=rng.uniform(-np.pi, np.pi)))
            x += rng.uniform(8.0, 16.0)
    return scene
