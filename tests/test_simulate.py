"""`vict simulate`: a tiny synthetic specimen in the layout of a real one, with consistent truth."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vict.io import read_ct, read_fcsv, read_image
from vict.simulate.specimen import INTERVALS, SIDES


@pytest.fixture(scope="module")
def specimen(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "tiny01"
    res = subprocess.run([sys.executable, "-m", "vict.cli", "-q", "simulate", str(out), "--seed", "7",
                          "--preset", "tiny"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


def test_layout_is_that_of_a_real_specimen(specimen):
    out, summary = specimen
    assert (out / "pct").is_dir() and (out / "landmarks_ct.fcsv").is_file() and (out / "intrinsics.json").is_file()
    for interval in INTERVALS:
        assert (out / f"ct_{interval}").is_dir()
        for side in SIDES:
            assert (out / f"video_{interval}_{side}.mp4").stat().st_size > 10_000
            assert (out / "truth" / f"cameras_{interval}_{side}.json").is_file()
    assert summary["videos"]["complete_L"]["frames"] == 40
    from vict.io import read_ct
    from vict.simulate.specimen import read_protected

    protected = read_protected(out / "truth", like=read_ct(out / "pct"))  # the file simulate wrote
    assert set(np.unique(protected)) == {0, 1, 2, 3}
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_ct_geometry_and_hu(specimen):
    out, _ = specimen
    pct = read_ct(out / "pct")
    assert pct.hu.shape == (58, 88, 84)
    assert np.allclose(pct.spacing, 1.0) and np.allclose(pct.direction, np.eye(3))
    assert pct.meta["PatientID"] == "VICT-tiny01"
    lo, hi = np.percentile(pct.hu, [1, 99])
    assert lo < -900 and hi > 1000  # air and cortical bone both present
    ct = read_ct(out / "ct_complete")
    assert ct.hu.shape == pct.hu.shape and ct.meta["SeriesInstanceUID"] != pct.meta["SeriesInstanceUID"]


def test_interval_ct_carries_the_known_rescan_offset(specimen):
    out, _ = specimen
    T = np.array(json.loads((out / "truth/rescan_complete.json").read_text())["T_scan_from_world"])
    rotation_deg = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
    assert 0.5 < rotation_deg < 3.5 and 0.5 < np.linalg.norm(T[:3, 3]) < 6.0


def test_camera_centres_are_in_air_and_depths_match_poses(specimen):
    out, _ = specimen
    air = read_image(out / "truth/air_complete.nrrd")
    cams = json.loads((out / "truth/cameras_complete_L.json").read_text())
    assert cams["units"] == "mm" and len(cams["frames"]) == 40
    depth = np.load(out / "truth/depth_complete_L.npz")["depth_mm"]
    assert depth.shape == (40, 180, 320)
    finite = depth[np.isfinite(depth)]
    assert finite.size > 0.9 * depth.size and 0.5 < np.median(finite) < 40
    for frame in cams["frames"]:
        T = np.array(frame["cam_from_world"])
        centre = -T[:3, :3].T @ T[:3, 3]
        ijk = np.linalg.solve(np.diag(air.spacing), centre - np.asarray(air.origin))
        assert air.hu[tuple(np.round(ijk[::-1]).astype(int))] == 255  # fully air where the scope is


def test_intrinsics_json_is_the_rendered_camera(specimen):
    out, summary = specimen
    intr = json.loads((out / "intrinsics.json").read_text())
    cams = json.loads((out / "truth/cameras_complete_L.json").read_text())
    assert (intr["width"], intr["height"]) == (cams["width"], cams["height"]) == (320, 180)  # 16:9
    K = np.array(cams["K"])
    assert np.allclose([intr["fx"], intr["fy"], intr["cx"], intr["cy"]], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    assert np.allclose([intr["cx"], intr["cy"]], [160.0, 90.0])  # pixel centres at u + 0.5
    assert summary["look"] == "textured"  # the tiny preset's look (see presets.py)


def test_intrinsics_for_each_look_match_the_renderer():
    from vict.simulate.endoscopy import scope_intrinsics
    from vict.simulate.presets import get_preset
    from vict.simulate.specimen import intrinsics_for

    p = get_preset("default")
    assert (p.video_width, p.video_height, p.look) == (960, 540, "realistic")
    for look, fov in (("realistic", 80.0), ("textured", 90.0)):
        intr = intrinsics_for(p.video_width, p.video_height, p.fov_deg, look)
        K = scope_intrinsics(p.video_width, p.video_height, p.fov_deg, look)
        assert np.allclose([intr["fx"], intr["cx"], intr["cy"]], [K[0, 0], 480.0, 270.0])
        # The stated field of view: across the field stop (realistic) or the width (textured).
        half = 0.54 * 540 if look == "realistic" else 480.0
        assert np.isclose(np.degrees(2 * np.arctan(half / intr["fx"])), fov)


def test_landmarks_file(specimen):
    out, _ = specimen
    marks = read_fcsv(out / "landmarks_ct.fcsv")
    assert 12 <= len(marks.labels) <= 20
    assert {lab.split("_")[0] for lab in marks.labels} == {"L", "R"}
    anatomy = json.loads((out / "truth/anatomy.json").read_text())
    by_label = {lm["label"]: lm for lm in anatomy["landmarks"]}
    for label, p in zip(marks.labels, marks.points_lps):
        assert np.allclose(p, by_label[label]["xyz_lps"], atol=1e-6)


def test_removed_volumes_grow_with_the_intervals(specimen):
    _, summary = specimen
    for side in SIDES:
        vols = [summary["removed_ml"][i][side]["cumulative_ml"] for i in INTERVALS]
        assert 0 < vols[0] < vols[1] < vols[2] < 5.0


def test_same_seed_same_specimen(specimen, tmp_path):
    out, _ = specimen
    again = tmp_path / "tiny01"
    res = subprocess.run([sys.executable, "-m", "vict.cli", "-q", "simulate", str(again), "--seed", "7",
                          "--preset", "tiny", "--workers", "1"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert np.array_equal(read_ct(again / "ct_ethmoid").hu, read_ct(out / "ct_ethmoid").hu)
    d1 = np.load(again / "truth/depth_maxillary_R.npz")["depth_mm"]
    d2 = np.load(out / "truth/depth_maxillary_R.npz")["depth_mm"]
    assert np.array_equal(d1, d2)
