"""Learned matcher (qreg3d.frontend.learned, qreg3d.lab.train): invariance, shapes, losses, L_pose gradients, training + resume."""
import json
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

torch = pytest.importorskip("torch")

from qreg3d.frontend.learned import (DEFAULT_CHECKPOINT, Matcher, geometry, learned_correspondences, matcher_losses,  # noqa: E402
                            pose_loss_term)


def _surface(n=1500, seed=0):
    """A wavy surface patch (1 m x 1 m), well away from planar degeneracy."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.5, 0.5, size=(n, 2))
    z = 0.1 * np.sin(4 * xy[:, 0]) * np.cos(3 * xy[:, 1]) + 0.05 * xy[:, 0] ** 2
    return np.c_[xy, z]


def _rotation(seed=1):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_descriptor_rotation_invariance_float64():
    torch.manual_seed(0)
    pts = _surface()
    R, t = _rotation(), np.array([0.3, -1.0, 2.0])
    model = Matcher().double()
    with torch.no_grad():
        f1 = model.describe(geometry(pts, 0.05))
        f2 = model.describe(geometry(pts @ R.T + t, 0.05))
    assert f1.shape == (len(pts), model.out_dim) and f1.dtype == torch.float64
    assert torch.allclose(f1.norm(dim=1), torch.ones(len(pts), dtype=torch.float64))
    assert float((f1 - f2).abs().max()) < 1e-4


def test_subset_descriptors_match_full():
    model = Matcher()
    g = geometry(_surface(600), 0.05)
    sub = np.array([5, 17, 300, 2])
    with torch.no_grad():
        assert torch.allclose(model.describe(g, sub), model.describe(g)[sub], atol=1e-6)


def _toy_pair():
    pts = _surface(1200)
    R, t = _rotation(3), np.array([0.05, 0.02, -0.03])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return pts, pts @ R.T + t, T


def _matched_toy_pair():
    """A fresh (seeded) matcher's output on subsets si, ti of the toy pair."""
    torch.manual_seed(0)
    src, tgt, T = _toy_pair()
    gs, gt = geometry(src, 0.05), geometry(tgt, 0.05)
    model = Matcher()
    si, ti = np.arange(0, 1200, 6), np.arange(0, 1200, 4)
    out = model.match(model.describe(gs, si), model.describe(gt, ti), torch.as_tensor(tgt[ti], dtype=torch.float32))
    return model, out, src, tgt, T, si, ti


def test_match_shapes_losses_and_pose_gradients():
    model, out, src, tgt, T, si, ti = _matched_toy_pair()
    assert out["log_p"].shape == (len(si), len(ti)) and out["soft"].shape == (len(si), 3)
    assert out["j"].shape == (len(si),) and ((out["score"] > 0) & (out["score"] < 1)).all()
    moved = src[si] @ T[:3, :3].T + T[:3, 3]
    pos = torch.as_tensor(np.linalg.norm(moved[:, None] - tgt[ti][None], axis=-1) < 0.075)
    correct = pos[torch.arange(len(si)), out["j"]]
    losses = matcher_losses(out, pos, correct)
    assert all(torch.isfinite(v) for v in losses.values())
    lp = pose_loss_term(out, torch.as_tensor(src[si]), torch.as_tensor(src), torch.as_tensor(tgt), T, src[si],
                        num=16, k=32, gamma=0.2)
    assert torch.isfinite(lp["pose"])
    model.zero_grad()
    lp["pose"].backward()
    # L_pose alone reaches the descriptor network (through the soft coordinates / scores) and the score head
    for name in ("mlp1.0.weight", "mlp2.0.weight", "head.0.weight", "score_b"):
        g = dict(model.named_parameters())[name].grad
        assert g is not None and torch.isfinite(g).all() and float(g.abs().sum()) > 0, name


def test_smoke_training_and_resume(tmp_path, capsys):
    from qreg3d.lab.train import main

    cfg = {"name": "smoke", "steps": 3, "lambda_pose": 0.5, "pose_start": 0, "pose_num": 16,
           "data": {"synthetic_room": 1, "real": False}, "num_source": 64, "num_target": 96,
           "log_every": 1, "save_every": 2, "model": {"k": 16, "hidden": 16, "dim": 8},
           "cache_dir": str(tmp_path / "cache")}
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg))
    out = tmp_path / "run"
    assert main(["--config", str(path), "--out", str(out)]) == 0
    ck = torch.load(out / "last.pt", weights_only=True)  # tensors and plain data only
    assert ck["step"] == 3 and "optimizer" in ck and (out / "model.pt").exists()
    assert torch.load(out / "model.pt", weights_only=True)["config"]["model"]["k"] == 16
    assert main(["--config", str(path), "--out", str(out), "--steps", "5", "--resume"]) == 0
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 5
    # the preprocessing cache is one npz of plain arrays (no pickle: no class paths, nothing to run) and the
    # resumed run read it
    (cache,) = (tmp_path / "cache").glob("train-data-*.npz")
    with np.load(cache, allow_pickle=False) as z:
        assert int(z["count"]) == 1 and z["0/gs.points"].shape[1] == 3
    assert "from cache" in capsys.readouterr().out
    steps = [json.loads(x)["step"] for x in (out / "log.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5]


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no committed checkpoint")
def test_learned_correspondences_committed_checkpoint():
    src, tgt, _ = _toy_pair()
    a, b, corr, scores = learned_correspondences(src, tgt, 0.05)
    assert corr.dtype == np.int64 and corr.ndim == 2 and corr.shape[1] == 2 and len(corr) > 0
    assert (corr[:, 0] < len(a)).all() and (corr[:, 1] < len(b)).all() and (corr >= 0).all()
    assert scores.shape == (len(corr),) and ((scores > 0) & (scores < 1)).all()
    assert len(np.unique(corr[:, 0])) == len(corr)  # one match per source keypoint (its best target)


def test_fragment_views_ground_truth_maps_source_onto_target():
    from qreg3d.lab.train import fragment_views

    pts = np.random.default_rng(0).uniform(-1, 1, size=(2000, 3))
    for name, src, tgt, T in fragment_views("scene/0", pts, 3, np.random.default_rng(1), noise=0.0):
        moved = src @ T[:3, :3].T + T[:3, 3]
        d, _ = cKDTree(pts).query(moved)
        assert d.max() < 1e-9 and name.startswith("scene/0/view")  # every source point is a fragment point
        assert 0.3 <= (len(src) + len(tgt) - len(pts)) / len(pts) <= 0.81  # the overlap fraction asked for
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.linalg.det(T[:3, :3]) > 0


def test_fpfh_with_oriented_normals_is_rotation_invariant():
    from qreg3d.frontend.learned import fpfh_histograms

    pts = _surface(1500)
    R, t = _rotation(5), np.array([1.0, 2.0, -0.5])
    a, b = fpfh_histograms(pts, 0.05), fpfh_histograms(pts @ R.T + t, 0.05)
    assert a.shape == (len(pts), 99)
    assert np.median(np.linalg.norm(a - b, axis=1)) < 1e-6  # Open3D's own normal signs: far from it


def test_bad_checkpoints_are_named(tmp_path):
    from qreg3d.frontend.learned import load_matcher

    with pytest.raises(FileNotFoundError, match="not found"):
        load_matcher(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a qreg3d matcher checkpoint"):
        load_matcher(junk)


def test_cli_register_with_the_learned_matcher(tmp_path, capsys):
    from qreg3d.cli import main
    from qreg3d.data.io import write_points

    src, tgt, T = _toy_pair()
    write_points(tmp_path / "s.npy", src)
    write_points(tmp_path / "t.npy", tgt)
    out = tmp_path / "T.txt"
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--voxel-size", "0.05",
                 "--features", "learned", "--output", str(out)]) == 0
    assert np.loadtxt(out).shape == (4, 4)
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--voxel-size", "0.05",
                 "--features", "learned", "--checkpoint", str(tmp_path / "nope.pt")]) == 2
    assert "nope.pt" in capsys.readouterr().err


def test_pose_loss_restricted_to_a_subset():
    model, out, src, tgt, T, si, ti = _matched_toy_pair()
    args = (torch.as_tensor(src[si]), torch.as_tensor(src), torch.as_tensor(tgt), T, src[si])
    none = pose_loss_term(out, *args, num=16, among=torch.zeros(len(si), dtype=torch.bool))
    assert float(none["pose"].detach()) == 0.0 and none["pose_good"] == 0.0
    some = torch.zeros(len(si), dtype=torch.bool)
    some[:5] = True
    lp = pose_loss_term(out, *args, num=16, among=some)  # at most the 5 allowed matches
    model.zero_grad()
    lp["pose"].backward()
    assert torch.isfinite(lp["pose"]) and float(model.score_b.grad.abs()) > 0


@pytest.mark.parametrize("points, normals, radius, match", [
    (np.zeros((0, 3)), np.zeros((0, 3)), 0.1, "N >= 1"),
    (np.zeros((5, 3)), np.zeros((4, 3)), 0.1, r"\(5, 3\) and \(4, 3\)"),
    (np.zeros((5, 2)), np.zeros((5, 2)), 0.1, "must both be"),
    (np.zeros((5, 3)), np.zeros((5, 3)), -1.0, "radius"),
])
def test_orient_normals_bad_input_is_named(points, normals, radius, match):
    from qreg3d.frontend import orient_normals_by_curvature

    with pytest.raises(ValueError, match=match):
        orient_normals_by_curvature(points, normals, radius)


def test_fpfh_rejects_empty_or_negative_radii():
    from qreg3d.frontend import fpfh

    for bad in ([], [0.1, -0.2]):
        with pytest.raises(ValueError, match="feature_radius"):
            fpfh(_surface(200), 0.05, feature_radius=bad)


def test_inference_matching_skips_the_soft_points_and_nothing_else():
    torch.manual_seed(0)
    model = Matcher().eval()
    pts = _surface(600)
    with torch.no_grad():
        fs, ft = model.describe(geometry(pts, 0.05)), model.describe(geometry(pts[::-1].copy(), 0.05))
        full, fast = model.match(fs, ft, torch.as_tensor(pts, dtype=fs.dtype)), model.match(fs, ft)
    assert fast["soft"] is None and full["soft"].shape == (len(pts), 3)
    for key in ("log_p", "j", "score"):
        assert torch.equal(full[key], fast[key]), key


def test_the_split_package_keeps_its_public_names():
    import qreg3d.frontend.learned as learned
    from qreg3d.frontend.learned import checkpoint, inference, inputs, losses, network
    from qreg3d.core.surface import neighbourhoods, pca_frames

    assert learned.load_matcher is checkpoint.load_matcher and learned.Matcher is network.Matcher
    assert learned.match is inference.match and learned.pose_loss_term is losses.pose_loss_term
    assert set(learned.__all__) >= {"geometry", "pca_normals", "learned_correspondences", "DEFAULT_CHECKPOINT"}
    pts = _surface(300)
    idx, _ = neighbourhoods(pts, pts, 16)  # one PCA: the surface module's
    np.testing.assert_array_equal(inputs.pca_normals(pts, 16), np.asarray(pca_frames(pts[idx], pts).normals))


def test_keypoint_cap_describes_and_matches_a_strided_subset():
    """The learned front end's cap: the geometry computes histograms at the described keypoints only (the same
    rows as the full call's), their descriptors are the full geometry's there, and the matches index the
    downsampled clouds through the subset."""
    from qreg3d.frontend.descriptors import keypoint_subset
    from qreg3d.frontend.learned import match

    torch.manual_seed(0)
    model = Matcher().eval()
    src, tgt, _ = _toy_pair()
    keep = keypoint_subset(len(src), 300)
    full, capped = geometry(src, 0.05), geometry(src, 0.05, described=keep)
    np.testing.assert_array_equal(capped.hist, full.hist[keep])
    np.testing.assert_array_equal(capped.ppf, full.ppf)
    with torch.no_grad():
        assert torch.allclose(model.describe(capped), model.describe(full, keep), atol=1e-6)
    with pytest.raises(ValueError, match="described rows only"):
        model.describe(capped, keep)
    corr, scores = match(model, src, tgt, 0.05, max_matches=None, max_keypoints=300)
    kept_t = keypoint_subset(len(tgt), 300)
    assert len(corr) == len(keep) and np.array_equal(np.sort(corr[:, 0]), keep)
    assert np.isin(corr[:, 1], kept_t).all() and np.all(np.diff(scores) <= 0)
    a, b = match(model, src, tgt, 0.05, max_keypoints=None), match(model, src, tgt, 0.05)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])  # None: every keypoint (match()'s default)


@pytest.mark.parametrize("cap", [0, 5, -1, True, 2.5, "all"])
def test_bad_keypoint_caps_are_named(cap):
    import qreg3d

    src, tgt, _ = _toy_pair()
    with pytest.raises(ValueError, match="max_keypoints"):
        qreg3d.frontend.match_clouds(src, tgt, 0.05, max_keypoints=cap)


@pytest.mark.parametrize("cap", [0, -3, True, 2.5])
def test_bad_keypoint_caps_are_named_by_every_front_end(cap):
    from qreg3d.frontend import fpfh_correspondences

    src, tgt, _ = _toy_pair()
    with pytest.raises(ValueError, match="max_keypoints"):
        learned_correspondences(src, tgt, 0.05, model=Matcher(), max_keypoints=cap)
    with pytest.raises(ValueError, match="max_keypoints"):
        fpfh_correspondences(src, tgt, 0.05, max_keypoints=cap)


@pytest.mark.parametrize("described, words", [([10**6], "lie in [0, 1200)"), ([-1], "lie in [0, 1200)"),
                                              ([1.5], "integer point indices"), ([[1, 2]], "1-D")])
def test_bad_described_keypoints_are_named(described, words):
    from qreg3d.frontend.descriptors import fpfh

    src, _, _ = _toy_pair()
    with pytest.raises(ValueError, match="described.*" + re.escape(words)):
        geometry(src, 0.05, described=described)
    with pytest.raises(ValueError, match="indices.*" + re.escape(words)):  # the FPFH below it names them too
        fpfh(src, 0.05, indices=described)
