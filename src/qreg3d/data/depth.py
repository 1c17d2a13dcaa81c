"""Depth-camera scans of synthetic scenes, and deterministic source / target scan pairs with ground truth.

A scan is rendered like a depth sensor: a pinhole camera casts rays (:func:`~qreg3d.data.raycast.cast_rays`),
keeps the nearest hit over all primitives (so views self-occlude), adds range noise along the ray, drops some
returns and voxel-downsamples. Points are returned in each camera's own frame (OpenCV convention: x right, y down,
z forward), so the ground truth is a genuine rigid motion. Only ``np.random.default_rng`` is used: equal arguments
give bit-identical arrays.
"""
from __future__ import annotations

import numpy as np

from ..checks import POSITIVE, Bounds
from ..geometry import overlap_fraction, relative_pose, transform_points
from ..preprocess import voxel_downsample
from .pairs import BenchPair
from .raycast import cast_rays
from .scenes import make_scene

__all__ = ["SENSORS", "render_scan", "scan_pair", "scan_pairs"]

# Per scene kind: voxel size, sensor max range and horizontal FOV.
SENSORS = {
    "room": dict(voxel=0.025, max_range=6.0, hfov=65.0),
    "objects": dict(voxel=0.01, max_range=3.0, hfov=60.0),
}


def _look(pos, yaw, pitch, roll):
    """(4, 4) camera-to-world pose: optical axis at yaw (about world z) and pitch (up from
    horizontal), rolled about the optical axis. Camera axes: x right, y down, z forward."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    cr, sr = np.cos(roll), np.sin(roll)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([cr * right + sr * down, -sr * right + cr * down, f])
    pose[:3, 3] = pos
    return pose


def _pixel_rays(resolution, hfov_deg):
    """(H*W, 3) unit ray directions in the camera frame, row-major over (v, u)."""
    w, h = resolution
    f = 0.5 * w / np.tan(np.radians(hfov_deg) / 2)
    u, v = np.meshgrid(np.arange(w) - (w - 1) / 2, np.arange(h) - (h - 1) / 2)
    d = np.stack([u / f, v / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def render_scan(scene, cam_to_world, rng, *, resolution=(240, 180), hfov_deg=65.0, noise=0.005,
                max_range=6.0, dropout=0.03, voxel_size=0.025):
    """Simulated depth scan -> (K, 3) float64 points in the camera frame (x right, y down, z fwd).

    cam_to_world: (4, 4) pose. Range noise is Gaussian along each ray, sigma growing linearly with
    range t like a structured-light sensor: noise * max(0.3, t / 2.5 m). A random `dropout`
    fraction of returns and all beyond max_range are lost; then voxel-downsampled to voxel_size."""
    dirs = _pixel_rays(resolution, hfov_deg)
    t = cast_rays(scene, cam_to_world[:3, 3], dirs @ cam_to_world[:3, :3].T)
    keep = (t < max_range) & (rng.random(len(t)) >= dropout)
    t, dirs = t[keep], dirs[keep]
    t = t + noise * np.maximum(0.3, t / 2.5) * rng.standard_normal(len(t))
    return voxel_downsample(dirs * t[:, None], voxel_size)


# ----------------------------------------------------------------------------- scan pairs

def _view_family(kind, scene, rng):
    """A 1-D family pose(s), s in [0, 1], of camera-to-world poses; pose(0) is the source view and
    increasing s turns and moves the camera away from it (roughly decreasing overlap)."""
    deg = np.pi / 180
    droll, dpitch, sgn = rng.uniform(-5, 5) * deg, rng.uniform(-8, 8) * deg, rng.choice([-1.0, 1.0])
    roll0 = rng.uniform(-3, 3) * deg
    if kind == "room":
        hx, hy, _ = scene[0].size
        free = np.array([hx - 1.0, hy - 1.0])  # camera region, clear of the tall furniture
        yaw0, z0 = rng.uniform(-np.pi, np.pi), rng.uniform(1.3, 1.6)
        p0 = np.clip(-0.7 * free * (np.cos(yaw0), np.sin(yaw0)) + rng.uniform(-0.2, 0.2, 2), -free, free)
        pitch0 = rng.uniform(-25, -10) * deg
        step = rng.normal(size=2)
        step *= rng.uniform(0.5, 1.0) / np.linalg.norm(step)
        dz = rng.uniform(-0.15, 0.15)

        def pose(s):
            xy = np.clip(p0 + s * step, -free, free)
            yaw = yaw0 + s * sgn * 80 * deg
            return _look((*xy, z0 + s * dz), yaw, pitch0 + s * dpitch, roll0 + s * droll)
        return pose
    # objects: the look-at point sweeps across the table while the camera orbits it
    az0 = rng.uniform(-np.pi, np.pi)
    sweep = rng.uniform(0.9, 1.1) * np.array([np.sin(az0), -np.cos(az0)]) * sgn  # roughly sideways
    look0 = np.array([*(-0.5 * sweep + rng.uniform(-0.05, 0.05, 2)), 0.05])
    dist, el0 = rng.uniform(0.8, 1.0), rng.uniform(38, 50) * deg

    def pose(s):
        az, el = az0 + s * sgn * 55 * deg, el0 + s * dpitch
        look = look0 + s * np.array([*sweep, 0.0])
        pos = look + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return _look(pos, az + np.pi, -el, roll0 + s * droll)
    return pose


def _visible_fraction(scene, points_world, poses, cfg, tol, resolution=(64, 48)):
    """Cheap overlap estimate per candidate pose: fraction of points_world (N, 3) that project into
    the candidate's image, within max range and not behind its (coarse) depth map."""
    w, h = resolution
    dirs = _pixel_rays(resolution, cfg["hfov"])
    origins = np.concatenate([np.broadcast_to(p[:3, 3], dirs.shape) for p in poses])
    depth = cast_rays(scene, origins, np.concatenate([dirs @ p[:3, :3].T for p in poses]))
    depth = depth.reshape(len(poses), h, w)
    f = 0.5 * w / np.tan(np.radians(cfg["hfov"]) / 2)
    out = []
    for dmap, p in zip(depth, poses):
        pc = (points_world - p[:3, 3]) @ p[:3, :3]
        z = np.maximum(pc[:, 2], 1e-6)
        u, v = np.rint(pc[:, 0] / z * f + (w - 1) / 2), np.rint(pc[:, 1] / z * f + (h - 1) / 2)
        ok = (pc[:, 2] > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        rng_ = np.linalg.norm(pc[ok], axis=1)
        seen = (rng_ < cfg["max_range"]) & (rng_ <= dmap[v[ok].astype(int), u[ok].astype(int)] + tol)
        out.append(seen.sum() / max(len(points_world), 1))
    return np.array(out)


def scan_pair(kind="room", *, overlap=0.5, seed=0, noise=0.005, resolution=(240, 180),
              density_ratio=1.0) -> BenchPair:
    """Render a deterministic source/target scan pair of make_scene(kind, seed).

    Returns a BenchPair (dataset "synthetic", scene = kind, name e.g. "room-s0-o0.50"): source (N, 3) in the
    source camera frame, target (M, 3) in the target camera frame, transformation (4, 4) source -> target;
    ``overlap`` (info) = fraction of source points with a target point within 2 * max(source, target voxel)
    under the GT, ``voxel_size`` (info) = nominal point spacing of the source (target: voxel_size /
    sqrt(density_ratio)).

    overlap: requested overlap in [0.1, 0.9]; the target viewpoint is the member of a 1-D family
        of views whose estimated overlap is closest, and the measured value is reported.
    noise: range noise sigma in metres at 2.5 m depth (linear in depth, at least 0.3 * noise).
    resolution: (width, height) rays of the source camera.
    density_ratio: target rays per axis scale by sqrt(density_ratio) and its voxel size by
        1 / sqrt(density_ratio), so its point density is about density_ratio times the source's.
    """
    Bounds(float, 0, open_low=True, high=1, open_high=True).check("overlap", overlap)
    POSITIVE.check("density_ratio", density_ratio)
    scene, cfg = make_scene(kind, seed), SENSORS[kind]
    rng = np.random.default_rng([seed, 1])
    pose = _view_family(kind, scene, rng)
    scale = np.sqrt(density_ratio)
    vox_s, vox_t = cfg["voxel"], cfg["voxel"] / scale
    res_t = tuple(max(8, int(round(r * scale))) for r in resolution)
    sensor = dict(hfov_deg=cfg["hfov"], noise=noise, max_range=cfg["max_range"])

    src_pose = pose(0.0)
    source = render_scan(scene, src_pose, rng, resolution=resolution, voxel_size=vox_s, **sensor)
    # Pick the target view: estimate overlap along the family, render the best, then correct once
    # by the gap between estimate and measurement if that lands on a different candidate.
    poses = [pose(s) for s in np.linspace(0.0, 1.0, 26)]
    radius = 2 * max(vox_s, vox_t)
    est = _visible_fraction(scene, transform_points(src_pose, source), poses, cfg, tol=2 * radius)
    best, tried = None, set()
    k = int(np.argmin(np.abs(est - overlap)))
    while k not in tried and len(tried) < 2:
        tried.add(k)
        target = render_scan(scene, poses[k], rng, resolution=res_t, voxel_size=vox_t, **sensor)
        gt = relative_pose(poses[k], src_pose)
        got = overlap_fraction(source, target, gt, radius)
        if best is None or abs(got - overlap) < abs(best[2] - overlap):
            best = (target, gt, got)
        k = int(np.argmin(np.abs(est + (got - est[k]) - overlap)))
    target, gt, got = best
    return BenchPair("synthetic", kind, f"{kind}-s{seed}-o{overlap:.2f}", source, target, gt,
                     {"overlap": got, "voxel_size": vox_s})


def scan_pairs(n, kind="room", *, overlaps=(0.1, 0.9), seed=0, **kw) -> list[BenchPair]:
    """n deterministic pairs: pair i uses seed + i and an overlap spaced evenly over the
    (low, high) range `overlaps` (the midpoint when n == 1). kw go to scan_pair."""
    lo, hi = overlaps
    req = np.linspace(lo, hi, n) if n > 1 else [0.5 * (lo + hi)]
    return [scan_pair(kind, overlap=float(o), seed=seed + i, **kw) for i, o in enumerate(req)]
