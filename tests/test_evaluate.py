"""Evaluation in the side's ROI (vict.evaluate) on a hand-built case with anisotropic voxels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from vict.errors import VictError
from vict.evaluate import evaluate_case, evaluate_files, roi_mask
from vict.io import CT, write_ct_nrrd
from vict.metrics import compare_masks

SPACING_XYZ = (0.5, 0.5, 2.0)
SPACING_ZYX = SPACING_XYZ[::-1]
SHAPE = (12, 40, 44)


def _ct(hu: np.ndarray) -> CT:
    return CT(hu=hu.astype(np.float32), spacing=SPACING_XYZ, origin=(-10.0, 5.0, 3.0), direction=np.eye(3))


@pytest.fixture(scope="module")
def case():
    pct = np.full(SHAPE, 40.0)
    pct[:, :, :3] = -1000.0  # air outside the specimen, far from the ROI
    gt = pct.copy()
    gt[4:8, 10:25, 12:30] = -1000.0  # the true cavity
    vict = pct.copy()
    vict[4:8, 11:25, 14:31] = -1000.0  # the update's cavity: slightly off
    m_rec = (vict < -300) & (pct > -300)  # what the update removed
    return _ct(pct), _ct(gt), _ct(vict), m_rec


def test_roi_margin_is_an_ellipsoid_in_mm():
    m = np.zeros(SHAPE, bool)
    m[6, 20, 22] = True
    roi, box = roi_mask(m, SPACING_ZYX, 3.0)
    full = np.zeros(SHAPE, bool)
    full[box] = roi
    # 3 mm is 6 voxels in x and y (0.5 mm) but only 1 slice in z (2 mm)
    assert np.flatnonzero(full[6, 20]).tolist() == list(range(16, 29))
    assert np.flatnonzero(full[:, 20, 22]).tolist() == [5, 6, 7]
    expected = ndimage.distance_transform_edt(~m, sampling=SPACING_ZYX) <= 3.0
    assert np.array_equal(full, expected)


def test_metrics_match_compare_masks_on_the_roi(case):
    pct, gt, vict, m_rec = case
    res = evaluate_case(vict, gt, m_rec, pct=pct, roi_margin_mm=3.0)
    roi = ndimage.distance_transform_edt(~m_rec, sampling=SPACING_ZYX) <= 3.0
    assert res["roi_voxels"] == int(roi.sum())
    ref = compare_masks((vict.hu <= -300) & roi, (gt.hu <= -300) & roi, SPACING_ZYX)
    for key in ("dsc", "jaccard", "hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2"):
        assert res["viCT"][key] == pytest.approx(ref[key], rel=1e-12)
    a, b = 4 * 14 * 17, 4 * 15 * 18
    inter = 4 * 14 * 16
    assert res["viCT"]["dsc"] == pytest.approx(2 * inter / (a + b))
    static = res["static_pCT"]
    assert static["dsc"] == 0.0 and static["hd95_mm"] == float("inf")


def test_a_tighter_margin_excludes_the_far_cavity_wall(case):
    pct, gt, vict, m_rec = case
    wide = evaluate_case(vict, gt, m_rec, roi_margin_mm=3.0)
    narrow = evaluate_case(vict, gt, m_rec, roi_margin_mm=0.0)
    assert narrow["roi_voxels"] == int(m_rec.sum()) < wide["roi_voxels"]
    # gt cavity columns 12-13 lie outside M_rec: counted only with the margin
    assert narrow["viCT"]["n_gt"] == 4 * 14 * 16 < wide["viCT"]["n_gt"] == 4 * 15 * 18


def test_grid_mismatch_and_empty_mrec_are_refused(case):
    pct, gt, vict, m_rec = case
    shifted = CT(hu=gt.hu, spacing=SPACING_XYZ, origin=(0.0, 0.0, 0.0), direction=np.eye(3))
    with pytest.raises(VictError, match="not on the viCT's grid"):
        evaluate_case(vict, shifted, m_rec)
    with pytest.raises(VictError, match="M_rec is empty"):
        evaluate_case(vict, gt, np.zeros(SHAPE, bool))


def test_evaluate_files_writes_the_contract(case, tmp_path):
    pct, gt, vict, m_rec = case
    paths = {name: tmp_path / f"{name}.nrrd" for name in ("pct", "gt", "vict", "mrec")}
    for name, ct in (("pct", pct), ("gt", gt), ("vict", vict)):
        write_ct_nrrd(ct, paths[name])
    write_ct_nrrd(m_rec, paths["mrec"], like=pct)
    truth = tmp_path / "rescan.json"
    truth.write_text(json.dumps({"T_scan_from_world": np.eye(4).tolist()}))
    out = tmp_path / "metrics.json"
    record = evaluate_files(paths["vict"], paths["gt"], paths["pct"], paths["mrec"], out, specimen="s1",
                            interval="ethmoid", side="L", rescan_truth_json=truth, register=False)
    on_disk = json.loads(out.read_text())
    assert on_disk == record
    assert (on_disk["specimen"], on_disk["interval"], on_disk["side"]) == ("s1", "ethmoid", "L")
    for key in ("dsc", "jaccard", "hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2"):
        assert on_disk[key] == on_disk["viCT"][key]
    direct = evaluate_case(vict, gt, m_rec, pct=pct)
    assert on_disk["dsc"] == pytest.approx(direct["viCT"]["dsc"])
    assert on_disk["roi_voxels"] == direct["roi_voxels"] and on_disk["roi_voxels_outside_fov"] == 0
    assert on_disk["static_pCT"]["dsc"] == 0.0 and on_disk["static_pCT"]["hd95_mm"] is None
    assert on_disk["ct_registration"]["residual_vs_truth"]["volume"]["rms_mm"] == 0.0


def test_evaluate_files_registers_a_displaced_interval_ct(tmp_path):
    from vict.simulate.phantom import make_phantom

    ph = make_phantom(0, spacing_mm=1.0)
    T_true = ph.rescan_offset("complete")
    grid = CT(hu=ph.ct_hu("pre"), spacing=(1.0, 1.0, 1.0), origin=tuple(ph.origin_lps), direction=np.eye(3))
    write_ct_nrrd(grid, tmp_path / "pct.nrrd")
    write_ct_nrrd(grid.with_values(ph.ct_hu("complete", T_scan_from_world=T_true)), tmp_path / "gt.nrrd")
    write_ct_nrrd(grid.with_values(ph.ct_hu("complete")), tmp_path / "vict.nrrd")  # a perfect update
    write_ct_nrrd(ph.resection_mask("complete", "L"), tmp_path / "mrec.nrrd", like=grid)
    (tmp_path / "rescan.json").write_text(json.dumps({"T_scan_from_world": T_true.tolist()}))
    rec = evaluate_files(tmp_path / "vict.nrrd", tmp_path / "gt.nrrd", tmp_path / "pct.nrrd", tmp_path / "mrec.nrrd",
                         tmp_path / "metrics.json", specimen="p0", interval="complete", side="L",
                         rescan_truth_json=tmp_path / "rescan.json")
    assert rec["ct_registration"]["residual_vs_truth"]["roi"]["rms_mm"] < 0.3
    assert np.allclose(rec["ct_registration"]["T_interval_from_pct"], T_true, atol=0.05)
    assert rec["dsc"] > 0.95 and rec["hd95_mm"] <= 1.0  # only interpolation and noise differ
    assert rec["static_pCT"]["dsc"] < rec["dsc"] - 0.05  # the resection is missing from the pCT
