"""How well the surfaces pin a pose down: the point-to-plane information matrix at the pose and what it implies.

At a pose ``x_target = R x_source + t`` the overlap of the two clouds (source points with a target point within
the threshold) constrains a small correction ``(w, v)`` applied on the left, ``x -> x + w x x + v``, through the
point-to-plane residuals ``n_i . (x_i + w x x_i + v - q_i)``: each overlap point adds ``J_i^T J_i`` with
``J_i = [(x_i x n_i)^T, n_i^T]`` (x_i the moved source point, n_i the unit PCA normal at its nearest target point).
The parameter order and reference point are Open3D's (``get_information_matrix_from_point_clouds``, 3DMatch's
``gt.info``): ``(rx, ry, rz, tx, ty, tz)``, rotation about the target frame's origin.  Open3D sums point-to-point
rows instead; those fix all three translations at every point, so they cannot show a pose sliding along a
corridor, a road or a plane, which is what this module is for (the matches alone fix such a direction, and
repeated structure makes matches lie; issue 23).

Moving both clouds by ``x -> G x`` (rotation Rg, translation d) maps the information to ``M^T H M`` with
``M = [[Rg^T, 0], [-Rg^T [d]x, Rg^T]]`` (tests/test_uncertainty.py); the quantities in :class:`PoseUncertainty`
(about the overlap's centroid, in the target frame) just turn with the clouds.

Example:
    >>> import numpy as np
    >>> from qreg3d.core.uncertainty import pose_information
    >>> rng = np.random.default_rng(0)
    >>> x = rng.normal(size=(500, 3)); n = x / np.linalg.norm(x, axis=1, keepdims=True)
    >>> pose_information(x, n).shape
    (6, 6)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import cross_rows, rotate_translate
from .surface import pca_frames

__all__ = ["MAX_OVERLAP_POINTS", "NORMAL_NEIGHBOURS", "PoseUncertainty", "overlap_points", "pose_information",
           "pose_uncertainty"]

MAX_OVERLAP_POINTS = 2000  # source points sampled (index stride) for the overlap: ~10 ms, stable eigenvalues
NORMAL_NEIGHBOURS = 16  # target neighbours of each PCA normal
EIGEN_FLOOR = 1e-12  # relative: eigenvalues below this x the largest count as 0 (covariance entries then huge)


def pose_information(points: np.ndarray, normals: np.ndarray, centre=None) -> np.ndarray:
    """(6, 6) point-to-plane information ``sum_i J_i^T J_i``, ``J_i = [((x_i - c) x n_i)^T, n_i^T]``.

    Args:
        points: (n, 3) float64 points in the target frame (moved source points or their target neighbours).
        normals: (n, 3) unit normals at them (sign free).
        centre: (3,) rotation reference c; None: the target frame's origin (Open3D's convention).
    Returns:
        (6, 6) float64, parameter order (rx, ry, rz, tx, ty, tz).
    """
    x = np.asarray(points, dtype=np.float64) - (0.0 if centre is None else np.asarray(centre, dtype=np.float64))
    J = np.c_[cross_rows(x, normals), normals]
    return J.T @ J


def overlap_points(source, target, R, t, threshold, target_tree=None, max_points: int = MAX_OVERLAP_POINTS):
    """The overlap at a pose: (moved source points (n, 3), target normals there (n, 3), point-to-plane residuals (n,)).

    Source points are taken with an index stride (at most ``max_points``, the same ones wherever the clouds sit);
    a point belongs to the overlap when its nearest target point is within ``threshold``.
    """
    tree = cKDTree(target) if target_tree is None else target_tree
    sample = source[:: max(1, -(-len(source) // max_points))]
    x = rotate_translate(R, t, sample)
    d, j = tree.query(x, k=1, distance_upper_bound=threshold)
    keep = np.isfinite(d)
    x, j = x[keep], j[keep]
    if len(x) == 0:
        return x, x, np.zeros(0)
    k = min(NORMAL_NEIGHBOURS, len(target))
    first, inverse = np.unique(j, return_inverse=True)
    nb = tree.query(target[first], k=k)[1].reshape(len(first), k)
    normals = np.asarray(pca_frames(target[nb], target[first]).normals)[inverse]
    residuals = np.einsum("ij,ij->i", x - target[j], normals)
    return x, normals, residuals


@dataclass(frozen=True)
class PoseUncertainty:
    """The pose's information, covariance and weakest directions (target frame).

    Attributes:
        information: (6, 6) point-to-plane information of the overlap, (rx, ry, rz, tx, ty, tz) about the target
            origin (:func:`pose_information`).  covariance: (6, 6) ``sigma^2 H^-1``, sigma^2 the residual
            variance (sum r^2 / (n - 6)); eigenvalues of H below ``EIGEN_FLOOR`` x the largest are floored there.
        num_points: overlap points used.  sigma: RMS point-to-plane residual.
        weakest_translation: (3,) unit direction whose translation (rotation free, about the overlap centroid)
            is least constrained; translation_std: its standard deviation from ``covariance`` (metres).
        translation_stiffness: smallest eigenvalue of the rotation-marginalised translation information divided
            by n, in [0, 1]: 1/3 for normals spread evenly, ~0 where the surfaces let the pose slide.
        translation_slide: ``threshold / sqrt(translation_stiffness)``: how far the pose can slide along
            ``weakest_translation`` before the overlap's RMS point-to-plane residual grows by the threshold.
        weakest_rotation, rotation_std_deg, rotation_stiffness, rotation_slide_deg: the same for rotations about
            the centroid (stiffness divided by n x the mean squared distance to the centroid).
    """

    information: np.ndarray
    covariance: np.ndarray
    num_points: int
    sigma: float
    weakest_translation: np.ndarray
    translation_std: float
    translation_stiffness: float
    translation_slide: float
    weakest_rotation: np.ndarray
    rotation_std_deg: float
    rotation_stiffness: float
    rotation_slide_deg: float

    def to_dict(self) -> dict:
        """JSON-serialisable (arrays as lists, infinities as None); the matrices are on the result itself."""
        out = {}
        for k in self.__dataclass_fields__:
            if k in ("information", "covariance"):
                continue
            v = getattr(self, k)
            out[k] = v.tolist() if isinstance(v, np.ndarray) else (None if not np.isfinite(v) else v)
        return out


def _floored_inverse(H: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh((H + H.T) / 2)
    w = np.maximum(w, EIGEN_FLOOR * max(w[-1], 1e-300))
    return (V / w) @ V.T


def _weakest(block_info: np.ndarray, scale: float):
    """(direction, stiffness) of the smallest eigenvalue of a 3x3 marginal information divided by ``scale``."""
    w, V = np.linalg.eigh((block_info + block_info.T) / 2)
    return V[:, 0], max(float(w[0]), 0.0) / scale


def pose_uncertainty(source, target, R, t, threshold, target_tree=None) -> PoseUncertainty:
    """:class:`PoseUncertainty` of the pose ``x_target = R x_source + t`` from the clouds' overlap.

    Args:
        source: (N, 3), target: (M, 3) float64 clouds.  R: (3, 3), t: (3,) the pose source -> target.
        threshold: overlap distance (the inlier threshold).  target_tree: optional ``cKDTree(target)``.
    Example:
        >>> import numpy as np
        >>> from qreg3d.core.uncertainty import pose_uncertainty
        >>> g = np.random.default_rng(0).uniform(0, 1, (3000, 2))
        >>> plane = np.c_[g, np.zeros(len(g))]  # a plane lets the pose slide in it
        >>> u = pose_uncertainty(plane, plane, np.eye(3), np.zeros(3), 0.05)
        >>> u.translation_stiffness < 1e-6
        True
    """
    x, n, r = overlap_points(source, target, R, t, threshold, target_tree)
    H = pose_information(x, n)
    if len(x) < 7:
        inf = float("inf")
        return PoseUncertainty(H, np.full((6, 6), inf), len(x), inf, np.zeros(3), inf, 0.0, inf, np.zeros(3),
                               inf, 0.0, inf)
    sigma2 = float(r @ r) / (len(x) - 6)
    cov = sigma2 * _floored_inverse(H)
    c = x.mean(axis=0)
    Hc = pose_information(x, n, c)
    A, B, D = Hc[:3, :3], Hc[:3, 3:], Hc[3:, 3:]
    # marginal informations (Schur complements): a rotation may compensate a slide and vice versa
    trans_info = D - B.T @ _floored_inverse(A) @ B
    rot_info = A - B @ _floored_inverse(D) @ B.T
    spread2 = float(np.mean(np.sum((x - c) ** 2, axis=1)))
    u_t, k_t = _weakest(trans_info, len(x))
    u_r, k_r = _weakest(rot_info, len(x) * max(spread2, 1e-300))
    cov_c = sigma2 * _floored_inverse(Hc)
    std_t = float(np.sqrt(max(u_t @ cov_c[3:, 3:] @ u_t, 0.0)))
    std_r = float(np.degrees(np.sqrt(max(u_r @ cov_c[:3, :3] @ u_r, 0.0))))
    slide_t = threshold / np.sqrt(k_t) if k_t > 0 else float("inf")
    slide_r = float(np.degrees(threshold / np.sqrt(k_r * spread2))) if k_r > 0 and spread2 > 0 else float("inf")
    return PoseUncertainty(H, cov, len(x), float(np.sqrt(sigma2)), u_t, std_t, k_t, float(slide_t), u_r, std_r, k_r,
                           slide_r)
