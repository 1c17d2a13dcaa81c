"""The pose graph of :func:`qreg3d.register_many`: a spanning-tree start, then least squares on SE(3) with
``scipy.optimize.least_squares`` (why scipy and not Open3D's ``global_optimization``: docs/multiway.md).

Edges are any objects with ``i, j`` (i < j), ``transformation`` (4, 4: cloud j -> frame of cloud i),
``information`` (6, 6, rotation first, frame i), ``confidence``, ``fitness`` and ``kept``
(:class:`qreg3d.multiway.Edge`); poses (4, 4) map cloud k into the frame of cloud ``reference``.
"""
from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .geometry import rotation_angle_deg

__all__ = ["edge_residual", "optimise", "solve_graph", "spanning_poses"]


def spanning_poses(n: int, edges: list, reference: int) -> list:
    """Initial poses by breadth-first search from ``reference`` over kept edges (most confident first);
    None where a cloud is not connected."""
    adj = {k: [] for k in range(n)}
    for e in sorted(edges, key=lambda e: (-e.confidence * e.fitness, e.i, e.j)):
        if e.kept:
            adj[e.i].append((e.j, e.transformation))
            adj[e.j].append((e.i, np.linalg.inv(e.transformation)))
    poses, todo = [None] * n, deque([reference])
    poses[reference] = np.eye(4)
    while todo:
        a = todo.popleft()
        for b, T in adj[a]:  # T maps b into a
            if poses[b] is None:
                poses[b] = poses[a] @ T
                todo.append(b)
    return poses


def optimise(poses: list, edges: list, reference: int) -> list:
    """Least squares on SE(3): each free pose is ``exp(x) P0`` (x: rotation vector, translation), each kept edge
    a residual ``L^T log(P_i^-1 P_j T_ij^-1)`` (frame i, like the information) with ``L L^T`` the edge's
    information divided by its inlier count (every trusted edge weighs alike; rotation by its spread)."""
    free = [k for k, p in enumerate(poses) if p is not None and k != reference]
    col = {k: 6 * n for n, k in enumerate(free)}
    used = [e for e in edges if e.kept and poses[e.i] is not None and poses[e.j] is not None]
    if not free or not used:
        return poses
    weights = []
    for e in used:
        info = e.information / max(e.information[3, 3], 1.0) + 1e-9 * np.eye(6)
        weights.append(np.linalg.cholesky(info).T)

    def pose(x, k):
        if k not in col:
            return poses[k]
        d = x[col[k]:col[k] + 6]
        R = Rotation.from_rotvec(d[:3]).as_matrix()
        return np.block([[R @ poses[k][:3, :3], (R @ poses[k][:3, 3] + d[3:])[:, None]], [np.zeros((1, 3)), 1.0]])

    def residuals(x):
        out = []
        for e, W in zip(used, weights):
            E = np.linalg.solve(pose(x, e.i), pose(x, e.j)) @ np.linalg.inv(e.transformation)
            out.append(W @ np.concatenate([Rotation.from_matrix(E[:3, :3]).as_rotvec(), E[:3, 3]]))
        return np.concatenate(out)

    # each edge's 6 residuals depend on its two poses only: the sparsity makes finite differences cost a few
    # residual evaluations per step instead of one per parameter (hundreds of scans)
    sparsity = np.zeros((6 * len(used), 6 * len(free)), dtype=bool)
    for n, e in enumerate(used):
        for k in {e.i, e.j} & col.keys():
            sparsity[6 * n:6 * n + 6, col[k]:col[k] + 6] = True
    sol = least_squares(residuals, np.zeros(6 * len(free)), method="trf", x_scale="jac", xtol=1e-12,
                        ftol=1e-12, gtol=1e-12, max_nfev=200, jac_sparsity=sparsity)
    return [pose(sol.x, k) if p is not None else None for k, p in enumerate(poses)]


def edge_residual(poses, e) -> tuple[float, float]:
    E = np.linalg.solve(poses[e.i], poses[e.j]) @ np.linalg.inv(e.transformation)
    return float(rotation_angle_deg(E[:3, :3])), float(np.linalg.norm(E[:3, 3]))


def solve_graph(n: int, edges: list, reference: int, max_rotation_deg: float, max_translation: float):
    """Spanning-tree start, least squares, then drop the kept edge the solution disagrees with most (beyond
    ``max_rotation_deg`` / ``max_translation``) and solve again, until every kept edge agrees: cycles longer than
    triangles.  Returns (poses, edges) (the rejected ones ``kept=False`` with their reason)."""
    while True:
        poses = optimise(spanning_poses(n, edges, reference), edges, reference)
        off = {}
        for k, e in enumerate(edges):
            if e.kept and poses[e.i] is not None:
                rot, trans = edge_residual(poses, e)
                if rot > max_rotation_deg or trans > max_translation:
                    off[k] = rot / max_rotation_deg + trans / max_translation
        if not off:
            return poses, edges
        k = max(off, key=lambda k: (off[k], -k))
        edges = list(edges)
        edges[k] = replace(edges[k], kept=False, reason="disagrees with the optimised graph")
