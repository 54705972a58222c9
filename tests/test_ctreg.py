"""Interval CT -> pCT rigid registration (vict.ctreg) against the phantom's known rescan offset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vict.ctreg import read_rescan_truth, register_ct, resample_to, roi_sample_points, transform_residual
from vict.errors import VictError
from vict.io import CT


def _ct(hu: np.ndarray, origin, spacing=(1.0, 1.0, 1.0)) -> CT:
    return CT(hu=hu, spacing=tuple(spacing), origin=tuple(float(v) for v in origin), direction=np.eye(3))


@pytest.fixture(scope="module")
def tiny_case():
    from vict.simulate.phantom import make_phantom

    ph = make_phantom(0, spacing_mm=1.0)
    T_true = ph.rescan_offset("complete")
    pct = _ct(ph.ct_hu("pre"), ph.origin_lps)
    interval = _ct(ph.ct_hu("complete", T_scan_from_world=T_true), ph.origin_lps)
    aligned = _ct(ph.ct_hu("complete"), ph.origin_lps)
    return pct, interval, aligned, T_true, register_ct(pct, interval)


def test_recovers_the_known_rescan_offset(tiny_case):
    pct, _, _, T_true, result = tiny_case
    T = result["T_interval_from_pct"]
    before = transform_residual(np.eye(4), T_true, roi_sample_points(pct))
    after = transform_residual(T, T_true, roi_sample_points(pct))
    assert before["rms_mm"] > 1.0  # the offset is real, so the test can fail
    assert after["rms_mm"] < 0.3 and after["max_mm"] < 0.4
    assert after["rotation_deg"] < 0.2
    assert np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert result["direction"] == "pct -> interval" and result["metric"] < -0.5


def test_registration_is_deterministic(tiny_case):
    pct, interval, _, _, result = tiny_case
    again = register_ct(pct, interval)
    # Same samples; only the threads' summation order may differ (far below a micrometre).
    assert np.allclose(again["T_interval_from_pct"], result["T_interval_from_pct"], rtol=0, atol=1e-5)


def test_resampled_interval_ct_lands_on_the_pct_grid(tiny_case):
    pct, interval, aligned, _, result = tiny_case
    moved = resample_to(interval, pct, result["T_interval_from_pct"])
    assert moved.hu.shape == pct.hu.shape and moved.hu.dtype == np.float32
    inner = (slice(5, -5),) * 3  # away from the border, where the offset brings in default air
    err_after = np.mean(np.abs(moved.hu[inner] - aligned.hu[inner]))
    err_before = np.mean(np.abs(interval.hu[inner] - aligned.hu[inner]))
    assert err_after < 0.35 * err_before


def test_resample_direction_with_a_known_translation():
    hu = np.zeros((6, 7, 8), np.float32)
    hu[3, 3, 4] = 100.0
    moving = _ct(hu, (10.0, 20.0, 30.0), spacing=(0.5, 1.0, 2.0))
    fixed = _ct(np.zeros((6, 7, 8), np.float32), (10.0, 20.0, 30.0), spacing=(0.5, 1.0, 2.0))
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 2.0]  # fixed point p shows moving(p + (1 voxel in x, 1 voxel in z))
    out = resample_to(moving, fixed, T, default_hu=-7.0)
    assert out.hu[2, 3, 3] == pytest.approx(100.0)
    assert out.hu[3, 3, 4] == pytest.approx(0.0)
    assert out.hu[-1, 0, 0] == pytest.approx(-7.0)  # maps past the moving CT's last slice


def test_transform_residual_by_hand():
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 2.0, 0], [0, -2.0, 0]])
    shift = np.eye(4)
    shift[:3, 3] = [0.0, 0.0, 3.0]
    r = transform_residual(shift, np.eye(4), pts)
    assert r["rms_mm"] == pytest.approx(3.0) and r["max_mm"] == pytest.approx(3.0) and r["rotation_deg"] == 0.0
    rot = np.eye(4)
    rot[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    r = transform_residual(rot, np.eye(4), pts)
    assert r["rotation_deg"] == pytest.approx(90.0)
    assert r["max_mm"] == pytest.approx(2 * np.sqrt(2))


def test_roi_corners_and_bad_input(tmp_path):
    ct = _ct(np.zeros((3, 4, 5), np.float32), (1.0, 2.0, 3.0), spacing=(2.0, 1.0, 0.5))
    corners = roi_sample_points(ct)
    assert np.allclose(corners.min(0), [1, 2, 3]) and np.allclose(corners.max(0), [9, 5, 4])
    with pytest.raises(ValueError, match="sampling_percentage"):
        register_ct(ct, ct, sampling_percentage=0.0)
    bad = tmp_path / "rescan.json"
    bad.write_text(json.dumps({"T_scan_from_world": [[1, 0], [0, 1]]}))
    with pytest.raises(VictError, match="4x4"):
        read_rescan_truth(bad)


def test_register_ct_files_writes_what_evaluation_reads(tiny_case, tmp_path):
    from vict.ctreg import read_ct_registration, register_ct_files
    from vict.io import write_ct_nrrd

    pct, interval, _, T_true, result = tiny_case
    write_ct_nrrd(pct, tmp_path / "pct.nrrd")
    write_ct_nrrd(interval, tmp_path / "ct_complete.nrrd")
    (tmp_path / "rescan.json").write_text(json.dumps({"T_scan_from_world": T_true.tolist()}))
    out = register_ct_files(tmp_path / "pct.nrrd", tmp_path / "ct_complete.nrrd", tmp_path / "reg.json",
                            rescan_truth_json=tmp_path / "rescan.json")
    back = read_ct_registration(tmp_path / "reg.json")
    np.testing.assert_allclose(back["T_interval_from_pct"], result["T_interval_from_pct"], atol=1e-5)
    np.testing.assert_array_equal(back["T_interval_from_pct"], np.asarray(out["T_interval_from_pct"]))
    assert back["residual_vs_truth"]["volume"]["rms_mm"] < 0.3 and back["direction"] == "pct -> interval"
    (tmp_path / "bad.json").write_text('{"T_interval_from_pct": [[1, 0], [0, 1]]}')
    with pytest.raises(VictError, match="not an interval-CT registration .*rerun rule register_interval_ct"):
        read_ct_registration(tmp_path / "bad.json")
