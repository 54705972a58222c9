"""The workflow's DAG from dry runs: job counts per rule follow the config and the sheet."""

from __future__ import annotations

import re
import subprocess
import tempfile
from pathlib import Path

import pytest

from conftest import REPO


def dry_run(snakemake_bin, *args: str) -> subprocess.CompletedProcess:
    """A dry run in an empty working directory, so results/ of the checkout don't change the DAG."""
    with tempfile.TemporaryDirectory() as work:
        return subprocess.run([snakemake_bin, "-s", str(REPO / "Snakefile"), "-d", work, "-n", "--nolock",
                               "--cores", "1", "--configfile", str(REPO / "config/config.yaml"), *args],
                              cwd=REPO, capture_output=True, text=True, timeout=120)


def job_counts(stdout: str) -> dict[str, int]:
    """The dry run's 'Job stats' table as {rule: count}."""
    block = stdout.split("Job stats:")[1].split("Reasons:")[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)\s*$", block, re.M)}


def test_default_study_dag_lists_every_specimen(snakemake_bin):
    res = dry_run(snakemake_bin)
    assert res.returncode == 0, res.stderr
    counts = job_counts(res.stdout)
    assert counts["simulate"] == 4
    assert counts["specimen_figures"] == 4
    # 4 specimens x 3 intervals x 2 sides, the paper's design
    for rule in ("frames", "sfm", "nerf", "fuse", "place_landmarks", "register", "evaluate"):
        assert counts[rule] == 24, rule
    assert counts["update"] == 12  # one viCT per specimen and interval, both sides combined
    assert counts["all"] == 1


def test_test_config_dag_is_one_tiny_specimen(snakemake_bin):
    res = dry_run(snakemake_bin, "--configfile", str(REPO / "config/test.yaml"))
    assert res.returncode == 0, res.stderr
    counts = job_counts(res.stdout)
    assert counts["simulate"] == 1 and counts["specimen_figures"] == 1
    for rule in ("frames", "sfm", "nerf", "fuse", "place_landmarks", "register", "update", "evaluate"):
        assert counts[rule] == 1, rule


def test_a_sheet_row_adds_that_specimens_jobs(snakemake_bin, tmp_path):
    sheet = (REPO / "config/specimens.tsv").read_text().rstrip("\n")
    sheet += "\nsynth05\tsynthetic\t5\t\tdefault\t\t\ta fifth synthetic head\n"
    (tmp_path / "specimens.tsv").write_text(sheet)
    res = dry_run(snakemake_bin, "--config", f"specimens={tmp_path / 'specimens.tsv'}")
    assert res.returncode == 0, res.stderr
    counts = job_counts(res.stdout)
    assert counts["simulate"] == 5 and counts["specimen_figures"] == 5
    assert counts["frames"] == counts["sfm"] == counts["evaluate"] == 30 and counts["update"] == 15
    assert "synth05" in res.stdout


@pytest.mark.parametrize(
    ("override", "named"),
    [
        (["simulate={'presett': 'tiny'}"], "presett"),
        (["sides=['X']"], "sides"),
        (["figures={'montage_frames': 'many'}"], "figures.montage_frames"),
        (["specimens=config/missing.tsv"], "config/missing.tsv"),
    ],
)
def test_broken_config_names_the_key(snakemake_bin, override, named):
    res = dry_run(snakemake_bin, "--config", *override)
    assert res.returncode != 0
    lines = [line for line in (res.stdout + res.stderr).splitlines() if line.startswith("vict: error:")]
    assert len(lines) == 1 and named in lines[0], res.stderr


@pytest.mark.parametrize(
    ("row", "named"),
    [
        ("cad01\tdata\t\tdata/no_such_cadaver\t\t\t\t", "data/no_such_cadaver"),
        ("synth09\tsynthetic\tnine\t\t\t\t\t", "seed"),
        ("synth09\tsimulated\t9\t\t\t\t\t", "source"),
        ("synth09\tsynthetic\t9\t\t\tLR\t\t", "sides"),
    ],
)
def test_broken_sheet_names_the_cell(snakemake_bin, tmp_path, row, named):
    header = (REPO / "config/specimens.tsv").read_text().splitlines()[0]
    (tmp_path / "sheet.tsv").write_text(f"{header}\n{row}\n")
    res = dry_run(snakemake_bin, "--config", f"specimens={tmp_path / 'sheet.tsv'}")
    assert res.returncode != 0
    lines = [line for line in (res.stdout + res.stderr).splitlines() if line.startswith("vict: error:")]
    assert len(lines) == 1 and named in lines[0], res.stderr


def test_real_specimen_with_its_files_joins_the_dag(snakemake_bin, tmp_path):
    root = tmp_path / "cad01"
    (root / "pct").mkdir(parents=True)
    (root / "landmarks_ct.fcsv").write_text("# Markups fiducial file version = 5.6\n")
    for side in "LR":
        (root / f"video_maxillary_{side}.mp4").write_bytes(b"")
    header = (REPO / "config/specimens.tsv").read_text().splitlines()[0]
    (tmp_path / "sheet.tsv").write_text(f"{header}\ncad01\tdata\t\t{root}\t\t\tmaxillary\t\n")
    res = dry_run(snakemake_bin, "--config", f"specimens={tmp_path / 'sheet.tsv'}")
    assert res.returncode == 0, res.stderr
    counts = job_counts(res.stdout)
    assert "simulate" not in counts and counts["specimen_figures"] == 1
    assert counts["frames"] == counts["sfm"] == counts["register"] == 2  # maxillary only, both sides
    # no interval CT: the viCT is the target, nothing to evaluate; no simulated landmark placement
    assert counts["update"] == 1 and "evaluate" not in counts and "place_landmarks" not in counts
    # No intrinsics.json: allowed, with a warning that SfM will estimate the camera.
    assert f"no {root / 'intrinsics.json'}; SfM will estimate one camera" in res.stdout + res.stderr
    # A wrong key stops the dry run, naming the file and the key.
    (root / "intrinsics.json").write_text('{"f_x": 1, "fy": 1, "cx": 1, "cy": 1, "width": 2, "height": 2}')
    res = dry_run(snakemake_bin, "--config", f"specimens={tmp_path / 'sheet.tsv'}")
    assert res.returncode != 0
    assert f"{root / 'intrinsics.json'}: intrinsics lack fx (it has unknown key(s) f_x)" in res.stdout + res.stderr
    (root / "intrinsics.json").unlink()
    # Without the video of one listed side, the run stops before any job and names the file.
    (root / "video_maxillary_R.mp4").unlink()
    res = dry_run(snakemake_bin, "--config", f"specimens={tmp_path / 'sheet.tsv'}")
    assert res.returncode != 0 and "video_maxillary_R.mp4" in res.stdout + res.stderr


def test_conda_env_mirrors_requirements():
    def pins(text):
        return {line.strip().lstrip("- ").lower() for line in text.splitlines()
                if "==" in line and not line.strip().startswith("#")}

    req = {p for p in pins((REPO / "requirements.txt").read_text()) if not p.startswith("snakemake")}
    env = pins((REPO / "envs/vict.yaml").read_text())
    assert req == env
