"""Tests of vict.metrics against hand-computed cases, MedPy and a k-d tree reference.

MedPy 0.5.2 (medpy.metric.binary, test-only dependency) uses the same surface
(mask XOR face-connected erosion, the outside counted as background) and the
same distance transform, so DSC, Jaccard, HD and the directed means match ours
exactly, and its ``assd`` (in 0.5.2: the mean of the pooled distances; older
releases averaged the two directed means) equals our MSD. Its ``hd95`` differs:
the 95th percentile of the pooled distances, where ours is the larger of the two
directed 95th percentiles (MONAI's symmetric HD95); the test recomputes MedPy's
value from our directed distances.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from vict.metrics import RESECTION_KEYS, compare_masks, metrics_json, resection_metrics, surface_distances

medpy_binary = pytest.importorskip("medpy.metric.binary")

ANISO = (2.0, 0.7, 0.5)
DISTANCE_KEYS = ("hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2")


def blob_pair(seed: int, shape=(24, 36, 40)) -> tuple[np.ndarray, np.ndarray]:
    """Two correlated blobby masks: smoothed noise thresholded, the second perturbed."""
    rng = np.random.default_rng(seed)
    field, error = (ndimage.gaussian_filter(rng.standard_normal(shape), sigma) for sigma in (3.0, 2.0))
    gt = field / field.std() > 0.3
    pred = field / field.std() + 0.4 * error / error.std() > 0.3
    return pred, gt


def reference_distances(a: np.ndarray, b: np.ndarray, spacing) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force directed surface distances on the full, zero-padded volume (no cropping, no EDT)."""
    structure = ndimage.generate_binary_structure(a.ndim, 1)

    def surface_points(m):
        padded = np.pad(m, 1)
        surf = padded ^ ndimage.binary_erosion(padded, structure=structure)
        return np.argwhere(surf) * np.asarray(spacing, dtype=float)

    pa, pb = surface_points(a), surface_points(b)
    return cKDTree(pb).query(pa)[0], cKDTree(pa).query(pb)[0]


# --- hand-computed cases ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("axis", [0, 1, 2])
def test_single_voxel_shifted_along_each_axis(axis):
    pred = np.zeros((5, 6, 7), bool)
    gt = np.zeros_like(pred)
    pred[2, 3, 3] = True
    idx = [2, 3, 3]
    idx[axis] += 1
    gt[tuple(idx)] = True
    m = compare_masks(pred, gt, ANISO)
    s = ANISO[axis]
    assert m["dsc"] == 0.0 and m["jaccard"] == 0.0
    assert m["hd_mm"] == pytest.approx(s) and m["hd95_mm"] == pytest.approx(s)
    assert m["msd_mm"] == pytest.approx(s) and m["rmsd_mm"] == pytest.approx(s)
    assert m["chamfer_mm2"] == pytest.approx(s**2)
    assert (m["n_pred"], m["n_gt"], m["n_surface_pred"], m["n_surface_gt"]) == (1, 1, 1, 1)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_two_cube_shifted_by_one_voxel(axis):
    # 2x2x2 cubes (all voxels on the surface) overlapping in half: 4 voxels per
    # mask are at exactly that axis's spacing from the other, 4 are shared (0).
    pred = np.zeros((6, 6, 6), bool)
    pred[2:4, 2:4, 2:4] = True
    gt = np.roll(pred, 1, axis=axis)
    m = compare_masks(pred, gt, ANISO)
    s = ANISO[axis]
    assert m["dsc"] == pytest.approx(2 * 4 / 16)
    assert m["jaccard"] == pytest.approx(4 / 12)
    d_pg, d_gp = surface_distances(pred, gt, ANISO)
    for d in (d_pg, d_gp):
        np.testing.assert_allclose(np.sort(d), [0, 0, 0, 0, s, s, s, s])
    assert m["hd_mm"] == pytest.approx(s)
    assert m["hd95_mm"] == pytest.approx(s)  # 0.95*7 = 6.65 lies between two values equal to s
    assert m["msd_mm"] == pytest.approx(s / 2)
    assert m["rmsd_mm"] == pytest.approx(s / math.sqrt(2))
    assert m["chamfer_mm2"] == pytest.approx(s**2 / 2)


def test_four_cube_shifted_by_one_voxel_isotropic():
    # 4^3 cube: 56 surface voxels. Shifted by one along z, 16 voxels of the
    # leaving face and the 4 inner voxels of the leading face are 1 voxel from
    # the other surface; the 36 others (side faces) are shared.
    s = 0.8
    pred = np.zeros((8, 8, 8), bool)
    pred[2:6, 2:6, 2:6] = True
    gt = np.roll(pred, 1, axis=0)
    m = compare_masks(pred, gt, (s, s, s))
    assert m["n_surface_pred"] == m["n_surface_gt"] == 56
    assert m["dsc"] == pytest.approx(2 * 48 / 128)
    assert m["jaccard"] == pytest.approx(48 / 80)
    assert m["msd_mm"] == pytest.approx(s * 20 / 56)
    assert m["chamfer_mm2"] == pytest.approx(s**2 * 20 / 56)
    assert m["rmsd_mm"] == pytest.approx(s * math.sqrt(20 / 56))
    assert m["hd95_mm"] == pytest.approx(s) and m["hd_mm"] == pytest.approx(s)


def test_identical_masks_have_zero_distances():
    pred, _ = blob_pair(3)
    m = compare_masks(pred, pred.copy(), ANISO)
    assert m["dsc"] == 1.0 and m["jaccard"] == 1.0
    assert all(m[k] == 0.0 for k in DISTANCE_KEYS)


# --- borders, cropping, spacing option --------------------------------------------------------------------------

def test_faces_on_the_volume_border_count_as_surface():
    full = np.ones((3, 4, 5), bool)
    m = compare_masks(full, full, (1.0, 1.0, 1.0))
    assert m["n_surface_pred"] == 3 * 4 * 5 - 1 * 2 * 3  # all but the 1x2x3 interior
    # A slab on the z=0 edge against a slab one voxel thicker: the edge face is
    # shared, the far faces are one z-step apart.
    pred = np.zeros((6, 4, 4), bool)
    pred[:2] = True
    gt = np.zeros_like(pred)
    gt[:3] = True
    d_pg, d_gp = surface_distances(pred, gt, ANISO)
    # pred: both layers are faces (32 voxels); gt: 16 + the 12-voxel ring of its middle layer + 16.
    assert d_pg.size == 32 and d_gp.size == 44
    # pred's 4 inner top voxels are inside gt: nearest gt surface is its ring, one x step away.
    np.testing.assert_allclose(np.sort(d_pg), [0.0] * 28 + [ANISO[2]] * 4)
    np.testing.assert_allclose(np.sort(d_gp), [0.0] * 28 + [ANISO[0]] * 16)


@pytest.mark.parametrize("seed", [0, 1])
def test_cropping_changes_nothing(seed):
    pred, gt = blob_pair(seed, shape=(16, 20, 18))
    pads = ((3, 7), (0, 5), (9, 1))
    small = compare_masks(pred, gt, ANISO)
    big = compare_masks(np.pad(pred, pads), np.pad(gt, pads), ANISO)
    assert small == big
    d_pg, d_gp = surface_distances(pred, gt, ANISO)
    ref_pg, ref_gp = reference_distances(np.pad(pred, pads), np.pad(gt, pads), ANISO)
    np.testing.assert_allclose(d_pg, ref_pg, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d_gp, ref_gp, rtol=0, atol=1e-12)


def test_mean_spacing_option():
    pred, gt = blob_pair(4)
    mean = float(np.mean(ANISO))
    m_mean = compare_masks(pred, gt, ANISO, distance_spacing="mean")
    m_iso = compare_masks(pred, gt, (mean, mean, mean))
    m_exact = compare_masks(pred, gt, ANISO)
    assert m_mean == pytest.approx(m_iso, rel=1e-12)
    assert m_mean["dsc"] == m_exact["dsc"]
    assert m_mean["hd_mm"] != pytest.approx(m_exact["hd_mm"])
    # The shifted 2-cube: the shift reads as the mean spacing on every axis.
    cube = np.zeros((6, 6, 6), bool)
    cube[2:4, 2:4, 2:4] = True
    for axis in range(3):
        m = compare_masks(cube, np.roll(cube, 1, axis=axis), ANISO, distance_spacing="mean")
        assert m["hd_mm"] == pytest.approx(mean)


# --- against independent implementations ------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_medpy_on_blobs(seed):
    pred, gt = blob_pair(seed)
    m = compare_masks(pred, gt, ANISO)
    d_pg, d_gp = surface_distances(pred, gt, ANISO)
    assert 0.7 < m["dsc"] < 0.95  # a non-trivial pair
    assert m["dsc"] == pytest.approx(medpy_binary.dc(pred, gt), rel=1e-12)
    assert m["jaccard"] == pytest.approx(medpy_binary.jc(pred, gt), rel=1e-12)
    assert m["hd_mm"] == pytest.approx(medpy_binary.hd(pred, gt, voxelspacing=ANISO), rel=1e-12)
    asd_pg = medpy_binary.asd(pred, gt, voxelspacing=ANISO)
    asd_gp = medpy_binary.asd(gt, pred, voxelspacing=ANISO)
    assert d_pg.mean() == pytest.approx(asd_pg, rel=1e-12)
    assert d_gp.mean() == pytest.approx(asd_gp, rel=1e-12)
    # Pooling weights the directed means by surface size; MedPy 0.5.2's assd pools too.
    n_p, n_g = m["n_surface_pred"], m["n_surface_gt"]
    assert (n_p, n_g) == (d_pg.size, d_gp.size)
    assert m["msd_mm"] == pytest.approx((n_p * asd_pg + n_g * asd_gp) / (n_p + n_g), rel=1e-12)
    assert m["msd_mm"] == pytest.approx(medpy_binary.assd(pred, gt, voxelspacing=ANISO), rel=1e-12)
    assert m["msd_mm"] != pytest.approx((asd_pg + asd_gp) / 2, rel=1e-6)  # not the mean of the two means
    # MedPy's hd95 is the percentile of the pooled distances; ours is MONAI's max of directed ones.
    pooled = np.concatenate([d_pg, d_gp])
    assert medpy_binary.hd95(pred, gt, voxelspacing=ANISO) == pytest.approx(np.percentile(pooled, 95), rel=1e-12)
    assert m["hd95_mm"] == pytest.approx(max(np.percentile(d_pg, 95), np.percentile(d_gp, 95)), rel=1e-12)
    assert m["hd95_mm"] > medpy_binary.hd95(pred, gt, voxelspacing=ANISO) + 0.05  # the conventions differ here


@pytest.mark.parametrize("seed", [5, 6])
def test_matches_kdtree_reference_on_blobs(seed):
    pred, gt = blob_pair(seed)
    m = compare_masks(pred, gt, ANISO)
    ref_pg, ref_gp = reference_distances(pred, gt, ANISO)
    pooled = np.concatenate([ref_pg, ref_gp])
    expected = {
        "hd95_mm": max(np.percentile(ref_pg, 95), np.percentile(ref_gp, 95)),
        "hd_mm": pooled.max(),
        "msd_mm": pooled.mean(),
        "rmsd_mm": np.sqrt(np.mean(pooled**2)),
        "chamfer_mm2": (np.mean(ref_pg**2) + np.mean(ref_gp**2)) / 2,
    }
    assert m["n_surface_pred"] == ref_pg.size and m["n_surface_gt"] == ref_gp.size
    for key, value in expected.items():
        assert m[key] == pytest.approx(value, rel=1e-12), key
    assert m["hd95_mm"] < m["hd_mm"]
    inter = np.count_nonzero(pred & gt)
    assert m["dsc"] == pytest.approx(2 * inter / (pred.sum() + gt.sum()))
    assert m["jaccard"] == pytest.approx(inter / np.count_nonzero(pred | gt))


def test_2d_masks():
    pred = np.zeros((10, 10), bool)
    pred[2:6, 2:6] = True
    gt = np.roll(pred, 2, axis=1)
    m = compare_masks(pred, gt, (0.5, 1.5))
    assert m["dsc"] == pytest.approx(0.5)
    assert m["hd_mm"] == pytest.approx(medpy_binary.hd(pred, gt, voxelspacing=(0.5, 1.5)))
    assert m["hd_mm"] == pytest.approx(3.0)


# --- empty masks and JSON ---------------------------------------------------------------------------------------

def test_both_empty():
    empty = np.zeros((4, 5, 6), bool)
    m = compare_masks(empty, empty, ANISO)
    assert m["dsc"] == 1.0 and m["jaccard"] == 1.0
    assert all(m[k] == 0.0 for k in DISTANCE_KEYS)
    assert (m["n_pred"], m["n_gt"], m["n_surface_pred"], m["n_surface_gt"]) == (0, 0, 0, 0)


@pytest.mark.parametrize("empty_side", ["pred", "gt"])
def test_one_empty_is_infinite_with_warning(empty_side, caplog):
    mask = np.zeros((4, 5, 6), bool)
    mask[1:3, 1:4, 2:5] = True
    empty = np.zeros_like(mask)
    pred, gt = (empty, mask) if empty_side == "pred" else (mask, empty)
    with caplog.at_level(logging.WARNING, logger="vict.metrics"):
        m = compare_masks(pred, gt, ANISO)
    assert m["dsc"] == 0.0 and m["jaccard"] == 0.0
    assert all(math.isinf(m[k]) for k in DISTANCE_KEYS)
    assert m["n_surface_pred" if empty_side == "gt" else "n_surface_gt"] == 18
    assert any("empty" in r.getMessage() for r in caplog.records)
    record = metrics_json(m, specimen="s1", interval="ethmoid", side="L", roi_voxels=120)
    assert record["hd95_mm"] is None and record["chamfer_mm2"] is None
    assert json.loads(json.dumps(record, allow_nan=False)) == record


def test_metrics_json_converts_and_orders():
    m = {"dsc": np.float64(0.5), "hd_mm": float("nan"), "n_pred": np.int64(7), "flag": np.bool_(True)}
    record = metrics_json(m, specimen="s1", side="R")
    assert list(record) == ["specimen", "side", "dsc", "hd_mm", "n_pred", "flag"]
    assert record == {"specimen": "s1", "side": "R", "dsc": 0.5, "hd_mm": None, "n_pred": 7, "flag": True}
    assert type(record["n_pred"]) is int and type(record["dsc"]) is float
    with pytest.raises(ValueError, match="overwrite"):
        metrics_json(m, dsc=1.0)


# --- input validation -------------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("pred_shape", "spacing", "kwargs", "match"),
    [
        ((4, 4, 5), ANISO, {}, "same shape"),
        ((4, 4, 4), (1.0, 1.0), {}, "one value per numpy axis"),
        ((4, 4, 4), (1.0, 0.0, 1.0), {}, "finite and positive"),
        ((4, 4, 4), (1.0, -0.5, 1.0), {}, "finite and positive"),
        ((4, 4, 4), (1.0, float("nan"), 1.0), {}, "finite and positive"),
        ((4, 4, 4), ANISO, {"distance_spacing": "voxel"}, "'exact' or 'mean'"),
    ],
)
def test_bad_input_raises(pred_shape, spacing, kwargs, match):
    gt = np.ones((4, 4, 4), bool)
    with pytest.raises(ValueError, match=match):
        compare_masks(np.ones(pred_shape, bool), gt, spacing, **kwargs)


def test_non_bool_masks_are_nonzero_foreground():
    pred, gt = blob_pair(7)
    ref = compare_masks(pred, gt, ANISO)
    assert compare_masks(pred.astype(np.uint8) * 255, gt.astype(np.int16), ANISO) == ref


# --- resection metrics (what an update removed against what the surgery removed) ---------------------------------

RES_SPACING = (2.0, 2.0, 0.5)  # a voxel is 2 mm³ = 0.002 mL; distances along the line are 0.5 mm per voxel


def _line(air: list[int], n: int = 12) -> np.ndarray:
    """Tissue mask of a 1 x 1 x n line with air at the given x indices."""
    tissue = np.ones((1, 1, n), bool)
    tissue[0, 0, air] = False
    return tissue


def _resection_line():
    pct = _line([0])                      # pCT: air only at x = 0
    gt = _line([0, 1, 2, 3])              # truly removed: x = 1, 2, 3
    pred = _line([0, 1, 2, 4, 5, 6])      # viCT removed: x = 1, 2, 4, 5, 6
    return pct, pred, gt


def test_resection_metrics_hand_computed_line():
    pct, pred, gt = _resection_line()
    protected = np.zeros_like(pct)
    protected[0, 0, [6, 9]] = True        # x = 6 was carved, x = 9 was not
    r = resection_metrics(pct, pred, gt, RES_SPACING, protected=protected)
    assert tuple(r) == RESECTION_KEYS
    assert r["removed_precision"] == pytest.approx(2 / 5)   # {1, 2} of {1, 2, 4, 5, 6}
    assert r["removed_recall"] == pytest.approx(2 / 3)      # {1, 2} of {1, 2, 3}
    assert r["removed_dsc"] == pytest.approx(2 * 2 / (5 + 3))
    assert r["removed_ml"] == pytest.approx(5 * 0.002)
    assert r["truly_removed_ml"] == pytest.approx(3 * 0.002)
    assert r["false_air_ml"] == pytest.approx(3 * 0.002)    # x = 4, 5, 6: interval CT tissue
    # depths of x = 4, 5, 6 below the true air at x = 3: 0.5, 1.0, 1.5 mm; deeper than 0.5: x = 5, 6
    assert r["false_air_deep_ml"] == pytest.approx(2 * 0.002)
    assert r["missed_ml"] == pytest.approx(1 * 0.002)       # x = 3 kept
    assert r["false_air_protected_ml"] == pytest.approx(1 * 0.002)


def test_resection_deep_means_strictly_deeper_than_the_threshold():
    pct, pred, gt = _resection_line()
    assert resection_metrics(pct, pred, gt, RES_SPACING, deep_mm=1.0)["false_air_deep_ml"] == pytest.approx(0.002)
    assert resection_metrics(pct, pred, gt, RES_SPACING, deep_mm=0.0)["false_air_deep_ml"] == pytest.approx(0.006)
    assert resection_metrics(pct, pred, gt, RES_SPACING, deep_mm=1.5)["false_air_deep_ml"] == 0.0


@pytest.mark.parametrize("spacing_z, deep", [(0.4, False), (2.0, True)])
def test_resection_depth_uses_the_anisotropic_spacing(spacing_z, deep):
    # One false-air voxel whose only true-air neighbour lies one voxel away along z.
    pct = np.ones((3, 3, 3), bool)
    gt = pct.copy()
    gt[0, 1, 1] = False                   # true air (and truly removed)
    pred = pct.copy()
    pred[1, 1, 1] = False                 # false air, one z-step from the true air
    r = resection_metrics(pct, pred, gt, (spacing_z, 1.0, 1.0))
    voxel_ml = spacing_z / 1000
    assert r["false_air_ml"] == pytest.approx(voxel_ml)
    assert r["false_air_deep_ml"] == pytest.approx(voxel_ml if deep else 0.0)
    assert r["removed_precision"] == 0.0 and r["removed_recall"] == 0.0 and r["missed_ml"] == pytest.approx(voxel_ml)


def test_resection_region_and_field_of_view():
    pct, pred, gt = _resection_line()
    region = np.zeros_like(pct)
    region[0, 0, :5] = True               # counts x = 0..4 only
    r = resection_metrics(pct, pred, gt, RES_SPACING, region=region)
    assert r["removed_ml"] == pytest.approx(3 * 0.002)      # {1, 2, 4}
    assert r["removed_precision"] == pytest.approx(2 / 3)
    assert r["removed_recall"] == pytest.approx(2 / 3)
    assert r["false_air_ml"] == pytest.approx(0.002) and r["false_air_deep_ml"] == 0.0
    # Outside the interval CT's field of view nothing counts, and its air there is no air for the depth:
    # without x = 0..3 the nearest true air of x = 4, 5, 6 is gone, so all of the false air is deep.
    known = np.ones_like(pct)
    known[0, 0, :4] = False
    r = resection_metrics(pct, pred, gt, RES_SPACING, gt_known=known)
    assert r["truly_removed_ml"] == 0.0 and math.isnan(r["removed_recall"])
    assert r["false_air_ml"] == pytest.approx(3 * 0.002) and r["false_air_deep_ml"] == pytest.approx(3 * 0.002)


def test_resection_of_an_unchanged_pct_and_of_nothing():
    pct, _, gt = _resection_line()
    static = resection_metrics(pct, pct, gt, RES_SPACING)
    assert math.isnan(static["removed_precision"])          # removed nothing: precision undefined
    assert static["removed_recall"] == 0.0 and static["removed_dsc"] == 0.0
    assert static["removed_ml"] == 0.0 and static["false_air_ml"] == 0.0 and static["false_air_deep_ml"] == 0.0
    assert static["missed_ml"] == pytest.approx(static["truly_removed_ml"]) == pytest.approx(3 * 0.002)
    assert math.isnan(static["false_air_protected_ml"])     # no protected mask: not measured
    none = resection_metrics(pct, pct, pct, RES_SPACING)
    assert none["removed_dsc"] == 1.0 and math.isnan(none["removed_precision"]) and math.isnan(none["removed_recall"])
    assert metrics_json(none)["removed_precision"] is None


@pytest.mark.parametrize("seed", [0, 1])
def test_resection_deep_false_air_matches_a_full_volume_distance_transform(seed):
    rng = np.random.default_rng(seed)
    shape = (20, 30, 26)
    smooth = [ndimage.gaussian_filter(rng.standard_normal(shape), 2.5) for _ in range(3)]
    pct = smooth[0] > -0.05
    gt = pct & ~(smooth[1] > 0.08)
    pred = pct & ~(smooth[1] + 0.5 * smooth[2] > 0.08)
    r = resection_metrics(pct, pred, gt, ANISO, deep_mm=1.0)
    depth = ndimage.distance_transform_edt(gt, sampling=ANISO)  # full grid, no crop
    false_air = pct & ~pred & gt
    assert false_air.sum() > 50
    expected = np.count_nonzero(false_air & (depth > 1.0)) * np.prod(ANISO) / 1000
    assert 0 < r["false_air_deep_ml"] == pytest.approx(expected)


@pytest.mark.parametrize("kwargs, match", [
    ({"region": np.ones((1, 1, 5), bool)}, "region has shape"),
    ({"deep_mm": -0.1}, "deep_mm"),
])
def test_resection_bad_input_raises(kwargs, match):
    pct, pred, gt = _resection_line()
    with pytest.raises(ValueError, match=match):
        resection_metrics(pct, pred, gt, RES_SPACING, **kwargs)
    with pytest.raises(ValueError, match="spacing"):
        resection_metrics(pct, pred, gt, (1.0, 1.0))
