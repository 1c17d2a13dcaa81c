"""Opening a file never runs code from it (docs/file-safety.md).

For every path that reads a pickle or a torch file, a malicious file whose ``__reduce__`` runs a shell
command that would create a marker file: the marker must not appear and the error must name the file.
The legitimate shared-data files still load, with the same contents.
"""
import json
import os
import pickle
import zipfile
from collections import OrderedDict

import numpy as np
import pytest

from qreg3d.data import kitti, threedmatch
from qreg3d.data.io import PointCloudIOError, read_points
from qreg3d.data.safe_pickle import UnsafeFileError, load_pickle, loads

TORCH_MAGIC = 0x1950A86A20F9469CFC6C
SYS_INFO = {"protocol_version": 1001, "little_endian": True, "type_sizes": {"short": 2, "int": 4, "long": 4}}


class Evil:
    """Unpickling this runs ``touch <marker>``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture
def marker(tmp_path):
    m = tmp_path / "MARKER"
    yield m
    assert not m.exists(), "a file ran code while it was opened"


def _assert_refused(excinfo, path, name="posix.system"):
    msg = str(excinfo.value)
    assert str(path) in msg and "\n" not in msg
    assert f"refuses to load {name}" in msg
    return msg


def _legacy_pth(path, payload, position=3):
    """A legacy torch.save file (4 pickles) with ``payload`` at ``position``."""
    objs = [TORCH_MAGIC, 1001, SYS_INFO, np.zeros((40, 3))]
    objs[position] = payload
    with open(path, "wb") as f:
        for o in objs:
            pickle.dump(o, f, protocol=2)
    return path


def _cli(argv, capsys):
    from qreg3d.cli import main

    code = main(argv)
    return code, capsys.readouterr().err


# ----------------------------------------------------------------------------- point cloud files
@pytest.mark.parametrize("position", [0, 2, 3])
def test_legacy_pth_read_points(tmp_path, marker, position):
    f = _legacy_pth(tmp_path / "evil.pth", Evil(marker), position)
    with pytest.raises(UnsafeFileError) as e:
        read_points(f)
    msg = _assert_refused(e, f)
    assert "only numpy arrays and plain Python data are allowed" in msg


def test_legacy_pth_nested_payload(tmp_path, marker):
    f = _legacy_pth(tmp_path / "evil.pth", [np.zeros(3), {"deep": (1, Evil(marker))}])
    with pytest.raises(PointCloudIOError) as e:
        read_points(f)
    _assert_refused(e, f)


@pytest.mark.torch
def test_zip_pth_read_points(tmp_path, marker):
    torch = pytest.importorskip("torch")
    for name, obj in (("evil.pth", Evil(marker)), ("mixed.pth", {"points": torch.zeros(5, 3), "x": Evil(marker)})):
        f = tmp_path / name
        torch.save(obj, f)
        assert zipfile.is_zipfile(f)
        with pytest.raises(UnsafeFileError) as e:
            read_points(f)
        _assert_refused(e, f)


def test_zip_pth_without_torch_is_still_refused(tmp_path, marker):
    """The zip's data.pkl goes through the restricted unpickler first (no torch needed to refuse it)."""
    f = tmp_path / "evil.pth"
    with zipfile.ZipFile(f, "w") as z:
        z.writestr("evil/data.pkl", pickle.dumps(Evil(marker), protocol=2))
    with pytest.raises(UnsafeFileError) as e:
        read_points(f)
    _assert_refused(e, f)


@pytest.mark.torch
def test_cli_register_refuses_evil_pth(tmp_path, marker, capsys):
    good = tmp_path / "good.npy"
    np.save(good, np.random.default_rng(0).normal(size=(200, 3)))
    legacy = _legacy_pth(tmp_path / "evil.pth", Evil(marker))
    code, err = _cli(["register", str(legacy), str(good), "--voxel-size", "0.1"], capsys)
    assert code == 2 and "evil.pth" in err and "refuses to load posix.system" in err
    torch = pytest.importorskip("torch")
    zipped = tmp_path / "evil_zip.pth"
    torch.save(Evil(marker), zipped)
    code, err = _cli(["register", str(good), str(zipped), "--voxel-size", "0.1"], capsys)
    assert code == 2 and "evil_zip.pth" in err and "refuses to load posix.system" in err


@pytest.mark.torch
def test_pth_tensors_load_through_weights_only(tmp_path):
    torch = pytest.importorskip("torch")
    pts = np.random.default_rng(1).normal(size=(30, 3))
    f = tmp_path / "t.pth"
    torch.save(torch.as_tensor(pts), f)
    np.testing.assert_array_equal(read_points(f), pts)
    torch.save(pts, tmp_path / "n.pth")  # a numpy array in the zip format: the restricted unpickler
    np.testing.assert_array_equal(read_points(tmp_path / "n.pth"), pts)
    legacy = tmp_path / "legacy_tensor.pth"
    torch.save(torch.as_tensor(pts), legacy, _use_new_zipfile_serialization=False)
    np.testing.assert_array_equal(read_points(legacy), pts)


# ----------------------------------------------------------------------------- benchmark metadata
def _evil_3dmatch_root(root, marker):
    (root / "metadata").mkdir(parents=True)
    meta = [dict(scene_name="s", frag_id0=0, frag_id1=1, pcd0="a.npy", pcd1="b.npy", rotation=np.eye(3),
                 translation=np.zeros(3), overlap=Evil(marker))]
    with open(root / "metadata" / "3DMatch.pkl", "wb") as f:
        pickle.dump(meta, f)
    return root / "metadata" / "3DMatch.pkl"


def _evil_kitti_root(root, marker):
    (root / "metadata").mkdir(parents=True)
    (root / "data").mkdir()
    with open(root / "metadata" / "test.pkl", "wb") as f:
        pickle.dump([dict(seq_id=8, frame0=0, frame1=5, transform=Evil(marker), pcd0="a.npy", pcd1="b.npy")], f)
    return root / "metadata" / "test.pkl"


@pytest.mark.parametrize("module, load, make", [(threedmatch, threedmatch.load_3dmatch, _evil_3dmatch_root),
                                                 (kitti, kitti.load_kitti, _evil_kitti_root)])
def test_dataset_metadata(tmp_path, marker, module, load, make):
    pkl = make(tmp_path / "root", marker)
    assert module.detect_layout(tmp_path / "root") == "metadata"
    with pytest.raises(UnsafeFileError) as e:
        load(tmp_path / "root")
    _assert_refused(e, pkl)


@pytest.mark.parametrize("dataset, make", [("3dmatch", _evil_3dmatch_root), ("kitti", _evil_kitti_root)])
def test_cli_bench_refuses_evil_metadata(tmp_path, marker, capsys, dataset, make):
    pkl = make(tmp_path / "root", marker)
    code, err = _cli(["bench", "--dataset", dataset, "--root", str(tmp_path / "root"),
                      "--out", str(tmp_path / "out"), "--methods", "qreg"], capsys)
    assert code == 2 and str(pkl) in err and "refuses to load posix.system" in err


# ----------------------------------------------------------------------------- checkpoints and training
@pytest.mark.torch
def test_register_clouds_learned_checkpoint(tmp_path, marker):
    torch = pytest.importorskip("torch")
    from qreg3d import register_clouds
    from qreg3d.frontend.learned import Matcher

    f = tmp_path / "evil.pt"
    torch.save({"state_dict": Matcher().state_dict(), "config": {"k": 32}, "extra": Evil(marker)}, f)
    pts = np.random.default_rng(0).uniform(size=(500, 3))
    with pytest.raises(ValueError) as e:
        register_clouds(pts, pts, voxel_size=0.05, features="learned", checkpoint=f)
    msg = _assert_refused(e, f)
    assert "weights_only=True" in msg


def _tiny_config(tmp_path):
    cfg = {"name": "tiny", "steps": 1, "data": {"synthetic_room": 1, "real": False}, "num_source": 32,
           "num_target": 48, "log_every": 1, "save_every": 1, "model": {"k": 16, "hidden": 16, "dim": 8},
           "cache_dir": str(tmp_path / "cache")}
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg))
    return path


@pytest.mark.parametrize("entry", ["cli", "module"])
@pytest.mark.torch
def test_train_resume_refuses_evil_last_pt(tmp_path, marker, capsys, entry):
    torch = pytest.importorskip("torch")
    out = tmp_path / "run"
    out.mkdir()
    torch.save({"model": {}, "optimizer": {}, "step": Evil(marker)}, out / "last.pt")
    argv = ["--config", str(_tiny_config(tmp_path)), "--out", str(out), "--resume"]
    if entry == "cli":
        code, err = _cli(["train", *argv], capsys)
    else:
        from qreg3d.lab.train import main

        code, err = main(argv), capsys.readouterr().err
    assert code == 2 and str(out / "last.pt") in err and "refuses to load posix.system" in err


@pytest.mark.torch
def test_train_resume_from_a_foreign_checkpoint_is_named(tmp_path):
    torch = pytest.importorskip("torch")
    from qreg3d.lab.train import main

    out = tmp_path / "run"
    out.mkdir()
    torch.save({"model": {"w": torch.zeros(2)}}, out / "last.pt")  # safe, but not a trainer checkpoint
    assert main(["--config", str(_tiny_config(tmp_path)), "--out", str(out), "--resume"]) == 2


@pytest.mark.torch
def test_training_cache_is_not_unpickled(tmp_path, marker):
    pytest.importorskip("torch")
    from qreg3d.lab.train import _data_key, load_config, load_training_data

    cfg = load_config(_tiny_config(tmp_path))
    cache = tmp_path / "cache"
    cache.mkdir()
    key = _data_key(cfg)
    npz, old = cache / f"train-data-{key}.npz", cache / f"train-data-{key}.pkl"
    for f in (npz, old):  # the cache path, and where the pickle cache used to be
        f.write_bytes(pickle.dumps(Evil(marker)))
    logs = []
    data = load_training_data(cfg, logs.append)
    assert len(data) == 1 and any(f"ignoring the cache {npz}" in m for m in logs)
    # rebuilt as plain arrays; an npz holding an object array is refused (allow_pickle=False) and rebuilt too
    with np.load(npz, allow_pickle=False) as z:
        assert int(z["count"]) == 1
    with open(npz, "wb") as f:
        np.savez(f, count=np.array(1), evil=np.array([Evil(marker)], dtype=object))
    logs = []
    assert len(load_training_data(cfg, logs.append)) == 1 and "ignoring the cache" in logs[0]
    logs = []
    again = load_training_data(cfg, logs.append)
    assert "from cache" in logs[0]
    for a, b in zip(vars(data[0]).items(), vars(again[0]).items()):
        assert a[0] == b[0]
        if isinstance(a[1], np.ndarray):
            np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.torch
def test_committed_checkpoints_load_with_weights_only():
    torch = pytest.importorskip("torch")
    from qreg3d.frontend.learned import CHECKPOINT_DIR, load_matcher

    files = sorted(CHECKPOINT_DIR.glob("matcher_*.pt"))
    assert files
    for f in files:
        blob = torch.load(f, map_location="cpu", weights_only=True)
        assert set(blob) == {"state_dict", "config"}
        model = load_matcher(f)
        for k, v in model.state_dict().items():
            assert torch.equal(v, blob["state_dict"][k])


# ----------------------------------------------------------------------------- the allow-list itself
NUMPY_OK = [np.arange(12.0).reshape(3, 4), np.arange(6, dtype=">i4"), np.asfortranarray(np.ones((2, 3))),
            np.array(["ab", "c"]), np.array([b"x"]), np.array([True]), np.array([1 + 2j]), np.zeros((0, 3)),
            np.float64(2.5), np.int64(-3), np.str_("s"), np.float16(1)]
PLAIN_OK = [{1, 2}, frozenset([3]), b"", b"abc", bytearray(b"xy"), 1 + 2j, 10 ** 40, None, True, "text",
            [1, "a", 2.5, (1, None), {"k": [1]}]]


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_allowed_content_round_trips(protocol):
    for obj in NUMPY_OK + PLAIN_OK:
        data = pickle.dumps(obj, protocol=protocol)
        (got,) = loads(data)
        ref = pickle.loads(data)
        if isinstance(obj, np.ndarray):
            assert got.dtype == ref.dtype and got.shape == ref.shape and np.array_equal(got, ref)
        else:
            assert type(got) is type(ref) and got == ref


@pytest.mark.parametrize("protocol", [2, pickle.HIGHEST_PROTOCOL])
@pytest.mark.parametrize("obj, refused", [
    (OrderedDict(a=1), "collections.OrderedDict"),
    (np.array([1, "a"], dtype=object), "numpy dtype 'object'"),
    (np.zeros(2, dtype=[("a", "f8")]), "numpy dtype"),
    (np.zeros(2, dtype="M8[s]"), "numpy dtype 'datetime64"),
    (np.ma.array([1.0]), "numpy.ma.core._mareconstruct"),
    (np.matrix([[1.0]]), "numpy.matrix"),
    (pickle.loads, "pickle.loads"),  # protocol 2 writes it as pickle.loads
])
def test_refused_content(tmp_path, protocol, obj, refused):
    f = tmp_path / "x.pkl"
    f.write_bytes(pickle.dumps(obj, protocol=protocol))
    with pytest.raises(UnsafeFileError) as e:
        load_pickle(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: refuses to load ") and refused in msg.split(" (only")[0]


@pytest.mark.parametrize("data", [
    b"cnumpy\nndarray\n(J\x00\xca\x9a;tR.",  # ndarray((10**9,)): the class is never callable
    b"cnumpy.core.multiarray\n_reconstruct\n(cnumpy\nndarray\n(J\x00\xca\x9a;tU\x01dtR.",  # a huge empty array
    b"c__builtin__\nbytearray\n(J\x00\xca\x9a;tR.",  # bytearray(10**9)
    b"\x80\x02]r\xff\xff\xff\x7f.",  # LONG_BINPUT at index 2**31 - 1 (the C unpickler sizes its memo by it)
    b"\x80\x04\x8e\x00\x00\x00\x00\x01\x00\x00\x00.",  # BINBYTES8 of 4 GiB, not there
])
def test_no_large_allocation(tmp_path, data):
    import tracemalloc

    f = tmp_path / "big.pkl"
    f.write_bytes(data)
    tracemalloc.start()
    try:
        try:
            load_pickle(f)
        except PointCloudIOError as e:
            assert str(f) in str(e)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20


# ----------------------------------------------------------------------------- the real files
def test_shared_metadata_loads_as_before(shared_data):
    """The restricted unpickler returns exactly what pickle.load does on the real metadata and .pth files."""
    def same(a, b):
        if type(a) is not type(b):
            return False
        if isinstance(a, (np.ndarray, np.generic)):
            return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == b

    pkls = sorted(shared_data.glob("3dmatch/metadata/*.pkl")) + sorted(shared_data.glob("kitti/*/*.pkl"))
    pths = sorted(shared_data.glob("3dmatch/**/*.pth"))
    assert len(pkls) == 5 and len(pths) == 4
    for f in pkls:
        with open(f, "rb") as fh:
            assert same(load_pickle(f)[0], pickle.load(fh)), f
    for f in pths:
        with open(f, "rb") as fh:
            assert same(load_pickle(f, 4), [pickle.load(fh) for _ in range(4)]), f
        pts = read_points(f)
        assert pts.dtype == np.float64 and pts.shape[1] == 3 and len(pts) > 10000
    rows = threedmatch.read_3dmatch_metadata(shared_data / "3dmatch" / "metadata" / "3DMatch.pkl")
    assert len(rows) == 1623 and rows[0]["T"].shape == (4, 4)
    krows = kitti.read_kitti_metadata(shared_data / "kitti" / "geotransformer_metadata" / "test.pkl")
    assert len(krows) > 500 and all(r["transform"].shape == (4, 4) for r in krows)
