"""--dataset geotransformer-output: GeoTransformer's test.py files (<root>/<scene>/<ref>_<src>.npz, its key set)
read as pairs with their correspondences, scores and LGR pose; method ``file``; named errors on bad files."""
import json

import numpy as np
import pytest
from conftest import random_rotation, wavy_surface

from qreg3d import cli
from qreg3d.lab.bench import BenchConfig, run
from qreg3d.data import DATASETS, PointCloudIOError
from qreg3d.data.geotransformer import GeoTransformerFileError, load_geotransformer_output, read_output_file


def geotransformer_arrays(seed, n=700, k=120, inlier_share=0.5):
    """The arrays GeoTransformer's Tester.after_test_step saves (all its keys), for a synthetic pair: ref = T src."""
    rng = np.random.default_rng(seed)
    src = wavy_surface(rng, n)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng, 40), rng.normal(scale=0.3, size=3)
    ref = src @ T[:3, :3].T + T[:3, 3] + rng.normal(scale=0.002, size=src.shape)
    idx = rng.choice(n, k, replace=False)
    src_corr, ref_corr = src[idx], ref[idx].copy()
    outliers = rng.random(k) >= inlier_share
    ref_corr[outliers] = ref[rng.choice(n, outliers.sum())]
    est = T.copy()
    est[:3, 3] += 0.01  # GeoTransformer's own pose: close to GT, not equal
    f32 = np.float32
    return dict(ref_points=ref.astype(f32), src_points=src.astype(f32), ref_points_f=ref[::2].astype(f32),
                src_points_f=src[::2].astype(f32), ref_points_c=ref[::20].astype(f32),
                src_points_c=src[::20].astype(f32),
                ref_feats_c=rng.normal(size=(35, 8)).astype(f32), src_feats_c=rng.normal(size=(35, 8)).astype(f32),
                ref_node_corr_indices=np.arange(10), src_node_corr_indices=np.arange(10),
                ref_corr_points=ref_corr.astype(f32), src_corr_points=src_corr.astype(f32),
                corr_scores=rng.random(k).astype(f32), gt_node_corr_indices=np.c_[np.arange(5), np.arange(5)],
                gt_node_corr_overlaps=rng.random(5).astype(f32), estimated_transform=est.astype(f32),
                transform=T.astype(f32), overlap=np.float64(0.8))


def write_outputs(root, pairs=(("7-scenes-redkitchen", 2, 10), ("7-scenes-redkitchen", 2, 3), ("sun3d-home_at", 0, 5)),
                  **changes):
    """GeoTransformer's layout: root/<scene>/<ref>_<src>.npz, np.savez_compressed as its test.py."""
    for seed, (scene, ref, src) in enumerate(pairs):
        arrays = {**geotransformer_arrays(seed), **changes}
        arrays = {k: v for k, v in arrays.items() if v is not None}
        (root / scene).mkdir(parents=True, exist_ok=True)
        np.savez_compressed(root / scene / f"{ref}_{src}.npz", **arrays)
    return root


def test_loader_reads_the_layout(tmp_path):
    root = write_outputs(tmp_path / "3DMatch")
    pairs = DATASETS["geotransformer-output"](str(root))
    # eval.py's order: scenes by name, then (ref, src) as numbers (2_3 before 2_10)
    assert [p.name for p in pairs] == ["7-scenes-redkitchen/2_3", "7-scenes-redkitchen/2_10", "sun3d-home_at/0_5"]
    a = geotransformer_arrays(1)  # 2_3 was written with seed 1
    p = pairs[0]
    assert p.scene == "7-scenes-redkitchen" and p.info["frag_ids"] == (2, 3)
    np.testing.assert_array_equal(p.source, a["src_points"].astype(np.float64))  # source = src, target = ref
    np.testing.assert_array_equal(p.target, a["ref_points"].astype(np.float64))
    np.testing.assert_array_equal(p.transformation, a["transform"].astype(np.float64))  # src -> ref
    src_c, ref_c = p.info["correspondences"]
    np.testing.assert_array_equal(src_c, a["src_corr_points"])
    np.testing.assert_array_equal(ref_c, a["ref_corr_points"])
    np.testing.assert_array_equal(p.info["scores"], a["corr_scores"])
    np.testing.assert_array_equal(p.info["method_options"]["file"]["transformation"], a["estimated_transform"])
    assert p.info["overlap"] == 0.8 and p.info["ir_radius"] == 0.1
    assert len(load_geotransformer_output(root, limit=2)) == 2


def test_bench_reports_qreg_and_file_side_by_side(tmp_path, capsys):
    root = write_outputs(tmp_path / "3DMatch")
    out = tmp_path / "out"
    assert cli.main(["bench", "--dataset", "geotransformer-output", "--root", str(root), "--methods", "qreg,file",
                     "--out", str(out)]) == 0
    table = (out / "table.md").read_text()
    assert "protocol: 3dmatch-rmse" in table and "| qreg |" in table and "| file |" in table
    for name in ("7-scenes-redkitchen_2_3", "7-scenes-redkitchen_2_10", "sun3d-home_at_0_5"):
        rec = json.loads((out / "pairs" / "file" / f"{name}.json").read_text())
        seed = {"7-scenes-redkitchen_2_10": 0, "7-scenes-redkitchen_2_3": 1, "sun3d-home_at_0_5": 2}[name]
        a = geotransformer_arrays(seed)
        np.testing.assert_array_equal(rec["transformation"], a["estimated_transform"].astype(np.float64))
        assert rec["error"] == "" and rec["success"]  # 1 cm off: within the 0.2 m RMSE criterion
        q = json.loads((out / "pairs" / "qreg" / f"{name}.json").read_text())
        assert q["num_correspondences"] == 120 and q["error"] == ""  # the file's matches, not bench's own
        # IR of the file's matches at GeoTransformer's 10 cm: exactly the inliers the test wrote (outliers are
        # random cloud points, farther than 10 cm from their partner unless by chance)
        T = a["transform"].astype(np.float64)
        d = np.linalg.norm(a["src_corr_points"] @ T[:3, :3].T + T[:3, 3] - a["ref_corr_points"], axis=1)
        assert q["ir"] == pytest.approx(np.mean(d < 0.1))


def test_missing_key_is_named(tmp_path):
    root = write_outputs(tmp_path / "3DMatch", pairs=(("scene", 0, 2),), corr_scores=None, transform=None)
    with pytest.raises(GeoTransformerFileError, match=r"0_2\.npz: missing key\(s\) corr_scores, transform"):
        load_geotransformer_output(root)


def test_wrong_shape_is_named(tmp_path):
    root = write_outputs(tmp_path / "3DMatch", pairs=(("scene", 0, 2),), corr_scores=np.ones((120, 2)))
    with pytest.raises(GeoTransformerFileError,
                       match=r"0_2\.npz: key 'corr_scores': expected shape \(K,\) = \(120,\) .* got \(120, 2\)"):
        load_geotransformer_output(root)
    root = write_outputs(tmp_path / "b", pairs=(("scene", 0, 2),), estimated_transform=np.eye(3))
    with pytest.raises(GeoTransformerFileError, match=r"key 'estimated_transform': expected shape \(4, 4\), got "
                                                      r"\(3, 3\)"):
        read_output_file(root / "scene" / "0_2.npz")
    root = write_outputs(tmp_path / "c", pairs=(("scene", 0, 2),), src_points=np.ones((700, 2)))
    with pytest.raises(GeoTransformerFileError, match=r"key 'src_points': expected shape \(N, 3\), got \(700, 2\)"):
        load_geotransformer_output(root)
    # the cli says it in one line, exit status 2
    assert cli.main(["bench", "--dataset", "geotransformer-output", "--root", str(root), "--methods", "file",
                     "--out", str(tmp_path / "out")]) == 2


def test_untrusted_content_is_refused(tmp_path):
    root = write_outputs(tmp_path / "3DMatch", pairs=(("scene", 0, 2),), corr_scores=np.array([{"a": 1}] * 120))
    with pytest.raises(PointCloudIOError, match="Python objects"):  # a pickled array: never unpickled
        load_geotransformer_output(root)
    bad = tmp_path / "x" / "scene"
    bad.mkdir(parents=True)
    (bad / "0_2.npz").write_bytes(b"not a zip file")
    with pytest.raises(PointCloudIOError, match=r"0_2\.npz: not a readable \.npz file"):
        load_geotransformer_output(tmp_path / "x")
    root = write_outputs(tmp_path / "nan", pairs=(("scene", 0, 2),), transform=np.full((4, 4), np.nan))
    with pytest.raises(GeoTransformerFileError, match="key 'transform': holds NaN or inf"):
        load_geotransformer_output(root)


def test_empty_root_is_named(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(PointCloudIOError, match="no <scene>/<ref>_<src>.npz files"):
        load_geotransformer_output(tmp_path / "empty")
    write_outputs(tmp_path / "3DMatch", pairs=(("scene", 0, 2),))
    with pytest.raises(PointCloudIOError, match="give the folder above the scene folders"):
        load_geotransformer_output(tmp_path / "3DMatch" / "scene")
    (tmp_path / "kitti").mkdir()
    np.savez_compressed(tmp_path / "kitti" / "8_15_25.npz", **geotransformer_arrays(0))
    with pytest.raises(PointCloudIOError, match="GeoTransformer's KITTI layout, not supported"):
        load_geotransformer_output(tmp_path / "kitti")


def test_file_method_without_a_stored_pose_fails_each_pair_clearly(tmp_path):
    cfg = BenchConfig(dataset="synthetic-objects", root=None, methods=["file"], num_correspondences=300, limit=1,
                      out=str(tmp_path / "out"), pictures=0)
    run(cfg)
    rec = json.loads(next((tmp_path / "out" / "pairs" / "file").glob("*.json")).read_text())
    assert "this pair has none" in rec["error"] and not rec["success"]
