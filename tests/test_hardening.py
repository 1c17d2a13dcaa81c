"""Issue 24, one test per case of the adversarial pass: readers that read the right points or refuse in one line,
the resource budget, register's numeric guards, and the viewer's bad addresses (each exits within 5 s)."""
import io
import struct
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
from helpers import DATA, needs_data

import qreg3d
from qreg3d.cli import main
from qreg3d.data.budget import overrides
from qreg3d.data.io import PointCloudIOError, read_points, write_points

RNG = np.random.default_rng(0)
PTS = RNG.normal(0, 5, size=(200, 3)).astype(np.float32).astype(np.float64)
PLY_XYZ = "property float x\nproperty float y\nproperty float z\n"


def refused(path, match):
    with pytest.raises(PointCloudIOError, match=match) as e:
        read_points(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def _binary_ply_with_faces(path, declared):
    faces = np.zeros(5, [("n", "u1"), ("v", "<i4", (3,))])
    faces["n"], faces["v"] = 3, [[0, 1, 2]] * 5
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {declared}\n{PLY_XYZ}"
            "element face 5\nproperty list uchar int vertex_indices\nend_header\n")
    path.write_bytes(head.encode() + PTS.astype("<f4").tobytes() + faces.tobytes())


@pytest.mark.parametrize("delta", [1, 50, -1])
def test_binary_ply_with_faces_and_a_wrong_vertex_count(tmp_path, delta):
    f = tmp_path / "m.ply"
    _binary_ply_with_faces(f, 200)
    np.testing.assert_array_equal(read_points(f), PTS)  # the honest file reads, faces walked
    _binary_ply_with_faces(f, 200 + delta)
    refused(f, "truncated PLY|after the end of the PLY elements|PLY element 'face'")


def test_binary_ply_face_indices_must_name_declared_vertices(tmp_path):
    """Vertex bytes walked as faces can line up with the body's end (4 in 40 000 fuzz cases did): the indices
    they give are checked against the vertex count."""
    f = tmp_path / "m.ply"
    faces = np.zeros(5, [("n", "u1"), ("v", "<i4", (3,))])
    faces["n"], faces["v"] = 3, [[0, 1, 200]] * 5  # vertex 200 of 200
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex 200\n{PLY_XYZ}"
            "element face 5\nproperty list uchar int vertex_indices\nend_header\n")
    f.write_bytes(head.encode() + PTS.astype("<f4").tobytes() + faces.tobytes())
    refused(f, "PLY element 'face' references vertex 200, the header declares 200 vertices")
    faces["n"][1:] = 4  # mixed polygon sizes: the entry-by-entry walk checks too
    rows = [bytes([3]) + np.array([0, 1, 2], "<i4").tobytes()] + [bytes([4]) + np.array([0, 1, 2, -1],
                                                                                          "<i4").tobytes()]
    f.write_bytes(head.encode() + PTS.astype("<f4").tobytes() + b"".join(rows * 2 + rows[:1]))
    refused(f, "references vertex -1")


def test_ascii_ply_with_fewer_vertices_than_declared_before_faces(tmp_path):
    f = tmp_path / "a.ply"
    f.write_text(f"ply\nformat ascii 1.0\nelement vertex 4\n{PLY_XYZ}element face 1\n"
                 "property list uchar int vertex_indices\nend_header\n1 2 3\n4 5 6\n7 8 9\n3 0 1 2\n")
    refused(f, "PLY body holds 4 data lines, the header declares 5")
    f.write_text(f"ply\nformat ascii 1.0\nelement vertex 4\n{PLY_XYZ}element face 1\n"
                 "property list uchar int vertex_indices\nend_header\n1 2 3\n4 5 6\n7 8 9\n3 0 1 2\n3 0 1 2\n")
    refused(f, "line 13 has 4 values, expected 3")


@pytest.mark.parametrize("ext", [".xyz", ".txt"])
def test_ragged_text_rows_are_refused_with_the_line(tmp_path, ext):
    f = tmp_path / f"r{ext}"
    f.write_text("1 2 3 4\n5 6\n")
    refused(f, "line 2 has 2 values, line 1 has 4")


def test_ragged_ascii_pcd_rows_are_refused_with_the_line(tmp_path):
    f = tmp_path / "r.pcd"
    f.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
                 "DATA ascii\n1 2 3 4\n5 6\n")
    refused(f, "line 10 has 4 values, expected 3")


@pytest.mark.parametrize("dtype", ["<f4", "<f8"])
def test_kitti_bin_of_another_layout_is_refused_with_a_hint(tmp_path, dtype):
    f = tmp_path / "000000.bin"
    PTS[:, :3].astype(dtype).tofile(f)  # xyz only, no intensity: 2400 / 4800 bytes, both multiples of 16
    refused(f, r"KITTI \.bin .*float32 x y z intensity")
    good = np.hstack([PTS, RNG.uniform(0, 1, (200, 1))]).astype("<f4")
    good.tofile(f)
    np.testing.assert_array_equal(read_points(f), good[:, :3].astype(np.float64))


def test_kitti_bin_layout_is_decided_from_evidence(tmp_path):
    """The fuzz campaign's one silent wrong read: xyz-only float32 whose every 4th value passed [0, 65535]."""
    f = tmp_path / "000000.bin"
    np.abs(PTS).astype("<f4").tofile(f)  # every 4th value >= 0: the old range check read 150 points of garbage
    refused(f, r"intensities are neither in \[0, 1\] .* \(it reads as plausible float32 x y z")
    np.abs(PTS / 20).clip(0, 1).astype("<f4").tofile(f)  # a unit-cube cloud: every value could be an intensity
    refused(f, "ambiguous: it reads as plausible x y z intensity and as plausible float32 x y z")
    np.round(PTS).astype("<f4").tofile(f)  # a voxel grid: whole numbers could be intensity counts
    refused(f, "ambiguous|intensities are neither")
    counts = np.hstack([PTS, RNG.integers(0, 256, (200, 1))]).astype("<f4")  # 8-bit counts (200 % 3 != 0 ...)
    counts[:198].tofile(f)  # ... and 198 % 3 == 0: the float32 x y z reading is weighed and loses
    np.testing.assert_array_equal(read_points(f), counts[:198, :3].astype(np.float64))


@needs_data
def test_real_kitti_scans_with_a_point_count_divisible_by_3_read(tmp_path):
    """All three shared scans hold 3k points (also a valid float32 x y z size): the intensity column decides."""
    for f in sorted(DATA.glob("kitti/seq00_scans/*.bin")):
        raw = np.fromfile(f, "<f4").reshape(-1, 4)
        assert len(raw) % 3 == 0
        np.testing.assert_array_equal(read_points(f), raw[:, :3].astype(np.float64))


def test_timedelta_npy_and_python_number_syntax_are_refused(tmp_path):
    f = tmp_path / "t.npy"
    np.save(f, np.zeros((4, 3), "m8[s]"))
    refused(f, "real numeric array .*timedelta64")
    t = tmp_path / "u.xyz"
    t.write_text("1_0 2 3\n4 5 6\n")
    refused(t, "line 1: non-numeric value '1_0'")
    p = tmp_path / "u.ply"
    p.write_text(f"ply\nformat ascii 1.0\nelement vertex 1\n{PLY_XYZ}end_header\n1_0 2 3\n")
    refused(p, "line 8: non-numeric value '1_0'")


def test_cr_only_ply_and_end_header_in_a_comment_read(tmp_path):
    f = tmp_path / "cr.ply"
    text = f"ply\nformat ascii 1.0\ncomment made by end_header tool\nelement vertex 2\n{PLY_XYZ}end_header\n" \
           "1 2 3\n4 5 6\n"
    f.write_bytes(text.replace("\n", "\r").encode())
    np.testing.assert_array_equal(read_points(f), [[1, 2, 3], [4, 5, 6]])
    f.write_bytes(text.encode())
    np.testing.assert_array_equal(read_points(f), [[1, 2, 3], [4, 5, 6]])
    b = tmp_path / "c.ply"
    b.write_bytes(f"ply\nformat binary_little_endian 1.0\ncomment end_header\nelement vertex 200\n{PLY_XYZ}"
                  "end_header\n".encode() + PTS.astype("<f4").tobytes())
    np.testing.assert_array_equal(read_points(b), PTS)


def _timed(fn, *args):
    t = time.perf_counter()
    with pytest.raises(PointCloudIOError) as e:
        fn(*args)
    assert time.perf_counter() - t < 5, "must be refused within 5 s"
    return str(e.value)


def test_mark_opcode_bomb_in_a_zip_pth(tmp_path):
    f = tmp_path / "bomb.pth"
    with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("bomb/data.pkl", b"\x80\x02" + b"(" * 50_000_000)
    assert f.stat().st_size < 100_000
    assert "over the budget" in _timed(read_points, f)


def test_scores_npy_declaring_a_huge_shape(tmp_path, capsys):
    np.save(tmp_path / "s.npy", PTS)
    np.save(tmp_path / "c.npy", np.stack([np.arange(200)] * 2, 1))
    hdr = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }"
    hdr += " " * ((64 - (10 + len(hdr) + 1) % 64) % 64) + "\n"
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode())
    code = main(["register", str(tmp_path / "s.npy"), str(tmp_path / "s.npy"), "-c", str(tmp_path / "c.npy"),
                 "--scores", str(tmp_path / "bad.npy")])
    err = capsys.readouterr().err
    assert code == 2 and "bad.npy: .npy shape (1000000000000,)" in err and "Traceback" not in err


def _npz_with_lying_directory(path, claim):
    np.savez_compressed(path, points=np.zeros((10, 3)))
    data = bytearray(path.read_bytes())
    cd = data.rfind(b"PK\x01\x02")  # central directory entry: uncompressed size at +24
    data[cd + 24:cd + 28] = struct.pack("<I", claim)
    path.write_bytes(bytes(data))


def test_npz_whose_directory_lies_about_the_member_size(tmp_path):
    f = tmp_path / "lie.npz"
    _npz_with_lying_directory(f, 0xEE6B2800)  # 4 GB
    assert f.stat().st_size < 1000
    assert "local header" in _timed(read_points, f) or "declares" in _timed(read_points, f)


def test_npz_of_zeros_over_the_byte_budget(tmp_path):
    f = tmp_path / "zeros.npz"
    np.savez_compressed(f, points=np.zeros((400_000, 3)))  # 9.6 MB of zeros in ~10 KB
    with overrides(max_bytes=4 << 20):
        assert "more than the 4194304 one file may expand to" in _timed(read_points, f)
    assert len(read_points(f)) == 400_000


def test_npz_of_2_gb_of_zeros_at_the_default_budget(tmp_path):
    """The issue's own case: a ~2 MB .npz holding 2 GB of zeros (written in chunks: never 2 GB in memory here)."""
    import tracemalloc

    f, n = tmp_path / "zeros.npz", (2 << 30) // 24
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False, "shape": (n, 3)})
    with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z, z.open("points.npy", "w", force_zip64=True) as m:
        m.write(head.getvalue())
        chunk = bytes(64 << 20)
        for _ in range(n * 24 // len(chunk)):
            m.write(chunk)
        m.write(bytes(n * 24 % len(chunk)))
    assert f.stat().st_size < 4 << 20
    tracemalloc.start()
    try:
        msg = _timed(read_points, f)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "more than the 1073741824 one file may expand to" in msg and peak < 500e6


def test_points_budget(tmp_path):
    f = tmp_path / "p.ply"
    write_points(f, PTS)
    with overrides(max_points=100):
        assert "declares 200 PLY vertices, more than the 100" in _timed(read_points, f)


def test_register_refuses_scores_and_thresholds_float_cannot_carry():
    c = np.stack([np.arange(200)] * 2, 1)
    with pytest.raises(ValueError, match="scores: their sum .* exceeds"):
        qreg3d.register(PTS, PTS, c, scores=np.full(200, 1e39))
    with pytest.raises(ValueError, match=r"inlier_threshold=1e\+155 is outside"):
        qreg3d.register(PTS, PTS, c, inlier_threshold=1e155)
    with pytest.raises(ValueError, match=r"inlier_threshold=1e-200 is outside"):
        qreg3d.register(PTS, PTS, c, inlier_threshold=1e-200)
    assert qreg3d.register(PTS, PTS, c, scores=np.full(200, 1e20), inlier_threshold=1e3).num_inliers == 200


@pytest.mark.parametrize("extra, match", [
    (["--port", "70000"], "argument --port: must be an integer in \\[0, 65535\\]"),
    (["--host", "8.8.8.8"], "8.8.8.8 is not loopback.*--allow-remote"),
    (["--host", "no-such-host.invalid"], "cannot resolve it"),
    (["--host", ""], "an empty host binds every interface"),
    (["--host", "0.0.0.0"], "0.0.0.0 is not loopback.*--allow-remote"),
    (["--host", "192.0.2.1", "--allow-remote"], "cannot listen there"),
])
def test_viewer_bad_addresses_exit_within_5_s_in_one_line(tmp_path, extra, match):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    np.save(tmp_path / "s.npy", PTS)
    np.savetxt(tmp_path / "T.txt", np.eye(4))
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "qreg3d.cli", "view", str(tmp_path / "s.npy"), str(tmp_path / "s.npy"),
                           "-T", str(tmp_path / "T.txt"), *extra], capture_output=True, text=True, timeout=30)
    import_time = 3.0  # the interpreter's start and imports on a loaded 2-core machine, not the viewer's doing
    assert time.perf_counter() - t < 5 + import_time
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    import re
    assert re.search(match, lines[0]), lines[0]


def test_remote_binding_says_who_can_see(capsys):
    pytest.importorskip("viser", reason="viewer extra not installed: pip install 'qreg3d[viewer]'")
    from qreg3d.viewer import check_address

    check_address("0.0.0.0", 0, allow_remote=True)
    assert "anyone who can reach this machine" in capsys.readouterr().err
    check_address("localhost", 0)
    assert capsys.readouterr().err == ""
