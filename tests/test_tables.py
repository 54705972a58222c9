"""The study's tables and figures (vict.report.tables, vict.report.study_figures) on synthetic metrics files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from vict.errors import VictError
from vict.report import tables
from vict.report.study_figures import stratified_figure, summary_figure, write_study_figures

SPECIMENS = ("cad_A", "cad_B")
INTERVALS = ("maxillary", "ethmoid", "complete")
SIDES = ("L", "R")
METRICS = ("dsc", "jaccard", "hd95_mm", "chamfer_mm2", "msd_mm", "rmsd_mm", "hd_mm",
           "removed_precision", "removed_recall", "removed_dsc", "removed_ml", "truly_removed_ml",
           "false_air_ml", "false_air_deep_ml", "missed_ml", "false_air_protected_ml")
N_METRICS = len(METRICS)
NULL_CASE = ("cad_B", "ethmoid", "R")  # its static pCT mask is empty: distances null
REAL = "cad_B"  # no truth: false_air_protected_ml is null for both methods


def _method(rng, offset):
    dsc = float(np.clip(rng.normal(0.88 - offset, 0.04), 0.5, 0.99))
    return {"dsc": dsc, "jaccard": dsc / (2 - dsc), "hd95_mm": float(rng.uniform(0.3, 1.5) + offset),
            "hd_mm": float(rng.uniform(2, 5)), "msd_mm": float(rng.uniform(0.05, 0.2)),
            "rmsd_mm": float(rng.uniform(0.2, 0.5)), "chamfer_mm2": float(rng.uniform(0.03, 0.2)),
            "n_pred": 1000, "n_gt": 1100}


def _resection(rng, specimen):
    """viCT and static pCT resection metrics as vict.metrics.resection_metrics gives them (null = undefined)."""
    truly, removed = float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.5, 4.0))
    both = min(truly, removed) * float(rng.uniform(0.3, 0.9))
    protected = None if specimen == REAL else float(rng.uniform(0, 0.02))
    vict = {"removed_precision": both / removed, "removed_recall": both / truly,
            "removed_dsc": 2 * both / (truly + removed), "removed_ml": removed, "truly_removed_ml": truly,
            "false_air_ml": removed - both, "false_air_deep_ml": 0.4 * (removed - both), "missed_ml": truly - both,
            "false_air_protected_ml": protected}
    static = {"removed_precision": None, "removed_recall": 0.0, "removed_dsc": 0.0, "removed_ml": 0.0,
              "truly_removed_ml": truly, "false_air_ml": 0.0, "false_air_deep_ml": 0.0, "missed_ml": truly,
              "false_air_protected_ml": None if specimen == REAL else 0.0}
    return vict, static


@pytest.fixture
def metric_files(tmp_path):
    """12 cases of metrics.json as `vict evaluate` writes them, listed in sheet order."""
    rng = np.random.default_rng(3)
    paths = []
    for s in SPECIMENS:
        for i in INTERVALS:
            for side in SIDES:
                vict, static = _method(rng, 0.0), _method(rng, 0.05)
                res_vict, res_static = _resection(rng, s)
                vict.update(res_vict)
                static.update(res_static)
                if (s, i, side) == NULL_CASE:
                    static.update(dsc=0.0, jaccard=0.0, n_pred=0,
                                  **dict.fromkeys(("hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2")))
                path = tmp_path / "metrics" / s / f"{i}_{side}.json"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps({"specimen": s, "interval": i, "side": side, **vict, "method": "viCT",
                                            "viCT": vict, "static_pCT": static, "roi_voxels": 5000}))
                paths.append(path)
    return paths


@pytest.fixture
def written(metric_files, tmp_path):
    out = tmp_path / "tables"
    tables.write_study_tables(
        metric_files, metrics=out / "metrics.csv",
        summary_paths=[out / "summary.csv", out / "summary.md", out / "summary.tex"],
        per_specimen_paths=[out / "per_specimen.csv", out / "per_specimen.md", out / "per_specimen.tex"],
        stratified_paths=[out / "stratified.csv", out / "stratified.md", out / "stratified.tex"])
    return out


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tidy_has_one_row_per_case_method_metric(metric_files):
    tidy = tables.tidy_metrics(metric_files)
    assert list(tidy.columns) == ["specimen", "interval", "side", "method", "metric", "value"]
    assert len(tidy) == 2 * 3 * 2 * 2 * N_METRICS
    assert not tidy.duplicated(["specimen", "interval", "side", "method", "metric"]).any()
    assert set(tidy["method"]) == {"viCT", "static pCT"} and set(tidy["metric"]) == set(METRICS)
    # study order: sheet, then surgery, then side
    first = tidy.drop_duplicates(["specimen", "interval", "side"])
    assert list(first["interval"][:6]) == ["maxillary", "maxillary", "ethmoid", "ethmoid", "complete", "complete"]
    assert list(first["specimen"]) == ["cad_A"] * 6 + ["cad_B"] * 6
    m = json.loads(metric_files[0].read_text())
    row = tidy[(tidy["specimen"] == "cad_A") & (tidy["interval"] == "maxillary") & (tidy["side"] == "L")
               & (tidy["method"] == "static pCT") & (tidy["metric"] == "hd95_mm")]
    assert row["value"].item() == pytest.approx(m["static_pCT"]["hd95_mm"])


def test_null_distances_are_nan_and_left_out(metric_files):
    tidy = tables.tidy_metrics(metric_files)
    case = tidy[(tidy["specimen"] == NULL_CASE[0]) & (tidy["interval"] == NULL_CASE[1])
                & (tidy["side"] == NULL_CASE[2]) & (tidy["method"] == "static pCT")].set_index("metric")["value"]
    # 5 distances, the precision of a method that removed nothing, no protected truth on a real specimen
    assert case["dsc"] == 0.0 and np.isnan(case["hd95_mm"]) and case.isna().sum() == 5 + 1 + 1
    assert np.isnan(case["removed_precision"]) and np.isnan(case["false_air_protected_ml"])
    s = tables.summary(tidy).set_index(["metric", "method"])
    assert s.loc[("hd95_mm", "static pCT"), "n"] == 11 and s.loc[("hd95_mm", "static pCT"), "n_null"] == 1
    assert s.loc[("dsc", "static pCT"), "n"] == 12 and s.loc[("hd95_mm", "viCT"), "n_null"] == 0
    defined = tidy[(tidy["metric"] == "hd95_mm") & (tidy["method"] == "static pCT")]["value"].dropna()
    assert s.loc[("hd95_mm", "static pCT"), "mean"] == pytest.approx(defined.mean())


def test_summary_matches_an_independent_computation_from_metrics_csv(written):
    rows = _csv(written / "metrics.csv")
    assert len(rows) == 12 * 2 * N_METRICS
    summary = {(r["metric"], r["method"]): r for r in _csv(written / "summary.csv")}
    assert len(summary) == 2 * N_METRICS
    for metric in METRICS:
        for method in ("viCT", "static pCT"):
            sel = [r for r in rows if r["metric"] == metric and r["method"] == method and r["value"] != ""]
            values = np.array([float(r["value"]) for r in sel])
            got = summary[(metric, method)]
            assert int(got["n"]) == len(values)
            if not len(values):  # the static pCT's removal precision: undefined in every case
                assert (metric, method) == ("removed_precision", "static pCT") and int(got["n_null"]) == 12
                assert got["mean"] == "" and int(got["n_specimens"]) == 0
                continue
            if metric == "false_air_protected_ml":  # measured on the synthetic specimen only
                assert int(got["n"]) == 6 and int(got["n_null"]) == 6 and int(got["n_specimens"]) == 1
                assert float(got["mean"]) == pytest.approx(values.mean(), rel=1e-9)
                continue
            per_spec = [np.mean([float(r["value"]) for r in sel if r["specimen"] == s]) for s in SPECIMENS]
            assert float(got["mean"]) == pytest.approx(values.mean(), rel=1e-9)
            assert float(got["sd"]) == pytest.approx(values.std(ddof=1), rel=1e-9)
            assert float(got["specimen_min"]) == pytest.approx(min(per_spec), rel=1e-9)
            assert float(got["specimen_max"]) == pytest.approx(max(per_spec), rel=1e-9)
            assert int(got["n_specimens"]) == 2
            paper = tables.PAPER.get(metric) if method == "viCT" else None
            if paper:
                assert (float(got["paper_mean"]), float(got["paper_sd"])) == paper
            else:
                assert got["paper_mean"] == "" and got["paper_sd"] == ""


def test_per_specimen_and_stratified_tables(written):
    rows = _csv(written / "metrics.csv")
    per = {(r["specimen"], r["method"], r["metric"]): r for r in _csv(written / "per_specimen.csv")}
    assert len(per) == 2 * 2 * N_METRICS
    vals = [float(r["value"]) for r in rows if r["specimen"] == "cad_B" and r["method"] == "viCT"
            and r["metric"] == "dsc"]
    assert float(per[("cad_B", "viCT", "dsc")]["mean"]) == pytest.approx(np.mean(vals))
    strat = _csv(written / "stratified.csv")
    assert len(strat) == (2 + 3) * 2 * N_METRICS
    assert [r["level"] for r in strat[::2 * N_METRICS]] == ["L", "R", "maxillary", "ethmoid", "complete"]
    got = next(r for r in strat if r["stratum"] == "interval" and r["level"] == "ethmoid"
               and r["method"] == "static pCT" and r["metric"] == "msd_mm")
    vals = [float(r["value"]) for r in rows if r["interval"] == "ethmoid" and r["method"] == "static pCT"
            and r["metric"] == "msd_mm" and r["value"] != ""]
    assert int(got["n"]) == 3 and int(got["n_null"]) == 1
    assert float(got["mean"]) == pytest.approx(np.mean(vals))
    assert float(got["sd"]) == pytest.approx(np.std(vals, ddof=1))


def test_markdown_and_latex_carry_the_paper_column_and_the_null_note(written):
    md = (written / "summary.md").read_text()
    header, rule = md.splitlines()[:2]
    assert "paper" in header and rule.count("---") == header.count("|") - 1
    assert "| DSC | viCT | 12 |" in md and "| 0.88 ± 0.05 |" in md and "| 0.69 ± 0.28 |" in md
    assert "| HD95 (mm) | static pCT | 11 (1 undefined) |" in md
    assert "HD95 (mm), Chamfer (mm²), MSD (mm), RMSD (mm), HD (mm) of the static pCT in cad_B ethmoid R (one mask" in md
    assert "removal precision of the static pCT in all 12 cases (nothing removed)" in md
    assert "false air on protected (mL) of the viCT in 6 cases (no truth" in md
    assert len([line for line in md.splitlines() if line.startswith("| ")]) == 1 + 2 * N_METRICS
    assert "| removal DSC | viCT | 12 |" in md and "| removal precision | static pCT | 0 (12 undefined) | – |" in md
    assert "| false air on protected (mL) | viCT | 6 (6 undefined) |" in md
    tex = (written / "summary.tex").read_text()
    assert r"\begin{tabular}" in tex and r"\end{tabular}" in tex and "paper" in tex
    assert r"0.88 $\pm$ 0.05" in tex and r"Chamfer (mm$^2$)" in tex and "±" not in tex
    per = (written / "per_specimen.tex").read_text()
    assert r"cad\_A" in per and "cad_A" not in per  # LaTeX specials escaped
    strat_md = (written / "stratified.md").read_text()
    assert "| interval | ethmoid | static pCT | 4 |" in strat_md and "(n=3)" in strat_md


def test_bad_metrics_files_are_refused(metric_files, tmp_path):
    with pytest.raises(VictError, match="no metrics files"):
        tables.tidy_metrics([])
    with pytest.raises(VictError, match="a second metrics file"):
        tables.tidy_metrics([metric_files[0], metric_files[0]])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"specimen": "x", "interval": "complete", "side": "L", "viCT": {}}))
    with pytest.raises(VictError, match="bad.json: no static_pCT"):
        tables.tidy_metrics([bad])
    old = json.loads(metric_files[0].read_text())
    del old["viCT"]["removed_dsc"]  # a metrics.json from before the resection metrics
    bad.write_text(json.dumps(old))
    with pytest.raises(VictError, match="viCT has no removed_dsc; rerun the evaluate rule"):
        tables.tidy_metrics([bad])
    bad.write_text(json.dumps({"specimen": "x", "interval": "pre", "side": "L", "viCT": {}, "static_pCT": {}}))
    with pytest.raises(VictError, match="interval 'pre'"):
        tables.tidy_metrics([bad])


def _bench(path, s, rss):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
                    f"{s}\t0:00:00\t{rss}\t1\t1\t1\t0\t0\t50\t{s}\n")
    return path


def test_runtime_table_from_benchmark_files(tmp_path):
    b = tmp_path / "benchmarks"
    paths = [_bench(b / "simulate/s1.tsv", 50.0, 2000)]
    for job, scale in (("s1_complete_L", 1.0), ("s1_complete_R", 2.0), ("s1_ethmoid_L", 4.0)):
        for step, s in (("frames", 2.0), ("sfm", 30.0), ("nerf", 200.0), ("fuse", 3.0)):
            if job == "s1_ethmoid_L" and step == "fuse":
                continue  # a reconstruction that never finished: no total
            paths.append(_bench(b / step / f"{job}.tsv", s * scale, 100 * scale + len(step)))
    paths += [_bench(b / "update/s1_complete.tsv", 4.0, 400), _bench(b / "update/s1_ethmoid.tsv", 6.0, "-")]
    t = tables.runtime_table(paths).set_index("step")
    total = "total per video (frames + sfm + nerf + fuse)"
    assert list(t.index) == ["simulate", "frames", "sfm", "nerf", "fuse", total, "update"]
    assert t.loc["nerf", "n_jobs"] == 3 and t.loc["nerf", "median_s"] == 400.0 and t.loc["nerf", "max_s"] == 800.0
    assert t.loc["fuse", "n_jobs"] == 2
    assert t.loc[total, "n_jobs"] == 2 and t.loc[total, "median_s"] == pytest.approx(1.5 * 235.0)
    assert t.loc[total, "max_s"] == pytest.approx(470.0) and t.loc[total, "max_rss_mb"] == 206.0
    assert t.loc["update", "median_s"] == 5.0 and t.loc["update", "max_rss_mb"] == 400.0  # "-": not measured
    assert t.loc[total, "paper"] == "< 10 min (600 s)" and t.loc["update", "paper"] == "< 2 min (120 s)"
    assert t.loc["sfm", "paper"] == "" and t.loc["nerf", "stage"] == "reconstruction"
    out = tables.write_runtime_table(paths, [tmp_path / "runtime.csv", tmp_path / "runtime.md"])
    assert len(out) == 7
    md = (tmp_path / "runtime.md").read_text()
    assert "| reconstruction | total per video (frames + sfm + nerf + fuse) | 2 | 352.5 | 470.0 | 206 |" in md
    with pytest.raises(VictError, match="no benchmark files"):
        tables.runtime_table([])


@pytest.mark.parametrize("n_cases", [1, 12])
def test_figures_are_written(metric_files, tmp_path, n_cases):
    from PIL import Image

    tidy = tables.tidy_metrics(metric_files[:n_cases])
    paths = summary_figure(tidy, [tmp_path / "summary.png", tmp_path / "summary.pdf"])
    paths += stratified_figure(tidy, [tmp_path / "stratified.png", tmp_path / "stratified.pdf"])
    assert [p.name for p in paths] == ["summary.png", "summary.pdf", "stratified.png", "stratified.pdf"]
    for png in (tmp_path / "summary.png", tmp_path / "stratified.png"):
        assert png.stat().st_size > 30_000
        with Image.open(png) as img:
            assert img.width > 500 and img.height > 700
            # not blank: a good share of non-white pixels
            assert (np.asarray(img.convert("L")) < 200).mean() > 0.01
    assert (tmp_path / "summary.pdf").read_bytes()[:4] == b"%PDF"


def test_figures_from_metrics_csv(written, tmp_path):
    write_study_figures(written / "metrics.csv", summary=[tmp_path / "a.png"], stratified=[tmp_path / "b.png"])
    assert (tmp_path / "a.png").stat().st_size > 30_000 and (tmp_path / "b.png").stat().st_size > 30_000
    with pytest.raises(VictError, match="unknown figure format"):
        summary_figure(tables.read_tidy(written / "metrics.csv"), [tmp_path / "a.jpg"])
    # 5 distances, 12 static removal precisions, 2 x 6 protected false air of the real specimen
    assert tables.read_tidy(written / "metrics.csv")["value"].isna().sum() == 5 + 12 + 12
