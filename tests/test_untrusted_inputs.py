"""Issue 24, the untrusted inputs part 1 left: ``train --config`` JSON, ``--checkpoint`` / ``--resume`` torch files
(zip members and pickle opcodes checked before torch opens them) and coordinates large enough to overflow squared
distances.  Each hostile file is refused in one line naming it, within 5 s and 500 MB of traced allocation."""
import json
import pickle
import struct
import time
import tracemalloc
import zipfile

import numpy as np
import pytest

import qreg3d
from qreg3d.data.io import PointCloudIOError


def _refused(fn, *args, match=None):
    t = time.perf_counter()
    with pytest.raises(PointCloudIOError, match=match):
        fn(*args)
    assert time.perf_counter() - t < 5, "must be refused within 5 s"
    tracemalloc.start()  # a second read, traced (tracing slows it several times over: not timed)
    try:
        with pytest.raises(PointCloudIOError, match=match) as e:
            fn(*args)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 500e6, f"{peak / 1e6:.0f} MB traced before the refusal"
    assert "\n" not in str(e.value) and str(args[0]) in str(e.value)
    return str(e.value)


# ---------------------------------------------------------------- train --config
def _config(tmp_path, text):
    f = tmp_path / "c.json"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    return f


@pytest.mark.parametrize("text, match", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"lr": NaN}', "NaN is not a number"),
    ('{"steps": Infinity}', "Infinity is not a number"),
    (b'{"name": "\xff"}', "not a valid training config"),
    ('{"steps": ', "not a valid training config"),
    (" " * (2 << 20) + "{}", "more than the 1048576 allowed"),
])
def test_hostile_training_config_files(tmp_path, text, match):
    from qreg3d.lab.train import load_config

    _refused(load_config, _config(tmp_path, text), match=match)


@pytest.mark.parametrize("body, match", [
    ({"lr": 1e999}, "lr: expected a finite number"),
    ({"model": {"hidden": 10**9}}, r"model.hidden: expected an integer in \[0, 4096\]"),
    ({"num_source": -1}, r"num_source: expected an integer in \[0, 1000000\]"),
    ({"model": {"fpfh_scales": [1.0] * 10**5}}, "at most 1000 entries"),
    ({"data": {"holdout_fragments": ["a"]}}, "a list of finite numbers"),
])
def test_training_config_values_that_would_allocate_or_overflow(tmp_path, body, match):
    from qreg3d.lab.train import load_config

    f = _config(tmp_path, json.dumps(body).replace("Infinity", "1e999"))
    with pytest.raises(ValueError, match=match):
        load_config(f)


def test_the_shipped_configs_still_load():
    from pathlib import Path

    from qreg3d.lab.train import load_config

    for f in sorted((Path(__file__).parents[1] / "configs").glob("*.json")):
        load_config(f)


def test_cli_train_names_a_hostile_config_in_one_line(tmp_path, capsys):
    pytest.importorskip("torch")
    from qreg3d.cli import main

    f = _config(tmp_path, "[" * 100_000)
    assert main(["train", "--config", str(f), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and "nested too deeply" in err[0]


# ---------------------------------------------------------------- --checkpoint / --resume torch files
def _zip(path, members):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def test_checkpoint_mark_bomb_is_refused_before_torch_opens_it(tmp_path):
    pytest.importorskip("torch")
    from qreg3d.frontend.learned import load_matcher

    f = _zip(tmp_path / "bomb.pt", {"archive/data.pkl": b"\x80\x02" + b"(" * 50_000_000,
                                    "archive/version": b"3\n"})
    assert f.stat().st_size < 100_000
    assert "over the budget" in _refused(load_matcher, f)


def test_resume_checkpoint_with_a_lying_zip_member_is_refused(tmp_path):
    pytest.importorskip("torch")
    from qreg3d.data.safe_pickle import load_torch

    f = _zip(tmp_path / "last.pt", {"archive/data.pkl": pickle.dumps({"step": 1}, protocol=2),
                                    "archive/data/0": b"\0" * 4096})
    data = bytearray(f.read_bytes())
    where = data.rfind(b"PK\x01\x02") + 24  # the directory's uncompressed size of the last member
    struct.pack_into("<I", data, where, 2**31)
    f.write_bytes(bytes(data))
    _refused(load_torch, f, "qreg3d training checkpoint", match="zip member")


def test_legacy_torch_file_of_millions_of_opcodes_is_refused(tmp_path):
    pytest.importorskip("torch")
    from qreg3d.data.safe_pickle import load_torch

    f = tmp_path / "old.pt"
    f.write_bytes(pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2) + b"\x80\x02]" + b"0]" * 1_500_000 + b".")
    _refused(load_torch, f, match="over the budget")


def test_honest_checkpoints_still_load(tmp_path):
    torch = pytest.importorskip("torch")
    from qreg3d.data.safe_pickle import load_torch

    f = tmp_path / "ok.pt"
    torch.save({"state_dict": {"w": torch.ones(3)}, "step": 7, "config": {"lr": 0.1}}, f)
    assert load_torch(f)["step"] == 7
    torch.save({"w": torch.ones(2)}, f, _use_new_zipfile_serialization=False)  # the legacy format
    assert load_torch(f)["w"].tolist() == [1.0, 1.0]


# ---------------------------------------------------------------- coordinates that overflow squared distances
@pytest.mark.parametrize("scale", [1e155, 1e200, 1e300])
def test_coordinates_that_overflow_squared_distances_are_refused_at_the_entry(scale):
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    src[0] *= scale
    corr = np.c_[np.arange(50), np.arange(50)]
    with pytest.raises(ValueError, match="coordinates .*too large"):
        qreg3d.register(src, src.copy(), corr)
    with pytest.raises(ValueError, match="coordinates .*too large"):
        qreg3d.register(src[:, :3].copy() / scale * 1e3, src, corr)


def test_a_pth_with_a_persistent_id_but_no_torch_magic_never_reaches_torch(tmp_path):
    """Found by the fuzz campaign: a truncated zip .pth whose DOS time stamp made its bytes parse as a protocol-0
    pickle with a persistent id was handed to torch (importing torch: seconds and ~160 MB), then refused."""
    import subprocess
    import sys

    f = tmp_path / "x.pth"
    f.write_bytes(b"Pabc\n.")
    code = ("import sys\nfrom qreg3d.data.io import PointCloudIOError, read_points\n"
            f"try:\n    read_points({str(f)!r})\nexcept PointCloudIOError as e:\n    print(e)\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "PYTHONPATH": str(__import__("pathlib").Path(
                             qreg3d.__file__).parents[1])}).stdout.splitlines()
    assert out == [f"{f}: not a legacy torch pickle of a numpy array (no torch magic number)", "False"]
