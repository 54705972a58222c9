"""The per-case summary (vict.report.cases): read from what the rules wrote, with or without registration."""

from __future__ import annotations

import json
import math

import numpy as np

from vict.io import CT, write_ct_nrrd
from vict.report.cases import CASE_COLUMNS, CaseFiles, case_summary, write_case_summary


def _case(tmp_path):
    (tmp_path / "sfm").mkdir()
    (tmp_path / "sfm" / "sfm_report.json").write_text(json.dumps({"registered": 70, "total": 80, "camera": "given"}))
    (tmp_path / "fuse").mkdir()
    (tmp_path / "fuse" / "fuse_report.json").write_text(json.dumps({"faces": 1234, "valid_depth_fraction": 0.8}))
    (tmp_path / "reg").mkdir()
    (tmp_path / "reg" / "register_report.json").write_text(json.dumps({
        "method": "landmarks", "fre_mm": 0.5, "warnings": ["only 70% of the registered cameras lie in air"],
        "landmarks": {"n_landmarks": 4, "loo_tre_mean_mm": 1.5, "loo_tre_max_mm": 2.5},
        "checks": {"cameras": {"in_air_fraction": 0.7}, "surface": {"median_mm": 1.2}}}))
    upd = tmp_path / "update"
    (upd / "mrec_sides").mkdir(parents=True)
    removed = np.zeros((4, 5, 6), np.uint8)
    removed[1:3, :, :3] = 1  # 30 voxels on the L side's M_rec, 30 on R's
    removed[1:3, :, 3:] = 1
    mrec_l = np.zeros_like(removed)
    mrec_l[:, :, :3] = 1
    geo = dict(spacing=(0.5, 0.5, 2.0), origin=(0.0, 0.0, 0.0))
    write_ct_nrrd(CT(hu=removed, **geo), upd / "removed.nrrd")
    write_ct_nrrd(CT(hu=mrec_l, **geo), upd / "mrec_sides" / "mrec_L.nrrd")
    bench = {}
    for k, step in enumerate(("frames", "sfm", "nerf", "fuse", "update")):
        bench[step] = tmp_path / f"{step}.tsv"
        bench[step].write_text(f"s\th:m:s\tmax_rss\n{10.0 * (k + 1)}\t0:00:10\t100\n")
    return CaseFiles("cad01", "maxillary", "L", sfm=tmp_path / "sfm", fuse=tmp_path / "fuse", register=tmp_path / "reg",
                     update=upd, benchmarks=bench)


def test_case_row_from_the_rules_outputs(tmp_path):
    done = _case(tmp_path)
    waiting = CaseFiles("cad01", "maxillary", "R", sfm=done.sfm, fuse=done.fuse)
    table = case_summary([done, waiting])
    assert list(table.columns) == list(CASE_COLUMNS)
    row = table.iloc[0]
    assert (row.frames_registered, row.frames_total, row.camera, row.fused_faces) == (70, 80, "given", 1234)
    assert (row.registration, row.landmarks_used, row.fre_mm, row.loo_tre_max_mm) == ("landmarks", 4, 0.5, 2.5)
    assert row.cameras_in_air == 0.7 and row.surface_median_mm == 1.2
    assert row.removed_ml == 30 * 0.5 * 0.5 * 2.0 / 1000  # only the side's own M_rec counts
    assert row.recon_s == 10 + 20 + 30 + 40 and row.update_s == 50
    other = table.iloc[1]
    assert other.registration == "awaiting landmarks" and math.isnan(other.fre_mm) and math.isnan(other.removed_ml)
    write_case_summary(table, tmp_path / "cases.csv", tmp_path / "cases.md")
    md = (tmp_path / "cases.md").read_text()
    assert "| cad01 | maxillary | R | 70 | 80 | given | awaiting landmarks |" in md
    assert "- cad01 maxillary L: only 70% of the registered cameras lie in air" in md
