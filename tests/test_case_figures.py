"""Per-case figures (vict.report.case_figures) on a small hand-made case: slice choice, re-indexing,
disagreement masks, and that each figure is written at a sensible size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vict.errors import VictError
from vict.io import CT, write_ct_nrrd, write_fcsv, write_stl
from vict.io.fcsv import Markups
from vict.report.case_figures import (
    axis_aligned,
    comparison_figure,
    disagreement,
    recon_qc_figure,
    slice_index,
    update_rays_figure,
)

SHAPE = (24, 40, 44)  # z, y, x
SPACING = (0.8, 0.7, 1.2)  # x, y, z mm
ORIGIN = (-17.0, -12.0, -14.0)


def _png_size(path):
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def test_slice_index_is_the_centroid_of_the_removed_voxels():
    m = np.zeros(SHAPE, bool)
    m[4:9, 10:13, 30:41] = True  # centroid (6, 11, 35)
    m[20, 2, 3] = True  # one far voxel pulls the centroid by 1/166 of its offset
    idx = np.argwhere(m).mean(0)
    assert slice_index(m) == tuple(int(v) for v in np.rint(idx))
    assert slice_index(m) == (6, 11, 35)


def test_slice_index_falls_back_to_the_true_change_then_the_centre():
    empty = np.zeros(SHAPE, bool)
    change = empty.copy()
    change[2:5, 30:33, 1:4] = True
    assert slice_index(empty, fallback=change) == (3, 31, 2)
    assert slice_index(empty) == (12, 20, 22)


def test_axis_aligned_reindexes_flipped_and_permuted_axes():
    rng = np.random.default_rng(0)
    hu = rng.integers(-1000, 1000, size=SHAPE).astype(np.int16)
    # index x runs along -y (posterior to anterior), index y along +x, index z along -z
    D = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    ct = CT(hu=hu, spacing=SPACING, origin=ORIGIN, direction=D)
    out = axis_aligned(ct)
    assert np.allclose(out.direction, np.eye(3))
    assert out.spacing == (SPACING[1], SPACING[0], SPACING[2])
    # every voxel keeps its LPS position: compare a few voxels through both index-to-LPS maps
    for k, j, i in [(0, 0, 0), (5, 17, 3), (23, 39, 43), (11, 2, 40)]:
        lps = (ct.index_to_lps @ np.array([i, j, k, 1.0]))[:3]
        ijk = np.rint(np.linalg.solve(out.index_to_lps[:3, :3], lps - out.origin)).astype(int)
        assert out.hu[ijk[2], ijk[1], ijk[0]] == hu[k, j, i]


def test_disagreement_counts_false_air_and_missed_inside_the_roi_only():
    vict_air = np.zeros((3, 4, 5), bool)
    gt_air = np.zeros_like(vict_air)
    roi = np.zeros_like(vict_air)
    roi[:, :, :4] = True
    vict_air[1, 1, 0:3] = True  # 3 false air
    vict_air[1, 1, 4] = True  # outside the ROI
    gt_air[1, 2, 1:3] = True  # 2 missed
    gt_air[1, 1, 2] = True  # agrees with the viCT: neither
    false_air, missed = disagreement(vict_air, gt_air, roi)
    assert false_air.sum() == 2 and missed.sum() == 2
    assert false_air[1, 1, 0] and false_air[1, 1, 1] and not false_air[1, 1, 4]


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """A tissue block with an air pocket on each side; the interval CT widens both, the update gets one."""
    import trimesh

    d = tmp_path_factory.mktemp("case")
    like = CT(hu=np.zeros(SHAPE, np.int16), spacing=SPACING, origin=ORIGIN, direction=np.eye(3))
    pct = np.full(SHAPE, 40, np.int16)
    pct[:, :, :2] = -1000
    gt, vict = pct.copy(), pct.copy()
    mrec = {"L": np.zeros(SHAPE, np.uint8), "R": np.zeros(SHAPE, np.uint8)}
    removed = np.zeros(SHAPE, np.uint8)
    # R (x < 0 in LPS, low x index) and L cavities
    gt[8:14, 14:24, 8:16] = -1000
    gt[8:14, 14:24, 28:36] = -1000
    vict[8:14, 15:24, 9:16] = -1000  # R: close to the truth
    vict[9:15, 14:26, 30:38] = -1000  # L: shifted, some false air and some missed
    for side, xs in (("R", slice(8, 17)), ("L", slice(28, 39))):
        mrec[side][7:16, 13:27, xs] = 1
    removed[(vict < -300) & (pct > -300)] = 1
    paths = {"pct": d / "pct.nrrd", "vict": d / "vict.nrrd", "gt": d / "gt.nrrd", "removed": d / "removed.nrrd",
             "mrec": d / "mrec.nrrd"}
    for name, arr in (("pct", pct), ("vict", vict), ("gt", gt), ("removed", removed)):
        write_ct_nrrd(like.with_values(arr), paths[name])
    write_ct_nrrd(like.with_values((mrec["L"] | mrec["R"]).astype(np.uint8)), paths["mrec"])
    for side in mrec:
        paths[f"mrec_{side}"] = d / f"mrec_{side}.nrrd"
        write_ct_nrrd(like.with_values(mrec[side]), paths[f"mrec_{side}"])
    # Register folders: a box surface around each cavity and cameras on a line through it.
    centre_z = ORIGIN[2] + SPACING[2] * 11.0  # the removed voxels' centroid slice
    for side, x in (("R", -7.0), ("L", 9.0)):
        folder = d / f"register_{side}"
        folder.mkdir()
        box = trimesh.creation.box(extents=(6.0, 8.0, 7.0))
        box = box.subdivide().subdivide().subdivide()  # vertices near every plane, for the paper mode
        box.apply_translation((x, 1.0, centre_z))
        box.invert()  # normals into the cavity's wall, seen from inside
        write_stl(box, folder / "registered.stl")
        ys = np.linspace(-2.0, 3.0, 6)
        centres = np.c_[np.full(6, x), ys, np.full(6, centre_z + 0.2)]
        labels = [f"frame_{n:05d}.png" for n in range(6)] + ["origin"]
        write_fcsv(Markups(labels=labels, points_lps=np.vstack([centres, [x, 0.5, centre_z]])),
                   folder / "registered_cameras.fcsv")
        frames = []
        for c in centres:  # looking along +y (posterior): camera z = LPS y, camera x = LPS x, camera y = -z
            R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, -R @ c
            frames.append({"name": "f", "cam_from_world": T.tolist()})
        (folder / "registered_cameras.json").write_text(json.dumps(
            {"width": 64, "height": 48, "K": [[40, 0, 32], [0, 40, 24], [0, 0, 1]], "units": "mm",
             "frames": frames}))
        paths[f"register_{side}"] = folder
    return paths


def test_comparison_figure_is_written_through_the_removed_centroid(case, tmp_path):
    out = tmp_path / "cmp.png"
    res = comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"],
                            {"L": case["mrec_L"], "R": case["mrec_R"]}, out, T_interval_from_pct=np.eye(4),
                            specimen="t", interval="ethmoid", dpi=60)
    assert out.is_file()
    w, h = _png_size(out)
    assert 500 < w < 1200 and 400 < h < 2000
    from vict.io import read_image

    removed = read_image(case["removed"]).hu > 0
    assert res["index_zyx"] == slice_index(removed)
    for side in ("L", "R"):
        side_removed = removed & (read_image(case[f"mrec_{side}"]).hu > 0)
        assert res["sagittal_x"][side] == slice_index(side_removed)[2]
    assert res["sagittal_x"]["R"] < 20 < res["sagittal_x"]["L"]
    assert res["false_air_voxels"] > 0 and res["missed_voxels"] > 0


def test_comparison_figure_takes_the_registration_from_the_metrics(case, tmp_path):
    T = np.eye(4)
    T[0, 3] = 50.0  # a shift that moves the interval CT out of view: no truth, so no disagreement
    metrics = {}
    for side in ("L", "R"):
        metrics[side] = tmp_path / f"{side}.json"
        metrics[side].write_text(json.dumps({"viCT": {"dsc": 0.5}, "static_pCT": {"dsc": 0.4},
                                             "ct_registration": {"T_interval_from_pct": T.tolist()}}))
    res = comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"],
                            {"L": case["mrec_L"], "R": case["mrec_R"]}, tmp_path / "cmp.png",
                            metrics_jsons=metrics, dpi=40)
    assert res["false_air_voxels"] == 0 and res["missed_voxels"] == 0


def test_comparison_figure_takes_the_registration_rule_register_interval_ct_wrote(case, tmp_path, caplog):
    """The study's figure reads register_ct/<specimen>/<interval>.json over the metrics' copy, and says when the
    two differ (metrics of an older registration)."""
    T = np.eye(4)
    T[0, 3] = 50.0  # out of view: no truth, so no disagreement
    reg = tmp_path / "ethmoid.json"
    reg.write_text(json.dumps({"T_interval_from_pct": T.tolist(), "direction": "pct -> interval"}))
    metrics = {}
    for side in ("L", "R"):
        metrics[side] = tmp_path / f"{side}.json"
        metrics[side].write_text(json.dumps({"viCT": {"dsc": 0.5}, "static_pCT": {"dsc": 0.4},
                                             "ct_registration": {"T_interval_from_pct": np.eye(4).tolist()}}))
    mrecs = {"L": case["mrec_L"], "R": case["mrec_R"]}
    with caplog.at_level("WARNING", logger="vict.report.comparison"):
        res = comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"], mrecs, tmp_path / "cmp.png",
                                metrics_jsons=metrics, ct_registration=reg, dpi=40)
    assert res["false_air_voxels"] == 0 and res["missed_voxels"] == 0
    assert "not the one the metrics were scored with" in caplog.text
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(VictError, match="rerun rule register_interval_ct"):
        comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"], mrecs, tmp_path / "x.png",
                          ct_registration=tmp_path / "bad.json", dpi=40)


def test_comparison_figure_marks_false_air_on_protected_structures(case, tmp_path):
    from PIL import Image

    from vict.io import read_image
    from vict.report.case_figures import PROTECTED_AIR_RGBA

    # A protected wall lateral to the L cavity: 2 of its columns lie where the viCT carved (x 36, 37),
    # the other 2 (x 38, 39) stayed tissue.
    labels = np.zeros(SHAPE, np.uint8)
    labels[9:15, 14:26, 36:40] = 1
    (tmp_path / "truth").mkdir()
    pct = read_image(case["pct"])
    write_ct_nrrd(pct.with_values(labels), tmp_path / "truth" / "protected.nrrd")
    kw = dict(T_interval_from_pct=np.eye(4), specimen="t", interval="ethmoid", dpi=60)
    res = comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"],
                            {"L": case["mrec_L"], "R": case["mrec_R"]}, tmp_path / "prot.png",
                            truth_dir=tmp_path / "truth", **kw)
    assert res["protected_false_air_voxels"] == 6 * 12 * 2
    plain = comparison_figure(case["pct"], case["vict"], case["gt"], case["removed"],
                              {"L": case["mrec_L"], "R": case["mrec_R"]}, tmp_path / "plain.png", **kw)
    assert "protected_false_air_voxels" not in plain

    def violet(path):  # pixels of the protected false-air colour in the panels (the legend is at the bottom)
        rgb = np.asarray(Image.open(path).convert("RGB"), float)[:-100] / 255
        return int((np.abs(rgb - np.array(PROTECTED_AIR_RGBA[:3])) < 0.12).all(axis=-1).sum())

    assert violet(tmp_path / "prot.png") > 20 and violet(tmp_path / "plain.png") == 0


def test_update_rays_figure_draws_in_plane_rays_of_both_sides(case, tmp_path):
    out = tmp_path / "rays.png"
    res = update_rays_figure(case["pct"], case["removed"], case["mrec"],
                             {"L": case["register_L"], "R": case["register_R"]}, out, mode="occlusion",
                             update_options={"occlusion_max_cameras": 6, "occlusion_pixels": [32, 24]},
                             specimen="t", interval="ethmoid", plane_tol_mm=1.0, dpi=60)
    assert out.is_file() and min(_png_size(out)) > 300
    from vict.io import read_image

    assert res["index_zyx"][0] == slice_index(read_image(case["removed"]).hu > 0)[0]
    for side in ("L", "R"):
        assert res["sides"][side]["cameras_near"] == 6
        assert 0 < res["sides"][side]["rays_drawn"] <= 4 * 9
    paper = update_rays_figure(case["pct"], case["removed"], case["mrec"], {"L": case["register_L"]},
                               tmp_path / "paper.png", mode="paper", dpi=40)
    assert paper["sides"]["L"]["rays_drawn"] > 0


def test_update_rays_figure_refuses_masks_of_another_grid(case, tmp_path):
    other = tmp_path / "small.nrrd"
    write_ct_nrrd(CT(hu=np.zeros((4, 4, 4), np.uint8), spacing=SPACING, origin=ORIGIN), other)
    with pytest.raises(VictError, match="not on the grid"):
        update_rays_figure(case["pct"], other, case["mrec"], {"L": case["register_L"]}, tmp_path / "x.png")


def _qc_inputs(tmp_path, rounds):
    qc = tmp_path / "qc.json"
    qc.write_text(json.dumps({"frames": 40, "held_out": 5, "render_width": 80, "render_height": 60,
                              "device": "cpu", "seconds": 12.0, "settings": {"tol": 0.01}, "rounds": rounds}))
    sfm = tmp_path / "sfm_report.json"
    sfm.write_text(json.dumps({"registered": 38, "total": 40, "mean_reprojection_error_px": 0.3,
                               "points3D": 900, "camera_model": "PINHOLE", "matching": "sequential"}))
    reg = tmp_path / "register_report.json"
    reg.write_text(json.dumps({"mode": "similarity", "scale": 3.1, "fre_mm": 1.2,
                               "landmarks": {"residuals_mm": {"L_a": 1.0, "L_b": 1.5, "L_c": 0.7},
                                             "loo_tre_mm": {"L_a": 2.0, "L_b": 2.5, "L_c": 1.1}}}))
    return qc, sfm, reg


def test_recon_qc_figure_with_and_without_depth_error(tmp_path):
    rounds = [{"round": 0, "iterations": 100, "train_psnr_db": 24.0, "heldout_psnr_db": 23.0},
              {"round": 1, "iterations": 50, "train_psnr_db": 25.0, "heldout_psnr_db": 24.0,
               "median_rel_depth_change": 0.2, "depth_supervised": True},
              {"round": 2, "iterations": 50, "train_psnr_db": 25.5, "heldout_psnr_db": 24.5,
               "median_rel_depth_change": 0.005, "median_rel_depth_error_nerf": 0.03,
               "median_depth_error_mm": 0.8}]
    qc, sfm, reg = _qc_inputs(tmp_path, rounds)
    out = tmp_path / "qc.png"
    res = recon_qc_figure(qc, sfm, reg, out, specimen="t", interval="complete", side="L", dpi=60)
    assert out.is_file() and 600 < _png_size(out)[0] < 1000
    assert res["rounds"] == [0, 1, 2]
    assert res["depth_error_keys"] == ["median_depth_error_mm", "median_rel_depth_error_nerf"]
    assert res["landmarks"] == ["L_a", "L_b", "L_c"]

    qc1, *_ = _qc_inputs(tmp_path, rounds[:1])
    res1 = recon_qc_figure(qc1, sfm, reg, tmp_path / "qc1.png", dpi=40)
    assert res1["rounds"] == [0] and res1["depth_error_keys"] == []


def test_recon_qc_figure_names_a_qc_without_rounds(tmp_path):
    qc, sfm, reg = _qc_inputs(tmp_path, [])
    with pytest.raises(VictError, match="no rounds"):
        recon_qc_figure(qc, sfm, reg, tmp_path / "qc.png")


def test_update_rays_figure_draws_the_rays_the_update_wrote(case, tmp_path):
    """The study's figure reads the update's rays.npz instead of casting the rays again: same rays drawn."""
    from vict.update import read_rays, update_ct_files

    # 6 cameras: the study's 8 agreeing views would carve nothing, and the slice would be a fallback's.
    opts = {"mode": "occlusion", "occlusion_max_cameras": 6, "occlusion_pixels": (32, 24), "min_views": 2}
    folders = [case["register_L"], case["register_R"]]
    update_ct_files(case["pct"], tmp_path / "vict", meshes=[f / "registered.stl" for f in folders],
                    cameras=[f / "registered_cameras.json" for f in folders], rays_path=tmp_path / "rays.npz",
                    mrec_path=tmp_path / "mrec.nrrd", removed_path=tmp_path / "removed.nrrd", **opts)
    mode, rays = read_rays(tmp_path / "rays.npz")
    assert mode == "occlusion" and len(rays) == 2 and all(len(s) == len(e) > 0 for s, e in rays)
    kw = dict(update_options={k: v for k, v in opts.items() if k != "mode"}, mode="occlusion", dpi=40)
    regs = {"L": case["register_L"], "R": case["register_R"]}
    read = update_rays_figure(case["pct"], tmp_path / "removed.nrrd", tmp_path / "mrec.nrrd", regs,
                              tmp_path / "read.png", rays=tmp_path / "rays.npz", **kw)
    cast = update_rays_figure(case["pct"], tmp_path / "removed.nrrd", tmp_path / "mrec.nrrd", regs,
                              tmp_path / "cast.png", **kw)
    assert read["sides"] == cast["sides"] and read["sides"]["L"]["rays_drawn"] > 0
    with pytest.raises(VictError, match="rays of a occlusion-mode update of 2 side"):
        update_rays_figure(case["pct"], tmp_path / "removed.nrrd", tmp_path / "mrec.nrrd", {"L": case["register_L"]},
                           tmp_path / "x.png", rays=tmp_path / "rays.npz", **kw)
