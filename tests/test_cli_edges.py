"""Rough edges of the command line: impossible settings, contradicting options, unwritable outputs, methods
the CLI cannot run, bench resumes under other settings, help/version/methods output.  Each gives the right
answer or a clear error (exit 2, one line, before any work), never silence."""
import json
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import qreg3d
import qreg3d.cli as cli
from qreg3d.lab.bench import BenchConfig
from qreg3d.lab.bench import run as bench_run
from qreg3d.cli import main
from qreg3d.estimators import ESTIMATORS, describe, methods, required_options


@pytest.fixture
def no_work(monkeypatch):
    """Every subcommand's work function fails the test: errors must come before any work."""
    def forbidden(args):
        raise AssertionError(f"{args.command} ran although its arguments are impossible")

    for name in ("_demo", "_register", "_bench", "_train"):
        monkeypatch.setattr(cli.parser, name, forbidden)  # what build_parser binds each command to


def one_line_error(capsys, *words):
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    return err


BAD_NUMBERS = [
    (["demo", "--pairs", "0"], "--pairs", "integer >= 1"),
    (["demo", "--pairs", "-1"], "--pairs", "integer >= 1"),
    (["demo", "--pairs", "1.5"], "--pairs", "integer >= 1"),
    (["demo", "--K", "0"], "--K", "integer >= 3"),
    (["demo", "--K", "2"], "--K", "integer >= 3"),  # the old name of --num-correspondences, still accepted
    (["demo", "--num-correspondences", "2"], "--num-correspondences", "integer >= 3"),
    (["demo", "--inlier-ratio", "2"], "--inlier-ratio", "(0, 1]"),
    (["demo", "--inlier-ratio", "0"], "--inlier-ratio", "(0, 1]"),
    (["demo", "--inlier-ratio", "nan"], "--inlier-ratio", "(0, 1]"),
    (["demo", "--seed", "-1"], "--seed", "integer >= 0"),
    (["register", "s", "t", "-c", "c", "--threshold", "0"], "--threshold", "number > 0"),
    (["register", "s", "t", "-c", "c", "--threshold", "inf"], "--threshold", "number > 0"),
    (["register", "s", "t", "--voxel-size", "-0.05"], "--voxel-size", "number > 0"),
    (["register", "s", "t", "--voxel-size", "0.05", "--max-keypoints", "5"], "--max-keypoints", "integer >= 10"),
    (["register", "s", "t", "--voxel-size", "0.05", "--max-keypoints", "many"], "--max-keypoints", "'all'"),
    (["register", "s", "t", "-c", "c", "--k", "8"], "--k", "integer >= 9"),  # the old name of --neighbours
    (["register", "s", "t", "-c", "c", "--neighbours", "8"], "--neighbours", "integer >= 9"),
    (["register", "s", "t", "-c", "c", "--seed", "-3"], "--seed", "integer >= 0"),
    (["bench", "--dataset", "synthetic-objects", "--inlier-ratio", "2"], "--inlier-ratio", "(0, 1]"),
    (["bench", "--dataset", "synthetic-objects", "--K", "0"], "--K", "integer >= 3"),
    (["bench", "--dataset", "synthetic-objects", "--num-correspondences", "0"], "--num-correspondences",
     "integer >= 3"),
    (["bench", "--dataset", "synthetic-objects", "--match-radius", "0"], "--match-radius", "number > 0"),
    (["bench", "--dataset", "synthetic-objects", "--superpoint", "-1"], "--superpoint", "number > 0"),
    (["bench", "--dataset", "synthetic-objects", "--pictures", "-1"], "--pictures", "integer >= 0"),
    (["bench", "--dataset", "synthetic-objects", "--workers", "0"], "--workers", "integer >= 1"),
    (["bench", "--dataset", "synthetic-objects", "--workers", "-2"], "--workers", "integer >= 1"),
    (["bench", "--dataset", "synthetic-objects", "--limit", "0"], "--limit", "integer >= 1"),
    (["bench", "--dataset", "synthetic-objects", "--threshold", "-1"], "--threshold", "number > 0"),
    (["bench", "--dataset", "synthetic-objects", "--voxel-size", "-1"], "--voxel-size", "number >= 0"),
    (["bench", "--dataset", "synthetic-objects", "--feature-voxel", "0"], "--feature-voxel", "number > 0"),
    (["train", "--out", "x", "--steps", "0"], "--steps", "integer >= 1"),
    (["train", "--out", "x", "--seed", "-1"], "--seed", "integer >= 0"),
]


@pytest.mark.parametrize("argv, option, allowed", BAD_NUMBERS, ids=[" ".join(a[0:1] + a[-2:]) for a, _, _ in
                                                                     BAD_NUMBERS])
def test_impossible_numbers_exit_2_naming_option_and_range(no_work, capsys, argv, option, allowed):
    assert main(argv) == 2
    one_line_error(capsys, f"qreg3d {argv[0]}: error", option, allowed, repr(argv[-1]))


def test_bench_config_is_checked_from_python_too(tmp_path):
    base = dict(dataset="synthetic-objects", root=None, methods=["wk"], limit=1, out=str(tmp_path / "o"))
    for field, value, words in [("inlier_ratio", 2.0, "inlier_ratio must be a number in (0, 1]"),
                                ("num_correspondences", 0, "num_correspondences must be an integer >= 3"),
                                ("workers", 0, "workers must be"),
                                ("limit", 0, "limit must be"), ("threshold", -1.0, "threshold must be"),
                                ("superpoint", 0.0, "superpoint must be a number > 0"),
                                ("methods", ["wk", "wk"], "more than once"),
                                ("methods", ["qreg:nope=1"], "'qreg' has no option 'nope'"),
                                ("methods", ["ransac:iterations=many"], "option iterations: expected an integer"),
                                ("dataset", "nope", "unknown dataset"),
                                ("correspondences", str(tmp_path / "none"), "existing folder")]:
        with pytest.raises(ValueError) as e:
            bench_run(BenchConfig(**{**base, field: value}))
        assert words in str(e.value)
    assert not (tmp_path / "o").exists()  # refused before anything was written


# ----------------------------------------------------------------------------- register: options
@pytest.mark.parametrize("extra, words", [
    (["-c", "c.npy", "--voxel-size", "0.05"], ["--voxel-size", "not with --correspondences"]),
    (["-c", "c.npy", "--features", "fpfh"], ["--features", "not with --correspondences"]),
    (["-c", "c.npy", "--checkpoint", "m.pt"], ["--checkpoint", "not with --correspondences"]),
    (["--voxel-size", "0.05", "--scores", "s.npy"], ["--scores", "only with --correspondences"]),
    (["--voxel-size", "0.05", "--checkpoint", "m.pt"], ["--checkpoint", "only with --features learned"]),
    (["--features", "learned"], ["--correspondences FILE", "--voxel-size"]),
    (["-c", "c.npy", "--max-keypoints", "all"], ["--max-keypoints", "not with --correspondences"]),
    (["-c", "c.npy", "-o", "same.txt", "--json", "same.txt"], ["--output and --json"]),
])
def test_register_contradicting_options_fail_before_reading(tmp_path, capsys, extra, words):
    # the clouds do not exist: the option error must come first, before any file is read
    assert main(["register", str(tmp_path / "missing_s.ply"), str(tmp_path / "missing_t.ply"), *extra]) == 2
    err = one_line_error(capsys, "qreg3d register: error", *words)
    assert "missing_s" not in err


@pytest.mark.parametrize("option", ["--json", "--output"])
def test_unwritable_outputs_fail_before_the_registration(no_work, tmp_path, capsys, option):
    target = str(tmp_path / "nodir" / "R.json")
    assert main(["register", "s.ply", "t.ply", "-c", "c.npy", option, target]) == 2
    one_line_error(capsys, option, "nodir", "does not exist")
    assert main(["register", "s.ply", "t.ply", "-c", "c.npy", option, str(tmp_path)]) == 2  # a folder
    one_line_error(capsys, option, "is a folder")


def test_output_folders_that_are_files_are_refused(no_work, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for argv in (["demo", "--out", str(f)], ["bench", "--dataset", "synthetic-objects", "--out", str(f)],
                 ["train", "--out", str(f / "sub")]):
        assert main(argv) == 2
        one_line_error(capsys, "--out", "is a file")


def test_register_writes_into_an_existing_folder(tmp_path, capsys):
    """The output checks accept what is fine: relative names in the working folder, existing folders."""
    rng = np.random.default_rng(3)
    src = rng.uniform(-1, 1, (400, 3))
    np.save(tmp_path / "s.npy", src)
    np.save(tmp_path / "c.npy", np.c_[np.arange(400), np.arange(400)])
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "s.npy"), "-c", str(tmp_path / "c.npy"),
                 "-m", "wk", "-o", str(tmp_path / "T.txt"), "--json", str(tmp_path / "R.json")]) == 0
    np.testing.assert_allclose(np.loadtxt(tmp_path / "T.txt"), np.eye(4), atol=1e-9)
    assert json.loads((tmp_path / "R.json").read_text())["method"] == "wk"


# ----------------------------------------------------------------------------- methods the CLI cannot run
def test_methods_needing_options_are_refused_up_front(no_work, capsys):
    assert required_options("lgr") == ("groups",)
    assert "lgr" in methods() and "lgr" not in qreg3d.estimators.cli_methods()
    for argv in (["register", "s", "t", "-c", "c", "-m", "lgr"], ["demo", "--method", "lgr"]):
        assert main(argv) == 2
        one_line_error(capsys, "'lgr' needs groups=", "from Python", "qreg")
    # bench gives lgr its groups (superpoint voxels), but a method spec cannot
    assert main(["bench", "--dataset", "synthetic-objects", "--methods", "q,lgr:groups=1"]) == 2
    one_line_error(capsys, "--methods", "'groups' is given by the harness per pair")
    assert main(["bench", "--dataset", "synthetic-objects", "--methods", "q,nope"]) == 2
    one_line_error(capsys, "unknown method 'nope'")
    assert main(["bench", "--dataset", "synthetic-objects", "--methods", "q,wk,q"]) == 2
    one_line_error(capsys, "--methods", "q given more than once")


def test_methods_prints_a_description_per_estimator(capsys):
    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == methods()
    for line, name in zip(lines, methods()):
        assert len(line.split()) >= 3 and describe(name) in line
    assert "Python API only: needs groups=" in next(line for line in lines if line.startswith("lgr "))


def test_an_estimator_without_a_description_falls_back_to_its_docstring(monkeypatch):
    class Toy:
        """A toy estimator.

        More text."""

    monkeypatch.setitem(ESTIMATORS, "toy", Toy())
    assert describe("toy") == "A toy estimator."


# ----------------------------------------------------------------------------- bench: settings of a run
def bench_argv(out, *extra):
    return ["bench", "--dataset", "synthetic-objects", "--methods", "wk", "--K", "300", "--limit", "1",
            "--out", str(out), *extra]


def test_bench_refuses_to_resume_under_other_settings(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(bench_argv(out)) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["inlier_ratio"] == 0.05 and saved["num_correspondences"] == 300  # given as the old --K
    assert saved["dataset"] == "synthetic-objects"
    assert not {"methods", "workers", "limit", "out", "pictures", "fresh"} & set(saved)
    run = json.loads((out / "run.json").read_text())  # the whole configuration of the run
    assert run["methods"] == ["wk"] and run["limit"] == 1 and run["protocol"] == "3dmatch-rmse"
    rec = out / "pairs" / "wk"
    stamps = {p: p.stat().st_mtime_ns for p in rec.glob("*.json")}
    capsys.readouterr()
    assert main(bench_argv(out, "--inlier-ratio", "0.2", "--threshold", "0.1")) == 2
    err = one_line_error(capsys, "inlier_ratio: 0.05 there, 0.2 now", "threshold: None there, 0.1 now",
                         "another --out", "--fresh")
    assert "dataset" not in err  # only the keys that differ
    assert {p: p.stat().st_mtime_ns for p in rec.glob("*.json")} == stamps  # nothing recomputed or mixed


def test_bench_resumes_with_more_methods_pairs_or_workers(tmp_path):
    out = tmp_path / "out"
    assert main(bench_argv(out)) == 0
    first = {p: p.stat().st_mtime_ns for p in (out / "pairs" / "wk").glob("*.json")}
    # more methods, more pairs, other workers: the same settings, so the wk record of pair 0 is reused
    assert main(bench_argv(out, "--methods", "wk,q", "--limit", "2", "--workers", "2")) == 0
    assert {p: p.stat().st_mtime_ns for p in first} == first
    assert len(list((out / "pairs" / "wk").glob("*.json"))) == 2 and len(list((out / "pairs" / "q").glob("*"))) == 2


def test_bench_fresh_starts_again_under_new_settings(tmp_path):
    out = tmp_path / "out"
    assert main(bench_argv(out)) == 0
    old = next((out / "pairs" / "wk").glob("*.json")).read_text()
    assert main(bench_argv(out, "--inlier-ratio", "0.5", "--fresh")) == 0
    assert json.loads((out / "config.json").read_text())["inlier_ratio"] == 0.5
    new = next((out / "pairs" / "wk").glob("*.json")).read_text()
    assert json.loads(new)["ir"] > json.loads(old)["ir"]  # recomputed with the new share of true matches
    assert main(bench_argv(out, "--inlier-ratio", "0.5")) == 0  # and resumable under those


def test_bench_records_without_settings_are_not_resumed(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(bench_argv(out)) == 0
    (out / "config.json").unlink()  # as an older qreg3d left it
    capsys.readouterr()
    assert main(bench_argv(out)) == 2
    one_line_error(capsys, "no config.json", "settings that made them are unknown", "--fresh")


def test_bench_settings_file_normalises_paths_and_unused_options(tmp_path, monkeypatch):
    from qreg3d.lab.bench import result_config

    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    a = BenchConfig(dataset="kitti", root="data", methods=["q"], correspondences="fpfh", num_correspondences=10,
                    inlier_ratio=0.9, match_radius=0.1)
    b = BenchConfig(dataset="kitti", root=str(tmp_path / "data"), methods=["qreg", "q"], correspondences="fpfh",
                    workers=4, limit=3)
    assert result_config(a, "kitti") == result_config(b, "kitti")  # same data; K and ratio unused with fpfh
    assert not {"num_correspondences", "inlier_ratio", "match_radius"} & set(result_config(a, "kitti"))
    assert {"feature_voxel", "use_scores"} <= set(result_config(a, "kitti"))


def test_bench_options_that_would_be_ignored_are_errors(monkeypatch, capsys):
    import qreg3d.lab.bench

    monkeypatch.setattr(qreg3d.lab.bench, "run", lambda cfg: pytest.fail("bench ran"))
    assert main(["bench", "--dataset", "3dmatch", "--correspondences", "fpfh", "--inlier-ratio", "0.1"]) == 2
    one_line_error(capsys, "--inlier-ratio: only with --correspondences gt-outliers")
    assert main(["bench", "--dataset", "3dmatch", "--feature-voxel", "0.05"]) == 2
    one_line_error(capsys, "--feature-voxel: only with --correspondences fpfh or raw")


# ----------------------------------------------------------------------------- help, version, train
@pytest.mark.parametrize("command", ["demo", "register", "bench", "train", "methods"])
def test_each_subcommand_has_its_own_usage_and_examples(capsys, command):
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: qreg3d {command} ")
    assert "examples:" in out and f"  qreg3d {command}" in out


def test_bench_options_are_the_config_fields(capsys):
    """Every BenchConfig field is a bench option with its help; the old --K is accepted but not shown."""
    import dataclasses

    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    for f in dataclasses.fields(BenchConfig):
        flag = cli.commands._flag(f)
        assert flag in out, flag
        assert f.metadata["help"].split()[0] in out
    assert "--K" not in out and "3dmatch-all" in out  # hidden alias; the dataset list


def test_hidden_aliases_reach_the_new_names(monkeypatch):
    seen = {}
    monkeypatch.setattr(cli.parser, "_register", lambda args: seen.update(k=args.neighbours) or 0)
    monkeypatch.setattr(cli.parser, "_demo", lambda args: seen.update(K=args.num_correspondences) or 0)
    assert main(["register", "s", "t", "-c", "c", "--k", "12"]) == 0 and seen["k"] == 12
    assert main(["register", "s", "t", "-c", "c"]) == 0 and seen["k"] == 50
    assert main(["demo", "--K", "700"]) == 0 and seen["K"] == 700
    assert main(["demo"]) == 0 and seen["K"] == 2000


def test_version(capsys, monkeypatch):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"qreg3d {metadata.version('qreg3d')}"

    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", not_installed)
    assert cli.version() == qreg3d.__version__


def test_train_goes_through_the_checked_parser(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    import qreg3d.lab.train

    seen = {}
    monkeypatch.setattr(qreg3d.lab.train, "train", lambda cfg, out, resume: seen.update(cfg=cfg, out=out, resume=resume))
    config = Path(__file__).resolve().parents[1] / "configs" / "matcher_base.json"
    assert main(["train", "--config", str(config), "--steps", "2", "--seed", "7",
                 "--out", str(tmp_path / "run"), "--resume"]) == 0
    assert seen["cfg"].steps == 2 and seen["cfg"].seed == 7 and seen["resume"] is True
    assert seen["cfg"].name == "matcher_base" and seen["cfg"].data.fragment_views == 8  # the file's values
    assert seen["out"] == str(tmp_path / "run")


def test_train_without_torch_names_the_extra(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "torch", None)
    for name in [m for m in sys.modules if m.startswith(("qreg3d.lab.train", "qreg3d.frontend.learned"))]:
        monkeypatch.delitem(sys.modules, name)  # imported afresh, as in a process without torch
    assert main(["train", "--out", str(tmp_path / "run")]) == 2
    one_line_error(capsys, "qreg3d train: error: needs torch")
    assert main(["train", "--help"]) == 0  # the help needs no torch


def test_train_config_keys_are_checked_by_name(tmp_path, capsys):
    pytest.importorskip("torch")
    from qreg3d.lab.train import TrainConfig, load_config

    for text, words in [('{"steps": 5, "lamda_pose": 1}', "unknown key(s) 'lamda_pose'"),
                        ('{"data": {"reel": true}}', ".data: unknown key(s) 'reel'"),
                        ('{"steps": "5"}', ".steps: expected int, got str"),
                        ('{"real_root": 3}', "unknown key(s) 'real_root'"),  # a data key at the top level
                        ('{"lr": true}', ".lr: expected float, got bool")]:
        (tmp_path / "c.json").write_text(text)
        assert main(["train", "--config", str(tmp_path / "c.json"), "--out", str(tmp_path / "run")]) == 2
        one_line_error(capsys, "qreg3d train: error", words)
    assert not (tmp_path / "run").exists()
    for path in sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.json")):  # the committed ones
        cfg = load_config(path, seed=4)
        assert isinstance(cfg, TrainConfig) and cfg.seed == 4 and cfg.name == path.stem


def test_front_end_errors_name_the_cli_options(tmp_path, capsys):
    """The library says ``voxel_size=``; the command line says ``--voxel-size``."""
    pytest.importorskip("open3d")
    from qreg3d.data.io import write_points

    pts = np.random.default_rng(0).uniform(0, 1, (3000, 3))
    write_points(tmp_path / "a.ply", pts)
    write_points(tmp_path / "b.ply", pts + 0.01)
    assert main(["register", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "--voxel-size", "0.00001"]) == 2
    err = capsys.readouterr().err
    assert "--voxel-size 1e-05 is far below" in err and "voxel_size=" not in err


def test_register_does_not_offer_file(capsys):
    """``file`` reports a pose stored with a bench pair: nothing the register command can give it."""
    assert main(["register", "a.ply", "b.ply", "-c", "m.npy", "-m", "file"]) == 2
    assert "needs transformation=" in capsys.readouterr().err
    from qreg3d.estimators import cli_methods

    assert "file" not in cli_methods() and "file" in qreg3d.methods()
