"""Fine registration: point-to-plane ICP on the dense clouds, from a given source -> target pose.

Deterministic by construction (the reason it is ours and not Open3D's ``registration_icp``, whose OpenMP
reductions sum in a thread-dependent order): nearest neighbours from ``cKDTree`` (exact, order-independent),
normals from a PCA of each target point's ``k`` neighbours (``numpy.linalg.eigh`` per point), and every sum of
the normal equations an ``einsum`` (no BLAS, no threads).  Timings against Open3D: docs/multiway.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .checks import POSITIVE, as_points, at_least, transform
from .geometry import transform_points

__all__ = ["REFINE_SCHEDULE", "IcpResult", "icp", "information_matrix", "point_normals", "refine_pose", "se3_exp"]

NORMAL_NEIGHBOURS = 20  # PCA normals: enough for a stable plane, few enough to keep thin structures


@dataclass(frozen=True)
class IcpResult:
    """Outcome of :func:`icp`.

    Attributes:
        transformation: (4, 4) float64, source -> target.
        fitness: share of source points with a target point within the last ``max_distance``.
        inlier_rmse: RMS point-to-plane residual of those points.  num_iterations: Gauss-Newton steps taken.
        information: (6, 6) float64 information matrix of the pose (rotation first, then translation; a
            perturbation applied on the left, in the target frame: Open3D's convention), from the inliers.
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    num_iterations: int
    information: np.ndarray


def se3_exp(xi) -> np.ndarray:
    """(4, 4) rigid motion of a 6-vector ``xi`` = (rotation vector (3,), translation (3,)), rotation first
    (the first-order update ``x -> x + w x x + t`` made exact on the rotation)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(xi[:3], dtype=np.float64)).as_matrix()
    T[:3, 3] = xi[3:]
    return T


def point_normals(points: np.ndarray, tree: cKDTree | None = None, k: int = NORMAL_NEIGHBOURS) -> np.ndarray:
    """(N, 3) unit normals of ``points`` (N, 3): the least-variance axis of each point's k nearest neighbours.

    Signs are arbitrary (point-to-plane residuals do not depend on them)."""
    tree = cKDTree(points) if tree is None else tree
    _, idx = tree.query(points, k=min(k, len(points)), workers=-1)
    nb = points[idx]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vec = np.linalg.eigh(cov)
    return np.ascontiguousarray(vec[:, :, 0])


def information_matrix(target_points: np.ndarray) -> np.ndarray:
    """(6, 6) information of a pose from its matched target points (K, 3): ``sum G^T G`` with
    ``G = [-[q]x | I]`` (3, 6), as Open3D's ``get_information_matrix_from_point_clouds``."""
    q = np.asarray(target_points, dtype=np.float64)
    G = np.zeros((len(q), 3, 6))
    G[:, 0, 1], G[:, 0, 2], G[:, 1, 0] = q[:, 2], -q[:, 1], -q[:, 2]
    G[:, 1, 2], G[:, 2, 0], G[:, 2, 1] = q[:, 0], q[:, 1], -q[:, 0]
    G[:, 0, 3] = G[:, 1, 4] = G[:, 2, 5] = 1.0
    return np.einsum("nki,nkj->ij", G, G)


def _step(moved, q, n):
    """Gauss-Newton step (6,) of point-to-plane residuals ``n . (moved - q)``; einsum sums (deterministic)."""
    r = np.einsum("ni,ni->n", n, moved - q)
    J = np.concatenate([np.cross(moved, n), n], axis=1)
    H = np.einsum("ni,nj->ij", J, J)
    g = np.einsum("ni,n->i", J, r)
    return np.linalg.solve(H + 1e-12 * np.trace(H) * np.eye(6), -g), r


def icp(source,
        target,
        init=None,
        *,
        max_distance: float,
        iterations: int = 30,
        tolerance: float = 1e-6,
        target_normals: np.ndarray | None = None) -> IcpResult:
    """Point-to-plane ICP: refine ``init`` (source -> target) so source points lie on the target's surface.

    Args:
        source: (N, 3) points, source frame.
        target: (M, 3) points, target frame (at least 3).
        init: (4, 4) initial source -> target pose (default: identity).
        max_distance: correspondence cut-off, > 0 (same unit as the points).
        iterations: Gauss-Newton steps at most.
        tolerance: stop when a step moves by less (radians + units).
        target_normals: optional (M, 3) normals of ``target`` (default: :func:`point_normals`).
    Returns:
        IcpResult; fitness 0 (and ``init`` back) when no source point comes within ``max_distance``.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> g = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30)), -1).reshape(-1, 2)
        >>> target = np.c_[g, 0.1 * np.sin(6 * g[:, 0]) + 0.1 * np.cos(5 * g[:, 1])]
        >>> T = se3_exp([0.02, -0.01, 0.03, 0.01, 0.0, -0.01])
        >>> source = (target - T[:3, 3]) @ T[:3, :3]          # the target seen from a moved sensor
        >>> res = icp(source, target, max_distance=0.1)
        >>> bool(np.abs(res.transformation - T).max() < 1e-4)
        True
    """
    source, target = as_points(source, "source"), as_points(target, "target")
    POSITIVE.check("max_distance", max_distance)
    at_least("target", len(target), 3, "points for ICP")
    T = np.eye(4) if init is None else transform(init, "init")
    tree = cKDTree(target)
    normals = point_normals(target, tree) if target_normals is None else np.asarray(target_normals, np.float64)
    done, r, q = 0, np.zeros(0), target[:0]
    for done in range(1, iterations + 1):
        moved = transform_points(T, source)
        d, j = tree.query(moved, distance_upper_bound=max_distance, workers=-1)
        keep = d < max_distance
        if keep.sum() < 6:
            return IcpResult(T, float(keep.mean()), 0.0, done, np.zeros((6, 6)))
        q = target[j[keep]]
        xi, r = _step(moved[keep], q, normals[j[keep]])
        T = se3_exp(xi) @ T
        if np.linalg.norm(xi) < tolerance:
            break
    return IcpResult(T, float(len(q) / len(source)), float(np.sqrt(np.mean(r**2))), done, information_matrix(q))


REFINE_SCHEDULE = (1.0, 0.5, 0.25)  # refine="icp": ICP cut-offs in inlier thresholds, coarse to fine


def refine_pose(source, target, transformation, threshold: float) -> IcpResult:
    """``register(..., refine="icp")``: :func:`icp` from ``transformation`` (4, 4, source -> target) with cut-offs
    ``REFINE_SCHEDULE`` x ``threshold`` (the inlier threshold, default 5 point spacings), normals computed once."""
    target = as_points(target, "target")
    normals = point_normals(target)
    out = None
    for f in REFINE_SCHEDULE:
        out = icp(source, target, transformation if out is None else out.transformation,
                  max_distance=f * threshold, target_normals=normals)
    return out
