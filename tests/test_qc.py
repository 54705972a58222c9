"""The per-reconstruction QC against truth (vict.qc), on a hand-made scene with known errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from vict.geometry import backproject
from vict.io import Markups, write_fcsv
from vict.qc import recon_qc, rotation_errors_deg

W, H, Z = 64, 48, 10.0  # image size and the wall's distance, mm
K = np.array([[32.0, 0, W / 2], [0, 32.0, H / 2], [0, 0, 1]])  # a pixel: 0.31 mm on the wall


def _scene(tmp_path, *, shift_mm=(0.0, 0.0, 0.0), depth_bias_mm=0.0):
    """Cameras along x looking at the wall z = 10 mm; the reconstruction is the truth under a
    similarity (s = 0.2), with a depth bias; the registration is the true one plus ``shift_mm``."""
    s, R, t = 0.2, Rotation.from_euler("xyz", [20, -10, 35], degrees=True).as_matrix(), np.array([1.0, -2.0, 0.5])
    truth, rec, sfm, nerf, fuse, reg = (tmp_path / n for n in ("truth", "rec", "sfm", "nerf", "fuse", "reg"))
    for d in (truth, sfm, nerf, fuse, reg):
        d.mkdir()
    names = [f"frame_{i:05d}" for i in range(6)]
    true_frames, est_frames = [], []
    for i, name in enumerate(names):
        c = np.array([2.0 * i, 0.3 * i * i, 0.5 * np.sin(i)])
        P = np.eye(4)
        P[:3, 3] = -c
        true_frames.append({"name": name, "cam_from_world": P.tolist()})
        Q = np.eye(4)
        Q[:3, :3] = R.T
        Q[:3, 3] = -R.T @ t - s * c
        est_frames.append({"name": f"{name}.png", "cam_from_world": Q.tolist()})
    depth = np.full((6, H, W), Z - 0.0, np.float32)
    (truth / "cameras_complete_L.json").write_text(json.dumps({"width": W, "height": H, "K": K.tolist(),
                                                               "units": "mm", "frames": true_frames}))
    np.savez(truth / "depth_complete_L.npz", depth_mm=depth, names=np.array(names))
    (sfm / "cameras.json").write_text(json.dumps({"width": W, "height": H, "K": K.tolist(), "units": "colmap",
                                                  "frames": est_frames}))
    est = (depth + depth_bias_mm) * s
    np.savez(nerf / "depth.npz", names=np.array([f"{n}.png" for n in names]), depth=est, depth_nerf=est * 1.1,
             valid=np.ones_like(est, bool), depth_stereo=est)
    import trimesh

    v = np.array([[0, 0, Z], [10, 0, Z], [10, 5, Z], [0, 5, Z]], float)  # inside every view's union
    v_rec = s * v @ R.T + t
    trimesh.Trimesh(v_rec, [[0, 1, 2], [0, 2, 3]]).export(fuse / "recon.stl")
    T = np.eye(4)
    T[:3, :3] = R.T / s
    T[:3, 3] = -R.T @ t / s + np.asarray(shift_mm)
    (reg / "rec_to_ct.json").write_text(json.dumps({"matrix": T.tolist(), "scale": 1 / s, "fre_mm": 0.3,
                                                    "method": "landmarks"}))
    write_fcsv(Markups(labels=["L_a", "L_b", "R_c"], points_lps=np.array([[0, 0, Z], [5, 5, Z], [9, 1, Z]])),
               tmp_path / "landmarks_ct.fcsv")
    (truth / "anatomy.json").write_text(json.dumps({"landmarks": [{"label": "L_a", "side": "L"},
                                                                  {"label": "L_b", "side": "L"},
                                                                  {"label": "R_c", "side": "R"}]}))
    return dict(surface_step=1, sfm_dir=sfm, nerf_dir=nerf, fuse_dir=fuse, truth_dir=truth, interval="complete", side="L",
                register_dir=reg, landmarks_ct=tmp_path / "landmarks_ct.fcsv")


def test_exact_reconstruction_has_zero_errors(tmp_path):
    q = recon_qc(**_scene(tmp_path))
    assert q["pose"]["scale_mm_per_unit"] == pytest.approx(5.0)
    assert q["pose"]["centre_rms_mm"] < 1e-9 and q["pose"]["rotation_max_deg"] < 1e-5
    assert q["depth"]["final"]["median_abs_mm"] == pytest.approx(0.0, abs=1e-5)
    assert q["depth"]["nerf_only"]["median_signed_mm"] == pytest.approx(1.0, rel=1e-4)  # 10% too far
    # (the true surface is the true depth maps' points: half a pixel's diagonal from any point of it)
    assert q["surface"]["accuracy_mm"]["max"] < 0.23 and q["surface"]["fraction_within_1mm"] == 1.0
    assert q["registration"]["tre_max_mm"] < 1e-9 and set(q["registration"]["tre_mm"]) == {"L_a", "L_b"}


def test_known_depth_bias_and_registration_shift_are_measured(tmp_path):
    q = recon_qc(**_scene(tmp_path, shift_mm=(0.0, 1.5, 0.0), depth_bias_mm=-0.5))
    assert q["depth"]["final"]["median_signed_mm"] == pytest.approx(-0.5, abs=1e-4)
    assert q["depth"]["final"]["median_abs_mm"] == pytest.approx(0.5, abs=1e-4)
    assert q["registration"]["tre_mean_mm"] == pytest.approx(1.5)
    assert q["registration"]["surface_displacement_mm"]["max"] == pytest.approx(1.5)


def test_tre_is_split_into_the_landmarks_clicked_on_the_reconstruction_and_the_others(tmp_path):
    """A registration turned by 2 degrees about L_a, the one landmark clicked: L_a is exact, L_b (7.1 mm away,
    beyond what was clicked) is off by 7.1 mm x 2 sin(1 degree); without the registration's report no split."""
    kw = _scene(tmp_path)
    assert "tre_clicked_max_mm" not in recon_qc(**kw)["registration"]
    reg = kw["register_dir"]
    T = np.asarray(json.loads((reg / "rec_to_ct.json").read_text())["matrix"])
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    a = np.array([0.0, 0.0, Z])
    turn[:3, 3] = a - turn[:3, :3] @ a
    (reg / "rec_to_ct.json").write_text(json.dumps({"matrix": (turn @ T).tolist(), "scale": 5.0, "fre_mm": 0.3,
                                                    "method": "landmarks"}))
    (reg / "register_report.json").write_text(json.dumps({"landmarks": {"labels": ["L_a"]}}))
    r = recon_qc(**kw)["registration"]
    off = np.hypot(5.0, 5.0) * 2 * np.sin(np.radians(1.0))
    assert r["tre_clicked_landmarks"] == 1 and r["tre_not_clicked_landmarks"] == 1
    assert r["tre_clicked_max_mm"] == pytest.approx(0.0, abs=1e-6)
    assert r["tre_not_clicked_max_mm"] == pytest.approx(off, rel=1e-6) == r["tre_not_clicked_mean_mm"]
    assert r["tre_max_mm"] == pytest.approx(off, rel=1e-6)


def test_cameras_of_the_depth_maps_are_scored_when_the_nerf_wrote_them(tmp_path):
    """With NERF/cameras.json (the cameras of the depth maps, refined or not), those are scored, not the SfM's;
    the NeRF's rounds, convergence and time come from its qc.json."""
    kw = _scene(tmp_path)
    sfm_cams = json.loads((kw["sfm_dir"] / "cameras.json").read_text())
    (kw["nerf_dir"] / "cameras.json").write_text(json.dumps(sfm_cams))
    shifted = json.loads(json.dumps(sfm_cams))
    shifted["frames"][3]["cam_from_world"][0][3] += 0.5  # the SfM's cameras now differ from the NeRF's
    (kw["sfm_dir"] / "cameras.json").write_text(json.dumps(shifted))
    (kw["nerf_dir"] / "qc.json").write_text(json.dumps(
        {"rounds": [{"heldout_psnr_db": 20.0}, {"heldout_psnr_db": 21.5, "median_rel_depth_change": 0.004}],
         "converged": True, "seconds": 12.5}))
    q = recon_qc(**kw)
    assert q["pose"]["cameras"] == "nerf" and q["pose"]["centre_rms_mm"] < 1e-9
    assert q["nerf"] == {"heldout_psnr_db": [20.0, 21.5], "train_psnr_db": [None, None], "heldout_psnr_final_db": 21.5,
                         "rounds": 2, "converged": True, "depth_change": 0.004, "seconds": 12.5}
    (kw["nerf_dir"] / "cameras.json").unlink()
    q = recon_qc(**kw)
    assert q["pose"]["cameras"] == "sfm" and q["pose"]["centre_rms_mm"] > 0.1


def test_qc_tables_tabulate_every_case_and_count_convergence(tmp_path):
    from vict.report.qc_table import qc_summary, qc_table, write_qc_tables

    kw = _scene(tmp_path)
    (kw["nerf_dir"] / "qc.json").write_text(json.dumps({"rounds": [{}, {"median_rel_depth_change": 0.02}],
                                                        "converged": False, "seconds": 100.0}))
    qc_dir = tmp_path / "qc" / "synth09"
    qc_dir.mkdir(parents=True)
    q = recon_qc(**kw)
    (qc_dir / "complete_L.json").write_text(json.dumps(q))
    q["side"], q["nerf"]["converged"], q["nerf"]["seconds"] = "R", True, 200.0
    del q["surface"]  # a case without a fused surface: NaN, left out of the summary
    (qc_dir / "complete_R.json").write_text(json.dumps(q))
    paths = sorted(qc_dir.glob("*.json"))
    table = qc_table(paths)
    assert list(table["side"]) == ["L", "R"] and set(table["specimen"]) == {"synth09"}
    assert list(table["nerf_converged"]) == [0.0, 1.0] and np.isnan(table["surface_within_1mm"][1])
    summ = qc_summary(table).set_index("measure")
    assert summ.loc["nerf_seconds", "mean"] == 150.0 and summ.loc["nerf_seconds", "max"] == 200.0
    assert summ.loc["surface_within_1mm", "n"] == 1 and summ.loc["surface_within_1mm", "mean"] == 1.0
    out = {k: tmp_path / f"{k}.{ext}" for k, ext in (("csv", "csv"), ("summary_csv", "csv"), ("summary_md", "md"))}
    write_qc_tables(paths, **out)
    assert "converged in 1 of 2 cases" in out["summary_md"].read_text()
    assert len(pd.read_csv(out["csv"])) == 2


def test_rotation_error_and_backprojection():
    R = Rotation.from_euler("z", 3, degrees=True).as_matrix()
    err = rotation_errors_deg(R[None], np.eye(3)[None], np.eye(3))
    assert err[0] == pytest.approx(3.0)
    d = np.full((2, 3), 4.0)
    P = np.eye(4)
    pts = backproject(d, np.array([[1.0, 0, 1.5], [0, 1.0, 1.0], [0, 0, 1]]), P)
    assert np.allclose(pts[:, 2], 4.0) and pts.shape == (6, 3)
    assert np.allclose(pts[0], [(0.5 - 1.5) * 4, (0.5 - 1.0) * 4, 4])


def test_depth_against_points_fits_the_scale_and_finds_bad_frames():
    from vict.qc import depth_against_points

    # A wall at z = 10 (reference units) seen by 3 cameras looking along +z; the reconstruction's
    # units are 4x smaller, and its third frame is 30% too far.
    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-6, 6, 4000), rng.uniform(-4, 4, 4000), np.full(4000, 10.0)])
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, -0.5, 0.5]
    depth = np.full((3, 48, 64), 10.0 / 4)
    depth[2] *= 1.3
    depth[0, :, :8] = np.nan  # invalid pixels are skipped
    out = depth_against_points(depth, K, poses, pts)
    assert out["scale"] == pytest.approx(4.0)
    assert out["per_frame"][0] == pytest.approx(0.0, abs=1e-9) and out["per_frame"][1] == pytest.approx(0.0, abs=1e-9)
    assert out["per_frame"][2] == pytest.approx(0.3, rel=1e-6)
    assert out["usable_fraction"] == pytest.approx(2 / 3)
    assert out["median_rel_error"] == pytest.approx(0.0, abs=1e-9)
    # Points hidden behind the wall (z = 14, same pixels) are not compared: the nearest per cell wins.
    hidden = pts.copy()
    hidden[:, 2] = 14.0
    again = depth_against_points(depth, K, poses, np.concatenate([pts, hidden]))
    assert again["scale"] == pytest.approx(4.0) and again["per_frame"][0] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="reference poses"):
        depth_against_points(depth, K, poses[:2], pts)


def test_resample_depth_to_the_working_grid():
    from vict.qc import resample_depth

    truth = np.arange(2 * 4 * 6, dtype=np.float32).reshape(2, 4, 6)
    half = resample_depth(truth, (2, 3))
    assert half.shape == (2, 2, 3)
    assert half[0, 0, 0] == pytest.approx(np.median([0, 1, 6, 7]))
    truth[0, :2, :2] = np.inf  # beyond the field stop: inf where the whole block is beyond it
    assert np.isinf(resample_depth(truth, (2, 3))[0, 0, 0])
    assert resample_depth(truth, (4, 4)) is None  # another aspect ratio
    third = resample_depth(np.ones((1, 9, 12), np.float32), (6, 8))  # 1.5x: the pixel under each centre
    assert third.shape == (1, 6, 8) and np.all(third == 1)


def test_depth_against_points_at_a_given_scale_and_hidden_points():
    from vict.qc import depth_against_points, visible_points

    K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    rng = np.random.default_rng(1)
    wall = np.column_stack([rng.uniform(-6, 6, 3000), rng.uniform(-4, 4, 3000), np.full(3000, 10.0)])
    poses = np.eye(4)[None]
    depth = np.full((1, 48, 64), 2.0)  # 10 / 4 would be right: at scale 4 the depth is 20% short
    out = depth_against_points(depth, K, poses, wall, scale=4.0)
    assert out["scale"] == 4.0 and out["median_rel_error"] == pytest.approx(0.2)
    # Points on a sphere seen from outside: only the near cap is visible.
    d = rng.normal(size=(4000, 3))
    sphere = d / np.linalg.norm(d, axis=1, keepdims=True) + [0, 0, 10]
    vis = visible_points(sphere, np.zeros(3))
    assert 0.3 < len(vis) / len(sphere) < 0.6
    assert np.all(sphere[vis, 2] < 10.2)  # the cap that faces the camera


def _model_and_truth(tmp_path, *, truth_scale):
    """A noise-free COLMAP model (pycolmap's synthetic dataset, one pinhole camera) written to SFM/sparse, and
    its truth: the same scene ``truth_scale`` times larger, depth maps holding each observation's true z."""
    import pycolmap

    from vict.qc import sfm_points_qc

    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_frames_per_rig, options.num_points3D = 1, 8, 300
    options.camera_model_id = pycolmap.CameraModelId.PINHOLE
    options.camera_params = [400.0, 400.0, 320.0, 240.0]
    options.camera_width, options.camera_height = 640, 480
    options.num_points2D_without_point3D = 0
    rec = pycolmap.synthesize_dataset(options)
    (tmp_path / "sparse").mkdir(parents=True)
    rec.write(tmp_path / "sparse")
    images = sorted((rec.image(i) for i in rec.reg_image_ids()), key=lambda im: im.name)
    true_by, depth = {}, {}
    for im in images:
        stem = im.name.rsplit(".", 1)[0]
        P = np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]])
        P[:3, 3] *= truth_scale
        true_by[stem] = P
        d = np.full((480, 640), np.nan, np.float32)
        for p2 in im.points2D:
            if p2.has_point3D():
                X = rec.points3D[p2.point3D_id].xyz * truth_scale
                d[int(p2.xy[1]), int(p2.xy[0])] = P[2, :3] @ X + P[2, 3]
        depth[stem] = d
    K = np.array([[400.0, 0, 320], [0, 400, 240], [0, 0, 1]])
    return sfm_points_qc(tmp_path, depth, K, true_by, scale=5.0)


def test_sfm_points_qc_measures_the_models_own_geometry(tmp_path):
    """The SfM model against its truth: exact points and tracks give zero errors; a model whose scene is 10%
    too small for the scale given (truth 5.5 mm a unit, scale 5) shows points 10% too near, every frame
    alike, while its tracks, which do not depend on the scale, stay exact."""
    exact = _model_and_truth(tmp_path / "a", truth_scale=5.0)
    assert exact["observations"] > 500
    assert exact["median_rel_depth_error"] < 1e-4
    assert exact["frame_depth_ratio_p10"] == pytest.approx(1.0, abs=1e-4)
    assert exact["track_px_median"] < 0.01 and set(exact["track_px_by_gap"]) >= {"1-1", "2-3", "4-7"}
    small = _model_and_truth(tmp_path / "b", truth_scale=5.5)
    assert small["median_rel_depth_error"] == pytest.approx(0.1, abs=1e-4)
    assert small["frame_depth_ratio_p10"] == pytest.approx(1.1, abs=1e-4)
    assert small["frame_depth_ratio_p90"] == pytest.approx(1.1, abs=1e-4)
    assert small["track_px_median"] < 0.01
