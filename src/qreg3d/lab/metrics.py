"""Registration metrics and benchmark protocols (paper supplementary, "Evaluation Metrics").

Units: degrees and the units of the points (metres for 3DMatch / KITTI); summaries give RR, IR, FMR in %.
"""
from __future__ import annotations

import numpy as np

from ..geometry import overlap_mask, rotate_translate, rotation_error, transform_points

__all__ = ["rotation_error", "translation_error", "correspondence_rmse", "pose_errors", "gt_info_rmse",
           "gt_correspondence_mask", "inlier_ratio", "feature_match_recall", "modified_chamfer_distance",
           "PROTOCOLS", "consecutive_pair", "valid_pairs", "summarize"]

# rotation_error (RRE, degrees): geodesic angle arccos((trace(R_est^T R_gt) - 1) / 2), from qreg3d.geometry


def translation_error(t_est, t_gt) -> np.ndarray:
    """RTE: Euclidean distance ``|t_est - t_gt|`` (not squared; the supplementary's eq. prints a square
    but every reported RTE, in cm, is the plain norm); (..., 3) -> (...)."""
    return np.linalg.norm(np.asarray(t_est) - np.asarray(t_gt), axis=-1)


def correspondence_rmse(T_est, T_gt, points) -> float:
    """RMSE of ground-truth correspondences under T_est: sqrt(mean |T_est p - T_gt p|^2), p (K, 3) source points
    (eq. RMSE of the supplementary with q* = T_gt p*)."""
    d = rotate_translate(T_est[:3, :3] - T_gt[:3, :3], T_est[:3, 3] - T_gt[:3, 3], points)  # T_est p - T_gt p
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def pose_errors(T_est, T_gt, points) -> dict:
    """RRE (deg), RTE and correspondence RMSE (units of the points) of one estimate."""
    return {"rre": float(rotation_error(T_est[:3, :3], T_gt[:3, :3])),
            "rte": float(translation_error(T_est[:3, 3], T_gt[:3, 3])),
            "rmse": correspondence_rmse(T_est, T_gt, points)}


# ---------------------------------------------------------------- 3DMatch / Redwood information-matrix error
def _quat_wxyz(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of the active rotation R (R v = q v q*), by the eigenvector method of
    ``transforms3d.quaternions.mat2quat`` (used by Predator / GeoTransformer).  For w > 0 its (x, y, z) equals
    ``(R32 - R23, R13 - R31, R21 - R12) / 4w``, i.e. MINUS the Redwood script's Aerospace-Toolbox ``dcm2quat``."""
    (xx, yx, zx), (xy, yy, zy), (xz, yz, zz) = np.asarray(R, dtype=np.float64)  # transforms3d names: yx = R[0, 1]
    K = np.array([[xx - yy - zz, 0, 0, 0], [yx + xy, yy - xx - zz, 0, 0],
                  [zx + xz, zy + yz, zz - xx - yy, 0], [yz - zy, zx - xz, xy - yx, xx + yy + zz]]) / 3.0
    vals, vecs = np.linalg.eigh(K)  # eigh reads the lower triangle only
    q = vecs[[3, 0, 1, 2], np.argmax(vals)]
    return -q if q[0] < 0 else q


def gt_info_rmse(T_est, T_gt, info6x6) -> float:
    """RMSE approximation of the 3DMatch / Redwood benchmark (``gt.info``), as used for registration recall by
    Zeng et al. (3DMatch), Predator and GeoTransformer; recall counts ``gt_info_rmse <= 0.2`` m (error <= 0.04).

    Definition (Redwood ``mrComputeTransformationError``, ported as Predator's ``computeTransformationErr``):
    ``dT = inv(T_gt) @ T_est``; ``x = [t(dT); -dcm2quat(R(dT))[1:4]]`` = ``[t; q_xyz]`` with q the active
    quaternion of R(dT) (w >= 0); ``error = x^T info x / info[0, 0]``; returns ``sqrt(error)``.
    The 6-vector is ordered (translation, rotation), as the info matrix.  Hence a pure error dT = [I | d]
    gives sqrt(d^T info[:3, :3] d / info[0, 0]) and dT = Rz(theta) gives sin(theta/2) sqrt(info[5, 5] / info[0, 0]).
    Shapes: T_est, T_gt (4, 4), info6x6 (6, 6); result in the units of the translations (m for 3DMatch).
    Note: on the real 3DMatch ``gt.info`` the matrix is sum J^T J with J = [I, -[p]x] over target-frame points,
    i.e. for (t, omega), so this official formula (source frame, q ~ omega / 2) is only an approximation.
    """
    dT = np.linalg.inv(np.asarray(T_gt, dtype=np.float64)) @ np.asarray(T_est, dtype=np.float64)
    x = np.concatenate([dT[:3, 3], _quat_wxyz(dT[:3, :3])[1:]])
    info = np.asarray(info6x6, dtype=np.float64)
    return float(np.sqrt(max(x @ info @ x / info[0, 0], 0.0)))


# ---------------------------------------------------------------- correspondences, IR / FMR, Chamfer
def gt_correspondence_mask(source, target, T_gt, radius=0.0375) -> np.ndarray:
    """(N,) bool: source points whose GT-transformed nearest target neighbour lies within ``radius`` (m)
    (:func:`qreg3d.geometry.overlap_mask` with the 3DMatch default radius 3.75 cm)."""
    return overlap_mask(source, target, T_gt, radius)


def inlier_ratio(p, q, T_gt, radius=0.1) -> float:
    """IR (Predator / GeoTransformer): fraction of correspondences (p_k, q_k), p (K, 3) source, q (K, 3) target,
    with ``|T_gt p_k - q_k| < radius`` (0.1 m on 3DMatch).  0.0 for K = 0."""
    p, q = np.asarray(p, dtype=np.float64).reshape(-1, 3), np.asarray(q, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return 0.0
    return float(np.mean(np.linalg.norm(transform_points(T_gt, p) - q, axis=1) < radius))


def feature_match_recall(inlier_ratios, tau2=0.05) -> float:
    """FMR (Deng et al. PPFNet; FCGF / Predator code): fraction of pairs with IR strictly above tau2 = 5 %."""
    ir = np.asarray(inlier_ratios, dtype=np.float64)
    return float(np.mean(ir > tau2)) if ir.size else float("nan")


def modified_chamfer_distance(T_est, source, target, source_raw, target_raw, squared=True) -> float:
    """Modified Chamfer distance of RPM-Net / Predator (paper eq. predator_CD), T = the ESTIMATED transform:
    ``mean_{p in P} min_{q in Q_raw} |T p - q|^2 + mean_{q in Q} min_{p in P_raw} |q - T p|^2``.
    P = source (N, 3) and P_raw (source frame) are moved by T_est in both terms, as in the equation and in RPM-Net
    (whose ``src_clean = T_est inv(T_gt) points_raw`` is P_raw moved by T_est), so CD = 0 iff T_est fits.
    ``squared=True`` follows the paper / RPM-Net; ``squared=False`` averages plain distances (GeoTransformer code)."""
    from scipy.spatial import cKDTree

    move = lambda X: transform_points(T_est, np.asarray(X, dtype=np.float64))  # noqa: E731
    d_pq, _ = cKDTree(target_raw).query(move(source))
    d_qp, _ = cKDTree(move(source_raw)).query(np.asarray(target, dtype=np.float64))
    e = 2 if squared else 1
    return float(np.mean(d_pq ** e) + np.mean(d_qp ** e))


# ---------------------------------------------------------------- per-pair protocols
def _rre_rte(T_est, pair) -> dict:
    T_gt = pair.transformation
    return {"rre": float(rotation_error(T_est[:3, :3], T_gt[:3, :3])),
            "rte": float(translation_error(T_est[:3, 3], T_gt[:3, 3]))}


def _gt_rmse(T_est, pair) -> float:
    """Correspondence RMSE over the GT correspondences (q* = T_gt p*); all source points if there are none."""
    mask = gt_correspondence_mask(pair.source, pair.target, pair.transformation,
                                  pair.info.get("gt_corr_radius", 0.0375))
    return correspondence_rmse(T_est, pair.transformation, pair.source[mask] if mask.any() else pair.source)


def _threedmatch_rmse(T_est, pair) -> dict:
    # 0.2 m unless the loader scales it to its data (the bunny: 7.5 mm, see data/stanford.py)
    out = {**_rre_rte(T_est, pair), "rmse": _gt_rmse(T_est, pair)}
    return {**out, "success": bool(out["rmse"] < pair.info.get("rmse_threshold", 0.2))}


def _threedmatch_info(T_est, pair) -> dict:
    if "gt_info" not in pair.info:
        raise KeyError(f"{pair.name}: protocol '3dmatch-info' needs pair.info['gt_info'] (6x6 from gt.info)")
    e = gt_info_rmse(T_est, pair.transformation, pair.info["gt_info"])
    return {**_rre_rte(T_est, pair), "rmse": _gt_rmse(T_est, pair), "info_rmse": e, "success": bool(e <= 0.2)}


def _rre_rte_protocol(max_rre, max_rte):
    def protocol(T_est, pair) -> dict:
        out = _rre_rte(T_est, pair)
        return {**out, "success": bool(out["rre"] < max_rre and out["rte"] < max_rte)}
    protocol.__doc__ = f"success = RRE < {max_rre} deg and RTE < {max_rte} m"
    return protocol


def _modelnet(T_est, pair, squared=True) -> dict:
    info = pair.info
    if "target_raw" not in info:
        raise KeyError(f"{pair.name}: protocol 'modelnet' needs pair.info['target_raw'] (and 'source_raw')")
    src_raw = info.get("source_raw")
    if src_raw is None:  # RPM-Net stores one clean cloud in the target frame: P_raw = inv(T_gt) Q_raw
        Ti = np.linalg.inv(pair.transformation)
        src_raw = transform_points(Ti, np.asarray(info["target_raw"]))
    cd = modified_chamfer_distance(T_est, pair.source, pair.target, src_raw, info["target_raw"], squared)
    return {**_rre_rte(T_est, pair), "chamfer": cd, "chamfer_squared": bool(squared), "success": None}


PROTOCOLS = {
    "3dmatch-rmse": _threedmatch_rmse,  # paper RR: GT-correspondence RMSE < 0.2 m
    "3dmatch-info": _threedmatch_info,  # Redwood / Predator / GeoTransformer gt.info RR
    "robust-indoor": _rre_rte_protocol(15.0, 0.3),  # PointDSC / SC2-PCR / MAC on 3DMatch
    "robust-kitti": _rre_rte_protocol(5.0, 0.6),  # PointDSC / SC2-PCR / MAC on KITTI
    "kitti": _rre_rte_protocol(5.0, 2.0),  # paper's KITTI RR (eq. KITTI_RR)
    "modelnet": _modelnet,  # no RR: success is None
}


# ---------------------------------------------------------------- 3DMatch valid pairs
def consecutive_pair(i, j) -> bool:
    """3DMatch / Redwood: fragments j = i + 1 are consecutive; only pairs with j - i > 1 are evaluated."""
    return int(j) - int(i) <= 1


def valid_pairs(pairs) -> list:
    """Keep the valid (non-consecutive) pairs: items are (i, j) tuples (e.g. ``read_gt_log`` keys) or
    BenchPairs with ``info["frag_ids"] = (i, j)``; BenchPairs without frag_ids are kept."""
    ids = lambda p: p.info.get("frag_ids") if hasattr(p, "info") else p  # noqa: E731
    return [p for p in pairs if ids(p) is None or not consecutive_pair(*ids(p))]


# ---------------------------------------------------------------- summaries
def _mean(v) -> float:
    v = np.asarray(v, dtype=np.float64)
    return float(np.nanmean(v)) if v.size and not np.isnan(v).all() else float("nan")


def summarize(rows, protocol, per_scene=None) -> dict:
    """Dataset summary of per-pair rows (protocol keys + "scene", optional "time" s and "ir").

    * ``rr`` (%): per_scene (default only for "3dmatch-info", as Predator / GeoTransformer): recall per scene,
      then mean over scenes; else the plain mean over pairs (paper eq. RR / KITTI_RR).  None for "modelnet".
    * ``rre``, ``rte`` (deg, m) over SUCCESSFUL pairs: 3DMatch protocols use the median (per scene then
      averaged over scenes when per_scene, as Predator and the paper's footnote state); KITTI / robust protocols the
      mean (paper: "mean RRE and RTE ... over the correctly registered pairs", PointDSC); "modelnet" the mean over
      all pairs (RPM-Net); ``rre_stat`` names the choice.
    * ``mean_rre``, ``mean_rte``, ``mean_rmse`` (and ``mean_chamfer``): simple means over ALL pairs (paper "Mean").
    * ``mean_ir``, ``fmr`` (%) when rows have "ir" (per-scene averaged like RR); ``median_time`` (s); ``n_pairs``.
    """
    rows = list(rows)
    if per_scene is None:
        per_scene = protocol == "3dmatch-info"
    col = lambda k, rs=rows: np.array([r[k] for r in rs], dtype=np.float64)  # noqa: E731
    has = lambda k: bool(rows) and all(r.get(k) is not None for r in rows)  # noqa: E731
    groups = {}
    for r in rows:
        groups.setdefault(r.get("scene", "") if per_scene else "", []).append(r)
    avg = lambda f: _mean([f(g) for g in groups.values()])  # noqa: E731

    out = {"protocol": protocol, "per_scene": bool(per_scene), "n_pairs": len(rows), "n_scenes": len(groups)}
    if protocol == "modelnet" or not has("success"):
        out.update(rr=None, rre=_mean(col("rre")), rte=_mean(col("rte")), rre_stat="mean-all")
    else:
        ok = lambda g: [r for r in g if r["success"]]  # noqa: E731
        stat, name = (np.median, "median") if protocol.startswith("3dmatch") else (np.mean, "mean")
        succ = lambda g, k: float(stat(col(k, ok(g)))) if ok(g) else float("nan")  # noqa: E731
        out.update(rr=100.0 * avg(lambda g: np.mean([bool(r["success"]) for r in g])),
                   rre=avg(lambda g: succ(g, "rre")), rte=avg(lambda g: succ(g, "rte")),
                   rre_stat=("scene-" if per_scene else "") + name + "-success", n_success=len(ok(rows)))
    for k in ("rre", "rte", "rmse", "chamfer"):
        if has(k):
            out["mean_" + k] = _mean(col(k))
    if has("ir"):
        out["mean_ir"] = 100.0 * avg(lambda g: np.mean(col("ir", g)))
        out["fmr"] = 100.0 * avg(lambda g: feature_match_recall(col("ir", g)))
    if has("time"):
        out["median_time"] = float(np.median(col("time")))
    return out
