"""Tests for qreg3d.data.io: real shared files, round trips, and error cases."""

import pickle
import struct
import zipfile

import numpy as np
import pytest
from helpers import DATA, needs_data, needs_open3d

from qreg3d.data.io import (
    PointCloudIOError,
    _lzf_decompress,
    read_correspondences,
    read_points,
    read_transform,
    write_points,
    write_transform,
)


try:
    import open3d as o3d
except ImportError:  # optional, only used as a reference writer/reader
    o3d = None


@pytest.fixture
def pts():
    rng = np.random.default_rng(0)
    return rng.normal(size=(37, 3)) * 10.0


def assert_io_error(path, match=None):
    """Reading path raises PointCloudIOError with one line naming the file."""
    with pytest.raises(PointCloudIOError, match=match) as info:
        read_points(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg
    return msg


# ---------------------------------------------------------------- real files
REAL = [
    ("3dmatch/redkitchen_full/cloud_bin_0.ply", 258342),
    ("3dmatch/redkitchen_full/cloud_bin_7.pcd", 246311),
    ("3dmatch/regtr_demo/7-scenes-redkitchen/cloud_bin_0.pth", 18977),
    ("3dmatch/geotransformer_demo/src.npy", 15953),
    ("kitti/seq00_scans/000000.bin", 124668),
    ("stanford_bunny/bun000.ply", 40256),
    ("lidar_fast_gicp/251370668.pcd", 69088),
    ("modelnet40/airplane/airplane_0627.txt", 10000),
]


@needs_data
@pytest.mark.parametrize("rel,n", REAL)
def test_real_files(rel, n):
    p = read_points(DATA / rel)
    assert p.shape == (n, 3) and p.dtype == np.float64
    assert p.flags.c_contiguous and np.isfinite(p).all()


@needs_data
def test_real_values():
    bunny = read_points(DATA / "stanford_bunny/bun000.ply")
    np.testing.assert_array_equal(bunny[0], [-0.06325, 0.0359793, 0.0420873])
    plane = read_points(DATA / "modelnet40/airplane/airplane_0627.txt")
    np.testing.assert_array_equal(plane[0], [-0.1232, -0.04525, -0.4234])
    kitti = DATA / "kitti/seq00_scans/000000.bin"
    raw = np.fromfile(kitti, np.float32).reshape(-1, 4)[:, :3]
    np.testing.assert_array_equal(read_points(kitti), raw)
    # GeoTransformer's ref.npy is the same array as RegTR's cloud_bin_0.pth
    pth = read_points(DATA / "3dmatch/regtr_demo/7-scenes-redkitchen/cloud_bin_0.pth")
    np.testing.assert_array_equal(pth, np.load(DATA / "3dmatch/geotransformer_demo/ref.npy"))


@needs_data
@needs_open3d
@pytest.mark.parametrize("rel", [r for r, _ in REAL if r.endswith((".ply", ".pcd"))])
def test_real_matches_open3d(rel):
    ref = np.asarray(o3d.io.read_point_cloud(str(DATA / rel)).points)
    np.testing.assert_array_equal(read_points(DATA / rel), ref)


@needs_data
def test_real_transform():
    T = read_transform(DATA / "lidar_fast_gicp/relative.txt")
    assert T.shape == (4, 4) and T.dtype == np.float64
    assert T[0, 0] == 0.999941 and T[0, 3] == 0.485657
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("ext,exact", [
    (".ply", False), (".pcd", False), (".bin", False), (".npy", True),
    (".npz", True), (".xyz", True), (".txt", True), (".csv", True)])
def test_write_read_roundtrip(tmp_path, pts, ext, exact):
    f = tmp_path / f"cloud{ext}"
    write_points(f, pts)
    got = read_points(f)
    assert got.shape == pts.shape and got.dtype == np.float64
    if exact:
        np.testing.assert_array_equal(got, pts)
    else:  # float32 on disk
        np.testing.assert_array_equal(got, pts.astype(np.float32))


def test_write_rejects_bad_input(tmp_path, pts):
    with pytest.raises(PointCloudIOError, match="shape"):
        write_points(tmp_path / "a.ply", pts[:, :2])
    with pytest.raises(PointCloudIOError, match="extension"):
        write_points(tmp_path / "a.foo", pts)


def test_ascii_ply_extra_props_and_later_element(tmp_path, pts):
    f = tmp_path / "a.ply"
    rgb = np.arange(len(pts) * 3).reshape(-1, 3) % 256
    body = "".join(f"{n:.6f} {x!r} {y!r} 0.5 {z!r} {r} {g} {b}\n"
                   for n, (x, y, z), (r, g, b) in zip(pts[:, 0], pts.tolist(), rgb))
    f.write_text(
        "ply\nformat ascii 1.0\ncomment made by a test\nobj_info hello\n"
        f"element vertex {len(pts)}\nproperty float nx\nproperty double x\n"
        "property double y\nproperty float intensity\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element range_grid 4\nproperty list uchar int vertex_indices\nend_header\n"
        + body + "1 0\n0\n2 1 2\n0\n")
    np.testing.assert_array_equal(read_points(f), pts)


def _binary_ply(path, order, vertex, pre="", pre_bytes=b""):
    names = vertex.dtype.names
    kinds = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "i2": "short"}
    props = "".join(f"property {kinds[vertex.dtype[n].str[1:]]} {n}\n" for n in names)
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    head = f"ply\nformat {fmt} 1.0\n{pre}element vertex {len(vertex)}\n{props}end_header\n"
    path.write_bytes(head.encode() + pre_bytes + vertex.tobytes())


@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_mixed_types(tmp_path, pts, order):
    dt = np.dtype([("red", "u1"), ("x", order + "f8"), ("intensity", order + "i4"),
                   ("y", order + "f8"), ("z", order + "f8"), ("nx", order + "f4")])
    v = np.zeros(len(pts), dt)
    v["x"], v["y"], v["z"], v["red"], v["intensity"] = *pts.T, 7, -3
    f = tmp_path / "b.ply"
    # a fixed-size element before 'vertex' must be skipped
    pre = "element camera 2\nproperty float fx\nproperty short id\n"
    _binary_ply(f, order, v, pre, b"\x01" * (2 * 6))
    np.testing.assert_array_equal(read_points(f), pts)


def test_binary_ply_list_element_before_vertex(tmp_path, pts):
    v = np.zeros(len(pts), [("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    v["x"], v["y"], v["z"] = pts.astype("<f4").T
    f = tmp_path / "c.ply"
    _binary_ply(f, "<", v, "element face 1\nproperty list uchar int vertex_indices\n",
                b"\x03" + np.arange(3, dtype="<i4").tobytes())
    np.testing.assert_array_equal(read_points(f), pts.astype("<f4"))  # the face list is walked, then the vertices read


def test_ascii_pcd_multi_count_fields(tmp_path, pts):
    f = tmp_path / "a.pcd"
    rows = "".join(f"1 2 3 {x!r} {y!r} {z!r} 9\n" for x, y, z in pts.tolist())
    f.write_text("# .PCD v0.7\nVERSION 0.7\nFIELDS normal x y z intensity\n"
                 "SIZE 4 8 8 8 4\nTYPE F F F F F\nCOUNT 3 1 1 1 1\n"
                 f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
                 f"POINTS {len(pts)}\nDATA ascii\n" + rows)
    np.testing.assert_array_equal(read_points(f), pts)


def _pcd_header(n, fields, sizes, types, counts, mode):
    return ("VERSION 0.7\n" f"FIELDS {fields}\nSIZE {sizes}\nTYPE {types}\n"
            f"COUNT {counts}\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {mode}\n").encode()


def test_binary_pcd_padding_and_counts(tmp_path, pts):
    n = len(pts)
    dt = np.dtype([("rgb", "u1", (4,)), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                   ("_", "u1", (3,)), ("t", "<f8")])
    rec = np.zeros(n, dt)
    rec["x"], rec["y"], rec["z"] = pts.T
    f = tmp_path / "b.pcd"
    f.write_bytes(_pcd_header(n, "rgb x y z _ t", "1 4 4 4 1 8", "U F F F U F",
                              "4 1 1 1 3 1", "binary") + rec.tobytes())
    np.testing.assert_array_equal(read_points(f), pts.astype(np.float32))


def _literal_lzf(raw: bytes) -> bytes:
    """Valid LZF stream made of literal runs only (no compression)."""
    out = bytearray()
    for i in range(0, len(raw), 32):
        chunk = raw[i:i + 32]
        out += bytes([len(chunk) - 1]) + chunk
    return bytes(out)


def test_binary_compressed_pcd_literal(tmp_path, pts):
    n = len(pts)
    cols = [np.arange(n, dtype="<f4"), *pts.T.astype("<f4")]  # intensity x y z
    raw = b"".join(c.tobytes() for c in cols)  # column-wise layout
    comp = _literal_lzf(raw)
    f = tmp_path / "c.pcd"
    f.write_bytes(_pcd_header(n, "intensity x y z", "4 4 4 4", "F F F F", "1 1 1 1",
                              "binary_compressed")
                  + struct.pack("<II", len(comp), len(raw)) + comp)
    np.testing.assert_array_equal(read_points(f), pts.astype(np.float32))
    f.write_bytes(f.read_bytes()[:-5])
    assert_io_error(f, "truncated")


@needs_open3d
def test_binary_compressed_pcd_open3d(tmp_path):
    rng = np.random.default_rng(1)
    xyz = np.round(rng.normal(size=(5000, 3)), 2)  # repetitive -> real back-references
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pc.normals = o3d.utility.Vector3dVector(rng.normal(size=(5000, 3)))
    pc.colors = o3d.utility.Vector3dVector(rng.uniform(size=(5000, 3)))
    f = tmp_path / "o3d.pcd"
    o3d.io.write_point_cloud(str(f), pc, compressed=True)
    assert b"DATA binary_compressed" in f.read_bytes()[:400]
    np.testing.assert_array_equal(read_points(f), xyz.astype(np.float32))


def test_lzf_back_references():
    # literal 'abc', then extended overlapping reference of length 9 at distance 3
    assert _lzf_decompress(b"\x02abc\xe0\x00\x02", 12) == b"abcabcabcabc"
    # short reference (length 3) at distance 2
    assert _lzf_decompress(b"\x01xy\x20\x01", 5) == b"xyxyx"
    with pytest.raises(ValueError):
        _lzf_decompress(b"\x02abc\xe0\x00\x09", 12)  # reference before start
    with pytest.raises(ValueError):
        _lzf_decompress(b"\x05ab", 6)  # literal run cut short


def test_text_variants(tmp_path, pts):
    f = tmp_path / "a.pts"
    f.write_text(f"# comment\n{len(pts)}\n" +
                 "".join(f"{x!r} {y!r} {z!r} 10 1 2 3\n" for x, y, z in pts.tolist()))
    np.testing.assert_array_equal(read_points(f), pts)
    f = tmp_path / "a.csv"
    f.write_text("x,y,z,nx\n" + "".join(f"{x!r},{y!r},{z!r},0\n" for x, y, z in pts.tolist()))
    np.testing.assert_array_equal(read_points(f), pts)
    f.write_text("1,2,3\n4,5\n")
    assert_io_error(f, "columns")


def test_npy_npz_variants(tmp_path, pts):
    np.save(tmp_path / "six.npy", np.hstack([pts, pts]).astype(np.float32))
    np.testing.assert_array_equal(read_points(tmp_path / "six.npy"), pts.astype(np.float32))
    np.savez(tmp_path / "k.npz", colors=pts * 0, xyz=pts)
    np.testing.assert_array_equal(read_points(tmp_path / "k.npz"), pts)
    np.savez(tmp_path / "one.npz", whatever=pts)
    np.testing.assert_array_equal(read_points(tmp_path / "one.npz"), pts)
    np.savez(tmp_path / "two.npz", a=pts, b=pts)
    assert_io_error(tmp_path / "two.npz", "no key")
    np.save(tmp_path / "two_cols.npy", pts[:, :2])
    assert_io_error(tmp_path / "two_cols.npy", "shape")


def test_legacy_pth(tmp_path, pts):
    f = tmp_path / "a.pth"
    with open(f, "wb") as fh:
        for obj in (0x1950A86A20F9469CFC6C, 1001, {"little_endian": True}, pts):
            pickle.dump(obj, fh, protocol=2)
    np.testing.assert_array_equal(read_points(f), pts)
    f.write_bytes(f.read_bytes()[:40])
    assert_io_error(f, "legacy torch pickle")


def test_zip_pth_needs_torch(tmp_path):
    try:
        import torch  # noqa: F401
        pytest.skip("torch is installed; zip .pth is read through torch")
    except ImportError:
        pass
    f = tmp_path / "new.pth"
    with zipfile.ZipFile(f, "w") as z:
        z.writestr("archive/data.pkl", b"x")
    assert_io_error(f, "torch")


# ---------------------------------------------------------------- errors
def test_missing_and_unknown(tmp_path):
    assert_io_error(tmp_path / "nope.ply", "not found")
    f = tmp_path / "a.foo"
    f.write_text("1 2 3\n")
    assert_io_error(f, "unknown point cloud extension")


def test_truncated_binary(tmp_path, pts):
    for ext in (".ply", ".pcd"):
        f = tmp_path / f"t{ext}"
        write_points(f, pts)
        f.write_bytes(f.read_bytes()[:-7])
        assert_io_error(f, "truncated")
    f = tmp_path / "t.ply"
    f.write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\n"
                 "property float y\nproperty float z\nend_header\n1 2 3\n")
    assert_io_error(f, "truncated")


def test_headers_without_xyz(tmp_path):
    f = tmp_path / "h.ply"
    f.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float u\n"
                 "property float y\nproperty float z\nend_header\n1 2 3\n")
    assert_io_error(f, "x/y/z")
    f = tmp_path / "h.pcd"
    f.write_bytes(_pcd_header(1, "u y z", "4 4 4", "F F F", "1 1 1", "ascii") + b"1 2 3\n")
    assert_io_error(f, "x/y/z")
    f.write_bytes(b"VERSION 0.7\nFIELDS x y z\n")
    assert_io_error(f, "DATA")
    f = tmp_path / "bad.ply"
    f.write_text("ply\nformat weird 1.0\nelement vertex 0\nend_header\n")
    assert_io_error(f, "format")


def test_kitti_bin_size(tmp_path):
    f = tmp_path / "s.bin"
    f.write_bytes(b"\x00" * 20)
    assert_io_error(f, "multiple of 16")


def test_nan_is_not_an_io_error(tmp_path, pts):
    pts[0, 0] = np.nan
    f = tmp_path / "n.npy"
    np.save(f, pts)
    assert np.isnan(read_points(f)[0, 0])


# ---------------------------------------------------------------- correspondences
def test_correspondences(tmp_path, pts):
    idx = np.array([[0, 5], [3, 2], [10, 10]])
    np.save(tmp_path / "c.npy", idx.astype(np.int32))
    c = read_correspondences(tmp_path / "c.npy")
    assert c.dtype == np.int64 and c.shape == (3, 2)
    np.testing.assert_array_equal(c, idx)
    np.savetxt(tmp_path / "c.txt", idx.astype(float))  # integer-valued floats
    c = read_correspondences(tmp_path / "c.txt")
    assert c.dtype == np.int64
    np.testing.assert_array_equal(c, idx)
    xyz = np.hstack([pts, pts + 1])
    np.savetxt(tmp_path / "x.csv", xyz, fmt="%.17g", delimiter=",")
    c = read_correspondences(tmp_path / "x.csv")
    assert c.dtype == np.float64 and c.shape == (len(pts), 6)
    np.testing.assert_array_equal(c, xyz)
    np.savez(tmp_path / "k.npz", other=pts, corr=idx)
    np.testing.assert_array_equal(read_correspondences(tmp_path / "k.npz"), idx)


@pytest.mark.parametrize("arr,match", [
    (np.zeros((4, 3)), "columns"),
    (np.zeros((4, 5)), "columns"),
    (np.array([[0.5, 1.0]]), "integer"),
    (np.array([[-1, 2]]), "negative"),
    (np.zeros(6), "columns"),
])
def test_correspondence_errors(tmp_path, arr, match):
    f = tmp_path / "bad.npy"
    np.save(f, arr)
    with pytest.raises(PointCloudIOError, match=match) as info:
        read_correspondences(f)
    assert str(f) in str(info.value)


def test_correspondence_unknown_extension(tmp_path):
    f = tmp_path / "c.ply"
    f.write_text("")
    with pytest.raises(PointCloudIOError, match="extension"):
        read_correspondences(f)


# ---------------------------------------------------------------- transforms
def test_transform_roundtrip_and_variants(tmp_path):
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.normal(size=3)
    write_transform(tmp_path / "T.txt", T)
    assert len((tmp_path / "T.txt").read_text().splitlines()) == 4
    np.testing.assert_array_equal(read_transform(tmp_path / "T.txt"), T)  # %.17g is exact
    (tmp_path / "T34.txt").write_text(" ".join(map(repr, T[:3].ravel().tolist())) + "\n")
    np.testing.assert_array_equal(read_transform(tmp_path / "T34.txt"), T)
    np.save(tmp_path / "T.npy", T[:3])
    np.testing.assert_array_equal(read_transform(tmp_path / "T.npy"), T)


def test_transform_errors(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(PointCloudIOError, match="12 or 16"):
        read_transform(f)
    f.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n1 1 1 1\n")
    with pytest.raises(PointCloudIOError, match="bottom row"):
        read_transform(f)
    np.save(tmp_path / "b.npy", np.eye(3))
    with pytest.raises(PointCloudIOError, match="shape"):
        read_transform(tmp_path / "b.npy")
    with pytest.raises(PointCloudIOError, match="not found"):
        read_transform(tmp_path / "missing.txt")
    with pytest.raises(PointCloudIOError, match="shape"):
        write_transform(tmp_path / "w.txt", np.eye(3))
