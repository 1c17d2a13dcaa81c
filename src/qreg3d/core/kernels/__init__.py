"""Compiled (numba) inference kernels of the core, each held to its array-API reference by tests/test_kernels.py.

Nothing is imported or compiled at ``import qreg3d``: :func:`warmup` (called by the estimators before their first
stage, and timed apart as ``timings["warmup"]``) imports numba, points its on-disk cache somewhere writable and
compiles (or loads from that cache) every kernel on a tiny input.  Kernels are ``cache=True``; numba keeps the
cache beside the package, or where that is not writable in ``$NUMBA_CACHE_DIR`` if set, else in a user cache dir
(:func:`cache_dir`).  Compiled serial (a fork or a second thread after a parallel call is unsafe with numba's
threading layers, see _surface.py), so results do not depend on ``NUMBA_NUM_THREADS`` either.

Example::

    >>> import numpy as np
    >>> from qreg3d.core import kernels
    >>> seconds = kernels.warmup()                          # first call in a process: import + compile / load
    >>> rng = np.random.default_rng(0)
    >>> cloud = rng.normal(size=(200, 3))
    >>> idx = np.argsort(((cloud[:10, None] - cloud[None]) ** 2).sum(-1), axis=1)[:, :20]
    >>> fr = kernels.quadric_frames(cloud, idx, cloud[:10])
    >>> fr.axes.shape, fr.eigenvalues.shape               # (U, 3, 3) proper frames, (U, 3) ascending spectra
    ((10, 3, 3), (10, 3))
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np

_STATE = {"warm": False}


def cache_dir() -> str | None:
    """Where numba's cache goes: None (numba's default, beside the package) when the package folder is writable
    or ``NUMBA_CACHE_DIR`` is set, else ``$XDG_CACHE_HOME/qreg3d/numba`` (``~/.cache``), else the temp dir."""
    if os.environ.get("NUMBA_CACHE_DIR") or os.access(os.path.dirname(__file__), os.W_OK):
        return None
    for base in (os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), tempfile.gettempdir()):
        path = os.path.join(base, "qreg3d", "numba")
        try:
            os.makedirs(path, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK):
            return path
    return None


def _modules():
    if "numba" not in sys.modules or not _STATE.get("configured"):
        path = cache_dir()
        if path is not None:
            os.environ["NUMBA_CACHE_DIR"] = path  # read when numba is first imported ...
            if "numba" in sys.modules:  # ... or, if the caller imported it already, from its live config
                sys.modules["numba"].config.CACHE_DIR = path
        _STATE["configured"] = True
    from . import _anchored, _normals, _pairs, _refine, _scoring, _surface
    return _Compiled(_surface.quadric_frames, _normals.pca_normals, _refine.point_to_plane,
                     _refine.pose_residuals, _anchored.anchored, _scoring.anchored_counts, _pairs.pair_consistency,
                     _pairs.anchor_pairs, _scoring.expanded_counts)


@dataclass(frozen=True)
class _Compiled:
    quadric_frames: object
    pca_normals: object
    point_to_plane: object
    pose_residuals: object
    anchored: object
    anchored_counts: object
    pair_consistency: object
    anchor_pairs: object
    expanded_counts: object


def warmup() -> float:
    """Import numba and compile (or load from the cache) every kernel; seconds spent, 0.0 once warm."""
    if _STATE["warm"]:
        return 0.0
    t0 = time.perf_counter()
    _modules()
    cloud = np.random.default_rng(0).normal(size=(8, 3))
    idx = np.tile(np.arange(8, dtype=np.int64), (2, 1))
    quadric_frames(cloud, idx, cloud[:2].copy())
    pca_normals(cloud, idx)
    point_to_plane_step(np.eye(3)[None], np.zeros((1, 3)), cloud, cloud, cloud, np.ones((1, 8)))
    pose_residuals(np.eye(3)[None], np.zeros((1, 3)), cloud, cloud)
    anchored_refinement(np.eye(3)[None], np.zeros(1, np.int64), cloud, cloud, cloud, cloud, 1.0, None, (5.0,), 0.9)
    anchored_counts(np.eye(3)[None], np.zeros((1, 3)), np.zeros(1, np.int64), cloud, cloud, 1.0,
                    np.zeros(8, np.int64), 1)
    oriented_pair_consistency(cloud, cloud, cloud, cloud, np.array([[0, 1]]), 1.0, min_length=0.1)
    oriented_anchor_pairs(cloud, cloud, cloud, cloud, np.array([0]), 1.0, min_length=0.1)
    count_block(np.ones((1, 17), np.float32), np.ones((17, 8), np.float32), np.float32(1.0), None, np.zeros(1))
    _STATE["warm"] = True
    return time.perf_counter() - t0


@dataclass
class KernelFrames:
    """The fused fit's outputs for U points (float64): P (U, 3, 3), g (U, 3), residual (U,) as
    :class:`~qreg3d.core.surface.Quadrics`; eigenvalues (U, 3), axes (U, 3, 3), normals (U, 3), gap (U,) as
    :class:`~qreg3d.core.surface.Frames` (axes proper, column signs the kernel's own convention)."""

    P: np.ndarray
    g: np.ndarray
    residual: np.ndarray
    eigenvalues: np.ndarray
    axes: np.ndarray
    normals: np.ndarray
    gap: np.ndarray


def quadric_frames(cloud: np.ndarray, idx: np.ndarray, centres: np.ndarray, ridge: float = 1e-14) -> KernelFrames:
    """``local_frames(fit_local_quadrics(cloud[idx], centres, ridge))`` in one compiled pass per point.

    Args:
        cloud: (N, 3) float64 points.
        idx: (U, k) int64 neighbour rows of ``cloud`` (e.g. :func:`~qreg3d.core.surface.neighbourhoods`).
        centres: (U, 3) float64 points the quadrics pass through.
        ridge: Tikhonov weight of the fit (the reference's default).
    Returns:
        KernelFrames (cloud frame).
    """
    cloud = np.ascontiguousarray(cloud, dtype=np.float64)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    n = len(idx)
    out = KernelFrames(np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3)),
                       np.empty((n, 3)), np.empty(n))
    _modules().quadric_frames(cloud, idx, centres, float(ridge), out.P, out.g, out.residual, out.eigenvalues,
                              out.axes, out.normals, out.gap)
    return out


def pca_normals(cloud: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``surface.pca_frames(cloud[idx], ...).normals`` without gathering the patches.

    Args:
        cloud: (N, 3) float64 points.
        idx: (U, k) int64 neighbour rows of ``cloud``.
    Returns:
        (U, 3) float64 unit normals (cloud frame; sign arbitrary, as the reference's).
    """
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    out = np.empty((len(idx), 3))
    _modules().pca_normals(np.ascontiguousarray(cloud, dtype=np.float64), idx, out)
    return out


def point_to_plane_step(R, t, p, q, normals, weights, plane_weight: float = 4.0, iterations: int = 2):
    """:func:`qreg3d.core.refine.point_to_plane_step` for S poses, compiled.

    Args:
        R: (S, 3, 3), t: (S, 3) poses source -> target.
        p, q: (K, 3) matched points.
        normals: (K, 3) target normals (sign irrelevant).
        weights: (S, K) non-negative (0 leaves a match out).
        plane_weight, iterations: as the reference's.
    Returns:
        R (S, 3, 3), t (S, 3) float64.
    """
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (R, t, p, q, normals, weights)]
    R_out, t_out = np.empty_like(f64[0]), np.empty_like(f64[1])
    _modules().point_to_plane(*f64, float(plane_weight), int(iterations), R_out, t_out)
    return R_out, t_out


def pose_residuals(R, t, p, q) -> np.ndarray:
    """(S, K) float64 squared residuals ``|R_s p_i + t_s - q_i|^2``: ``scoring.squared_residuals`` for S poses.

    Args:
        R: (S, 3, 3), t: (S, 3) poses source -> target.
        p, q: (K, 3) matched points.
    """
    R, t, p, q = (np.ascontiguousarray(a, dtype=np.float64) for a in (R, t, p, q))
    out = np.empty((len(R), len(p)))
    _modules().pose_residuals(R, t, p, q, out)
    return out


def anchored_refinement(R, anchors, p, q, normals_p, normals_q, threshold: float, weights, angles, normal_agreement,
                        prior: float = 1.0):
    """:func:`qreg3d.core.refine.anchored_refinement`, compiled (same arguments and returns).

    Args:
        R: (S, 3, 3) rotations; anchors: (S,) int correspondence of each hypothesis.
        p, q, normals_p, normals_q: (K, 3) matched points and unit normals (sign-free).
        threshold: tau; weights: (K,) or None; angles: degrees (``refine.ANCHOR_ANGLES``); normal_agreement: the
            cosine two normals must reach (``refine.NORMAL_AGREEMENT``); prior: as there.
    Returns:
        R (S, 3, 3), t (S, 3) with ``t = q_a - R p_a``, support (S,).
    """
    S, K = len(R), len(p)
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (p, q, normals_p, normals_q)]
    w_m = np.ones(K) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    R_out, t_out, support = np.empty((S, 3, 3)), np.empty((S, 3)), np.empty(S)
    _modules().anchored(np.ascontiguousarray(R, dtype=np.float64), np.ascontiguousarray(anchors, dtype=np.int64),
                        *f64, w_m, float(threshold), np.sin(np.radians(np.asarray(angles, dtype=np.float64))),
                        float(prior), float(normal_agreement), R_out, t_out, support)
    return R_out, t_out, support


def anchored_counts(R, t, anchors, p, q, threshold: float, bins, n_bins: int, weights=None) -> np.ndarray:
    """Inlier counts of H hypotheses that each map their anchor match within ``threshold``, per race bin.

    Args:
        R: (H, 3, 3), t: (H, 3) poses source -> target; anchors: (H,) int match each maps within ``threshold``
            (a one-point pose's correspondence, a two-point pose's first match).
        p, q: (K, 3) matched points.  threshold: tau.
        bins: (K,) int in [0, n_bins): the bin each match's count goes to (e.g. its sequential-race prefix).
        weights: (K,) or None (each inlier counts 1).
    Returns:
        (H, n_bins) float64: ``out[h, c]`` = the weight of the inliers (``|R p + t - q|^2 < tau^2``) in bin c;
        equal to counting on all K (see _scoring.py).
    """
    anchors = np.ascontiguousarray(anchors, dtype=np.int64)
    R, t, p, q = (np.ascontiguousarray(a, dtype=np.float64) for a in (R, t, p, q))
    w = np.ones(len(p)) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    out = np.zeros((len(R), int(n_bins)))
    _modules().anchored_counts(R, t, anchors, np.argsort(anchors, kind="stable"), p, q, float(threshold),
                               np.ascontiguousarray(bins, dtype=np.int64), w, weights is not None, out)
    return out


def count_block(h, c, thr2, w32, support, rows=None):
    """:func:`qreg3d.core.scoring._count_block`, compiled (same arguments: h (H, 17), c (17, n) float32 features,
    thr2 float32 tau^2, w32 (n,) float32 or None, support (H,) float64 updated in place for ``rows`` (or all)):
    one fused pass per hypothesis, no (H, n) residual block in memory."""
    idx = np.arange(len(h), dtype=np.int64) if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
    add = np.zeros(len(idx))
    w = np.empty(0, np.float32) if w32 is None else np.ascontiguousarray(w32, dtype=np.float32)
    h, c = np.ascontiguousarray(h, dtype=np.float32), np.ascontiguousarray(c, dtype=np.float32)
    # An internal invariant, not input validation: scoring always builds 17-term features (the kernel reads 17).
    assert h.shape[1] == 17 and c.shape[0] == 17, f"count_block: h {h.shape}, c {c.shape}"
    _modules().expanded_counts(h, c, np.float32(thr2), idx, w, add)
    support[idx] += add


def _pair_arguments(p, q, normals_p, normals_q, threshold, min_length, angle_tol, min_normal_angle):
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (p, q, normals_p, normals_q)]
    tol = float(np.radians(angle_tol))
    return f64 + [float(threshold), float(min_length), float(np.sin(np.radians(min_normal_angle))), tol,
                  2 * float(np.sin(tol))]


def oriented_pair_consistency(p, q, normals_p, normals_q, pairs, threshold: float, *, min_length: float,
                              angle_tol: float = 20.0, min_normal_angle: float = 20.0) -> np.ndarray:
    """:func:`qreg3d.core.hypotheses.oriented_pair_consistency`, compiled (same arguments; numpy).

    Returns:
        (P, 4) bool, column c for the target normal signs ``PAIR_SIGNS[c]``.
    """
    pairs = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
    out = np.empty((len(pairs), 4), dtype=bool)
    args = _pair_arguments(p, q, normals_p, normals_q, threshold, min_length, angle_tol, min_normal_angle)
    _modules().pair_consistency(*args[:4], pairs, *args[4:], out)
    return out


def oriented_anchor_pairs(p, q, normals_p, normals_q, anchors, threshold: float, *, min_length: float,
                          angle_tol: float = 20.0, min_normal_angle: float = 20.0):
    """The two-point step's pairs (a, j) of each anchor a with every match j: the length filter
    ``| |p_j - p_a| - |q_j - q_a| | < 2 threshold``, ``|p_j - p_a| > min_length``, then
    :func:`oriented_pair_consistency`.

    Args:
        p, q, normals_p, normals_q: (K, 3) matched points and unit normals.  anchors: (A,) int, in the order wanted.
        threshold, min_length, angle_tol, min_normal_angle: as :func:`oriented_pair_consistency`.
    Returns:
        pairs (P, 2) int64 (a in ``anchors`` order, j ascending), cols (P,) int64 index of the passing sign
        pattern in ``PAIR_SIGNS`` (one row per passing pattern): ``np.nonzero`` of the reference's (P, 4) test.
    """
    args = _pair_arguments(p, q, normals_p, normals_q, threshold, min_length, angle_tol, min_normal_angle)
    top = np.ascontiguousarray(anchors, dtype=np.int64)
    cap = 1 << 16
    while True:
        pairs, cols = np.empty((cap, 2), np.int64), np.empty(cap, np.int64)
        n = _modules().anchor_pairs(*args[:4], top, *args[4:], pairs, cols)
        if n <= cap:
            return pairs[:n], cols[:n]
        cap = n


__all__ = ["KernelFrames", "anchored_counts", "anchored_refinement", "cache_dir", "count_block",
           "oriented_anchor_pairs", "oriented_pair_consistency", "pca_normals", "point_to_plane_step",
           "pose_residuals", "quadric_frames", "warmup"]
