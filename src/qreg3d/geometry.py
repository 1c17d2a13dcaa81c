"""Rigid-motion helpers written once: move points, compare rotations, build rotations, measure overlap.

Conventions: a pose ``T`` is a (4, 4) homogeneous matrix mapping SOURCE coordinates to TARGET coordinates,
``x_target = R x_source + t`` with ``R = T[:3, :3]``, ``t = T[:3, 3]``; point sets are (N, 3) row vectors.
``transform_points`` / ``rotate_translate`` only use ``@``, ``.T``, indexing and ``+``, and ``cross_rows`` is
array-API code, so they accept numpy and torch arrays alike; the other helpers are numpy / scipy.

Every helper keeps the exact floating-point operation order of the inline code it replaced
(``X @ T[:3, :3].T + T[:3, 3]`` etc.), so switching a caller to it changes no result bit.
"""
from __future__ import annotations

import numpy as np
from array_api_compat import array_namespace

__all__ = ["cross_rows", "transform_points", "rotate_translate", "relative_pose", "rotation_angle_deg",
           "rotation_error_deg", "rotation_error", "rodrigues", "so3_exp", "rotation_zyx", "overlap_mask",
           "overlap_fraction"]


def cross_rows(a, b):
    """Row-wise cross product of (..., 3) arrays (numpy or torch): ``np.cross``'s arithmetic without its per-call
    overhead (the local optimisation calls it on every Gauss-Newton step)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return array_namespace(a, b).stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rotate_translate(R, t, X):
    """``X @ R.T + t``: rows of X (N, 3) moved by rotation R (3, 3) and translation t (3,), source -> target.

    Array-API friendly (numpy or torch); result has X's namespace, dtype promoted with R and t."""
    return X @ R.T + t


def transform_points(T, X):
    """Points X (N, 3) in the source frame, moved into the target frame by T (4, 4) source -> target: (N, 3).

    Same operations as the inline ``X @ T[:3, :3].T + T[:3, 3]`` (numpy or torch arrays)."""
    return rotate_translate(T[:3, :3], T[:3, 3], X)


def relative_pose(pose_target, pose_source) -> np.ndarray:
    """(4, 4) source -> target from two sensor poses (4, 4) sensor -> world: ``inv(pose_target) @ pose_source``."""
    return np.linalg.inv(pose_target) @ pose_source


def rotation_zyx(yaw, pitch=0.0, roll=0.0) -> np.ndarray:
    """(3, 3) rotation ``R_z(yaw) @ R_y(pitch) @ R_x(roll)`` (radians; yaw about z, pitch about y, roll about x)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def rotation_angle_deg(R) -> np.ndarray:
    """Rotation angle in degrees of R (..., 3, 3): ``arccos((trace(R) - 1) / 2)``, clipped to [0, 180]; -> (...)."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_error_deg(R_est, R_gt) -> np.ndarray:
    """RRE: geodesic angle in degrees between rotations, ``arccos((trace(R_est^T R_gt) - 1) / 2)``;
    R_est, R_gt (..., 3, 3) (broadcast) -> (...)."""
    return rotation_angle_deg(np.swapaxes(R_est, -1, -2) @ R_gt)


rotation_error = rotation_error_deg  # the name metrics.py and the tests use


def rodrigues(axis, angle) -> np.ndarray:
    """Rotation (3, 3) by ``angle`` radians about the UNIT vector ``axis`` (3,):
    ``I + sin(angle) K + (1 - cos(angle)) K^2`` with K the cross-product matrix of the axis (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def so3_exp(w) -> np.ndarray:
    """Exponential map of a rotation vector w (3,) (axis * angle, radians) -> rotation (3, 3); identity for
    ``|w| < 1e-12``."""
    theta = np.linalg.norm(w)
    if theta < 1e-12:
        return np.eye(3)
    return rodrigues(w / theta, theta)


def overlap_mask(source, target, T, radius, *, tree=None) -> np.ndarray:
    """(N,) bool: source points (N, 3) whose nearest target point (M, 3) lies closer than ``radius`` (strictly)
    once moved by T (4, 4) source -> target.  ``tree``: optional prebuilt ``cKDTree(target)``.

    This is "the overlap of two clouds under T" (GT correspondences in metrics, pair overlap in the loaders)."""
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(target)
    d, _ = tree.query(transform_points(T, source), distance_upper_bound=radius, workers=-1)
    return d < radius


def overlap_fraction(source, target, T, radius, *, tree=None) -> float:
    """Fraction of source points in ``overlap_mask`` (0.0 for an empty source)."""
    return float(overlap_mask(source, target, T, radius, tree=tree).mean()) if len(source) else 0.0
