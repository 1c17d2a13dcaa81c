"""A registration in the browser (viser, an optional extra: pip install 'qreg3d[viewer]').

:func:`serve` shows the target, the source before (as given) and after the estimated pose (source -> target),
the inlier correspondences as line segments (outliers behind a checkbox) and a panel with the result; the page is
served on ``http://HOST:PORT`` (localhost by default; over SSH: ``ssh -L 8080:localhost:8080 host``).  Clouds
are subsampled to ``MAX_POINTS`` points each and the lines to ``MAX_LINES`` per kind, so that a browser stays
responsive (docs/viewer.md).
"""
from __future__ import annotations

import argparse
import errno
import ipaddress
import re
import socket
import sys
import threading
import time

import numpy as np

from .checks import Bounds, as_points, correspondence_points, only_with, transform
from .geometry import transform_points
from .preprocess import median_spacing
from .core.scoring import squared_residuals

MAX_POINTS = 200_000  # per cloud sent to the browser (a 3DMatch fragment at 2.5 cm is ~30-150k)
MAX_LINES = 2_000  # per kind (inlier / outlier correspondences)
COLOURS = {"target": (40, 110, 235), "source": (255, 140, 0), "inlier": (30, 200, 60), "outlier": (220, 30, 30)}


PORT = Bounds(int, 0, high=65535)  # argparse type of --port (0: any free port)
START_TIMEOUT = 10.0  # seconds the server may take to start (viser waits forever when its thread dies)
_HOST_CHARS = re.compile(r"[A-Za-z0-9._:%\-\[\]]{1,253}")


def host_name(text: str) -> str:
    """argparse type of --host: a host name or an IP address (an empty host would bind every interface)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty host binds every interface; give 127.0.0.1 (this machine) or "
                                         "0.0.0.0 with --allow-remote")
    if not _HOST_CHARS.fullmatch(text):
        raise argparse.ArgumentTypeError(f"not a host name or IP address: {text!r}")
    return text.strip("[]")


def _within(timeout: float, work, errors=(Exception,)):
    """(``work()``, None) run in a daemon thread, or (None, why) when it raised one of ``errors`` or did not
    return within ``timeout`` s: a resolver or server thread that hangs cannot hang the command."""
    out = {}

    def run():
        try:
            out["ok"] = work()
        except errors as e:  # reported by the caller in one line
            out["err"] = e
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout)
    if "ok" in out:
        return out["ok"], None
    return None, out.get("err", f"no answer within {timeout:g} s")


def _resolve(host: str, port: int, timeout: float = 3.0) -> list:
    """getaddrinfo, at most ``timeout`` s; ValueError naming the host."""
    addrs, why = _within(timeout, lambda: socket.getaddrinfo(host, port, type=socket.SOCK_STREAM),
                         (OSError, UnicodeError, OverflowError))
    if why is not None:
        raise ValueError(f"--host {host}: cannot resolve it ({why})")
    return addrs


def check_address(host: str, port: int, allow_remote: bool = False) -> None:
    """Refuse (ValueError, one line) a port outside 0-65535, a host that does not resolve, one that is not this
    machine's, and a non-loopback host without ``allow_remote``; warn on stderr who can see the page otherwise.

    Example:
        >>> check_address("127.0.0.1", 0)
    """
    host = host_name(host) if isinstance(host, str) else host
    PORT.check("port", port)
    addrs = _resolve(host, port)
    remote = [a[4][0] for a in addrs if not ipaddress.ip_address(a[4][0].split("%")[0]).is_loopback]
    if remote and not allow_remote:
        raise ValueError(f"--host {host}: {remote[0]} is not loopback, so anyone who can reach it would see the "
                         "clouds; add --allow-remote to mean that (or ssh -L 8080:localhost:8080 instead)")
    for family, kind, proto, _, addr in addrs:
        with socket.socket(family, kind, proto) as s:
            try:
                s.bind(addr)
            except OSError as e:
                if e.errno != errno.EADDRINUSE:  # a busy port: viser takes the next free one
                    raise ValueError(f"--host {host} --port {port}: cannot listen there "
                                     f"({e.strerror or e})") from None
    if remote:
        print(f"warning: serving on {host}:{port} ({', '.join(sorted(set(remote)))}): anyone who can reach this "
              "machine on that port can see these clouds", file=sys.stderr, flush=True)


def _start(viser, host: str, port: int, verbose: bool):
    """``viser.ViserServer``, waited for at most START_TIMEOUT s: when its server thread dies (a port it cannot
    bind) the constructor never returns."""
    server, why = _within(START_TIMEOUT, lambda: viser.ViserServer(host=host, port=port, label="qreg3d view",
                                                                   verbose=verbose))
    if why is not None:
        raise ValueError(f"--host {host} --port {port}: the viewer's server did not start ({why})")
    return server


def _viser():
    try:
        import viser
    except ImportError:
        raise ImportError("the viewer needs viser: pip install 'qreg3d[viewer]'") from None
    return viser


def _subsample(points: np.ndarray, cap: int) -> np.ndarray:
    """An even stride through ``points`` (N, 3) down to at most ``cap`` rows (deterministic)."""
    if len(points) <= cap:
        return points
    return points[np.linspace(0, len(points) - 1, cap).astype(np.int64)]


def _segments(a: np.ndarray, b: np.ndarray, cap: int) -> np.ndarray:
    """(L, 2, 3) float32 segments from a[i] to b[i], at most ``cap`` of them."""
    idx = np.linspace(0, len(a) - 1, min(cap, len(a))).astype(np.int64) if len(a) else np.zeros(0, np.int64)
    return np.stack([a[idx], b[idx]], axis=1).astype(np.float32)


def summary_markdown(result) -> str:
    """The panel text: method, inliers, fitness, inlier RMSE, reliable/confidence, time (``result`` is a
    :class:`qreg3d.RegistrationResult`, or a dict with the same keys for a pose given from a file)."""
    r = result if isinstance(result, dict) else result.to_dict()
    rows = [("method", r["method"])]
    if r.get("num_inliers") is not None:
        rows.append(("inliers", f"{r['num_inliers']} / {r['num_correspondences']}" if r.get("num_correspondences")
                     else str(r["num_inliers"])))
        rows += [("fitness", f"{r['fitness']:.3f}"), ("inlier RMSE", f"{r['inlier_rmse']:.4g}"),
                 ("threshold", f"{r['inlier_threshold']:.4g}")]
    if r.get("confidence") is not None:
        rows.append(("reliable", f"{r['reliable']} (confidence {r['confidence']:.2f})"))
    if r.get("timings"):
        rows.append(("time", f"{1000 * r['timings']['total']:.0f} ms"))
    text = "\n".join(f"| {k} | {v} |" for k, v in rows)
    note = f"\n\n{r['message']}" if r.get("message") else ""
    return "| result | |\n|---|---|\n" + text + note


def _pose_only(T, p, q, threshold):
    """The panel's numbers for a pose read from a file: inliers of the matches under it (if any)."""
    info = {"method": "given pose (--transformation)", "transformation": T.tolist()}
    if p is None:
        return info, np.zeros(0, np.int64)
    r2 = squared_residuals(T[:3, :3], T[:3, 3], p, q)
    inl = np.flatnonzero(r2 < threshold**2)
    info.update(num_inliers=len(inl), num_correspondences=len(p), fitness=len(inl) / max(len(p), 1),
                inlier_rmse=float(np.sqrt(r2[inl].mean())) if len(inl) else 0.0, inlier_threshold=threshold)
    return info, inl


def prepare(source, target, *, correspondences=None, voxel_size=None, transformation=None, method="qreg"):
    """What ``qreg3d view`` shows: ``(result, (p, q) or None)`` for :func:`serve`.

    correspondences: (K, 2) indices or (K, 6) coordinates (as read by ``read_correspondences``), or
    voxel_size: FPFH matches computed here (Open3D), or neither (only with ``transformation``).
    transformation: a (4, 4) source -> target pose to show instead of registering.
    """
    from . import api
    from .frontend.clouds import match_clouds

    only_with("voxel_size", voxel_size is not None, correspondences is None,
              "matches computed from the clouds, not with correspondences: give one, not both")
    if correspondences is None and voxel_size is None and transformation is None:
        raise ValueError("give correspondences (-c FILE), voxel_size (--voxel-size V) or a transformation "
                         "(--transformation T.txt)")
    source, target = as_points(source, "source"), as_points(target, "target")
    matches = None
    if correspondences is not None:
        c = np.asarray(correspondences)
        matches = correspondence_points((c[:, :3], c[:, 3:]) if c.ndim == 2 and c.shape[1] == 6 else c,
                                        source, target)
    if transformation is not None:
        if voxel_size is not None:  # lines: the matches under the given pose
            m = match_clouds(source, target, voxel_size)
            matches = m.p, m.q
        return np.asarray(transformation, dtype=np.float64), matches
    res = (api.register(source, target, matches, method=method) if matches is not None
           else api.register_clouds(source, target, voxel_size=voxel_size, method=method))
    return res, res.correspondences  # the matches the pose was fitted on, in the order res.inliers indexes


def _pose_and_info(result, source, target, p, q, inlier_threshold):
    """(T (4, 4), inlier indices, the panel's dict) of a RegistrationResult, or of a bare matrix whose inliers are
    counted under it with ``inlier_threshold`` (default: the rule of :func:`qreg3d.register`)."""
    if isinstance(result, np.ndarray) or isinstance(result, (list, tuple)):
        T = transform(result, "result (a RegistrationResult or a (4, 4) matrix)")
        if inlier_threshold is None:
            from .api import default_threshold

            inlier_threshold = default_threshold(source, target)
        info, inliers = _pose_only(T, p, q, float(inlier_threshold))
        return T, inliers, info
    T, inliers = np.asarray(result.transformation, dtype=np.float64), np.asarray(result.inliers)
    info = dict(result.to_dict(), num_correspondences=None if p is None else len(p))
    if p is not None and len(inliers) and inliers.max() >= len(p):
        raise ValueError(f"correspondences: {len(p)} matches, but result.inliers indexes up to {inliers.max()}")
    return T, inliers, info


def _add_lines(scene, T, p, q, inliers, max_lines) -> dict:
    """Inlier / outlier match lines, before and after the pose: {(pose, kind): handle}; only after-inliers shown."""
    lines = {}
    is_in = np.zeros(len(p), bool)
    is_in[inliers] = True
    thick = 2.0
    for which, pp in (("after", transform_points(T, p)), ("before", p)):
        for kind, mask in (("inlier", is_in), ("outlier", ~is_in)):
            seg = _segments(pp[mask], q[mask], max_lines)
            if len(seg):
                lines[which, kind] = scene.add_line_segments(
                    f"/lines_{which}_{kind}", seg, COLOURS[kind], thickness=thick, thickness_units="screen",
                    visible=(which == "after" and kind == "inlier"))
    return lines


def _add_controls(server, info, clouds, lines, counts, max_lines) -> None:
    """The side panel: the result's summary and the visibility controls of the clouds and lines."""
    shown_src, n_src, shown_tgt, n_tgt = counts
    gui = server.gui
    gui.add_markdown(summary_markdown(info))
    pose = gui.add_dropdown("source pose", ("after", "before"), initial_value="after",
                            hint="after: moved by the estimated pose; before: as given")
    show_target = gui.add_checkbox("target", True)
    show_source = gui.add_checkbox("source", True)
    show_in = gui.add_checkbox("inlier lines", True, disabled=not lines)
    show_out = gui.add_checkbox("outlier lines", False, disabled=not lines)
    gui.add_markdown(f"{shown_src} / {n_src} source and {shown_tgt} / {n_tgt} target points shown"
                     + (f"; at most {max_lines} lines per kind" if lines else "; no correspondences given"))

    def refresh(_=None):
        clouds["target"].visible = show_target.value
        for name in ("after", "before"):
            clouds[name].visible = show_source.value and pose.value == name
        for (name, kind), handle in lines.items():
            on = show_in.value if kind == "inlier" else show_out.value
            handle.visible = on and pose.value == name

    for box in (pose, show_target, show_source, show_in, show_out):
        box.on_update(refresh)


def _until_interrupted(server, host: str, block: bool):
    """Serve until Ctrl-C (then stop the server) when ``block``; return the server."""
    if block:
        print(f"serving on http://{host}:{server.get_port()} (Ctrl-C to stop)", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            server.stop()
    return server


def serve(result, source, target, correspondences=None, *, host: str = "127.0.0.1", port: int = 8080,
          block: bool = True, max_points: int = MAX_POINTS, max_lines: int = MAX_LINES, inlier_threshold=None,
          verbose: bool = True, allow_remote: bool = False):
    """Serve an interactive 3D page of a registration; returns the ``viser.ViserServer``.

    Args:
        result: a :class:`qreg3d.RegistrationResult` (its ``transformation`` and ``inliers`` are shown), or a
            (4, 4) source -> target matrix (then inliers are counted under it with ``inlier_threshold``).
        source: (N, 3) points, in the source frame.  target: (M, 3) points, in the target frame.
        correspondences: optional ``(p (K, 3), q (K, 3))`` match coordinates (source / target frame) in the
            order ``result.inliers`` indexes; default: ``result.correspondences`` (none for a bare matrix: no lines).
        host, port: where to listen (viser takes the next free port if ``port`` is busy; ``port=0``: any
            free port; ``server.get_port()`` says which).  block: serve until Ctrl-C, then stop the server;
            False: return at once (the server runs in a background thread; call ``server.stop()``).
        allow_remote: bind a non-loopback host (ValueError without it); :func:`check_address` checks the
            address before anything is served.
        max_points: per-cloud cap for the browser.  max_lines: per-kind cap of drawn correspondences.
        inlier_threshold: with a bare matrix: the inlier distance (default: 5 x the larger median spacing,
            the rule of :func:`qreg3d.register`).
    """
    viser = _viser()
    check_address(host, port, allow_remote)
    source, target = as_points(source, "source"), as_points(target, "target")
    p = q = None
    if correspondences is None:  # a RegistrationResult keeps the matches it was fitted on
        correspondences = getattr(result, "correspondences", None)
    if correspondences is not None:
        p, q = correspondence_points(tuple(correspondences), source, target)
    T, inliers, info = _pose_and_info(result, source, target, p, q, inlier_threshold)

    src, tgt = _subsample(source, max_points), _subsample(target, max_points)
    moved = transform_points(T, src)
    size = 0.9 * max(median_spacing(tgt), median_spacing(src), 1e-6)  # about one spacing: a closed surface
    server = _start(viser, host, port, verbose)
    scene = server.scene
    common = dict(point_size=size, point_shading="flat", precision="float32")
    clouds = {"target": scene.add_point_cloud("/target", tgt.astype(np.float32), COLOURS["target"], **common),
              "after": scene.add_point_cloud("/source_after", moved.astype(np.float32), COLOURS["source"], **common),
              "before": scene.add_point_cloud("/source_before", src.astype(np.float32), COLOURS["source"],
                                              visible=False, **common)}
    lines = {} if p is None else _add_lines(scene, T, p, q, inliers, max_lines)

    # Camera: look at the target from above its centre, far enough to see all of it.
    centre = np.median(tgt, axis=0)
    extent = float(np.linalg.norm(np.percentile(tgt, 95, axis=0) - np.percentile(tgt, 5, axis=0)))
    server.initial_camera.look_at = tuple(centre)
    server.initial_camera.position = tuple(centre + extent * np.array([0.6, -0.6, 0.9]))
    server.initial_camera.up = (0.0, 0.0, 1.0)

    _add_controls(server, info, clouds, lines, (len(src), len(source), len(tgt), len(target)), max_lines)
    return _until_interrupted(server, host, block)

def scan_colours(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct colours, one per scan (evenly spaced hues)."""
    import colorsys

    return np.array([[round(255 * c) for c in colorsys.hsv_to_rgb(k / max(n, 1), 0.8, 0.95)] for k in range(n)],
                    dtype=np.uint8)


def serve_scans(clouds, poses, names=None, *, host: str = "127.0.0.1", port: int = 8080, block: bool = True,
                max_points: int = MAX_POINTS, verbose: bool = True):
    """Serve a merged model coloured per scan (``qreg3d view --poses``); returns the ``viser.ViserServer``.

    clouds: list of (N_k, 3) scans, each in its own frame.  poses: list of (4, 4) scan -> common frame, or None
    (an unregistered scan: not shown).  names: optional labels of the scans (default: their indices).
    """
    viser = _viser()
    names = [str(k) for k in range(len(clouds))] if names is None else list(names)
    colours, shown = scan_colours(len(clouds)), []
    server = _start(viser, host, port, verbose)  # cannot hang on an address it cannot bind
    for k, (cloud, T) in enumerate(zip(clouds, poses)):
        if T is not None:
            pts = transform_points(np.asarray(T, np.float64), _subsample(as_points(cloud, f"clouds[{k}]"), max_points))
            size = 0.9 * max(median_spacing(pts), 1e-6)
            shown.append((k, server.scene.add_point_cloud(f"/scan_{k}", pts.astype(np.float32), tuple(colours[k]),
                                                          point_size=size, point_shading="flat")))
    missing = [names[k] for k, T in enumerate(poses) if T is None]
    server.gui.add_markdown(f"{len(shown)} of {len(clouds)} scans registered"
                            + (f"; unregistered: {', '.join(missing)}" if missing else ""))
    for k, handle in shown:
        box = server.gui.add_checkbox(names[k], True)
        box.on_update(lambda _, h=handle, b=box: setattr(h, "visible", b.value))
    return _until_interrupted(server, host, block)


__all__ = ["COLOURS", "MAX_LINES", "MAX_POINTS", "PORT", "check_address", "host_name", "prepare", "scan_colours",
           "serve", "serve_scans", "summary_markdown"]
