"""Tests of the endoscopic video renderer: conventions, camera path, determinism, image content, mp4.

``tube_video`` has the textured look (the earlier one), ``real_video`` the realistic default.
"""

from __future__ import annotations

import numpy as np
import pytest

from vict.errors import VictError
from vict.geometry import camera_centres
from vict.simulate.endoscopy import (
    field_stop_radius,
    intrinsics_matrix,
    radial_gain,
    read_mp4,
    render_video,
    scope_intrinsics,
    tube_cavity,
    write_mp4,
)

SPACING = 1.0
PLANE_Y = 30.0  # mm: the wall of the plane scene


@pytest.fixture(scope="module")
def tube():
    return tube_cavity(spacing_mm=0.5, seed=3)


@pytest.fixture(scope="module")
def tube_video(tube):
    return render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4],
                        tube.targets_lps, width=160, height=120, n_frames=12, seed=1, texture_seed=2, look="textured")


@pytest.fixture(scope="module")
def real_video(tube):
    return render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps, tube.targets_lps,
                        width=320, height=180, n_frames=12, seed=1, texture_seed=2)


def outside_stop(width, height):
    """Pixels whose centre lies outside the realistic look's field stop."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.hypot(u - width / 2, v - height / 2) > field_stop_radius(height)


def plane_scene():
    """Air for y < PLANE_Y, tissue beyond; the 0.5 level lies exactly on y = PLANE_Y (linear ramp)."""
    origin = np.array([-40.0, 0.0, -40.0])
    shape = (81, 41, 81)  # z, y, x at 1 mm
    y = origin[1] + np.arange(shape[1]) * SPACING
    air = np.clip(0.5 + (PLANE_Y - y) / SPACING, 0.0, 1.0).astype(np.float32)
    return np.broadcast_to(air[None, :, None], shape).copy(), origin


def test_intrinsics_matrix_pixel_centres():
    K = intrinsics_matrix(320, 240, 90.0)
    np.testing.assert_allclose(K, [[160.0, 0.0, 160.0], [0.0, 160.0, 120.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("look", ["realistic", "textured"])
def test_plane_depth_and_projection_match_pose_and_K(look):
    air, origin = plane_scene()
    waypoints = np.array([[0.0, 8.0, 0.0], [0.0, 12.0, 0.0]])
    video = render_video(air, origin, SPACING, waypoints, np.zeros((0, 3)), width=64, height=36, n_frames=5,
                         seed=4, look=look)
    np.testing.assert_array_equal(video.K, scope_intrinsics(64, 36, None, look))
    # Truth where tissue is seen: everywhere but beyond the realistic field stop.
    seen = ~outside_stop(64, 36) if look == "realistic" else np.ones((36, 64), bool)
    assert np.array_equal(np.isfinite(video.depth), np.broadcast_to(seen, video.depth.shape))
    K, T = video.K, video.cam_from_world
    h, w = video.depth.shape[1:]
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    for i in range(len(T)):
        R, t = T[i, :3, :3], T[i, :3, 3]
        c = -R.T @ t
        # z-depth of the plane y = PLANE_Y along each pixel's ray, from the pose and K alone.
        expected = (PLANE_Y - c[1]) / (rays_cam @ R)[..., 1]
        np.testing.assert_allclose(video.depth[i][seen], expected[seen], atol=0.02)
        # A point on the plane projects to the pixel whose depth says it is there.
        p_world = np.array([1.5, PLANE_Y, -2.0])
        p_cam = R @ p_world + t
        uv = (K @ p_cam)[:2] / p_cam[2]
        col, rowi = int(uv[0]), int(uv[1])  # pixel (col, row) spans [col, col + 1)
        assert abs(video.depth[i, rowi, col] - p_cam[2]) < 0.25
    # The scope looks along the path (+y, posterior) with the patient's superior up on screen.
    assert np.all(T[:, 2, 1] > 0.95)
    assert np.all(T[:, 1, 2] < -0.9)
    assert np.all(T[:, 0, 0] > 0.9)  # image right = patient's left (+x LPS), seen from the front


def test_camera_centres_keep_clearance_in_air(tube):
    import open3d as o3d
    from skimage.measure import marching_cubes

    # Waypoints pulled 4 mm off the tube axis (radius about 5 mm): the path must be pushed back.
    off = tube.waypoints_lps + np.array([4.0, 0.0, 0.0])
    video = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, off, tube.targets_lps,
                         width=16, height=12, n_frames=40, clearance_mm=2.0)
    centres = camera_centres(video.cam_from_world)
    verts, faces, _, _ = marching_cubes(tube.air_fraction, 0.5, spacing=(tube.spacing_mm,) * 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((verts[:, ::-1] + tube.origin_lps).astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    dist = scene.compute_distance(o3d.core.Tensor(centres.astype(np.float32))).numpy()
    assert dist.min() >= 2.0 - 0.15
    idx = np.rint((centres - tube.origin_lps) / tube.spacing_mm).astype(int)[:, ::-1]
    assert np.all(tube.air_fraction[idx[:, 0], idx[:, 1], idx[:, 2]] > 0.99)
    # Roughly constant speed: no step more than 2.5x the mean one, all forward.
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert steps.max() < 2.5 * steps.mean()
    assert np.all(np.diff(centres[:, 1]) > -0.2)


def test_consecutive_views_overlap(tube_video):
    T = tube_video.cam_from_world
    rel = np.einsum("nij,nkj->nik", T[1:, :3, :3], T[:-1, :3, :3])
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angle.max() < 8.0
    step = np.linalg.norm(np.diff(camera_centres(T), axis=0), axis=1)
    assert step.max() < 0.5 * np.median(tube_video.depth)


def test_render_is_deterministic(tube, tube_video):
    again = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4],
                         tube.targets_lps, width=160, height=120, n_frames=12, seed=1, texture_seed=2, look="textured")
    np.testing.assert_array_equal(again.frames, tube_video.frames)
    np.testing.assert_array_equal(again.cam_from_world, tube_video.cam_from_world)
    other = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4],
                         tube.targets_lps, width=160, height=120, n_frames=12, seed=2, texture_seed=2, look="textured")
    assert np.abs(other.cam_from_world - tube_video.cam_from_world).max() > 1e-3


def test_realistic_render_is_deterministic(tube, real_video):
    again = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps, tube.targets_lps,
                         width=320, height=180, n_frames=12, seed=1, texture_seed=2)
    np.testing.assert_array_equal(again.frames, real_video.frames)
    np.testing.assert_array_equal(again.depth, real_video.depth)


def test_texture_is_fixed_in_the_world(tube, tube_video):
    """Another interval (tissue changed out of the way of the path) looks the same where the
    walls did not change; another texture_seed changes every wall."""
    air = tube.air_fraction.copy()
    y = tube.origin_lps[1] + np.arange(air.shape[1]) * tube.spacing_mm
    air[:, y > 55.0] = 0.0  # "resect" backwards: the far end of the tube closes earlier
    changed = render_video(air, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4], tube.targets_lps,
                           width=160, height=120, n_frames=12, seed=1, texture_seed=2, look="textured")
    np.testing.assert_array_equal(changed.cam_from_world, tube_video.cam_from_world)
    same = np.all(changed.frames == tube_video.frames, axis=-1)
    assert 0.6 < same.mean() < 1.0  # the far end differs, the near walls are identical
    near = tube_video.depth < 15.0
    assert same[near].mean() > 0.99
    retextured = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps[:4],
                              tube.targets_lps, width=160, height=120, n_frames=12, seed=1, texture_seed=3,
                              look="textured")
    assert np.abs(retextured.frames.astype(float) - tube_video.frames).mean() > 8.0


def test_frames_look_like_mucosa(tube_video):
    import cv2

    f = tube_video.frames
    assert f.dtype == np.uint8 and f.shape == (12, 120, 160, 3)
    assert 50 < f.mean() < 200
    assert f.std() > 25
    r, g, b = (f[..., k].mean() for k in range(3))
    assert r > g + 20 and r > b + 20  # pink-red
    sift = cv2.SIFT_create()
    kps = [len(sift.detect(cv2.cvtColor(fr, cv2.COLOR_RGB2GRAY), None)) for fr in f[::4]]
    assert min(kps) > 50  # a blur of sigma 2 px leaves about 4
    assert np.isfinite(tube_video.depth).all() and tube_video.depth.dtype == np.float32
    assert (f.max(axis=-1) > 0).mean() > 0.99  # the full rectangle is image: no field stop
    np.testing.assert_allclose(tube_video.K, intrinsics_matrix(160, 120, 90.0))


def test_radial_gain_is_the_real_scopes():
    """The realistic look dims off-axis rays as the NeRF learned the real sequence's frames dim (bench_real_depth.py:
    0.82 at 25.5 degrees, 0.56 at 37.4, in the frames' values, gamma 2.2); textured keeps the lens's cos^2."""
    cos = np.cos(np.radians([0.0, 25.5, 37.4]))
    np.testing.assert_allclose(radial_gain(cos) ** (1 / 2.2), [1.0, 0.82, 0.56], atol=0.015)
    np.testing.assert_allclose(radial_gain(cos, "textured"), cos ** 2, rtol=1e-6)
    assert np.all(np.diff(radial_gain(np.cos(np.radians(np.linspace(0, 45, 46))))) < 0)


def test_realistic_normals_lose_the_voxel_terraces():
    """Marching cubes on a binary voxel surface (a sphere, as the carved walls of the phantom, whose boundary
    voxels are about half without partial volume) leaves terraces in the vertex normals: neighbouring normals
    jump where the true ones turn by a few degrees. The realistic look smooths them to the sphere's own turn
    (their shading edges were SIFT corners that real mucosa lacks, bench/bench_sim_realism.py)."""
    from skimage.measure import marching_cubes

    from vict.simulate.endoscopy import _NORMAL_SMOOTHING, _smooth_normals

    r_vox, n = 14.3, 40
    zyx = np.mgrid[:n, :n, :n] - (n - 1) / 2
    verts, faces, normals, _ = marching_cubes((np.sqrt((zyx ** 2).sum(0)) < r_vox).astype(float), 0.5)
    true = verts - (n - 1) / 2
    true /= np.linalg.norm(true, axis=1, keepdims=True)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])

    def turn_deg(nrm):  # angle between the normals at the two ends of every mesh edge
        return np.degrees(np.arccos(np.clip((nrm[edges[:, 0]] * nrm[edges[:, 1]]).sum(1), -1.0, 1.0)))

    true_p90 = np.percentile(turn_deg(true), 90)
    few, used = (np.percentile(turn_deg(_smooth_normals(normals, faces, n_iter=k)), 99) for k in (3, _NORMAL_SMOOTHING))
    assert used < 1.3 * true_p90 < few
    assert used < 0.6 * few


def test_realistic_frames_dim_off_axis_by_the_radial_gain():
    """A wall facing the scope: with the light's inverse-square falloff and Lambert's cosine divided out, the
    frames' linear values fall from 20 to 35 degrees off-axis as the radial gain does (0.45; cos^2 would be 0.76)."""
    air, origin = plane_scene()
    video = render_video(air, origin, SPACING, np.array([[0.0, 8.0, 0.0], [0.0, 12.0, 0.0]]), np.zeros((0, 3)),
                         width=320, height=180, n_frames=3, seed=4)
    K = video.K
    u, v = np.meshgrid(np.arange(320) + 0.5, np.arange(180) + 0.5)
    cos = 1.0 / np.linalg.norm(np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1), axis=-1)
    theta = np.degrees(np.arccos(cos))
    inner, outer = (theta > 18) & (theta < 22), (theta > 33) & (theta < 37)
    expected = radial_gain(np.cos(np.radians([35.0])))[0] / radial_gain(np.cos(np.radians([20.0])))[0]
    for frame, depth in zip(video.frames, video.depth, strict=True):
        linear = (frame.astype(float).mean(axis=-1) / 255.0) ** 2.2
        lit = [(linear[sel] * ((depth[sel] / cos[sel]) ** 2 + 1.0) / cos[sel]).mean() for sel in (inner, outer)]
        ratio = lit[1] / lit[0]
        assert abs(ratio / expected - 1.0) < 0.12, (ratio, expected)


def test_realistic_frames_have_a_field_stop(real_video):
    f = real_video.frames
    assert f.shape == (12, 180, 320, 3)  # 16:9
    out = outside_stop(320, 180)
    assert out[:, 0].all() and out[:, -1].all()  # black left and right of the circle
    assert not out[0, 160] and not out[-1, 160]  # the circle is clipped by the sensor's top and bottom
    assert f[:, out].max() == 0
    assert np.isinf(real_video.depth[:, out]).all() and np.isfinite(real_video.depth[:, ~out]).all()
    lit = f[:, ~out].astype(float)
    assert 40 < lit.mean() < 160
    r, g, b = (lit[..., k].mean() for k in range(3))
    assert r > g + 20 and r > b + 20  # pink-red


def test_realistic_look_is_as_hard_for_sift_as_real_video(real_video, tube_video):
    """SIFT finds about 0.5 keypoints per visible kilopixel in real sinus video at 320 px width
    (bench/bench_sim_realism.py); the realistic look must stay near that, the textured one far above."""
    import cv2

    sift = cv2.SIFT_create()
    inside = (~outside_stop(320, 180)).astype(np.uint8)
    inside = cv2.erode(inside, np.ones((5, 5), np.uint8))

    def density(frames, mask):
        n = sum(len(sift.detect(cv2.cvtColor(fr, cv2.COLOR_RGB2GRAY), mask)) for fr in frames)
        return n / (len(frames) * mask.sum() / 1000.0)

    realistic = density(real_video.frames, inside)
    textured = density(tube_video.frames, np.ones(tube_video.frames.shape[1:3], np.uint8))
    assert 0.1 < realistic < 2.0
    assert textured > 3.0 * realistic


def test_realistic_noise_is_the_real_videos(real_video):
    """The sensor noise is calibrated on the real sequence (bench/bench_sim_realism.py: Immerkaer's estimate 1.12
    gray levels there at 640 px, about 1.1 in the synthetic video through the frames stage). Rendered straight at
    320x180 the same sensor gives about 2.3; the earlier, twice as noisy sensor gave 5.1, and none 0.7."""
    import cv2

    from vict.recon.frames import noise_sigma

    inside = ~outside_stop(320, 180)
    sigmas = [noise_sigma(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), inside) for f in real_video.frames]
    assert 1.2 < np.median(sigmas) < 3.5, np.median(sigmas)


def test_frames_stage_finds_the_circular_stop(real_video, tmp_path):
    from vict.recon.frames import extract_frames

    write_mp4(real_video.frames, tmp_path / "v.mp4", fps=10)
    report = extract_frames(tmp_path / "v.mp4", tmp_path / "frames", working_width=320, min_frames=4)
    assert report["border"] == "circle"


def test_path_outside_air_is_an_error(tube):
    with pytest.raises(VictError, match="air"):
        render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps + [15.0, 0, 0],
                     tube.targets_lps, width=16, height=12, n_frames=4)


def test_mp4_round_trip(tube_video, tmp_path):
    path = tmp_path / "v.mp4"
    write_mp4(tube_video.frames, path, fps=10)
    back = read_mp4(path)
    assert back.shape == tube_video.frames.shape
    assert np.abs(back.astype(float) - tube_video.frames).mean() < 4.0
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


def test_realistic_motion_blur_follows_the_shutter(tube):
    """The realistic look blurs each pixel along its image motion for the shutter's share of the frame interval
    (:data:`vict.simulate.endoscopy.SHUTTER`, a 30 frames-a-second camera's exposure): a longer shutter gives
    softer frames, none gives the sharpest, and the default lies between none and the 35% of a 10 frames-a-second
    interval that the simulator had before. Same seeds, so only the blur differs."""
    import cv2

    from vict.simulate.endoscopy import SHUTTER

    # The centre of the field: the motion there is a few pixels a frame, and the black beyond the stop is not
    # smeared into it.
    yy, xx = np.mgrid[0:180, 0:320]
    inside = np.hypot(xx + 0.5 - 160, yy + 0.5 - 90) < 50

    def sharpness(shutter):
        video = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps,
                             tube.targets_lps, width=320, height=180, n_frames=24, seed=1, texture_seed=2,
                             shutter=shutter)
        return np.mean([cv2.Laplacian(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float32), cv2.CV_32F)[inside].var()
                        for f in video.frames[4:-4]])

    none, default, long = sharpness(0.0), sharpness(SHUTTER), sharpness(0.35)
    assert 0 < SHUTTER < 0.35
    assert none > 1.05 * default and default > 1.05 * long, (none, default, long)
    with pytest.raises(ValueError, match="shutter"):
        sharpness(1.5)
