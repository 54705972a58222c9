"""Tests of structure from motion (pycolmap) on a rendered video, its failure path, and Umeyama alignment."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vict.errors import VictError
from vict.geometry import camera_centres, similarity_align, umeyama
from vict.recon.mapping import GLOBAL_MARGIN_DEG
from vict.recon.sfm import run_sfm
from vict.simulate.endoscopy import render_video, tube_cavity


def _write_frames(frames, folder):
    import cv2

    folder.mkdir()
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{i:04d}.png"), frame[:, :, ::-1])


@pytest.fixture(scope="module")
def video():
    tube = tube_cavity(spacing_mm=0.5, seed=0)
    return render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4],
                        tube.targets_lps, width=160, height=120, n_frames=25, seed=0, texture_seed=0, look="textured")


@pytest.mark.parametrize("features", ["flow", "sift"])
def test_sfm_recovers_the_rendered_camera_path(video, tmp_path, features):
    _write_frames(video.frames, tmp_path / "frames")
    K = video.K
    intrinsics = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 160, "height": 120,
                  "dist": [0, 0, 0, 0]}
    out = tmp_path / "sfm"
    report = run_sfm(tmp_path / "frames", out, intrinsics=intrinsics, seed=0, features=features)
    assert report["features"] == features and report["camera"] == "given"
    assert set(report["stage_s"]) == ({"tracks", "verification", "mapping", "final_bundle_adjustment"}
                                      if features == "flow" else
                                      {"features_and_matching", "mapping", "final_bundle_adjustment"})
    assert report["final_bundle_adjustment"]["loss"] == "cauchy"

    assert report["total"] == 25
    assert report["registered"] >= 23
    assert report["mean_reprojection_error_px"] < 1.0
    assert report["mean_keypoints_per_frame"] > 150
    assert report["camera_model"] == "PINHOLE"
    # the candidate mappers (2 incremental seeds and the global mapper) and the one kept
    mappers = report["mappers"]
    assert [(m["mapper"], m["seed"]) for m in mappers] == [("incremental", 0), ("incremental", 1), ("global", 0)]
    kept = [m for m in mappers if m["kept"]]
    assert len(kept) == 1 and kept[0]["registered"] == report["registered"]
    assert all(m["pairs"] > 20 and m["rotation_residual_deg"] < 5 for m in mappers if m["registered"])
    eligible = [m for m in mappers if m["registered"] >= 0.8 * max(n["registered"] for n in mappers)]
    best_incremental = min(m["rotation_residual_deg"] for m in eligible if m["mapper"] == "incremental")
    glob = mappers[-1]
    if kept[0]["mapper"] == "global":
        assert glob["gain_deg"] > GLOBAL_MARGIN_DEG
    else:
        assert kept[0]["rotation_residual_deg"] == best_incremental
        assert glob["gain_deg"] is None or glob["gain_deg"] <= GLOBAL_MARGIN_DEG
    # the global model holds no frame that no incremental run registered
    assert glob["registered"] <= max(m["registered"] for m in mappers[:-1])
    assert json.loads((out / "sfm_report.json").read_text())["registered"] == report["registered"]
    assert {p.name for p in (out / "sparse").iterdir()} >= {"cameras.bin", "images.bin", "points3D.bin"}

    cameras = json.loads((out / "cameras.json").read_text())
    assert cameras["units"] == "colmap" and (cameras["width"], cameras["height"]) == (160, 120)
    np.testing.assert_allclose(cameras["K"], K, atol=1e-6)  # fixed, not refined
    index = [int(f["name"][6:10]) for f in cameras["frames"]]
    assert index == sorted(index) and len(index) == report["registered"]
    est = camera_centres(np.array([f["cam_from_world"] for f in cameras["frames"]]))
    truth = camera_centres(video.cam_from_world)
    path_mm = np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
    _, _, _, residuals = similarity_align(est, truth[index])
    assert np.sqrt(np.mean(residuals ** 2)) < 0.02 * path_mm


def test_too_few_registered_frames_raises_and_leaves_nothing(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    frames = tmp_path / "noise"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"frame_{i:04d}.png"), rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
    out = tmp_path / "sfm"
    with pytest.raises(VictError, match=r"registered \d+ of 3 frames; need at least"):
        run_sfm(frames, out, min_registered_fraction=0.9)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noise"]


def test_bad_inputs_are_user_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(VictError, match="found 0 image"):
        run_sfm(tmp_path / "empty", tmp_path / "out")
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(2):
        cv2.imwrite(str(frames / f"{i}.png"), np.zeros((120, 160, 3), np.uint8))
    with pytest.raises(VictError, match="intrinsics are for 320 x 240"):
        run_sfm(frames, tmp_path / "out", intrinsics={"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 320,
                                                       "height": 240})
    assert not (tmp_path / "out").exists()


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 3.0]
    s, R_est, t = umeyama(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-10)
    s_rigid, _, _ = umeyama(src, src @ R.T, with_scale=False)
    assert s_rigid == 1.0
    # A reflection is never returned: mirrored points give a proper rotation and a residual.
    _, R_m, _, res = similarity_align(src, src * [-1, 1, 1])
    assert np.linalg.det(R_m) == pytest.approx(1.0) and res.max() > 0.1
    with pytest.raises(ValueError, match="collinear"):
        umeyama(np.outer(np.arange(4), [1, 2, 3]), np.outer(np.arange(4), [3, 2, 1]))


def test_flow_sfm_is_reproducible(video, tmp_path):
    """Same model twice, and the same whether the seeds' mappers run one after another or in parallel."""
    _write_frames(video.frames[:12], tmp_path / "frames")
    a = run_sfm(tmp_path / "frames", tmp_path / "a", seed=0, workers=1)
    b = run_sfm(tmp_path / "frames", tmp_path / "b", seed=0, workers=2)
    assert a["camera"] == "estimated" and a["camera_model"] == "SIMPLE_RADIAL"
    assert (tmp_path / "a" / "cameras.json").read_bytes() == (tmp_path / "b" / "cameras.json").read_bytes()
    assert a["mappers"] == b["mappers"]
    for name in ("points3D.bin", "images.bin"):
        assert (tmp_path / "a" / "sparse" / name).read_bytes() == (tmp_path / "b" / "sparse" / name).read_bytes()
    assert json.loads((tmp_path / "a" / "sfm_report.json").read_text())["camera"] == "estimated"


@pytest.mark.parametrize("content, message", [
    ('{"f_x": 100, "fy": 100, "cx": 80, "cy": 60, "width": 160, "height": 120}',
     r"intrinsics\.json: intrinsics lack fx \(it has unknown key\(s\) f_x\)"),
    ('{"fx": -1, "fy": 100, "cx": 80, "cy": 60, "width": 160, "height": 120}', r"key 'fx' must be a positive number"),
    ('{"fx": 100, "fy": 100, "cx": 80, "cy": 60, "width": 160, "height": 120, "dist": [0, 0]}',
     r"key 'dist' must be four numbers"),
    ("{fx: 1}", r"intrinsics\.json: cannot read intrinsics"),
])
def test_intrinsics_file_errors_name_the_file_and_key(tmp_path, content, message):
    from vict.recon.sfm import read_intrinsics

    path = tmp_path / "intrinsics.json"
    path.write_text(content)
    with pytest.raises(VictError, match=message):
        read_intrinsics(path)


def test_sfm_config_rejects_unknown_options():
    from vict.recon.sfm import SfmConfig

    with pytest.raises(VictError, match="unknown SfM option"):
        SfmConfig.from_options(featurez="flow")
    with pytest.raises(ValueError, match="features must be"):
        SfmConfig(features="orb")
    assert SfmConfig.from_options(pair_gaps=[1, 2], max_features=None).pair_gaps == (1, 2)


def test_global_mapper_is_a_candidate_when_asked(video, tmp_path):
    _write_frames(video.frames, tmp_path / "frames")
    K = video.K
    intrinsics = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 160, "height": 120}
    report = run_sfm(tmp_path / "frames", tmp_path / "sfm", intrinsics=intrinsics, mapper_seeds=1, global_mapper=True)
    assert [(m["mapper"], m["seed"]) for m in report["mappers"]] == [("incremental", 0), ("global", 0)]
    glob = report["mappers"][1]
    assert glob["registered"] >= 23 and glob["rotation_residual_deg"] < 5
    assert sum(m["kept"] for m in report["mappers"]) == 1


def test_the_flow_front_end_tracks_with_the_sfm_settings():
    from vict.recon.sfm import SfmConfig

    cfg = SfmConfig(max_features=321, clahe_clip=1.5, fb_max_px=0.3, flatten_sigma_px=9.0, anchor=False)
    t = cfg.tracker_config()
    assert (t.max_features, t.clahe_clip, t.fb_max_px, t.flatten_sigma_px, t.anchor) == (321, 1.5, 0.3, 9.0, False)
    assert SfmConfig().tracker_config().anchor and SfmConfig.from_options(anchor=None).anchor


def _noisy_synthetic_model(pycolmap, outlier_fraction: float):
    """COLMAP's synthetic scene (12 frames of one pinhole camera, 300 points seen by all) with 0.3 px noise on
    every observation and a 6 px jump on ``outlier_fraction`` of them (a track that slid), and its true
    centres."""
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 1, 1, 12
    options.num_points3D, options.num_points2D_without_point3D = 300, 0
    options.camera_model_id = pycolmap.CameraModelId.PINHOLE
    options.camera_params, options.camera_width, options.camera_height = [500.0, 500.0, 320.0, 240.0], 640, 480
    pycolmap.set_random_seed(0)
    rec = pycolmap.synthesize_dataset(options)
    truth = np.array([rec.images[i].projection_center() for i in sorted(rec.reg_image_ids())])
    rng = np.random.default_rng(0)
    for i in sorted(rec.images):
        for p in rec.images[i].points2D:
            jump = rng.choice([-6.0, 6.0], 2) if rng.random() < outlier_fraction else 0.0
            p.xy = p.xy + rng.normal(0.0, 0.3, 2) + jump
    return rec, truth


def test_final_bundle_adjustment_is_robust_to_slid_tracks():
    import pycolmap

    from vict.recon.sfm import SfmConfig, _final_bundle_adjustment

    def centre_error(rec, truth):
        est = np.array([rec.images[i].projection_center() for i in sorted(rec.reg_image_ids())])
        _, _, _, residuals = similarity_align(est, truth)
        return residuals.mean() / np.linalg.norm(truth - truth.mean(0), axis=1).mean()

    robust, truth = _noisy_synthetic_model(pycolmap, 0.15)
    summary = _final_bundle_adjustment(pycolmap, {0: robust}, fixed_camera=True, cfg=SfmConfig())
    assert summary["loss"] == "cauchy" and summary["loss_scale_px"] == SfmConfig().final_ba_loss_px
    squared, _ = _noisy_synthetic_model(pycolmap, 0.15)
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_principal_point = False
    pycolmap.bundle_adjustment(squared, options)  # COLMAP's default: a squared loss
    # the squared loss spreads the outliers over the poses (0.31% of the scene's size here), Cauchy's does not (0.06%)
    assert centre_error(robust, truth) < 0.4 * centre_error(squared, truth)
    assert centre_error(robust, truth) < 1e-3
    off, _ = _noisy_synthetic_model(pycolmap, 0.15)
    assert _final_bundle_adjustment(pycolmap, {0: off}, fixed_camera=True,
                                    cfg=SfmConfig(final_ba_loss_px=0)) is None
    assert centre_error(off, truth) < 1e-9  # untouched
    with pytest.raises(ValueError, match="final_ba"):
        SfmConfig(final_ba_loss_px=-1)
