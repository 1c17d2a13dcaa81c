"""Many scans, one frame: ``register_many`` = pairwise Q-REG edges (each scan's own work done once), ICP-refined,
checked over cycles, then a pose graph solved with ``scipy.optimize.least_squares`` on SE(3)
(:mod:`qreg3d.posegraph`; why scipy and not Open3D: docs/multiway.md).

Frames: ``poses[i]`` (4, 4) maps points of cloud i into the frame of the reference cloud; an edge (i, j), i < j,
holds the pose of cloud j (source) in the frame of cloud i (target), as 3DMatch's ``gt.log`` ``T_ij``.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np

from .api import register_clouds
from .checks import POSITIVE, Bounds, as_points, at_least, one_of, transform
from .frontend.clouds import PreparedCloud, prepare_cloud
from .geometry import rotation_angle_deg, transform_points
from .icp import icp, point_normals
from .posegraph import solve_graph
from .preprocess import voxel_downsample

__all__ = ["CYCLE_ROTATION_DEG", "CYCLE_VOXELS", "FRONT_END", "MIN_FITNESS", "Edge", "MultiwayResult", "Scan",
           "candidate_pairs", "loop_candidates", "prepare_scan", "read_poses", "register_many", "write_poses"]

CYCLE_ROTATION_DEG = 2.0  # a triangle of edges closes when its composed motion is under 2 deg ...
CYCLE_VOXELS = 1.0  # ... and 1 feature voxel (correct ICP-refined edges close to < 0.3 deg, < 0.2 voxel)
MIN_FITNESS = 0.05  # ICP inlier share below which a confident pose still cannot be refined: the edge is dropped
ICP_SCHEDULE = (1.0, 0.5, 0.25)  # ICP cut-offs in feature voxels, coarse to fine
LOOP_CANDIDATES = 2  # pairs="sequential": loop-closure candidates tried per scan
FRONT_END = ("features", "max_keypoints", "orient_voxels")  # register_clouds options a prepared scan depends on
MIN_POINTS = 100  # a cloud with fewer points (after the fine voxel) cannot give features and a surface


@dataclass(frozen=True)
class Edge:
    """One pairwise registration: cloud ``j`` (source) -> frame of cloud ``i`` (target), i < j.

    transformation: (4, 4) float64 after ICP.  confidence: Q-REG's calibrated confidence.  fitness: ICP's
    inlier share.  information: (6, 6) float64 (rotation first, in frame i).  kept: used by the graph;
    otherwise ``reason`` says why not (a kept low-confidence edge: the cycle that confirmed it).  seconds: time
    spent on the edge.  trusted: Q-REG called the pose reliable (else only a closed cycle can admit it).
    """

    i: int
    j: int
    transformation: np.ndarray
    confidence: float
    fitness: float
    information: np.ndarray
    kept: bool
    reason: str = ""
    seconds: float = 0.0
    trusted: bool = True


@dataclass(frozen=True)
class MultiwayResult:
    """Outcome of :func:`register_many`.

    poses: list of (4, 4) float64 (cloud i -> reference frame) or None for an unregistered cloud.
    edges: every candidate :class:`Edge`, kept or rejected.  unregistered: indices without a pose, with the reason
    in ``messages``.  clouds: the input clouds (for :meth:`merged`).  reference: the index of the frame.
    """

    poses: list
    edges: list
    reference: int
    clouds: list = field(repr=False)
    messages: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def unregistered(self) -> list[int]:
        return [i for i, p in enumerate(self.poses) if p is None]

    @property
    def kept_edges(self) -> list[Edge]:
        return [e for e in self.edges if e.kept]

    def merged(self, voxel_size: float | None = None, *, return_labels: bool = False):
        """(P, 3) float64: the registered clouds in the reference frame, voxel-downsampled at ``voxel_size``
        (None: every point).  return_labels: also (P,) int64, the cloud each point comes from (of a voxel's
        points, the one nearest its centroid)."""
        idx = [i for i, p in enumerate(self.poses) if p is not None]
        pts = np.concatenate([transform_points(self.poses[i], self.clouds[i]) for i in idx])
        labels = np.concatenate([np.full(len(self.clouds[i]), i, np.int64) for i in idx])
        if voxel_size:
            from scipy.spatial import cKDTree

            down = voxel_downsample(pts, voxel_size)
            labels = labels[cKDTree(pts).query(down, workers=-1)[1]] if return_labels else labels
            pts = down
        return (pts, labels) if return_labels else pts


def candidate_pairs(n: int, pairs="all") -> list[tuple[int, int]]:
    """Candidate edges (i, j), i < j, of ``n`` clouds: "all" (every pair), "sequential" (neighbours and
    second neighbours: each triangle (i, i+1, i+2) is a cycle to check; :func:`register_many` then adds
    :func:`loop_candidates`), or a list of index pairs."""
    if isinstance(pairs, str):
        if one_of("pairs (or a list of (i, j))", pairs, ("all", "sequential")) == "all":
            return list(itertools.combinations(range(n), 2))
        return sorted((i, j) for i in range(n) for j in (i + 1, i + 2) if j < n)
    out, index = set(), Bounds(int, 0, high=n - 1)
    for p in pairs:
        if len(p) != 2 or not all(index.contains(x) for x in p) or p[0] == p[1]:
            raise ValueError(f"pairs: {p!r} is not a pair (i, j) of distinct indices in [0, {n - 1}]")
        out.add(tuple(sorted(int(x) for x in p)))
    return sorted(out)


def _check_clouds(clouds, voxel_size) -> list[np.ndarray]:
    POSITIVE.check("voxel_size", voxel_size)
    clouds = [as_points(c, f"clouds[{i}]") for i, c in enumerate(clouds)]
    at_least("register_many", len(clouds), 2, "cloud(s)")
    for i, c in enumerate(clouds):
        at_least(f"clouds[{i}]", len(voxel_downsample(c, voxel_size / 2)), MIN_POINTS,
                 f"points at voxel {voxel_size / 2:g} (from {len(c)}) for features and surfaces (use a smaller "
                 "voxel_size)")
    for a, b in itertools.combinations(range(len(clouds)), 2):
        if clouds[a].shape == clouds[b].shape and np.array_equal(clouds[a], clouds[b]):
            raise ValueError(f"clouds[{a}] and clouds[{b}] are the same cloud (duplicate input)")
    return clouds


@dataclass(frozen=True)
class Scan:
    """One scan's own work, done once for all its edges (:func:`prepare_scan`): ``front`` the front end of
    :func:`~qreg3d.register_clouds` (:class:`~qreg3d.frontend.clouds.PreparedCloud`), ``fine`` (F, 3) float64 the
    scan at a quarter voxel (ICP) and ``normals`` (F, 3) float64 its normals."""

    front: PreparedCloud
    fine: np.ndarray
    normals: np.ndarray


def prepare_scan(task) -> Scan:
    """One scan, a picklable ``(cloud, voxel, options)`` task (``options``: those of register_clouds; the
    front-end ones, ``FRONT_END``, shape the prepared cloud): :class:`Scan`."""
    cloud, voxel, options = task
    front = prepare_cloud(cloud, voxel, **{k: options[k] for k in FRONT_END if k in options})
    fine = voxel_downsample(cloud, voxel / 4)
    return Scan(front, fine, point_normals(fine))


def _edge_task(task) -> Edge:
    """One edge, a picklable ``(i, j, source, target, voxel, options)`` task (source, target: :class:`Scan`):
    Q-REG on the prepared scans, then ICP on the fine clouds (cut-offs ``ICP_SCHEDULE`` voxels), also from a
    low-confidence pose: such an edge can still be admitted by a closed cycle (:func:`_confirm_by_cycles`)."""
    import time

    i, j, source, target, voxel, options = task
    start = time.perf_counter()
    res = register_clouds(source.front, target.front, voxel_size=voxel, **options)
    T = res.transformation
    for f in ICP_SCHEDULE:
        out = icp(source.fine, target.fine, T, max_distance=f * voxel, target_normals=target.normals)
        T, fit, info = out.transformation, out.fitness, out.information
    reason = "" if res.reliable else f"pairwise: {res.message}"
    if fit < MIN_FITNESS:
        reason = f"ICP fitness {fit:.3f} < {MIN_FITNESS}" + (f"; {reason}" if reason else "")
    return Edge(i, j, T, float(res.confidence), float(fit), info, not reason, reason,
                time.perf_counter() - start, bool(res.reliable))


def _closure(edges: dict, a: int, b: int, c: int) -> tuple[float, float]:
    """(rotation deg, translation) of ``T_ac^-1 T_ab T_bc``, the motion around triangle a < b < c."""
    D = np.linalg.solve(edges[a, c].transformation, edges[a, b].transformation @ edges[b, c].transformation)
    return float(rotation_angle_deg(D[:3, :3])), float(np.linalg.norm(D[:3, 3]))


def _confirm_by_cycles(edges: list[Edge], voxel: float) -> list[Edge]:
    """Admit the low-confidence edges (Q-REG not reliable, ICP overlap >= ``MIN_FITNESS``) that lie on a closed
    triangle (the cycle tolerances) of which at least one edge is trusted and kept: the cycle is the evidence
    (two pairwise poses agreeing with a trusted one), unless a triangle it forms with two trusted kept edges
    stays open (the trusted evidence contradicts it: the bunny's bun180, placed wrong alike against bun000 and
    bun045).  Admitted edges are not used to confirm others; :func:`_cycle_check` then checks them with the rest
    (ties: low confidence goes first)."""
    by = {(e.i, e.j): e for e in edges}
    kept = {k for k, e in by.items() if e.kept and e.trusted}
    low = {k for k, e in by.items() if not e.kept and e.reason.startswith("pairwise: ")}  # only Q-REG said no
    confirmed, vetoed = {}, set()
    for a, b, c in itertools.combinations(sorted({x for k in kept | low for x in k}), 3):
        tri = [(a, b), (b, c), (a, c)]
        if not all(t in kept | low for t in tri) or not any(t in kept for t in tri) or not any(t in low for t in tri):
            continue
        rot, trans = _closure(by, a, b, c)
        if rot < CYCLE_ROTATION_DEG and trans < CYCLE_VOXELS * voxel:
            confirmed.update({t: (a, b, c) for t in tri if t in low and t not in confirmed})
        elif sum(t in kept for t in tri) == 2:  # two trusted edges contradict it: never admitted
            vetoed |= {t for t in tri if t in low}
    confirmed = {t: tri for t, tri in confirmed.items() if t not in vetoed}
    return [replace(e, kept=True, reason=f"low confidence {e.confidence:.2f}, confirmed by the closed cycle "
                    f"{confirmed[e.i, e.j]}") if (e.i, e.j) in confirmed else e for e in edges]


def _cycle_check(edges: list[Edge], voxel: float, reference: int) -> list[Edge]:
    """Reject the edges that triangles contradict: repeatedly drop the edge on the most open triangles net of
    closed ones (ties: lowest confidence x fitness, then index) until every triangle of kept edges closes.  Then
    a cloud (not the reference) that lost at least as many edges so as it keeps, none of which closes a triangle,
    is cut off too: its evidence disagrees and nothing confirms any of it."""
    kept = {(e.i, e.j): e for e in edges if e.kept}
    closes = {}
    for a, b, c in itertools.combinations(sorted({k for e in kept for k in e}), 3):
        if (a, b) in kept and (b, c) in kept and (a, c) in kept:
            rot, trans = _closure(kept, a, b, c)
            closes[a, b, c] = rot < CYCLE_ROTATION_DEG and trans < CYCLE_VOXELS * voxel
    reasons, alive = {}, dict(closes)
    while not all(alive.values()):
        score = {}
        for tri, ok in alive.items():
            for e in itertools.combinations(tri, 2):
                score[e] = score.get(e, 0) + (-1 if ok else 1)
        worst = min(score, key=lambda e: (-score[e], kept[e].confidence * kept[e].fitness, e))
        reasons[worst] = "inconsistent with the cycles through it"
        alive = {t: ok for t, ok in alive.items() if worst not in itertools.combinations(t, 2)}
    confirmed = {e for t, ok in alive.items() if ok for e in itertools.combinations(t, 2)}
    for k in sorted({x for e in reasons for x in e} - {reference}):
        lost = sum(k in e for e in reasons)
        mine = [e for e in kept if k in e and e not in reasons]
        if mine and lost >= len(mine) and not any(e in confirmed for e in mine):
            for e in mine:
                reasons[e] = f"cloud {k}'s edges disagree and none closes a cycle"
    return [replace(e, kept=False, reason=reasons[e.i, e.j]) if (e.i, e.j) in reasons else e for e in edges]


def _map(map_fn, tasks, fn=_edge_task):
    return list(map(fn, tasks)) if map_fn is None else list(map_fn(fn, tasks))


def loop_candidates(poses, clouds, done, per_scan: int = LOOP_CANDIDATES) -> list[tuple[int, int]]:
    """Loop-closure candidates of ``pairs="sequential"``: for each placed cloud i, the ``per_scan`` nearest placed
    clouds j > i + 2 (not in ``done``) whose centroids, under ``poses``, are closer than the sum of the two clouds'
    median radii (distance of a point from its centroid): the regions they see may overlap."""
    placed = [k for k, P in enumerate(poses) if P is not None]
    centre, radius = {}, {}
    for k in placed:
        pts = transform_points(poses[k], clouds[k])
        centre[k] = pts.mean(axis=0)
        radius[k] = float(np.median(np.linalg.norm(pts - centre[k], axis=1)))
    out = set()
    for i in placed:
        near = sorted((float(np.linalg.norm(centre[i] - centre[j])), j) for j in placed
                      if j > i + 2 and (i, j) not in done)
        out |= {(i, j) for d, j in near[:per_scan] if d < radius[i] + radius[j]}
    return sorted(out)


def register_many(clouds,
                  voxel_size: float,
                  *,
                  pairs="all",
                  reference: int = 0,
                  map_fn=None,
                  **options) -> MultiwayResult:
    """Register many scans into the frame of one: pairwise :func:`qreg3d.register_clouds` edges, each refined by
    point-to-plane ICP (:func:`qreg3d.icp.icp`), kept only when Q-REG calls the pose reliable (or a closed
    triangle with a trusted edge confirms it), ICP finds overlap and the triangles of edges close; then a pose
    graph (least squares on SE(3)).  Deterministic.

    Args:
        clouds: sequence of (N_i, 3) raw scans (numpy, torch or open3d), at least 2, no two the same.
        voxel_size: feature voxel of :func:`~qreg3d.register_clouds` (> 0); ICP runs on the clouds at a quarter.
        pairs: candidate edges: "all" (up to a few dozen scans), "sequential" (i -> i+1, i+2, then loop closures
            near the first solution: :func:`loop_candidates`), or a list of (i, j) pairs.
        reference: the cloud whose frame the poses are in.
        map_fn: optional ``map``-like ``(function, tasks) -> results in task order`` running the scans' own work
            (:func:`prepare_scan`, once per scan) and then the edges (a process pool's ``map``, a Dask client's
            ...); default: the built-in ``map``, in this process.
        **options: passed to :func:`~qreg3d.register_clouds` (method, features, ...).
    Returns:
        MultiwayResult: ``poses[i]`` (4, 4) cloud i -> cloud ``reference``, or None where unregistered.

    Example:
        >>> res = qreg3d.register_many([scan0, scan1, scan2], voxel_size=0.05)   # doctest: +SKIP
        >>> res.poses[2]                      # (4, 4): scan2 -> frame of scan0
        >>> model = res.merged(0.02)          # (P, 3) merged, voxelised model
    """
    import time

    start = time.perf_counter()
    clouds = _check_clouds(list(clouds), voxel_size)
    n = len(clouds)
    Bounds(int, 0, high=n - 1).check("reference (a cloud index)", reference)
    t_scans = time.perf_counter()
    scans = _map(map_fn, [(c, voxel_size, options) for c in clouds], prepare_scan)  # each scan's work once

    def task(i, j):
        return i, j, scans[j], scans[i], voxel_size, options

    t_edges, tol = time.perf_counter(), (CYCLE_ROTATION_DEG, CYCLE_VOXELS * voxel_size)
    edges = _map(map_fn, [task(i, j) for i, j in candidate_pairs(n, pairs)])
    edges = _cycle_check(_confirm_by_cycles(edges, voxel_size), voxel_size, reference)
    if isinstance(pairs, str) and pairs == "sequential":  # loop closures near the first solution, then all again
        fine = [s.fine for s in scans]
        loops = loop_candidates(solve_graph(n, edges, reference, *tol)[0], fine, {(e.i, e.j) for e in edges})
        edges = _confirm_by_cycles(edges + _map(map_fn, [task(i, j) for i, j in loops]), voxel_size)
        edges = _cycle_check(edges, voxel_size, reference)
    t_graph = time.perf_counter()
    poses, edges = solve_graph(n, edges, reference, *tol)
    messages = {}
    for k in range(n):
        if poses[k] is None:
            mine = [e for e in edges if k in (e.i, e.j)]
            why = "; ".join(f"({e.i}, {e.j}): {e.reason}" for e in mine if not e.kept) or "no candidate edge"
            messages[k] = f"cloud {k} is not connected to cloud {reference} by a kept edge ({why})"
    timings = {"scans": t_edges - t_scans, "edges": t_graph - t_edges, "graph": time.perf_counter() - t_graph,
               "total": time.perf_counter() - start}
    return MultiwayResult(poses, edges, int(reference), clouds, messages, timings)


def write_poses(path, scans, poses, reference: int = 0) -> None:
    """Write ``register-many``'s poses file: a comment line, then per scan ``index path`` and 4 rows of its
    (4, 4) pose (scan -> frame of scan ``reference``), or ``index path unregistered``.  Paths must hold no
    newline."""
    lines = [f"# pose of each scan in the frame of scan {reference}: 'index path', then 4 rows; "
             "or 'index path unregistered'"]
    for k, (name, T) in enumerate(zip(scans, poses)):
        lines.append(f"{k} {name}" + (" unregistered" if T is None else ""))
        lines += [] if T is None else [" ".join(f"{v:.17g}" for v in row) for row in T]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def read_poses(path) -> list[tuple[str, np.ndarray | None]]:
    """Read a :func:`write_poses` file: [(scan path, (4, 4) pose or None)]; ValueError naming the bad line."""
    with open(path) as f:
        rows = [(n, ln.rstrip("\n")) for n, ln in enumerate(f, 1) if ln.strip() and not ln.startswith("#")]
    out, k = [], 0
    while k < len(rows):
        n, head = rows[k]
        index, _, name = head.partition(" ")
        if not index.isdigit() or int(index) != len(out) or not name:
            raise ValueError(f"{path}: line {n}: expected '{len(out)} <scan path>'")
        if name.endswith(" unregistered"):
            out.append((name[:-len(" unregistered")], None))
            k += 1
            continue
        try:
            T = [[float(v) for v in rows[k + r][1].split()] for r in range(1, 5)]
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {n}: scan {index} needs 4 rows of 4 numbers after it") from None
        out.append((name, transform(T, f"{path}: line {n}: scan {index}'s pose")))
        k += 5
    at_least(str(path), len(out), 1, "scan(s) in the poses file")
    return out
