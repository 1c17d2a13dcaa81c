"""Every file reader, fed malformed input: the only allowed outcomes are success or the package's named error
(PointCloudIOError, a ValueError), without a large allocation or a hang.

Property-based (hypothesis, derandomized: the same examples on every run) over random bytes, truncation at
every offset of small valid files, random byte flips and mutated headers (counts, types, formats, npy
shapes / dtypes), plus arbitrary plain data in place of the metadata pickles.  Then one regression test per
reader rough edge that the fuzzing and the tracker found.
"""
import pickle
import struct
import tracemalloc
import zipfile

import numpy as np
import pytest

pytest.importorskip("hypothesis", reason="the fuzz tests need hypothesis (in the test extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from qreg3d.data import kitti, modelnet, stanford, threedmatch  # noqa: E402
from qreg3d.data.io import (PointCloudIOError, read_correspondences, read_points, read_transform,  # noqa: E402
                            write_points)

try:
    import torch
except ImportError:  # the zip .pth seeds are then written without torch
    torch = None

FUZZ = settings(max_examples=40, derandomize=True, deadline=5000, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PEAK = 16 << 20  # bytes: far above what reading a file of a few KB needs, far below a declared 10^12 points
PTS = np.array([[0.5, -1.0, 2.0], [1.5, 0.25, -3.0], [4.0, 5.0, 6.0], [-7.0, 8.5, 9.0]])
TORCH_MAGIC = 0x1950A86A20F9469CFC6C


def _ply_ascii():
    head = ("ply\nformat ascii 1.0\ncomment c\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n")
    return (head + "".join(f"{x} {y} {z} 7\n" for x, y, z in PTS) + "3 0 1 2\n").encode()


def _ply_binary(order):
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    head = (f"ply\nformat {fmt} 1.0\nelement camera 1\nproperty short id\nelement vertex 4\n"
            "property double x\nproperty float y\nproperty double z\nproperty uchar red\nend_header\n")
    rec = np.zeros(4, [("x", order + "f8"), ("y", order + "f4"), ("z", order + "f8"), ("r", "u1")])
    rec["x"], rec["y"], rec["z"] = PTS.T
    return head.encode() + b"\x01\x00" + rec.tobytes()


def _pcd(mode):
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z i\nSIZE 4 4 4 2\nTYPE F F F U\nCOUNT 1 1 1 1\n"
            f"WIDTH 4\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA {mode}\n").encode()
    f4, i = PTS.astype("<f4"), np.arange(4, dtype="<u2")
    if mode == "ascii":
        return head + "".join(f"{x} {y} {z} {k}\n" for (x, y, z), k in zip(PTS, i)).encode()
    if mode == "binary":
        rec = np.zeros(4, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "<u2")])
        rec["x"], rec["y"], rec["z"], rec["i"] = *f4.T, i
        return head + rec.tobytes()
    raw = b"".join(np.ascontiguousarray(c).tobytes() for c in (*f4.T, i))  # column by column
    comp = b"".join(bytes([len(raw[k:k + 32]) - 1]) + raw[k:k + 32] for k in range(0, len(raw), 32))
    return head + struct.pack("<II", len(comp), len(raw)) + comp


def _written(ext, tmp, arr=PTS):
    p = tmp / f"seed{ext}"
    write_points(p, arr)
    return p.read_bytes()


def _pickles(*objs, protocol=2):
    return b"".join(pickle.dumps(o, protocol=protocol) for o in objs)


def _zip_pth(tmp):
    p = tmp / "seed_zip.pth"
    if torch is not None:
        torch.save(PTS, p)
    else:
        with zipfile.ZipFile(p, "w") as z:
            z.writestr("seed_zip/data.pkl", pickle.dumps(PTS, protocol=2))
    return p.read_bytes()


def _npz(tmp, **arrays):
    p = tmp / "seed.npz"
    np.savez(p, **arrays)
    return p.read_bytes()


GT_LOG = b"0 1 3\n1 0 0 0.5\n0 1 0 0\n0 0 1 0\n0 0 0 1\n0 2 3\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"
GT_INFO = b"0 1 3\n" + b"".join(b" ".join(b"1" if r == c else b"0" for c in range(6)) + b"\n" for r in range(6))
POSES = b"1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0 0 0 1 1.5\n"
CALIB = b"P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n"
META_3DMATCH = [dict(scene_name="s", frag_id0=0, frag_id1=1, pcd0="s/cloud_bin_0.pth", pcd1="s/cloud_bin_1.pth",
                     rotation=np.eye(3), translation=np.zeros(3), overlap=np.float64(0.5))]
META_PREDATOR = {"src": ["s/cloud_bin_1.pth"], "tgt": ["s/cloud_bin_0.pth"], "rot": [np.eye(3)],
                 "trans": [np.zeros((3, 1))], "overlap": [0.5]}
META_KITTI = [dict(seq_id=8, frame0=np.int64(0), frame1=5, transform=np.eye(4), pcd0="a.npy", pcd1="b.npy")]


# reader name -> (file name the reader gets, function, seed builder(tmp) -> bytes)
READERS = {
    "ply-ascii": ("c.ply", read_points, lambda t: _ply_ascii()),
    "ply-binary-le": ("c.ply", read_points, lambda t: _ply_binary("<")),
    "ply-binary-be": ("c.ply", read_points, lambda t: _ply_binary(">")),
    "ply-written": ("c.ply", read_points, lambda t: _written(".ply", t)),
    "pcd-ascii": ("c.pcd", read_points, lambda t: _pcd("ascii")),
    "pcd-binary": ("c.pcd", read_points, lambda t: _pcd("binary")),
    "pcd-compressed": ("c.pcd", read_points, lambda t: _pcd("binary_compressed")),
    "npy": ("c.npy", read_points, lambda t: _written(".npy", t)),
    "npz": ("c.npz", read_points, lambda t: _npz(t, points=PTS)),
    "xyz": ("c.xyz", read_points, lambda t: _written(".xyz", t)),
    "txt": ("c.txt", read_points, lambda t: b"x y z\n" + _written(".txt", t)),
    "csv": ("c.csv", read_points, lambda t: _written(".csv", t)),
    "pts": ("c.pts", read_points, lambda t: b"4\n" + _written(".xyz", t)),
    "kitti-bin": ("c.bin", read_points, lambda t: _written(".bin", t)),
    "pth-legacy": ("c.pth", read_points, lambda t: _pickles(TORCH_MAGIC, 1001, {"little_endian": True}, PTS, [])),
    "pth-zip": ("c.pth", read_points, _zip_pth),
    "corr-npy": ("k.npy", read_correspondences, lambda t: (np.save(t / "k.npy", np.array([[0, 1], [2, 3]])),
                                                          (t / "k.npy").read_bytes())[1]),
    "corr-npz": ("k.npz", read_correspondences, lambda t: _npz(t, corr=np.array([[0, 1], [2, 3]]))),
    "corr-txt": ("k.txt", read_correspondences, lambda t: b"0 1\n2 3\n"),
    "corr-csv": ("k.csv", read_correspondences, lambda t: b"1,2,3,4,5,6\n"),
    "transform-txt": ("T.txt", read_transform, lambda t: b"1 0 0 1\n0 1 0 2\n0 0 1 3\n0 0 0 1\n"),
    "transform-npy": ("T.npy", read_transform, lambda t: (np.save(t / "T.npy", np.eye(4)[:3]),
                                                         (t / "T.npy").read_bytes())[1]),
    "gt-log": ("gt.log", threedmatch.read_gt_log, lambda t: GT_LOG),
    "gt-info": ("gt.info", threedmatch.read_gt_info, lambda t: GT_INFO),
    "gt-overlap": ("gt_overlap.log", threedmatch.read_gt_overlap, lambda t: b"0,1,0.5\n0,2,0.25\n"),
    "kitti-poses": ("00.txt", kitti.read_kitti_poses, lambda t: POSES),
    "kitti-calib": ("calib.txt", kitti.read_kitti_calib, lambda t: CALIB),
    "bunny-conf": ("bun.conf", stanford.read_conf, lambda t: b"camera 0 0 0 0 0 0 1\nbmesh bun000.ply 0 0 0 0 0 0 1\n"),
    "bunny-poses": ("poses_4x4.txt", stanford.read_poses_4x4, lambda t: b"bun000.ply\n" + b"1 0 0 0\n" * 4),
    "modelnet-txt": ("shape.txt", modelnet.read_modelnet_txt, lambda t: b"0.1,0.2,0.3,0,0,1\n0.4,0.5,0.6,1,0,0\n"),
    "meta-3dmatch": ("m.pkl", threedmatch.read_3dmatch_metadata, lambda t: pickle.dumps(META_3DMATCH, protocol=4)),
    "meta-predator": ("m.pkl", threedmatch.read_3dmatch_metadata, lambda t: pickle.dumps(META_PREDATOR, protocol=2)),
    "meta-kitti": ("m.pkl", kitti.read_kitti_metadata, lambda t: pickle.dumps(META_KITTI, protocol=4)),
}
HEADER_FORMATS = ["ply-ascii", "ply-binary-le", "ply-binary-be", "pcd-ascii", "pcd-binary", "pcd-compressed"]


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("seeds")
    out = {name: (tmp / fname, fn, build(tmp)) for name, (fname, fn, build) in READERS.items()}
    for name, (path, fn, data) in out.items():  # every seed is a valid file (and warms up imports)
        path.write_bytes(data)
        fn(path)
    return out


def check(fn, path, data: bytes):
    """Write data, read it: success or PointCloudIOError naming the file; no big allocation."""
    path.write_bytes(data)
    tracemalloc.start()
    try:
        fn(path)
    except PointCloudIOError as e:
        assert str(path) in str(e) and "\n" not in str(e)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < PEAK, f"reading {len(data)} bytes allocated {peak} bytes"


# ----------------------------------------------------------------------------- fuzzing
@pytest.mark.parametrize("name", READERS)
def test_truncated_at_every_offset(seeds, name):
    path, fn, data = seeds[name]
    for k in range(len(data)):
        check(fn, path, data[:k])


@pytest.mark.parametrize("name", READERS)
@FUZZ
@given(data=st.binary(max_size=600))
def test_random_bytes(seeds, name, data):
    path, fn, seed = seeds[name]
    check(fn, path, seed[:12] + data if data[:1] == b"\x00" else data)  # half keep the seed's magic


@pytest.mark.parametrize("name", READERS)
@FUZZ
@given(flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=6))
def test_byte_flips(seeds, name, flips):
    path, fn, seed = seeds[name]
    data = bytearray(seed)
    for where, value in flips:
        data[int(where * len(data))] = value
    check(fn, path, bytes(data))


TOKENS = ["0", "1", "3", "4", "5", "-1", "2147483648", "1000000000000", "1e3", "x", "", "ascii", "binary",
          "binary_compressed", "binary_little_endian", "binary_big_endian", "float", "double", "uchar", "list",
          "int8", "char", "F", "U", "I", "X", "0x10", "\u00b2", "nan"]


@pytest.mark.parametrize("name", HEADER_FORMATS)
@settings(FUZZ, max_examples=150)  # cheap, and where the reader bugs were (SIZE 0, COUNT 0, POINTS -1)
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.floats(0, 1, exclude_max=True),
                                st.sampled_from(TOKENS)), min_size=1, max_size=3),
       drop=st.booleans())
def test_mutated_headers(seeds, name, edits, drop):
    """Header tokens (counts, types, formats, sizes) replaced by other plausible or absurd values."""
    path, fn, seed = seeds[name]
    if seed.startswith(b"ply"):
        end = seed.find(b"end_header\n") + len(b"end_header\n")
    else:  # PCD: the header ends with the DATA line
        end = seed.find(b"\n", seed.find(b"\nDATA ") + 1) + 1
    lines, body = seed[:end].decode().splitlines(), seed[end:]
    for line_at, token_at, value in edits:
        i = int(line_at * len(lines))
        tok = lines[i].split()
        if tok:
            tok[int(token_at * len(tok))] = value
        lines[i] = " ".join(tok)
    if drop and len(lines) > 2:
        del lines[len(lines) // 2]
    check(fn, path, ("\n".join(lines) + "\n").encode() + body)


DESCRS = ["<f8", "<f4", ">i8", "|u1", "|b1", "|O", "<U3", "|V8", "<M8[s]", "bogus", "<c16",
          [("x", "<f8"), ("y", "<f8"), ("z", "<f8")], [("a", "|O")]]
SHAPES = st.one_of(st.tuples(st.integers(0, 6), st.integers(0, 7)), st.tuples(st.integers(0, 10 ** 12)),
                   st.sampled_from([(10 ** 12, 3), (3, 10 ** 12), (-1, 3), (2 ** 62, 2 ** 62), (), (4, 3, 1)]))


def _npy_bytes(descr, fortran, shape, body):
    hdr = "{'descr': %r, 'fortran_order': %r, 'shape': %r, }" % (descr, fortran, shape)
    hdr += " " * ((64 - (10 + len(hdr) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode("latin1") + body


@pytest.mark.parametrize("reader", [read_points, read_correspondences, read_transform])
@FUZZ
@given(descr=st.sampled_from(DESCRS), fortran=st.booleans(), shape=SHAPES, body=st.binary(max_size=200))
def test_mutated_npy_headers(tmp_path_factory, reader, descr, fortran, shape, body):
    path = tmp_path_factory.getbasetemp() / "fuzz_header.npy"
    check(reader, path, _npy_bytes(descr, fortran, shape, body))
    npz = path.with_suffix(".npz")
    with zipfile.ZipFile(npz, "w") as z:
        z.writestr("points.npy", _npy_bytes(descr, fortran, shape, body))
    check(reader, npz, npz.read_bytes())


KEYS = st.sampled_from(["scene_name", "frag_id0", "frag_id1", "pcd0", "pcd1", "rotation", "translation",
                        "overlap", "src", "tgt", "rot", "trans", "seq_id", "frame0", "frame1", "transform"])
LEAVES = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=6),
                   st.binary(max_size=6), st.complex_numbers(max_magnitude=10),
                   st.sampled_from([np.eye(3), np.eye(4), np.zeros(3), np.zeros((3, 1)), np.float64(0.5),
                                    np.int64(2), np.array(["a"]), np.zeros((0, 4))]))
PLAIN = st.recursive(LEAVES, lambda c: st.one_of(st.lists(c, max_size=4), st.tuples(c, c),
                                                 st.dictionaries(KEYS, c, max_size=9),
                                                 st.frozensets(st.integers(), max_size=3)), max_leaves=25)


@pytest.mark.parametrize("name", ["meta-3dmatch", "meta-kitti", "pth-legacy"])
@FUZZ
@given(obj=PLAIN, protocol=st.integers(0, pickle.HIGHEST_PROTOCOL), wrap=st.booleans())
def test_arbitrary_plain_data_in_pickles(seeds, name, obj, protocol, wrap):
    """Whatever plain data a pickle holds, the readers give a result or a named error."""
    path, fn, _ = seeds[name]
    if name == "pth-legacy":
        data = _pickles(TORCH_MAGIC, 1001, {}, obj, protocol=protocol)
    else:
        data = pickle.dumps([obj] if wrap else obj, protocol=protocol)
    check(fn, path, data)


# ----------------------------------------------------------------------------- the rough edges, one by one
def _err(fn, path, match):
    with pytest.raises(PointCloudIOError, match=match) as e:
        fn(path)
    assert str(path) in str(e.value)
    return str(e.value)


def test_ply_declaring_fewer_vertices_than_it_holds(tmp_path):
    pts = np.random.default_rng(0).normal(size=(500, 3))
    f = tmp_path / "b.ply"
    write_points(f, pts)
    f.write_bytes(f.read_bytes().replace(b"element vertex 500", b"element vertex 100"))
    _err(read_points, f, r"4800 bytes after the end of the PLY elements")
    write_points(f, pts)
    f.write_bytes(f.read_bytes() + b"\n")  # a stray newline after complete data is tolerated
    assert len(read_points(f)) == 500
    a = tmp_path / "a.ply"
    a.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n1 2 3\n4 5 6\n7 8 9\n")
    _err(read_points, a, r"3 data lines, the header declares 2")


@pytest.mark.parametrize("header, body", [
    ("ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\n"
     "property float z\nend_header\n", b"\x00" * 120),
    ("ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\n"
     "property float z\nend_header\n", b"1 2 3\n" * 20),
    ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000000000000\nHEIGHT 1\n"
     "POINTS 1000000000000\nDATA binary\n", b"\x00" * 120),
    ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 357913941\nHEIGHT 1\n"
     "POINTS 357913941\nDATA binary_compressed\n", struct.pack("<II", 4, 4294967292) + b"\x00abc"),
])
def test_absurd_declared_counts_allocate_nothing(tmp_path, header, body):
    f = tmp_path / ("x.ply" if header.startswith("ply") else "x.pcd")
    f.write_bytes(header.encode() + body)
    tracemalloc.start()
    try:
        _err(read_points, f, "truncated|more than")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < PEAK


def test_npy_header_declaring_a_huge_shape(tmp_path):
    f = tmp_path / "h.npy"
    f.write_bytes(_npy_bytes("<f8", False, (10 ** 11, 3), b"\x00" * 96))
    tracemalloc.start()
    try:
        _err(read_points, f, r"\.npy shape \(100000000000, 3\) of float64 needs 2400000000000 data bytes, "
                             r"the file holds 96 \(truncated\)")
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < PEAK
    f.write_bytes(_npy_bytes("|O", False, (2, 3), b"\x00" * 48))
    _err(read_points, f, "Python objects")


def test_text_column_mismatch_names_the_row(tmp_path):
    f = tmp_path / "g.txt"
    f.write_text("1 2 3 4 5 6\n1 2 3 4 5 6\n# note\n7 8\n")
    msg = _err(read_points, f, r"line 4 has 2 values, line 1 has 6")
    assert "first row" not in msg
    f.write_text("x y z\n1 2 3\n4 five 6\n")
    _err(read_points, f, r"line 3: non-numeric value 'five'")


@pytest.mark.parametrize("name, content", [
    ("e.txt", b""), ("e.bin", b""), ("e.ply", b""), ("e.npy", b""), ("e.pth", b""), ("e.pcd", b""),
    ("c.txt", b"# only a comment\n"), ("h.csv", b"x,y,z\n"),
    ("h.ply", b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
              b"property float z\nend_header\n"),
    ("h.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\nPOINTS 0\n"
              b"DATA binary\n"),
])
def test_empty_files_say_so(tmp_path, name, content):
    f = tmp_path / name
    f.write_bytes(content)
    _err(read_points, f, "empty file")


def test_empty_correspondence_and_transform_files(tmp_path):
    for name in ("c.txt", "c.npy"):
        (tmp_path / name).write_bytes(b"")
        _err(read_correspondences, tmp_path / name, "empty file")
    np.save(tmp_path / "z.npy", np.zeros((0, 2), dtype=np.int64))
    _err(read_correspondences, tmp_path / "z.npy", r"empty file \(no correspondences\)")
    (tmp_path / "T.txt").write_bytes(b"")
    _err(read_transform, tmp_path / "T.txt", "empty file")


def test_cli_register_names_an_empty_file(tmp_path, capsys):
    from qreg3d.cli import main

    (tmp_path / "e.txt").write_bytes(b"")
    np.save(tmp_path / "ok.npy", PTS)
    assert main(["register", str(tmp_path / "e.txt"), str(tmp_path / "ok.npy"), "--voxel-size", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "e.txt: empty file" in err and "voxel" not in err


@pytest.mark.parametrize("header, match", [
    ("SIZE 4 4 4\nTYPE F F F\nCOUNT 0 1 1\nPOINTS 1\n", "unsupported PCD TYPE/SIZE/COUNT"),
    ("SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS -4\n", "non-negative integers"),
    ("SIZE 3 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n", "unsupported PCD TYPE/SIZE/COUNT"),
    ("SIZE 4 4 4\nTYPE S F F\nCOUNT 1 1 1\nPOINTS 1\n", "unsupported PCD TYPE/SIZE/COUNT"),
])
def test_pcd_header_values_are_checked(tmp_path, header, match):
    """Zero COUNT, negative POINTS (numpy reads count=-1 as 'everything') and odd types were crashes or
    silently wrong reads."""
    f = tmp_path / "p.pcd"
    f.write_bytes(b"VERSION 0.7\nFIELDS x y z\n" + header.encode() + b"DATA binary\n" + b"\x00" * 48)
    _err(read_points, f, match)


def test_pcd_binary_with_more_points_than_declared(tmp_path):
    f = tmp_path / "p.pcd"
    write_points(f, np.zeros((50, 3)))
    f.write_bytes(f.read_bytes().replace(b"POINTS 50", b"POINTS 10").replace(b"WIDTH 50", b"WIDTH 10"))
    _err(read_points, f, "480 bytes after the end of the PCD binary data")
    write_points(f, np.zeros((50, 3)))
    f.write_bytes(f.read_bytes().replace(b"POINTS 50", b"POINTS 10"))
    _err(read_points, f, r"WIDTH x HEIGHT = 50 x 1 differs from POINTS 10")


@pytest.mark.parametrize("meta, match", [
    ({"src": ["a"]}, "malformed metadata entry 0"),
    ([{"scene_name": "s"}], "malformed metadata entry 0"),
    ([{"scene_name": ["s"] * 3, "frag_id0": 0, "frag_id1": 1, "pcd0": "a", "pcd1": "b", "rotation": np.eye(3),
       "translation": np.zeros(3)}], r"scene_name must be a string, got list \['s', 's', 's'\]"),
    ([dict(META_3DMATCH[0], frag_id0=float("inf"))], "OverflowError"),
])
def test_malformed_metadata_entries_are_named(tmp_path, meta, match):
    f = tmp_path / "m.pkl"
    f.write_bytes(pickle.dumps(meta))
    _err(threedmatch.read_3dmatch_metadata, f, match)


def test_kitti_metadata_entries_are_checked(tmp_path):
    f = tmp_path / "m.pkl"
    f.write_bytes(pickle.dumps([dict(META_KITTI[0], transform=np.eye(3))]))
    _err(kitti.read_kitti_metadata, f, r"expected 16 numbers, got shape \(3, 3\)")
    f.write_bytes(pickle.dumps({"not": "a list"}))
    _err(kitti.read_kitti_metadata, f, "expected a list of dicts")


def _shared_nest(depth):
    """2**depth numbers in depth + 1 objects: [[x, x], [x, x]] with x itself shared, and so on."""
    v = 1.0
    for _ in range(depth):
        v = [v, v]
    return v


@pytest.mark.parametrize("reader, meta", [
    (threedmatch.read_3dmatch_metadata, [dict(META_3DMATCH[0], rotation=_shared_nest(40))]),
    (threedmatch.read_3dmatch_metadata, dict(META_PREDATOR, trans=[_shared_nest(40)])),
    (kitti.read_kitti_metadata, [dict(META_KITTI[0], transform=_shared_nest(40))]),
])
def test_shared_references_do_not_expand(tmp_path, reader, meta):
    """A few hundred bytes of pickle that numpy would expand to 2**40 numbers: refused before expanding."""
    f = tmp_path / "m.pkl"
    f.write_bytes(pickle.dumps(meta))
    assert f.stat().st_size < 2000
    tracemalloc.start()
    try:
        _err(reader, f, "larger nested structure")
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < PEAK


def test_undecodable_text_is_a_named_error(tmp_path):
    for fn, name in ((threedmatch.read_gt_log, "gt.log"), (kitti.read_kitti_poses, "00.txt"),
                     (kitti.read_kitti_calib, "calib.txt"), (threedmatch.read_gt_overlap, "o.log")):
        f = tmp_path / name
        f.write_bytes(b"\xff\xfe 1 2 3\n")
        _err(fn, f, name)
