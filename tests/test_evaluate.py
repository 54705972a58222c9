"""Evaluation in the side's ROI (vict.evaluate) on a hand-built case with anisotropic voxels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from vict.errors import VictError
from vict.evaluate import evaluate_case, evaluate_files, roi_mask, side_region
from vict.io import CT, write_ct_nrrd
from vict.metrics import RESECTION_KEYS, compare_masks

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
    # resection metrics over the L half (columns 22..43, see test_resection_metrics_of_one_side)
    for key in RESECTION_KEYS:
        assert key in on_disk["viCT"] and key in on_disk["static_pCT"]
        assert on_disk[key] == on_disk["viCT"][key]
    assert on_disk["removed_precision"] == pytest.approx(448 / 504)
    assert on_disk["false_air_protected_ml"] is None  # no truth folder: not measured
    assert on_disk["static_pCT"]["removed_precision"] is None and on_disk["static_pCT"]["removed_dsc"] == 0.0
    assert on_disk["static_pCT"]["missed_ml"] == pytest.approx(on_disk["truly_removed_ml"])
    assert on_disk["resection_region"]["midline_x_lps"] == pytest.approx(0.75)


def test_resection_metrics_of_one_side(case):
    pct, gt, vict, m_rec = case
    # grid centre x = -10 + 0.5 * 21.5 = 0.75 mm: L holds columns 22..43, R columns 0..21
    left, midline = side_region(pct, "L")
    assert midline == pytest.approx(0.75)
    assert left[0, 0, 22] and not left[0, 0, 21] and (side_region(pct, "R")[0] == ~left).all()
    ml = 0.5 * 0.5 * 2.0 / 1000  # mL per voxel
    r = evaluate_case(vict, gt, m_rec, pct=pct, side="L")["viCT"]
    # truly removed in L: z 4..7, y 10..24, x 22..29 = 480; viCT removed: y 11..24, x 22..30 = 504; both 448
    assert r["truly_removed_ml"] == pytest.approx(480 * ml) and r["removed_ml"] == pytest.approx(504 * ml)
    assert r["removed_precision"] == pytest.approx(448 / 504) and r["removed_recall"] == pytest.approx(448 / 480)
    assert r["removed_dsc"] == pytest.approx(2 * 448 / (480 + 504))
    assert r["false_air_ml"] == pytest.approx(4 * 14 * 1 * ml)  # column 30, next to the true cavity ...
    assert r["false_air_deep_ml"] == 0.0                       # ... so 0.5 mm deep: not deeper than 0.5 mm
    assert r["missed_ml"] == pytest.approx(4 * 1 * 8 * ml)      # row y = 10
    whole = evaluate_case(vict, gt, m_rec, pct=pct)["viCT"]    # no side: both halves
    assert whole["truly_removed_ml"] == pytest.approx(4 * 15 * 18 * ml)
    assert whole["removed_precision"] == pytest.approx(4 * 14 * 16 / (4 * 14 * 17))
    protected = np.zeros(SHAPE, bool)
    protected[4:8, 11:14, 30] = True                           # a wall the viCT carved: 12 voxels
    protected[4:8, 11:14, 35] = True                           # and one it kept
    r = evaluate_case(vict, gt, m_rec, pct=pct, side="L", protected=protected)
    assert r["viCT"]["false_air_protected_ml"] == pytest.approx(12 * ml)
    assert r["static_pCT"]["false_air_protected_ml"] == 0.0
    assert np.isnan(evaluate_case(vict, gt, m_rec, pct=pct, side="R")["viCT"]["false_air_protected_ml"])


def test_evaluate_files_reads_the_protected_structures_of_the_truth_folder(case, tmp_path):
    pct, gt, vict, m_rec = case
    paths = {name: tmp_path / f"{name}.nrrd" for name in ("pct", "gt", "vict", "mrec")}
    for name, ct in (("pct", pct), ("gt", gt), ("vict", vict)):
        write_ct_nrrd(ct, paths[name])
    write_ct_nrrd(m_rec, paths["mrec"], like=pct)
    labels = np.zeros(SHAPE, np.uint8)
    labels[4:8, 11:14, 30] = 1
    (tmp_path / "truth").mkdir()
    write_ct_nrrd(labels, tmp_path / "truth" / "protected.nrrd", like=pct)
    rec = evaluate_files(paths["vict"], paths["gt"], paths["pct"], paths["mrec"], tmp_path / "m.json", specimen="s1",
                         interval="ethmoid", side="L", truth_dir=tmp_path / "truth", register=False)
    assert rec["false_air_protected_ml"] == pytest.approx(12 * 0.0005)
    assert rec["static_pCT"]["false_air_protected_ml"] == 0.0
    write_ct_nrrd(CT(hu=labels[:, :, :40], spacing=SPACING_XYZ, origin=pct.origin), tmp_path / "truth" / "protected.nrrd")
    with pytest.raises(VictError, match="not the pCT's"):
        evaluate_files(paths["vict"], paths["gt"], paths["pct"], paths["mrec"], tmp_path / "m.json", specimen="s1",
                       interval="ethmoid", side="L", truth_dir=tmp_path / "truth", register=False)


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
