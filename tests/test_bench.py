"""qreg3d bench: outputs, resume, worker-count independence, Ctrl-C, method specs, lgr groups, stage times,
the shared-pairs dataset."""
import json

import pytest

import qreg3d.lab.bench as bench
from qreg3d.lab.bench import BenchConfig, benchmark, parse_method_spec, run, split_methods


def config(tmp_path, **kw):
    base = dict(dataset="synthetic-objects", root=None, methods=["q", "ransac-1k"], num_correspondences=600, limit=2,
                out=str(tmp_path / "out"), pictures=1)
    base.update(kw)
    return BenchConfig(**base)


def test_outputs_and_resume(tmp_path):
    cfg = config(tmp_path)
    summaries = run(cfg)
    out = tmp_path / "out"
    assert set(summaries) == {"q", "ransac-1k"} and summaries["q"]["n_pairs"] == 2
    table = (out / "table.md").read_text()
    assert "| q |" in table and "RR %" in table and "protocol: 3dmatch-rmse" in table
    assert (out / "table.csv").read_text().startswith("method,RR %")
    recs = sorted((out / "pairs" / "q").glob("*.json"))
    assert len(recs) == 2
    rec = json.loads(recs[0].read_text())
    assert {"rre", "rte", "rmse", "success", "time", "ir", "transformation"} <= set(rec)
    assert (out / "cdf.png").stat().st_size > 5000
    assert len(list((out / "pictures").glob("*.png"))) == 2  # 1 pair x 2 methods
    stamps = {p: p.stat().st_mtime_ns for p in recs}
    again = run(cfg)  # resumes: nothing recomputed, same summary
    assert {p: p.stat().st_mtime_ns for p in recs} == stamps
    assert again["q"]["rr"] == summaries["q"]["rr"]


def test_results_do_not_depend_on_worker_count(tmp_path):
    a = run(config(tmp_path / "a", methods=["q"], workers=1))
    b = run(config(tmp_path / "b", methods=["q"], workers=2))
    ra = sorted((tmp_path / "a" / "out" / "pairs" / "q").glob("*.json"))
    rb = sorted((tmp_path / "b" / "out" / "pairs" / "q").glob("*.json"))
    for x, y in zip(ra, rb):
        assert json.loads(x.read_text())["transformation"] == json.loads(y.read_text())["transformation"]
    assert a["q"]["rr"] == b["q"]["rr"]


def test_ctrl_c_keeps_what_is_done(tmp_path, monkeypatch):
    real = bench.run_pair
    calls = []

    def interrupt_second(cfg, protocol, pair, index):
        calls.append(index)
        if index == 1:
            raise KeyboardInterrupt
        return real(cfg, protocol, pair, index)

    monkeypatch.setattr(bench.loop, "run_pair", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        run(config(tmp_path, methods=["q"]))
    assert "| q |" in (tmp_path / "out" / "table.md").read_text()  # table of the one finished pair
    assert len(list((tmp_path / "out" / "pairs" / "q").glob("*.json"))) == 1


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown dataset"):
        run(config(tmp_path, dataset="nope"))
    with pytest.raises(ValueError, match="unknown protocol"):
        run(config(tmp_path, protocol="nope"))
    with pytest.raises(ValueError, match="unknown method"):
        run(config(tmp_path, methods=["nope"]))


def test_real_3dmatch_with_info_protocol(tmp_path, shared_data):
    cfg = config(tmp_path, dataset="3dmatch", root=str(shared_data / "3dmatch"), methods=["qreg"], limit=2,
                 num_correspondences=2000)
    s = run(cfg)["qreg"]
    assert s["protocol"] == "3dmatch-info" and s["rr"] == 100.0


def test_missing_root_is_named(tmp_path):
    with pytest.raises(ValueError, match="no such folder"):
        run(config(tmp_path, dataset="kitti", root=str(tmp_path / "nope")))


def test_method_specs_are_parsed_by_the_options_types():
    s = parse_method_spec("open3d-ransac:iterations=1000,confidence=0.99")
    assert (s.label, s.name, s.options) == ("open3d-ransac:iterations=1000,confidence=0.99", "open3d-ransac",
                                            {"iterations": 1000, "confidence": 0.99})
    assert type(s.options["iterations"]) is int and type(s.options["confidence"]) is float
    assert parse_method_spec("ransac:use_scores=false").options == {"use_scores": False}
    assert parse_method_spec("qreg:lo_threshold_multiplier=3").options == {"lo_threshold_multiplier": 3.0}
    assert split_methods("qreg,ransac:iterations=10,use_scores=0,q") == ["qreg", "ransac:iterations=10,use_scores=0",
                                                                       "q"]
    assert split_methods("qreg; q ;") == ["qreg", "q"]
    for bad, words in [("qreg:nope=1", "has no option 'nope'"), ("ransac:iterations=1.5", "expected an integer"),
                       ("ransac:iterations", "expected key=value"), ("ransac:use_scores=maybe", "true or false"),
                       ("ransac:iterations=1,iterations=2", "given twice"), ("nope", "unknown method"),
                       ("lgr:groups=3", "given by the harness per pair")]:
        with pytest.raises(ValueError, match=words):
            parse_method_spec(bad)


def test_spec_labels_options_lgr_and_stage_table(tmp_path):
    """A spec's options reach the estimator (its records differ from the default's), the label names the
    table row and the record folder, lgr runs on superpoint groups, stages.md has each method's stages."""
    cfg = config(tmp_path, methods=["ransac", "ransac:iterations=20", "lgr"], limit=1)
    res = benchmark(cfg)
    out = tmp_path / "out"
    assert list(res.summaries) == ["ransac", "ransac:iterations=20", "lgr"]
    assert "| ransac:iterations=20 |" in (out / "table.md").read_text()
    few = json.loads(next((out / "pairs" / "ransac_iterations_20").glob("*.json")).read_text())
    many = res.records["ransac"][0]
    assert few["method"] == "ransac:iterations=20" and few["transformation"] != many["transformation"]
    lgr = res.records["lgr"][0]
    assert lgr["error"] == "" and "hypotheses" in lgr["timings"]
    stages = (out / "stages.md").read_text()
    assert "| ransac | ransac |" in stages and "| lgr | refinement |" in stages
    assert json.loads((out / "run.json").read_text())["methods"] == cfg.methods


def test_real_pairs_dataset_matches_the_real_pairs_rules(tmp_path, shared_data):
    """3dmatch-all: the pairs of pairs.csv in order, 2.5 cm clouds, GT matches within 2.5 cm, 7.5 cm threshold,
    protocol 3dmatch-rmse (RR: GT-correspondence RMSE < 0.2 m)."""
    cfg = config(tmp_path, dataset="3dmatch-all", root=str(shared_data / "3dmatch"), methods=["q"], limit=1,
                 num_correspondences=1000, pictures=0)
    res = benchmark(cfg, echo=False)
    rec = res.records["q"][0]
    assert res.protocol == "3dmatch-rmse" and res.pairs == ["7-scenes-redkitchen/0-4"]
    assert rec["success"] and rec["num_correspondences"] == 1000 and rec["ir"] >= 0.05
    saved = json.loads((tmp_path / "out" / "run.json").read_text())
    assert saved["dataset_defaults"] == {"threshold": 0.075, "match_radius": 0.025}  # what stood in for None


def test_raw_mode_runs_each_methods_whole_pipeline(tmp_path, capsys):
    """--correspondences raw: qreg through register_clouds (FPFH front end), KISS-Matcher through its own end-to-end
    estimate; the same record format, no inlier ratio (there are no common matches to measure it on).  qreg, the
    default method: q (no local optimisation) misses this room at the 5000-keypoint cap (RMSE 0.32 m; it registers
    5 of the 6 first rooms at that cap, qreg 6 of 6: benchmarks/results_keypoint_cap.md)."""
    pytest.importorskip("open3d", reason="FPFH needs the open3d extra")
    pytest.importorskip("kiss_matcher", reason="kiss-matcher extra not installed: pip install 'qreg3d[kiss]'")
    from qreg3d.cli import main

    cfg = config(tmp_path, dataset="synthetic-indoor", correspondences="raw", methods=["qreg", "kiss-matcher"],
                 limit=1, pictures=0)
    res = benchmark(cfg, echo=False)
    q, kiss = res.records["qreg"][0], res.records["kiss-matcher"][0]
    assert q["ir"] is None and q["num_correspondences"] > 0 and "features" in q["timings"]
    assert {"features", "matching", "pruning", "solver"} <= set(kiss["timings"])  # KISS-Matcher's own stages
    assert q["success"], q  # an easy synthetic pair
    assert "correspondences: raw" in (tmp_path / "out" / "table.md").read_text()
    capsys.readouterr()
    assert main(["bench", "--dataset", "synthetic-indoor", "--correspondences", "raw", "--inlier-ratio", "0.1"]) == 2
    assert "--inlier-ratio: only with --correspondences gt-outliers" in capsys.readouterr().err


def test_standalone_pictures_carry_the_report_titles_and_thresholds(tmp_path, monkeypatch):
    """cdf.png has the protocol's success thresholds and each picture the RRE / RTE / success title of report.html."""
    pytest.importorskip("matplotlib")
    import qreg3d.lab.viz as viz
    from qreg3d.lab.report import picture_title, thresholds

    seen = {"cdf": [], "titles": []}
    real_cdfs, real_pictures = viz.save_cdfs, viz.save_before_after

    def cdfs(path, records, *a, **kw):
        if str(path).endswith("cdf.png"):
            seen["cdf"].append(kw.get("thresholds"))
        return real_cdfs(path, records, *a, **kw)

    def pictures(path, source, target, T, title="", *a, **kw):
        seen["titles"].append(title)
        return real_pictures(path, source, target, T, title, *a, **kw)

    monkeypatch.setattr(viz, "save_cdfs", cdfs)
    monkeypatch.setattr(viz, "save_before_after", pictures)
    run(config(tmp_path, methods=["q"], limit=1))
    assert seen["cdf"] == [thresholds("3dmatch-rmse")] and seen["cdf"][0]
    rec = json.loads(next((tmp_path / "out" / "pairs" / "q").glob("*.json")).read_text())
    assert seen["titles"] == [picture_title(rec)] and "RRE" in seen["titles"][0]
