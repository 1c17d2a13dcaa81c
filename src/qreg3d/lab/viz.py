"""Pictures of registrations (matplotlib, an optional extra: pip install 'qreg3d[plot]').

Views are chosen by the target's principal axes, not by the file's x/y/z: "top" looks along the axis of least
spread (the vertical of a LiDAR scan or a room), "side" along the middle one.  A whole-scan view hides a
translation error of a few point spacings (a KITTI scan is ~100 m across; a 0.9 m / 8.6 deg failure looked
aligned), so the "after" panels colour the source by its distance to the target and zoom onto the overlap
(docs/report.md).
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import transform_points
from ..preprocess import median_spacing

SOURCE, TARGET = "tab:orange", "tab:blue"
DISTANCE_SPACINGS = 4.0  # colour scale of "distance to target": 0 .. 4 target point spacings (red beyond)
ZOOM_SPACINGS, ZOOM_FRACTION = 25.0, 0.12  # zoom half-width: max(25 spacings, 12 % of the scan's extent)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("pictures need matplotlib: pip install 'qreg3d[plot]'") from None
    return plt


def _save(fig, path, colours: int | None = None) -> None:
    """PNG to a path (parents created) or to a binary file object; ``colours``: a palette of that many colours
    (scatter plots ~3x smaller; Pillow, matplotlib's own dependency) instead of full RGB."""
    plt = _pyplot()
    if isinstance(path, (str, Path)):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    if colours is None:
        fig.savefig(path, dpi=110, format="png")
    else:
        from PIL import Image

        fig.set_dpi(110)
        fig.canvas.draw()
        rgb = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
        rgb.quantize(colors=colours).save(path, format="PNG")
    plt.close(fig)


def _frame(points: np.ndarray) -> np.ndarray:
    """(3, 3) rows = principal axes of ``points`` by decreasing spread (a right-handed rotation)."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(points) // 20000)], full_matrices=False)
    if np.linalg.det(vt) < 0:
        vt[2] *= -1
    return vt


def _scatter(ax, pts, colour, size=0.3, **kw):
    ax.scatter(pts[:, 0], pts[:, 1], s=size, c=colour, alpha=kw.pop("alpha", 0.5), linewidths=0, **kw)


def _style(ax, title):
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def before_after_png(source, target, transformation, title="", max_points=20000, file=None,
                     colours: int | None = None) -> bytes:
    """PNG bytes (also written to ``file``, a path or binary file object, when given) of a registration
    (``colours``: a palette PNG of that many colours).

    Panels: before (as given) and after ``transformation`` seen from the top; the zoomed overlap from the top
    and from the side, source coloured by its distance to the nearest target point under the pose (green =
    on the surface, red = ``DISTANCE_SPACINGS`` target spacings or more away).
    source (N, 3), target (M, 3) float; transformation (4, 4) source -> target.
    """
    plt = _pyplot()
    src = np.asarray(source, dtype=np.float64)[:: max(1, len(source) // max_points)]
    tgt = np.asarray(target, dtype=np.float64)[:: max(1, len(target) // max_points)]
    T = np.asarray(transformation, dtype=np.float64)
    moved = transform_points(T, src)
    spacing = max(median_spacing(tgt), 1e-12)
    dist, _ = cKDTree(tgt).query(moved, workers=-1)
    axes, origin = _frame(tgt), np.median(tgt, axis=0)
    top = lambda X: (X - origin) @ axes[[0, 1]].T  # noqa: E731  (largest two axes: look along the least one)
    side = lambda X: (X - origin) @ axes[[0, 2]].T  # noqa: E731
    # Zoom on the overlap under the estimated pose (the source points near the target), else the target's middle.
    near = top(moved[dist < 3 * spacing])
    centre = np.median(near, axis=0) if len(near) >= 50 else np.zeros(2)
    extent = float(np.ptp(top(tgt)[:, 0]))
    half = max(ZOOM_SPACINGS * spacing, ZOOM_FRACTION * extent)

    def window(X2, X3):  # points whose top-view position is in the zoom square
        m = np.all(np.abs(X2 - centre) <= half, axis=1)
        return X2[m], side(X3[m]), m

    colour = dict(c=np.minimum(dist, DISTANCE_SPACINGS * spacing), cmap="RdYlGn_r", vmin=0,
                  vmax=DISTANCE_SPACINGS * spacing)
    fig, axs = plt.subplots(2, 2, figsize=(9, 7.6), layout="constrained")
    _scatter(axs[0, 0], top(tgt), TARGET, label="target")
    _scatter(axs[0, 0], top(src), SOURCE, label="source")
    _style(axs[0, 0], "before, top")
    axs[0, 0].legend(loc="upper right", markerscale=15, fontsize=8)
    _scatter(axs[0, 1], top(tgt), "0.75", alpha=0.4)
    sc = axs[0, 1].scatter(*top(moved).T, s=0.3, linewidths=0, **colour)
    axs[0, 1].add_patch(plt.Rectangle(centre - half, 2 * half, 2 * half, fill=False, ec="k", lw=0.8))
    _style(axs[0, 1], "after, top (square: zoom below)")
    t2, t3, _ = window(top(tgt), tgt)
    s2, s3, m = window(top(moved), moved)
    big = 4.0 if len(s2) < 5000 else 1.5
    _scatter(axs[1, 0], t2, TARGET, big, alpha=0.6)
    _scatter(axs[1, 0], s2, SOURCE, big, alpha=0.6)
    _style(axs[1, 0], f"after, zoom top ({2 * half:.3g} across)")
    axs[1, 0].set_xlim(centre[0] - half, centre[0] + half)
    axs[1, 0].set_ylim(centre[1] - half, centre[1] + half)
    _scatter(axs[1, 1], t3, "0.6", big, alpha=0.4)
    axs[1, 1].scatter(*s3.T, s=big, linewidths=0, **dict(colour, c=colour["c"][m]))
    # A scan is flat (KITTI: 25 m across, 3 m high): stretch the vertical so the slab is >= 1/3 as high as wide.
    height = float(np.ptp(np.r_[t3[:, 1], s3[:, 1]])) if len(t3) + len(s3) else 1.0
    stretch = max(1.0, 2 * half / max(3 * height, 1e-12))
    _style(axs[1, 1], "after, zoom side" + (f" (height x{stretch:.0f})" if stretch > 1.5 else ""))
    axs[1, 1].set_aspect(stretch)
    cb = fig.colorbar(sc, ax=axs[:, 1], shrink=0.6)
    cb.set_label(f"source: distance to target (red: >= {DISTANCE_SPACINGS:g} spacings = "
                 f"{DISTANCE_SPACINGS * spacing:.3g})", fontsize=8)
    fig.suptitle(title, fontsize=10)
    buf = io.BytesIO()
    _save(fig, buf, colours)
    data = buf.getvalue()
    if file is not None:
        if isinstance(file, (str, Path)):
            Path(file).parent.mkdir(parents=True, exist_ok=True)
            Path(file).write_bytes(data)
        else:
            file.write(data)
    return data


def save_before_after(path, source, target, transformation, title="", max_points=20000):
    """PNG file of :func:`before_after_png` at ``path``."""
    before_after_png(source, target, transformation, title, max_points, file=path)


CDF_METRICS = (("rre", "RRE (deg)", 1.0), ("rte", "RTE (cm)", 100.0), ("rmse", "RMSE (cm)", 100.0),
               ("info_rmse", "gt.info RMSE (cm)", 100.0))


def save_cdfs(path, records: dict, metrics=CDF_METRICS, thresholds: dict | None = None, colours: int | None = None):
    """One PNG (``path``: a file path or a binary file object) with the cumulative distribution of each metric
    per method (like the paper's supplementary figures).  records: {method: [per-pair dict with the metric
    keys]}.  thresholds: {metric key: success threshold in the record's units (m, deg)}, drawn as a dashed line."""
    plt = _pyplot()
    thresholds = thresholds or {}
    keys = [m for m in metrics if any(r.get(m[0]) is not None for recs in records.values() for r in recs)]
    fig, axs = plt.subplots(1, max(len(keys), 1), figsize=(4.2 * max(len(keys), 1), 3.4), squeeze=False)
    for ax, (key, label, scale) in zip(axs[0], keys):
        for method, recs in records.items():
            v = np.sort([scale * r[key] for r in recs if r.get(key) is not None])
            if len(v):
                ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=method)
        if key in thresholds:
            ax.axvline(scale * thresholds[key], color="k", ls="--", lw=1,
                       label=f"success: < {scale * thresholds[key]:g}")
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of pairs")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(left=0)  # errors are >= 0 (a threshold line must not widen the axis below 0)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path, colours)

__all__ = ["CDF_METRICS", "DISTANCE_SPACINGS", "before_after_png", "save_before_after", "save_cdfs"]
