"""The synthetic sinonasal phantom: anatomy sizes, CT intensities, surgery, landmarks and paths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, distance_transform_edt, map_coordinates

from vict.simulate.phantom import SIDES, STAGES, make_phantom

H = 1.0  # tiny preset spacing keeps the suite fast


@pytest.fixture(scope="module")
def ph():
    return make_phantom(0, spacing_mm=H)


@pytest.fixture(scope="module")
def ph_other():
    return make_phantom(1, spacing_mm=H)


def _struct(ph, name, side):
    return next(s for s in ph.anatomy()["structures"] if s["name"] == name and s["side"] == side)


def test_grid_contract(ph):
    assert ph.shape_zyx == (58, 88, 84)
    assert ph.origin_lps.shape == (3,)
    a = ph.air_fraction("pre")
    assert a.dtype == np.float32 and a.shape == ph.shape_zyx
    assert a.min() >= 0.0 and a.max() <= 1.0
    # room air in front of the face, tissue behind it: the nostrils are the way in
    iy = int(round((-6.0 - ph.origin_lps[1]) / H))
    assert a[:, iy, :].min() > 0.99


@pytest.mark.parametrize("side", SIDES)
def test_maxillary_sinus_volume(ph, ph_other, side):
    for p in (ph, ph_other):
        assert 10.0 <= _struct(p, "maxillary_sinus", side)["volume_ml"] <= 20.0


@pytest.mark.parametrize("side", SIDES)
def test_nasal_cavity_length_and_choana(ph, side):
    nc = _struct(ph, "nasal_cavity", side)["dims_mm"]
    assert 50.0 <= nc["length"] <= 60.0
    # measured: the septum's posterior free edge (the choana) on the CT truth, 5 mm above the floor
    air = ph.air_fraction("pre")
    iz = int(round((ph.params.z_floor + 5.0 - ph.origin_lps[2]) / H))
    ix = int(round((0.0 - ph.origin_lps[0]) / H))
    col = air[iz, :, ix]
    ys = ph.origin_lps[1] + H * np.arange(len(col))
    behind = (ys > nc["piriform_aperture_y"] + 20) & (col > 0.5)
    assert abs(ys[np.argmax(behind)] - nc["choana_y"]) <= 1.5


@pytest.mark.parametrize("side", SIDES)
def test_ethmoid_cells(ph, side):
    d = np.asarray(_struct(ph, "ethmoid_labyrinth", side)["dims_mm"]["cell_diameters"])
    assert len(d) >= 12
    assert 4.0 <= np.median(d) <= 7.5
    assert np.mean((d >= 3.0) & (d <= 8.0)) >= 0.9


def test_ethmoid_septa_are_partial_volume():
    # 0.2-0.45 mm septa in 0.5 mm voxels: fractional bone, never a full voxel inside the cells
    p = make_phantom(0, spacing_mm=0.5)
    sa = p.params.sides["L"]
    bone = p.bone_fraction("pre")
    lo = p.lps_to_index(np.array([sa.xl_e0 + 1.5, sa.y_bl0 + 3.0, sa.z_ef + 3.0])).astype(int)
    hi = p.lps_to_index(np.array([sa.x_lp0 - 1.0, sa.y_e[1] - 2.0, p.params.z_sb(sa.y_e[1]) - 2.0])).astype(int)
    sub = bone[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    septa = sub[sub > 0.05]
    assert septa.size > 100
    assert np.median(septa) < 0.8


def test_removed_volumes_increase(ph, ph_other):
    ranges = {"maxillary": (0.15, 1.0), "ethmoid": (0.4, 2.0), "complete": (0.7, 3.0)}
    for p in (ph, ph_other):
        r = p.removed_ml()
        for side in SIDES:
            assert r["pre"][side]["cumulative_ml"] == 0.0
            cum = [r[st][side]["cumulative_ml"] for st in STAGES]
            assert all(r[st][side]["increment_ml"] > 0.05 for st in STAGES[1:])
            assert np.all(np.diff(cum) > 0)
            for st, (lo, hi) in ranges.items():
                assert lo <= r[st][side]["cumulative_ml"] <= hi, (st, side, r[st][side])


def test_resection_masks(ph):
    pre = ph.air_fraction("pre")
    assert not ph.resection_mask("pre", "L").any()
    for st in STAGES[1:]:
        air = ph.air_fraction(st)
        for side in SIDES:
            m = ph.resection_mask(st, side)
            assert m.any()
            assert np.all(pre[m] < 0.5) and np.all(air[m] >= 0.5)
            # the side's own half only
            xs = ph.origin_lps[0] + H * np.nonzero(m)[2]
            assert np.all(xs * (1 if side == "L" else -1) > 0)
        prev = STAGES[STAGES.index(st) - 1]
        for side in SIDES:
            assert not np.any(ph.resection_mask(prev, side) & ~ph.resection_mask(st, side))


@pytest.mark.parametrize("seed", [0, 3])
def test_protected_walls_unchanged(seed):
    p = make_phantom(seed, spacing_mm=H)
    prot = p.protected_fraction() > 0
    assert prot.sum() > 500
    a0, b0 = p.air_fraction("pre")[prot], p.bone_fraction("pre")[prot]
    for st in STAGES[1:]:
        np.testing.assert_array_equal(p.air_fraction(st)[prot], a0)
        np.testing.assert_array_equal(p.bone_fraction(st)[prot], b0)


def test_protected_labels_cover_the_kept_walls_and_the_orbit_and_no_resection(ph):
    labels = ph.protected_labels()
    assert labels.dtype == np.uint8 and labels.shape == ph.shape_zyx
    counts = np.bincount(labels.ravel(), minlength=4)
    assert counts[1:].min() > 50  # lamina papyracea, skull base, orbit
    assert np.array_equal(labels[(ph.protected_fraction() > 0)] > 0, np.ones(int((ph.protected_fraction() > 0).sum()), bool))
    lamina_x = ph.index_to_lps(np.argwhere(labels == 1))[:, 0]
    assert (lamina_x > 0).any() and (lamina_x < 0).any()  # both sides
    for side in SIDES:
        assert not (ph.resection_mask("complete", side) & (labels > 0)).any()


def test_read_protected_rebuilds_from_anatomy_json_and_refuses_a_changed_anatomy(ph, tmp_path):
    import json

    from vict.errors import VictError
    from vict.simulate.specimen import read_protected

    anatomy = {"seed": ph.seed, "grid": {"origin_lps": ph.origin_lps.tolist(), "spacing_mm": ph.spacing_mm,
                                         "shape_zyx": list(ph.shape_zyx)},
               "structures": ph.anatomy()["structures"]}
    (tmp_path / "anatomy.json").write_text(json.dumps(anatomy))
    np.testing.assert_array_equal(read_protected(tmp_path), ph.protected_labels())
    anatomy["structures"][0]["centre_lps"][0] += 0.5
    (tmp_path / "anatomy.json").write_text(json.dumps(anatomy))
    with pytest.raises(VictError, match="no longer rebuilds"):
        read_protected(tmp_path)


def test_seeds(ph, ph_other):
    again = make_phantom(0, spacing_mm=H)
    np.testing.assert_array_equal(again.ct_hu("ethmoid"), ph.ct_hu("ethmoid"))
    assert again.landmarks() == ph.landmarks()
    differ = np.mean(np.abs((ph.air_fraction("pre") > 0.5).astype(int) - (ph_other.air_fraction("pre") > 0.5)))
    assert differ > 0.01
    assert not np.array_equal(ph.resection_mask("complete", "L"), ph_other.resection_mask("complete", "L"))
    assert ph.removed_ml() != ph_other.removed_ml()


def test_hu_by_tissue(ph):
    hu = ph.ct_hu("pre")
    assert hu.dtype == np.float32
    air, bone = ph.air_fraction("pre"), ph.bone_fraction("pre")
    fat = ph._fractions("pre").fat
    pure = {
        "air": binary_erosion(air == 1, iterations=2),
        "soft": binary_erosion((air == 0) & (bone == 0) & (fat == 0), iterations=2),
        "fat": binary_erosion(fat > 0.999, iterations=2),
        "bone": binary_erosion(bone > 0.999, iterations=1),
    }
    expect = {"air": (-1020, -980), "soft": (20, 60), "fat": (-100, -60), "bone": (300, 1500)}
    for k, (lo, hi) in expect.items():
        v = hu[pure[k]]
        assert v.size > 50, k
        assert lo <= v.mean() <= hi, (k, v.mean())
    sd = hu[pure["soft"]].std()
    assert 10 <= sd <= 25
    # noise is correlated: neighbours along x are not independent, but not identical either
    both = pure["soft"][..., 1:] & pure["soft"][..., :-1]
    c = np.corrcoef(hu[..., 1:][both], hu[..., :-1][both])[0, 1]
    assert 0.1 < c < 0.9


def test_rescan_offset_round_trip(ph):
    T = ph.rescan_offset("complete")
    R = T[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert 1.0 <= ang <= 3.0
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    c = ph.origin_lps + H * (np.array(ph.shape_zyx[::-1]) - 1) / 2
    assert 1.0 <= np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - c) <= 3.0
    assert np.array_equal(ph.rescan_offset("pre"), np.eye(4))
    assert not np.allclose(ph.rescan_offset("ethmoid"), T)

    scan = ph.ct_hu("complete", T_scan_from_world=T, noise=False)
    ref = ph.ct_hu("complete", noise=False)
    # resample the scan back: pCT point p was imaged at T @ p
    zz, yy, xx = np.indices(ph.shape_zyx)
    p = ph.index_to_lps(np.stack([zz, yy, xx], -1).reshape(-1, 3))
    q = p @ T[:3, :3].T + T[:3, 3]
    back = map_coordinates(scan, ph.lps_to_index(q).T, order=1, mode="nearest").reshape(ph.shape_zyx)
    inner = np.zeros(ph.shape_zyx, bool)
    inner[6:-6, 6:-6, 6:-6] = True
    diff = np.abs(back - ref)[inner]
    assert np.median(diff) < 5.0
    cav_a, cav_b = (back <= -300) & inner, (ref <= -300) & inner
    dsc = 2 * (cav_a & cav_b).sum() / (cav_a.sum() + cav_b.sum())
    assert dsc > 0.97
    # the scan really moved: without undoing T the cavities disagree more
    cav_raw = (scan <= -300) & inner
    assert 2 * (cav_raw & cav_b).sum() / (cav_raw.sum() + cav_b.sum()) < dsc - 0.02


def test_landmarks_on_surface(ph):
    lms = ph.landmarks()
    air = ph.air_fraction("pre")
    for side in SIDES:
        mine = [lm for lm in lms if lm["side"] == side]
        assert 6 <= len(mine) <= 10
        assert sum(lm["stages"] == list(STAGES) for lm in mine) >= 6
        assert all(lm["label"].startswith(side + "_") for lm in mine)
    labels = {lm["label"] for lm in lms}
    assert {"L_MT_axilla", "R_MT_head", "L_sphenoid_rostrum", "R_choana_roof"} <= labels
    bulla = next(lm for lm in lms if lm["label"] == "L_ethmoid_bulla")
    assert "pre" in bulla["stages"] and "ethmoid" not in bulla["stages"]
    for lm in lms:
        idx = ph.lps_to_index(np.array(lm["xyz_lps"]))
        a = map_coordinates(air, idx[:, None], order=1)[0]
        assert abs(a - 0.5) < 0.05, lm
        i0 = np.floor(idx).astype(int)
        cube = air[i0[0]:i0[0] + 2, i0[1]:i0[1] + 2, i0[2]:i0[2] + 2]
        assert cube.max() > 0.5 > cube.min(), lm


def test_landmarks_lie_on_their_own_side(ph):
    # Each side's landmarks face that side's airway: LPS +x is the patient's left. A septum
    # landmark found across the midline once revealed a septum only half as dense as tissue.
    for lm in ph.landmarks():
        assert np.sign(lm["xyz_lps"][0]) == (1 if lm["side"] == "L" else -1), lm
        if "septum" in lm["label"]:
            assert abs(lm["xyz_lps"][0]) < 3.0, lm


def test_septum_is_solid_tissue():
    fine = make_phantom(0, spacing_mm=0.5)
    an = fine.params
    air = fine.air_fraction("pre")
    k, j, i = np.round(fine.lps_to_index(np.array([an.x_sep(an.y_pa + 20, an.z_floor + 9), an.y_pa + 20,
                                                    an.z_floor + 9]))).astype(int)
    assert air[k, j, i] == 0.0


@pytest.mark.parametrize("stage", STAGES)
def test_waypoints_clearance(ph, stage):
    air = ph.air_fraction(stage) >= 0.5
    clear = distance_transform_edt(air, sampling=H) - H / 2
    for side in SIDES:
        w = ph.scope_waypoints(stage, side)
        assert w.ndim == 2 and w.shape[1] == 3 and len(w) >= 5
        assert w[0, 1] < 0.0  # starts in front of the nostril
        idx = np.round(ph.lps_to_index(w)).astype(int)
        assert np.all(clear[idx[:, 0], idx[:, 1], idx[:, 2]] >= 2.5)
        assert np.all(np.linalg.norm(np.diff(w, axis=0), axis=1) < 4.0)
        t = ph.view_targets(stage, side)
        assert t.shape[1] == 3 and len(t) >= 2
        if stage != "pre":
            assert np.linalg.norm(w[-1] - t[0]) < 3.0  # reaches the operated region
            m = ph.resection_mask(stage, side)
            ti = np.round(ph.lps_to_index(t[2:])).astype(int)
            assert m[ti[:, 0], ti[:, 1], ti[:, 2]].all()


def test_bad_input(ph):
    with pytest.raises(ValueError, match="stage"):
        ph.air_fraction("postop")
    with pytest.raises(ValueError, match="side"):
        ph.resection_mask("maxillary", "M")
    with pytest.raises(ValueError, match="spacing"):
        make_phantom(0, spacing_mm=0)
