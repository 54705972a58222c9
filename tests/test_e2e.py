"""The test study end to end through Snakemake, in a scratch working directory."""

from __future__ import annotations

import json
import subprocess

import pytest

from conftest import REPO


@pytest.fixture(scope="module")
def study(tmp_path_factory, snakemake_bin):
    work = tmp_path_factory.mktemp("study")
    cmd = [snakemake_bin, "-s", str(REPO / "Snakefile"), "-d", str(work), "--configfile",
           str(REPO / "config/test.yaml"), "--cores", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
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
    assert (work / "results/logs/simulate/tiny01.log").is_file()


def test_rerun_has_nothing_to_do(study):
    work, cmd = study
    res = subprocess.run([*cmd, "-n"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0
    assert "Nothing to be done" in res.stdout + res.stderr
