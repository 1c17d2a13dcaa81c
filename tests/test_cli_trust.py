"""``qreg3d register --require-reliable``: a distinct exit status and a plain reason when the pose is not reliable."""
import numpy as np
from conftest import random_rotation, wavy_surface

from qreg3d.cli import NOT_RELIABLE_STATUS, main
from qreg3d.data.io import write_points


def _write(tmp_path, src, tgt, corr):
    write_points(tmp_path / "s.npy", src)
    write_points(tmp_path / "t.npy", tgt)
    np.save(tmp_path / "c.npy", corr)
    return [str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "-c", str(tmp_path / "c.npy"),
            "-o", str(tmp_path / "T.txt")]


def test_require_reliable_passes_a_reliable_pose(tmp_path, capsys):
    rng = np.random.default_rng(5)
    src = wavy_surface(rng, 4000, noise=0.002)
    R = random_rotation(rng, 50.0)
    idx = rng.choice(4000, 600, replace=False)
    args = _write(tmp_path, src, src @ R.T + [0.3, -0.2, 0.5], np.c_[idx, idx])
    assert main(["register", *args, "--require-reliable"]) == 0
    assert "not reliable" not in capsys.readouterr().err


def test_require_reliable_exits_with_its_status_and_says_why(tmp_path, capsys):
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 5, (3000, 2)), rng.normal(0, 1e-3, 3000)]
    idx = rng.choice(3000, 1000, replace=False)
    args = _write(tmp_path, plane, plane + [0.1, 0.05, 0], np.c_[idx, idx])
    assert main(["register", *args, "-m", "ransac-1k"]) == 0  # without the flag: the pose, status 0
    capsys.readouterr()
    assert main(["register", *args, "-m", "ransac-1k", "--require-reliable"]) == NOT_RELIABLE_STATUS == 3
    err = capsys.readouterr().err
    assert "not reliable" in err and "translation along one direction undetermined (+-" in err
    assert (tmp_path / "T.txt").read_text().count("\n") == 4  # the pose is still written
    assert main(["register", *args, "--tolerance", "5", "-1"]) == 2  # a bad tolerance: usage error
