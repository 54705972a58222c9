"""The workflow's DAG from dry runs: job counts per rule follow the config and the sheet."""

from __future__ import annotations

import re
import subprocess
import tempfile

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
    assert counts["register_interval_ct"] == 12  # once per interval CT, read by both sides' evaluation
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


def _tiny_series(folder, description="CT"):
    """A 4-slice DICOM series; returns its SeriesInstanceUID."""
    import numpy as np
    import pydicom

    from vict.io import CT, write_ct_dicom

    write_ct_dicom(CT(hu=np.zeros((4, 6, 6), np.int16), spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)),
                   folder, description=description)
    return str(pydicom.dcmread(sorted(folder.iterdir())[0]).SeriesInstanceUID)


def _data_specimen(tmp_path, *, landmarks=("L", "R"), intervals=("maxillary",)):
    """A data specimen folder with a one-series pCT, CT landmarks, videos and landmarks_rec files."""
    root = tmp_path / "cad01"
    _tiny_series(root / "pct")
    (root / "landmarks_ct.fcsv").write_text("# Markups fiducial file version = 5.6\n")
    for interval in intervals:
        for side in "LR":
            (root / f"video_{interval}_{side}.mp4").write_bytes(b"")
            if side in landmarks:
                (root / f"landmarks_rec_{interval}_{side}.fcsv").write_text("# Markups fiducial file version = 5.6\n")
    return root


def _sheet(tmp_path, root, intervals="maxillary", extra_columns=None):
    header = (REPO / "config/specimens.tsv").read_text().splitlines()[0]
    row = f"cad01\tdata\t\t{root}\t\t\t{intervals}\t"
    for name, value in (extra_columns or {}).items():
        header, row = f"{header}\t{name}", f"{row}\t{value}"
    (tmp_path / "sheet.tsv").write_text(f"{header}\n{row}\n")
    return f"specimens={tmp_path / 'sheet.tsv'}"


def test_real_specimen_with_its_files_joins_the_dag(snakemake_bin, tmp_path):
    root = _data_specimen(tmp_path)
    _sheet(tmp_path, root)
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


def test_missing_landmarks_warn_per_case_and_stop_after_the_reconstruction(snakemake_bin, tmp_path):
    root = _data_specimen(tmp_path, landmarks=("L",), intervals=("maxillary", "ethmoid"))
    res = dry_run(snakemake_bin, "--config", _sheet(tmp_path, root, intervals="maxillary,ethmoid"))
    assert res.returncode == 0, res.stderr
    out = res.stdout + res.stderr
    for interval in ("maxillary", "ethmoid"):
        missing = root / f"landmarks_rec_{interval}_R.fcsv"
        assert (f"specimen 'cad01', {interval} R: no {missing}; the run stops this case after its reconstruction "
                f"and writes results/recon/cad01/{interval}_R/landmarks_rec_template.mrk.json: place its points "
                f"on fuse/recon.stl in 3D Slicer and save them as {missing} (data/README.md), then run again; "
                "or set `register: automatic: true`") in out
    assert "maxillary L: no" not in out  # that case has its file
    counts = job_counts(res.stdout)
    # every side is reconstructed; R gets a template, L is registered; no update waits on a missing side
    assert counts["fuse"] == 4 and counts["landmarks_template"] == 2 and counts["register"] == 2
    assert "update" not in counts and "evaluate" not in counts

    config = (REPO / "config/config.yaml").read_text()
    assert "\n  automatic: false\n" in config
    (tmp_path / "automatic.yaml").write_text(config.replace("\n  automatic: false\n", "\n  automatic: true\n"))
    res = dry_run(snakemake_bin, "--configfile", str(tmp_path / "automatic.yaml"),
                  "--config", _sheet(tmp_path, root, intervals="maxillary,ethmoid"))
    assert res.returncode == 0, res.stderr
    assert (f"specimen 'cad01', maxillary R: no {root / 'landmarks_rec_maxillary_R.fcsv'}; registering it "
            "without landmarks (register: automatic is true)") in res.stdout + res.stderr
    counts = job_counts(res.stdout)
    assert counts["register"] == 4 and counts["update"] == 2 and "landmarks_template" not in counts


def test_a_ct_folder_with_several_series_needs_the_sheet_to_name_one(snakemake_bin, tmp_path):
    root = _data_specimen(tmp_path)
    first = _tiny_series(root / "pct" / "a", "bone")  # the folder's own series moves aside: two subfolders
    for f in (root / "pct").glob("*.dcm"):
        f.unlink()
    second = _tiny_series(root / "pct" / "b", "soft tissue")
    res = dry_run(snakemake_bin, "--config", _sheet(tmp_path, root))
    assert res.returncode != 0
    out = res.stdout + res.stderr
    assert f"{root / 'pct'} holds 2 DICOM series: " in out and f"{first} (bone, 4 slices)" in out
    assert f"{second} (soft tissue, 4 slices)" in out and "Name the one to use in the sheet's `pct_series` column" in out

    res = dry_run(snakemake_bin, "--config", _sheet(tmp_path, root, extra_columns={"pct_series": second}))
    assert res.returncode == 0, res.stderr
    res = dry_run(snakemake_bin, "--config", _sheet(tmp_path, root, extra_columns={"pct_series": "1.2.3"}))
    assert res.returncode != 0
    assert "`pct_series` names series 1.2.3, which" in res.stdout + res.stderr
