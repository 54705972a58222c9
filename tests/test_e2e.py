"""The test study end to end through Snakemake, in a scratch working directory.

`rule all` and the metrics of the test case, i.e. every stage: simulate, figures, frames, SfM, NeRF,
fusion, landmark placement, registration, the update and the evaluation, then the study's tables, figures
and the Snakemake report.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import REPO

METRICS = "results/metrics/tiny01/complete_L.json"


@pytest.fixture(scope="module")
def study(tmp_path_factory, snakemake_bin):
    work = tmp_path_factory.mktemp("study")
    cmd = [snakemake_bin, "-s", str(REPO / "Snakefile"), "-d", str(work), "--configfile",
           str(REPO / "config/test.yaml"), "--cores", "2"]
    res = subprocess.run([*cmd, "all", METRICS], capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return work, cmd


def test_outputs_of_every_rule(study):
    from PIL import Image

    work, _ = study
    spec = work / "results/specimens/tiny01"
    assert (spec / "pct").is_dir() and (spec / "video_complete_L.mp4").is_file()
    for name in ("ct_slices.png", "video_montage.png"):
        with Image.open(work / "results/figures/tiny01" / name) as img:
            assert img.width > 600 and img.height > 150
    assert (work / "results/benchmarks/simulate/tiny01.tsv").read_text().startswith("s\t")
    recon = work / "results/recon/tiny01/complete_L"
    frames = json.loads((recon / "frames/frames.json").read_text())
    assert frames["kept"] >= 30
    sfm = json.loads((recon / "sfm/sfm_report.json").read_text())
    assert sfm["registered"] >= 0.8 * sfm["total"]
    depth = np.load(recon / "nerf/depth.npz")
    assert depth["depth"].shape[0] == sfm["registered"] and np.isfinite(depth["depth"]).mean() > 0.5
    assert (recon / "fuse/recon.stl").stat().st_size > 10_000
    reg = json.loads((work / "results/register/tiny01/complete_L/register_report.json").read_text())
    assert reg["scale"] > 0 and np.isfinite(reg["fre_mm"])


def test_metrics_and_the_vict_series(study):
    from vict.io import read_ct

    work, _ = study
    m = json.loads((work / METRICS).read_text())
    for key in ("specimen", "interval", "side", "dsc", "jaccard", "hd95_mm", "hd_mm", "msd_mm", "rmsd_mm",
                "chamfer_mm2", "roi_voxels"):
        assert key in m
    assert 0 < m["dsc"] <= 1 and 0 < m["static_pCT"]["dsc"] <= 1 and m["roi_voxels"] > 1000
    assert m["ct_registration"]["residual_vs_truth"]["roi"]["rms_mm"] < 0.5
    pct = read_ct(work / "results/specimens/tiny01/pct")
    vict = read_ct(work / "results/update/tiny01/complete/vict")
    assert vict.hu.shape == pct.hu.shape and np.allclose(vict.origin, pct.origin)
    assert vict.meta["StudyInstanceUID"] == pct.meta["StudyInstanceUID"]
    assert vict.meta["SeriesInstanceUID"] != pct.meta["SeriesInstanceUID"]
    changed = vict.hu != pct.hu
    assert changed.any() and np.all(vict.hu[changed] == -1000)  # only tissue set to air


def test_study_tables_and_report(study):
    import pandas as pd

    work, cmd = study
    m = json.loads((work / METRICS).read_text())
    tidy = pd.read_csv(work / "results/tables/metrics.csv")
    from vict.report.tables import METRICS as TABLE_METRICS

    # one case: method x metric, the ROI metrics and the resection metrics
    assert len(tidy) == 2 * len(TABLE_METRICS) and not tidy.duplicated(["method", "metric"]).any()
    assert {"dsc", "removed_dsc", "false_air_deep_ml", "false_air_protected_ml"} <= set(tidy["metric"])
    assert set(tidy["specimen"]) == {"tiny01"} and set(tidy["interval"]) == {"complete"}
    dsc = tidy[(tidy["method"] == "viCT") & (tidy["metric"] == "dsc")]["value"].item()
    assert dsc == pytest.approx(m["viCT"]["dsc"])
    runtime = pd.read_csv(work / "results/tables/runtime.csv").set_index("step")
    assert runtime.loc["total per video (frames + sfm + nerf + fuse)", "n_jobs"] == 1
    assert (work / "results/figures/study/summary.png").stat().st_size > 30_000
    qc = pd.read_csv(work / "results/tables/recon_qc.csv")
    assert list(qc["side"]) == ["L"] and qc["nerf_rounds"].item() >= 1 and qc["tre_mean_mm"].item() >= 0
    assert "NeRF rounds converged in" in (work / "results/tables/recon_qc_summary.md").read_text()
    report = work / "report.html"
    res = subprocess.run([*cmd, "--report", str(report)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    html = report.read_text()
    assert "summary.png" in html and "stratified.png" in html and "Study" in html


@pytest.mark.skipif(shutil.which("dciodvfy") is None, reason="dciodvfy (dicom3tools) not installed")
def test_vict_series_passes_dciodvfy(study):
    work, _ = study
    # (Snakemake leaves a .snakemake_timestamp file in directory outputs)
    first = sorted((work / "results/update/tiny01/complete/vict").glob("*.dcm"))[0]
    res = subprocess.run(["dciodvfy", str(first)], capture_output=True, text=True)
    assert "Error" not in res.stdout + res.stderr, res.stdout + res.stderr


def test_provenance_records_the_config_and_versions(study):
    from vict.provenance import config_hash

    work, _ = study
    prov = json.loads((work / "results/provenance.json").read_text())
    assert prov["config_sha256"] == config_hash(prov["config"])
    assert prov["config"]["specimens"] and "torch" in prov["packages"] and "snakemake" in prov["packages"]


def test_a_new_specimen_reruns_only_its_jobs_and_the_aggregates(study):
    """A second row in the sheet: the dry run lists that specimen's jobs and the study-level ones, and
    nothing of the first specimen."""
    import re

    work, cmd = study
    sheet = (REPO / "config/specimens_test.tsv").read_text().rstrip("\n").splitlines()
    row = sheet[1].split("\t")
    row[0], row[2] = "tiny02", "8"
    (work / "specimens2.tsv").write_text("\n".join([*sheet, "\t".join(row)]) + "\n")
    res = subprocess.run([*cmd, "-n", "--config", f"specimens={work / 'specimens2.tsv'}"], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    blocks = re.split(r"\n(?=(?:local)?rule \w+:)", res.stdout)
    jobs = [(re.match(r"(?:local)?rule (\w+):", b).group(1), b) for b in blocks if re.match(r"(?:local)?rule \w+:", b)]
    assert any(rule == "nerf" for rule, _ in jobs)
    for rule, block in jobs:
        if "wildcards:" in block:
            assert "tiny02" in block and "tiny01" not in block.split("wildcards:")[1].split("\n")[0], block
        else:
            assert rule in {"all", "aggregate_metrics", "runtime_table", "case_summary", "study_figures",
                            "qc_table", "provenance"}, block


def test_rerun_has_nothing_to_do(study):
    work, cmd = study
    res = subprocess.run([*cmd, "-n", "all", METRICS], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0
    assert "Nothing to be done" in res.stdout + res.stderr


def _hashes(root):
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_killed_run_resumes_to_the_same_results_and_never_touches_inputs(study, tmp_path_factory):
    """`kill -9` of the whole run while the NeRF trains, `--unlock`, then the same command: the resumed run
    finishes with a metrics.csv identical to the uninterrupted one's (which also shows two runs from
    scratch agree, seeded on the CPU), and no stage after `simulate` changed a byte of the
    specimen's files (pCT, interval CTs, videos, landmarks, truth)."""
    import os
    import signal
    import time

    work, cmd = study
    work2 = tmp_path_factory.mktemp("killed")
    cmd2 = [*cmd[:cmd.index("-d") + 1], str(work2), *cmd[cmd.index("-d") + 2:]]
    nerf_log = work2 / "results/logs/nerf/tiny01_complete_L.log"
    proc = subprocess.Popen([*cmd2, "all", METRICS], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 900
    while not (nerf_log.exists() and "iteration" in nerf_log.read_text()):
        assert proc.poll() is None, "the run ended before the NeRF started"
        assert time.time() < deadline, "the NeRF did not start in 15 minutes"
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (work2 / METRICS).exists()
    inputs = work2 / "results/specimens/tiny01"
    before = _hashes(inputs)
    # A killed Snakemake leaves its lock; --unlock is the documented way out, then the same command.
    assert subprocess.run([*cmd2, "--unlock"], capture_output=True, timeout=300).returncode == 0
    res = subprocess.run([*cmd2, "all", METRICS], capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "nerf" in res.stdout + res.stderr  # the interrupted job ran again
    assert _hashes(inputs) == before
    assert (work2 / "results/tables/metrics.csv").read_bytes() == (work / "results/tables/metrics.csv").read_bytes()
    # nothing half-written survives: the stage folders hold their complete outputs
    nerf = "results/recon/tiny01/complete_L/nerf/depth.npz"
    assert np.array_equal(np.load(work2 / nerf)["depth_nerf"], np.load(work / nerf)["depth_nerf"])


def test_a_data_specimen_without_truth_as_a_user_brings_it(study, tmp_path_factory):
    """The test specimen laid out as real data (pCT, video, intrinsics, CT landmarks; no truth/, no interval
    CT) in a fresh working directory: the first run reconstructs and stops at the landmark template, the
    per-case summary saying so; with the landmarks saved (here: the simulated clicks of the same
    reconstruction, which the deterministic pipeline reproduces), the second run registers, checks and
    updates, and the summary has the case's registration and removed volume."""
    import pandas as pd

    work, cmd = study
    work3 = tmp_path_factory.mktemp("data_specimen")
    src, cad = work / "results/specimens/tiny01", work3 / "data/cad01"
    cad.mkdir(parents=True)
    shutil.copytree(src / "pct", cad / "pct")
    for name in ("video_complete_L.mp4", "intrinsics.json", "landmarks_ct.fcsv"):
        shutil.copy(src / name, cad / name)
    header = (REPO / "config/specimens.tsv").read_text().splitlines()[0]
    (work3 / "sheet.tsv").write_text(f"{header}\ncad01\tdata\t\t{cad}\t\tL\tcomplete\tthe test specimen as data\n")
    cmd3 = [*cmd[:cmd.index("-d") + 1], str(work3), *cmd[cmd.index("-d") + 2:], "--config",
            f"specimens={work3 / 'sheet.tsv'}"]
    res = subprocess.run(cmd3, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert f"specimen 'cad01', complete L: no {cad / 'landmarks_rec_complete_L.fcsv'}; the run stops" in res.stderr
    template = json.loads((work3 / "results/recon/cad01/complete_L/landmarks_rec_template.mrk.json").read_text())
    points = template["markups"][0]["controlPoints"]
    assert len(points) >= 3 and {p["positionStatus"] for p in points} == {"undefined"}
    assert all(p["label"].startswith("L_") for p in points)
    cases = pd.read_csv(work3 / "results/tables/cases.csv")
    assert cases.loc[0, "registration"] == "awaiting landmarks" and not (work3 / "results/update").exists()

    shutil.copy(work / "results/recon/tiny01/complete_L/landmarks_rec.fcsv", cad / "landmarks_rec_complete_L.fcsv")
    res = subprocess.run(cmd3, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "rule frames:" not in res.stdout + res.stderr and "rule register:" in res.stdout + res.stderr
    report = json.loads((work3 / "results/register/cad01/complete_L/register_report.json").read_text())
    assert report["method"] == "landmarks" and report["checks"]["cameras"]["passed"]
    same = json.loads((work / "results/register/tiny01/complete_L/rec_to_ct.json").read_text())
    np.testing.assert_allclose(report["rec_to_ct"], same["matrix"], atol=1e-9)  # same video, same registration
    assert (work3 / "results/update/cad01/complete/vict").is_dir() and not (work3 / "results/metrics").exists()
    cases = pd.read_csv(work3 / "results/tables/cases.csv")
    row = cases.iloc[0]
    assert (row.registration, row.camera) == ("landmarks", "given") and row.removed_ml > 0
    assert row.frames_registered == json.loads(
        (work / "results/recon/tiny01/complete_L/sfm/sfm_report.json").read_text())["registered"]
