"""qreg3d view / qreg3d.viewer: what is shown, the page served, and the page rendered in headless Chromium."""
import os
import shutil
import subprocess
import urllib.request

import numpy as np
import pytest

import qreg3d
from qreg3d import viewer
from qreg3d.cli import main
from qreg3d.data.synthetic import correspondences_from_ground_truth


def _pair(shared=None):
    """(source, target, T_gt, name): the first shared 3DMatch pair when the data is there, else a synthetic one."""
    from qreg3d.data import DATASETS

    if shared is not None and (shared / "3dmatch").is_dir():
        pr = DATASETS["3dmatch"](str(shared / "3dmatch"), limit=1)[0]
    else:
        pr = DATASETS["synthetic-indoor"](None, limit=1)[0]
    return pr.source, pr.target, pr.transformation, pr.name


def _registered(shared=None):
    source, target, T, name = _pair(shared)
    c, _ = correspondences_from_ground_truth(source, target, T, 1000, 0.1, seed=0)
    p, q = source[c[:, 0]], target[c[:, 1]]
    return qreg3d.register(source, target, (p, q)), source, target, (p, q), name


def test_summary_lists_the_result():
    res, *_ = _registered()
    text = viewer.summary_markdown(dict(res.to_dict(), num_correspondences=1000))
    for key in ("qreg", f"{res.num_inliers} / 1000", "fitness", "inlier RMSE", "reliable", "confidence", "ms"):
        assert key in text


def test_prepare_modes():
    source, target, T, _ = _pair()
    c, _ = correspondences_from_ground_truth(source, target, T, 500, 0.2, seed=1)
    res, (p, q) = viewer.prepare(source, target, correspondences=c, method="qreg")
    np.testing.assert_array_equal(p, source[c[:, 0]])
    assert res.num_inliers >= 90  # 100 true matches among 500
    pose, matches = viewer.prepare(source, target, correspondences=c, transformation=T)
    assert pose.shape == (4, 4) and len(matches[0]) == 500
    info, inliers = viewer._pose_only(T, *matches, threshold=res.inlier_threshold)
    assert info["num_inliers"] == len(inliers) >= 90
    with pytest.raises(ValueError, match="give correspondences"):
        viewer.prepare(source, target)
    with pytest.raises(ValueError, match="target index.*out of range"):
        viewer.prepare(source, target, correspondences=np.array([[0, len(target)]] * 10))
    with pytest.raises(ValueError, match="not both"):
        viewer.prepare(source, target, correspondences=c, voxel_size=0.05)


def test_subsample_caps_and_keeps_order():
    pts = np.arange(30).reshape(10, 3).astype(float)
    assert len(viewer._subsample(pts, 4)) == 4 and viewer._subsample(pts, 4)[0, 0] == 0
    assert viewer._subsample(pts, 100) is pts


def test_cli_view_needs_matches_or_pose(tmp_path, capsys):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    source, target, _, _ = _pair()
    np.save(tmp_path / "s.npy", source)
    np.save(tmp_path / "t.npy", target)
    assert main(["view", str(tmp_path / "s.npy"), str(tmp_path / "t.npy")]) == 2
    assert "give correspondences" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "-c", "x.npy", "--voxel-size", "0.1"]) == 2
    assert "give one" in capsys.readouterr().err


def test_serve_returns_a_running_server():
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    res, source, target, corr, _ = _registered()
    server = viewer.serve(res, source, target, corr, port=0, block=False, verbose=False)
    try:
        assert server.get_host() == "127.0.0.1"  # localhost by default
        html = urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}", timeout=10).read().decode()
        assert "<html" in html.lower()
    finally:
        server.stop()


def _chromium():
    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def _serve_cli(tmp_path, source, target, correspondences, *extra):
    """``qreg3d view`` in its own process (the pytest process's threads and signal state cannot interfere);
    SIGINT gets its default action back in the child, since a parent that ignores it (a test runner, a script's
    background job) would otherwise pass that on.  Returns (process, url)."""
    import signal
    import sys
    import threading

    for name, arr in (("s", source), ("t", target), ("c", correspondences)):
        np.save(tmp_path / f"{name}.npy", arr)
    proc = subprocess.Popen([sys.executable, "-m", "qreg3d.cli", "view", str(tmp_path / "s.npy"),
                             str(tmp_path / "t.npy"), "-c", str(tmp_path / "c.npy"), "--port", "0", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    url, seen = None, []
    for line in proc.stdout:  # viser's banner, then ours: "serving on http://127.0.0.1:PORT (Ctrl-C to stop)"
        seen.append(line)
        if line.startswith("serving on "):
            url = line.split()[2]
            break
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep draining: a full pipe would block it
    assert url and url.startswith("http://127.0.0.1:"), "".join(seen)[-2000:]
    return proc, url


def _stop(proc) -> int:
    import os
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # Ctrl-C: the server stops and the command exits 0
    try:
        return proc.wait(timeout=60)  # generous: the CI machine may be loaded
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)


MIN_CLOUD_PIXELS = 0.005 * 1200 * 800  # each cloud on >= 0.5 % of the 1200 x 800 screenshot


def test_page_renders_the_clouds_in_headless_chromium(tmp_path, request):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium on PATH (apt-get install -y chromium; .ci/run does this where apt works)")
    from conftest import DATA

    source, target, T, name = _pair(DATA if DATA.is_dir() else None)
    c, _ = correspondences_from_ground_truth(source, target, T, 1000, 0.1, seed=0)
    proc, url = _serve_cli(tmp_path, source, target, c)  # registers with qreg, as _registered does
    shot = tmp_path / "view.png"
    # Headless Chromium (SwiftShader) drew every colour ~20 % lighter with MKL_NUM_THREADS=1 in its environment
    # (measured: 0 exact-colour pixels instead of 73 004 / 16 986), as a CI runner or an earlier dask cluster may
    # leave it; the page itself is the same, so the browser gets a minimal environment of its own.
    browser_env = {k: os.environ[k] for k in ("PATH", "HOME", "LANG", "TMPDIR") if k in os.environ}
    command = [browser, "--headless=new", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
               f"--screenshot={shot}", "--window-size=1200,800", "--virtual-time-budget=20000", url]
    try:
        # The clouds arrive over the websocket after the page loads; on a loaded machine a screenshot can come
        # before them (the panel's icons then give a few dozen pixels of similar colours), so take up to 8 and
        # judge the last.
        for _ in range(8):
            run = subprocess.run(command, capture_output=True, text=True, timeout=180, env=browser_env)
            assert shot.exists(), f"chromium wrote no screenshot (rc {run.returncode}): {run.stderr[-500:]}"
            count = _colour_pixels(shot)
            if min(count.values()) > MIN_CLOUD_PIXELS:
                break
    finally:
        assert _stop(proc) == 0
    # Both clouds are drawn (flat shading: their colours, see _colour_pixels), and they cover a real part of the page,
    # not a few stray pixels: >= 0.5 % of it each (3DMatch 7-scenes-redkitchen/0-4: ~8 % and ~2 %).
    assert min(count.values()) > MIN_CLOUD_PIXELS, (name, count)


def _colour_pixels(png) -> dict:
    from PIL import Image  # matplotlib's dependency, in the test extra

    # A pixel counts for a cloud when it is the cloud's colour c, possibly blended with the white background:
    # 255 - pixel = w (255 - c) per channel (within 12 levels) with w >= 0.5.  In some clean-clone CI runs
    # headless Chromium drew both clouds at w ~ 0.81 (every pixel (255, 162, 49) for the orange (255, 140, 0)),
    # e.g. with MKL_NUM_THREADS=1 in its environment; exact colours then counted 0 although the clouds were drawn.
    # Grey, black, white or another colour count nothing.
    d = 255.0 - np.asarray(Image.open(png).convert("RGB")).astype(float)
    out = {}
    for k in ("target", "source"):
        span = 255.0 - np.asarray(viewer.COLOURS[k], dtype=float)
        w = d @ span / (span @ span)  # least-squares blend weight of the cloud's colour
        out[k] = int(((np.abs(d - w[..., None] * span) <= 12).all(axis=-1) & (w >= 0.5) & (w <= 1.05)).sum())
    return out


def test_cli_view_serves_until_stopped(tmp_path):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    source, target, T, _ = _pair()
    c, _ = correspondences_from_ground_truth(source, target, T, 300, 0.2, seed=0)
    np.savetxt(tmp_path / "T.txt", T)
    proc, url = _serve_cli(tmp_path, source, target, c, "-T", str(tmp_path / "T.txt"))
    try:
        assert "<html" in urllib.request.urlopen(url, timeout=10).read().decode().lower()
    finally:
        assert _stop(proc) == 0


def test_bench_view_serves_one_pair_of_a_dataset():
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    from qreg3d.lab.bench import BenchConfig, view_pair

    cfg = BenchConfig(dataset="synthetic-indoor", root=None, methods=["q"], num_correspondences=500, inlier_ratio=0.2)
    server = viewer.serve(**view_pair(cfg, "0"), port=0, block=False)
    try:
        html = urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}", timeout=10).read().decode()
        assert "<html" in html.lower()
    finally:
        server.stop()


def test_bench_view_names_an_unknown_pair(capsys):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    code = main(["bench", "--dataset", "synthetic-indoor", "--limit", "1", "--view", "no-such-pair"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--view no-such-pair: no such pair" in err and "synthetic-indoor" in err
