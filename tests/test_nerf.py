"""NeRF building blocks: hash and SH encodings, volume rendering weights, determinism, errors."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vict.errors import VictError  # noqa: E402
from vict.recon import nerf as N  # noqa: E402
from vict.recon.nerf_stage import preset, run_nerf_stage  # noqa: E402


def test_hash_encoding_shape_and_vertex_value():
    torch.manual_seed(0)
    enc = N.HashEncoding(levels=4, log2_table_size=10, features=2, base_resolution=4, max_resolution=32)
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    x = torch.rand(7, 3)
    assert enc(x).shape == (7, 8)
    # A point on a vertex of every level's grid (0.5 is one for even resolutions) returns the
    # vertex's table entry exactly, one per level.
    res = enc.resolution.long()
    assert bool((res % 2 == 0).all())
    p = torch.full((1, 3), 0.5)
    ijk = (res[:, None] // 2).expand(-1, 3)
    expected = enc.table[enc.vertex_index(ijk)].reshape(-1)
    assert torch.allclose(enc(p)[0], expected, atol=1e-6)
    # Level 0 is dense (stride 8 for its 5 vertices a side, 8^3 <= 1024), the rest hashed: both
    # paths are exercised.
    assert enc.dense.tolist() == [True, False, False, False]


def test_hash_encoding_continuous_and_differentiable():
    torch.manual_seed(1)
    enc = N.HashEncoding(levels=3, log2_table_size=8, features=2, base_resolution=4, max_resolution=16)
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    x = torch.rand(50, 3) * 0.9 + 0.05
    eps = 1e-5
    diff = (enc(x + eps) - enc(x)).abs().max()
    assert diff < 1e-2  # Lipschitz: at most ~ res * |table| * eps per axis
    out = enc(x).sum()
    out.backward()
    g = enc.table.grad
    assert g is not None and int((g.abs() > 0).any(1).sum()) > 20
    # Trilinear weights sum to one, so each point spreads unit gradient per level and feature.
    assert math.isclose(float(g.sum()), 50 * 3 * 2, rel_tol=1e-4)


def test_sh_values_and_orthonormality():
    d = torch.tensor([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, -1.0, 0.0]])
    y = N.sh_encoding(d, degree=4)
    assert y.shape == (3, 16)
    assert torch.allclose(y[:, 0], torch.full((3,), 0.28209479), atol=1e-7)
    c1 = math.sqrt(3.0 / (4.0 * math.pi))
    assert torch.allclose(y[:, 1:4], c1 * torch.stack([-d[:, 1], d[:, 2], -d[:, 0]], 1), atol=1e-6)
    assert N.sh_encoding(d, degree=2).shape == (3, 4)
    # Orthonormality by quadrature on a Fibonacci sphere: (4 pi / M) sum Y_i Y_j = I.
    m = 20000
    k = torch.arange(m, dtype=torch.float64) + 0.5
    z = 1 - 2 * k / m
    phi = math.pi * (1 + 5 ** 0.5) * k
    r = torch.sqrt(1 - z * z)
    pts = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], 1)
    Y = N.sh_encoding(pts, degree=4)
    gram = (4 * math.pi / m) * Y.T @ Y
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=2e-3)


def test_volume_weights_hand_computed():
    sigma = torch.tensor([[1.0, 2.0, 0.5]])
    delta = torch.tensor([[0.5, 0.25, 1.0]])
    w, trans = N.volume_weights(sigma, delta)
    # tau = 0.5, 0.5, 0.5: T = 1, e^-0.5, e^-1; w = T (1 - e^-0.5).
    a = 1 - math.exp(-0.5)
    assert torch.allclose(trans, torch.tensor([[1.0, math.exp(-0.5), math.exp(-1.0)]]), atol=1e-6)
    assert torch.allclose(w, torch.tensor([[a, math.exp(-0.5) * a, math.exp(-1.0) * a]]), atol=1e-6)
    assert math.isclose(float(w.sum()), 1 - math.exp(-1.5), rel_tol=1e-6)


def _toy_rays(n=2000, seed=0):
    """Rays from a sphere of cameras towards the cube centre, coloured by direction."""
    g = np.random.default_rng(seed)
    d = g.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = 0.5 - 0.45 * d
    rgb = 0.5 + 0.4 * np.sign(o - 0.5)
    t = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
    return N.RayBatch(origins=t(o), dirs=t(d), near=t(np.full(n, 0.01)), far=t(np.full(n, 0.9)),
                      z_per_t=t(np.ones(n)), rgb=t(rgb), mask=torch.ones(n, dtype=torch.bool))


def _train_tiny(rays, lr=1e-2, iterations=30):
    torch.manual_seed(3)
    field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
    occ = N.OccupancyGrid(resolution=16)
    res = N.train_field(field, rays, iterations=iterations, batch_rays=128, n_samples=16, lr=lr, lambda_d=0.0,
                        occupancy=occ, generator=torch.Generator().manual_seed(3), occ_every=8, occ_warmup=8,
                        log_every=10)
    return field, res


def test_training_is_deterministic_and_learns():
    rays = _toy_rays()
    f1, r1 = _train_tiny(rays)
    f2, r2 = _train_tiny(rays)
    assert r1.loss == r2.loss
    for a, b in zip(f1.parameters(), f2.parameters(), strict=True):
        assert torch.equal(a, b)
    assert r1.loss[-1] < r1.loss[0]


def test_learning_rate_decays_within_a_round_and_restarts_in_the_next():
    rays = _toy_rays(500)
    torch.manual_seed(3)
    field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
    kw = dict(batch_rays=64, n_samples=8, lr=1e-2, lambda_d=0.0, occupancy=None, generator=torch.Generator().manual_seed(0))
    res = N.train_field(field, rays, iterations=11, lr_final_fraction=0.1, **kw)
    assert res.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)  # the last iteration ran at 10%
    seen = []
    real_step = res.optimizer.step

    def spy(*a, **k):
        seen.append(res.optimizer.param_groups[0]["lr"])
        return real_step(*a, **k)

    res.optimizer.step = spy
    N.train_field(field, rays, iterations=3, lr_final_fraction=0.25, optimizer=res.optimizer, start_iteration=11, **kw)
    assert seen == pytest.approx([1e-2, 5e-3, 2.5e-3])  # from the base again, geometric
    with pytest.raises(ValueError, match="lr_final_fraction"):
        N.train_field(field, rays, iterations=1, lr_final_fraction=0.0, **kw)


def test_nan_loss_raises_clear_error():
    rays = _toy_rays(500)
    rays.rgb[:] = float("nan")
    with pytest.raises(VictError, match=r"diverged at iteration 0 \(loss nan\); lower the learning rate"):
        _train_tiny(rays, iterations=3)


def test_render_rays_depth_of_a_wall():
    """A field that is an opaque slab x > 0.6 renders the slab's colour at depth 0.6 - o_x."""

    class Slab(torch.nn.Module):
        def forward(self, x, d):
            sigma = torch.where(x[:, 0] > 0.6, 1e3, 0.0)
            return sigma, torch.full((x.shape[0], 3), 0.25)

    o = torch.tensor([[0.1, 0.5, 0.5]]).repeat(4, 1)
    d = torch.tensor([[1.0, 0.0, 0.0]]).repeat(4, 1)
    out = N.render_rays(Slab(), o, d, torch.full((4,), 0.01), torch.full((4,), 0.9), n_samples=512)
    assert torch.allclose(out.opacity, torch.ones(4), atol=1e-3)
    assert torch.allclose(out.rgb, torch.full((4, 3), 0.25), atol=1e-3)
    assert torch.allclose(out.depth, torch.full((4,), 0.5), atol=3e-3)
    assert torch.allclose(out.depth_median, torch.full((4,), 0.5), atol=3e-3)


def test_stage_refuses_few_frames(tmp_path):
    (tmp_path / "sfm").mkdir()
    cams = {"width": 8, "height": 6, "K": np.eye(3).tolist(), "units": "colmap",
            "frames": [{"name": f"f{i}", "cam_from_world": np.eye(4).tolist()} for i in range(3)]}
    (tmp_path / "sfm" / "cameras.json").write_text(json.dumps(cams))
    with pytest.raises(VictError, match="only 3 registered frames"):
        run_nerf_stage(tmp_path / "frames", tmp_path / "sfm", tmp_path / "out", config=preset("tiny"))
    assert not (tmp_path / "out").exists()


def _tube_stage_inputs(tmp_path):
    """FRAMES/images and SFM/cameras.json of a 10-frame 64x48 tube video with its true poses and sparse
    points from the true depth; returns (frames of cameras.json, true depth [10, 48, 64])."""
    import cv2

    from vict.simulate.endoscopy import render_video, tube_cavity

    scene = tube_cavity(spacing_mm=0.5, seed=0)
    video = render_video(scene.air_fraction, scene.origin_lps, scene.spacing_mm, scene.waypoints_lps,
                         scene.targets_lps, width=64, height=48, n_frames=10, seed=1, look="textured")
    (tmp_path / "frames" / "images").mkdir(parents=True)
    (tmp_path / "sfm").mkdir()
    frames = []
    for i, img in enumerate(video.frames):
        cv2.imwrite(str(tmp_path / "frames" / "images" / f"f{i:03d}.png"), img[:, :, ::-1])
        frames.append({"name": f"f{i:03d}", "cam_from_world": video.cam_from_world[i].tolist()})
    truth = np.where(np.isfinite(video.depth), video.depth, np.nan).astype(np.float32)
    # Sparse points from the true depth bound the scene, as the SfM's points do.
    u, v = np.meshgrid(np.arange(64) + 0.5, np.arange(48) + 0.5)
    pts = []
    for i in range(10):
        z = truth[i].reshape(-1)
        cam = (np.stack([u.reshape(-1), v.reshape(-1), np.ones(z.size)], 1) @ np.linalg.inv(video.K).T) * z[:, None]
        R, t = video.cam_from_world[i, :3, :3], video.cam_from_world[i, :3, 3]
        pts.append(((cam - t) @ R)[np.isfinite(z)][::10])
    (tmp_path / "sfm" / "cameras.json").write_text(json.dumps(
        {"width": 64, "height": 48, "K": video.K.tolist(), "units": "mm", "frames": frames,
         "points": np.concatenate(pts).tolist()}))
    return frames, truth


def test_stage_on_small_tube_writes_finite_depth_and_qc(tmp_path):
    """The whole stage on a 10-frame 64x48 tube video with true poses: finite depth for every
    frame at the frames' resolution, PSNR per round in qc.json, depth near the truth."""
    frames, truth = _tube_stage_inputs(tmp_path)
    cfg = dataclasses.replace(preset("tiny"), render_width=32, iterations=60, iterations_refine=20)
    report = run_nerf_stage(tmp_path / "frames", tmp_path / "sfm", tmp_path / "out", config=cfg, truth_depth=truth)
    out = np.load(tmp_path / "out" / "depth.npz")
    assert list(out["names"]) == [f"f{i:03d}" for i in range(10)]
    assert out["depth"].shape == out["depth_nerf"].shape == out["valid"].shape == (10, 48, 64)
    assert out["depth"].dtype == np.float32
    assert np.isfinite(out["depth_nerf"]).all()
    valid = out["valid"]
    assert np.isfinite(out["depth"][valid]).all() and np.isnan(out["depth"][~valid]).all()
    assert (valid.reshape(10, -1).mean(1) > 0.3).all()  # every frame has depth for fusion
    qc = json.loads((tmp_path / "out" / "qc.json").read_text())
    assert qc == json.loads(json.dumps(report))
    assert len(qc["rounds"]) == 2 and all(e["heldout_psnr_db"] > 12.0 for e in qc["rounds"])
    # Loose: 60 iterations on 8 forward-moving views constrain depth only roughly (about 0.6).
    assert 0.0 < qc["rounds"][0]["median_rel_depth_error_nerf"] < 1.0
    last = qc["rounds"][-1]
    assert 0.0 < last["change_pixels_fraction"] <= 1.0
    assert qc["converged"] == (last["median_rel_depth_change"] < qc["tol"])
    assert (tmp_path / "out" / "qc.png").stat().st_size > 1000
    vig = qc["vignetting"]  # the learned radial gain (on by default), reported
    assert len(vig["coefficients"]) == 3 and 0.0 < vig["widest_angle_deg"] < 90.0
    assert all(0.0 < g < 2.0 for g in vig["gain_at_fraction_of_widest_sin2"].values())
    # the cameras of the depth maps, for fusion: the SfM's, unrefined
    cams = json.loads((tmp_path / "out" / "cameras.json").read_text())
    assert cams["pose_refinement"] is None and qc["pose_refinement"] is None
    assert [f["cam_from_world"] for f in cams["frames"]] == [f["cam_from_world"] for f in frames]


def test_depth_change_counts_only_the_pixels_fusion_keeps():
    """The convergence test's change is taken where both rounds' depth is used: a black field-stop
    surround (or fog) whose depth swings between rounds must not hold the rounds open."""
    from vict.recon.nerf_stage import _depth_change

    prev = np.full((2, 4, 4), 10.0)
    depth = prev.copy()
    depth[:, :, 1:] *= 1.005  # kept pixels: 0.5% change
    depth[:, :, 0] = 30.0  # the surround: 200%
    used = np.ones_like(prev, bool)
    used[:, :, 0] = False
    on_used, on_all = _depth_change(depth, prev, used)
    assert on_used == pytest.approx(0.005)
    assert on_all == pytest.approx(0.005)  # the median over all still 0.5% here (3 of 4 columns) ...
    depth[:, :, :3] = 30.0  # ... but not once the surround is most of the frame
    used[:, :, :3] = False
    on_used, on_all = _depth_change(depth, prev, used)
    assert on_used == pytest.approx(0.005) and on_all == pytest.approx(2.0)
    assert _depth_change(depth, prev, np.zeros_like(used))[0] == float("inf")


def test_final_depth_rendered_finer_than_the_training_width(tmp_path):
    """depth_render_width: the same trained field's final maps rendered at twice the training width, so the
    depth is no longer constant over each training pixel's 2x2 frame pixels; same field, same depth scale."""
    _, truth = _tube_stage_inputs(tmp_path)
    cfg = dataclasses.replace(preset("tiny"), render_width=32, iterations=60, iterations_refine=20)
    maps = {}
    for width in (None, 64):
        out_dir = tmp_path / f"out_{width}"
        report = run_nerf_stage(tmp_path / "frames", tmp_path / "sfm", out_dir,
                                config=dataclasses.replace(cfg, depth_render_width=width))
        assert (report["depth_width"], report["depth_height"]) == ((64, 48) if width else (32, 24))
        maps[width] = dict(np.load(out_dir / "depth.npz"))
    fine, coarse = maps[64], maps[None]
    assert fine["depth"].shape == fine["valid"].shape == (10, 48, 64)
    assert np.isnan(fine["depth"][~fine["valid"]]).all() and np.isfinite(fine["depth"][fine["valid"]]).all()
    np.testing.assert_array_equal(fine["depth_nerf"], coarse["depth_nerf"])  # the training is the same
    blocks = fine["depth"].reshape(10, 24, 2, 32, 2)
    ok = np.isfinite(blocks).all(axis=(2, 4))
    varies = np.nanmax(blocks, axis=(2, 4)) > np.nanmin(blocks, axis=(2, 4))
    assert varies[ok].mean() > 0.5  # finer than one value per training pixel
    both = fine["valid"] & coarse["valid"]
    assert np.median(np.abs(fine["depth"][both] / coarse["depth"][both] - 1.0)) < 0.05
    good = both & np.isfinite(truth)
    err = {k: np.median(np.abs(m["depth"][good] - truth[good]) / truth[good]) for k, m in maps.items()}
    assert err[64] <= 1.1 * err[None]


def test_stage_with_pose_refinement_writes_the_corrected_cameras(tmp_path):
    """refine_poses: the cameras the depth maps were rendered from go to OUT/cameras.json (the first
    training frame, the gauge anchor, unmoved) and the report says how far they moved."""
    frames, _ = _tube_stage_inputs(tmp_path)
    cfg = dataclasses.replace(preset("tiny"), render_width=32, iterations=60, iterations_refine=20, refine_poses=True,
                              pose_start=20)
    report = run_nerf_stage(tmp_path / "frames", tmp_path / "sfm", tmp_path / "out", config=cfg)
    cams = json.loads((tmp_path / "out" / "cameras.json").read_text())
    assert cams["pose_refinement"] == "nerf" and [f["name"] for f in cams["frames"]] == [f["name"] for f in frames]
    moved = [not np.allclose(a["cam_from_world"], b["cam_from_world"], atol=1e-9)
             for a, b in zip(cams["frames"], frames)]
    assert not moved[0] and sum(moved) == 9
    summary = report["pose_refinement"]
    assert 0 < summary["rotation_deg_median"] <= summary["rotation_deg_max"] < 10
    assert 0 < summary["centre_median_of_depth"] < 0.5


def test_sparse_observations_leave_out_short_tracks_and_badly_fitted_points(tmp_path):
    import pycolmap

    from vict.recon.nerf_stage import _sparse_observations

    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 1, 1, 4
    options.num_points3D, options.num_points2D_without_point3D = 40, 0
    pycolmap.set_random_seed(0)
    rec = pycolmap.synthesize_dataset(options)
    ids = sorted(rec.points3D)
    for pid in ids[:10]:
        rec.points3D[pid].error = 2.5  # a slid track's point, as the final bundle adjustment leaves it
    for pid in ids[10:]:
        rec.points3D[pid].error = 0.3
    rec.write(str(tmp_path))
    images = sorted(rec.images.values(), key=lambda im: im.name)
    names = [im.name for im in images]
    poses = np.array([np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]) for im in images])

    every = _sparse_observations(tmp_path, names, poses, min_track=3)
    kept = _sparse_observations(tmp_path, names, poses, min_track=3, max_error_px=1.0)
    assert [len(o) for o in every] == [40] * 4  # every point is seen by all 4 frames
    assert [len(o) for o in kept] == [30] * 4
    assert [len(o) for o in _sparse_observations(tmp_path, names, poses, min_track=5)] == [0] * 4
    # z is the point's depth in the frame, at its observation
    good = {tuple(np.round(p2.xy, 4)): float((images[0].cam_from_world() * rec.points3D[p2.point3D_id].xyz)[2])
            for p2 in images[0].points2D if p2.has_point3D() and p2.point3D_id in ids[10:]}
    assert {tuple(np.round(o[:2], 4)) for o in kept[0]} == set(good)
    for u, v, z in kept[0]:
        assert z == pytest.approx(good[(round(u, 4), round(v, 4))], rel=1e-9)


def test_sparse_depth_maps_bins_points_by_working_pixel():
    from vict.recon.nerf_stage import sparse_depth_maps

    obs = [np.array([[0.2, 0.3, 2.0], [1.9, 1.9, 4.0], [1.1, 1.5, 6.0], [7.9, 5.9, 1.0], [9.0, 1.0, 3.0]]),
           np.zeros((0, 3))]
    # 8x6 frames at 4x3: a working pixel covers 2x2 frame pixels.
    out = sparse_depth_maps(obs, 4, 3, 8, 6)
    assert out.shape == (2, 3, 4) and np.isnan(out[1]).all()
    assert out[0, 0, 0] == 4.0  # median of 2, 4, 6
    assert out[0, 2, 3] == 1.0
    assert np.isfinite(out[0]).sum() == 2  # the point at u = 9 lies outside the frame


def test_exact_sparse_rays_pass_through_their_observations():
    """Each sparse observation gets a colourless ray of its own through its sub-pixel position: the point at
    the observation's depth along it projects back onto the observation, whatever working pixel it is in."""
    from vict.recon.nerf_stage import NerfConfig, _ray_batch

    K_full = np.array([[40.0, 0, 16.0], [0, 40.0, 12.0], [0, 0, 1]])
    w, h, full = 8, 6, (32, 24)
    K = np.diag([w / full[0], h / full[1], 1.0]) @ K_full
    pose = np.eye(4)
    pose[:3, 3] = [0.2, -0.1, 0.5]
    box = N.SceneBox(lo=np.array([-2.0, -2.0, -1.0]), scale=0.2)
    obs = [np.array([[3.3, 5.7, 2.0], [20.9, 13.2, 3.5], [31.5, 23.5, 1.5], [40.0, 3.0, 2.0]])]
    images, masks = np.zeros((1, h, w, 3), np.float32), np.ones((1, h, w), bool)
    batch, info = _ray_batch(obs, images, masks, K, pose[None], box, 0.01, np.array([0]),
                             NerfConfig(sparse_rays="exact"), full, torch.device("cpu"))
    n_pix = w * h
    assert batch.origins.shape[0] == n_pix + 3 and info["rays"] == 3  # the point at u = 40 is outside
    assert torch.isnan(batch.sparse_depth[:n_pix]).all() and not batch.mask[n_pix:].any()
    o, d, zpt = (x[n_pix:].double().numpy() for x in (batch.origins, batch.dirs, batch.z_per_t))
    z = batch.sparse_depth[n_pix:].double().numpy()
    X_cube = o + d * (z / zpt)[:, None]  # t = z / z_per_t
    X = X_cube / box.scale + box.lo
    x_cam = X @ pose[:3, :3].T + pose[:3, 3]
    uv = (x_cam @ K_full.T)[:, :2] / x_cam[:, 2:3]
    assert np.allclose(uv, obs[0][:3, :2], atol=1e-3) and np.allclose(x_cam[:, 2], z, atol=1e-4)
    # "pixel": the observations bin into their working pixels' own rays instead.
    batch_px, info_px = _ray_batch(obs, images, masks, K, pose[None], box, 0.01, np.array([0]),
                                   NerfConfig(sparse_rays="pixel"), full, torch.device("cpu"))
    assert batch_px.origins.shape[0] == n_pix and info_px["pixels"] == 3


def test_sparse_depth_term_pulls_the_surface_to_the_points():
    """Colour alone cannot place a uniformly grey wall; its sparse points' depth can."""
    n = 3000
    g = np.random.default_rng(0)
    o = np.column_stack([np.full(n, 0.1), g.uniform(0.3, 0.7, n), g.uniform(0.3, 0.7, n)])
    d = np.tile([1.0, 0.0, 0.0], (n, 1))
    t = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
    sparse = np.full(n, np.nan)
    sparse[::5] = 0.5  # the wall at x = 0.6
    rays = N.RayBatch(origins=t(o), dirs=t(d), near=t(np.full(n, 0.01)), far=t(np.full(n, 0.85)),
                      z_per_t=t(np.ones(n)), rgb=t(np.full((n, 3), 0.4)), mask=torch.ones(n, dtype=torch.bool),
                      sparse_depth=t(sparse))

    def depth_after(lambda_sparse):
        torch.manual_seed(0)
        field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
        N.train_field(field, rays, iterations=150, batch_rays=256, n_samples=32, lr=1e-2, lambda_d=0.0,
                      lambda_sparse=lambda_sparse, occupancy=None, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            out = N.render_rays(field, rays.origins[:200], rays.dirs[:200], rays.near[:200], rays.far[:200],
                                n_samples=64)
        return float(out.depth_median.median())

    assert abs(depth_after(1.0) - 0.5) < 0.05


class _Slab(torch.nn.Module):
    """An opaque slab x > 0.6 of colour 0.25."""

    def forward(self, x, d):
        return torch.where(x[:, 0] > 0.6, 1e3, 0.0), torch.full((x.shape[0], 3), 0.25)


def test_tip_light_and_gain_scale_the_colour_hand_computed():
    # The wall is 0.5 from the camera: (0.25 / 0.5)^1 = 0.5 of its radiance, times the ray's gain.
    light = N.TipLight(power=1.0, t_ref=0.25, t_min=0.025)
    o = torch.tensor([[0.1, 0.5, 0.5]]).repeat(2, 1)
    d = torch.tensor([[1.0, 0.0, 0.0]]).repeat(2, 1)
    out = N.render_rays(_Slab(), o, d, torch.full((2,), 0.01), torch.full((2,), 0.9), n_samples=512, light=light,
                        gain=torch.tensor([1.0, 3.0]))
    assert torch.allclose(out.rgb[:, 0], torch.tensor([0.125, 0.375]), atol=2e-3)
    assert torch.allclose(out.depth_median, torch.full((2,), 0.5), atol=3e-3)  # depth is untouched
    assert torch.allclose(light.factor(torch.tensor([0.0, 0.025, 0.5])), torch.tensor([10.0, 10.0, 0.5]))


def test_exposure_gains_interpolate_held_out_frames_in_log():
    exp = N.Exposure(4)
    with torch.no_grad():
        exp.log_gain.copy_(torch.tensor([0.0, 5.0, math.log(4.0), 7.0]))
    g = exp.gains(np.array([True, False, True, False]))
    # Frame 1 lies between frames 0 and 2 (gain sqrt(1 * 4)); frame 3 takes its last neighbour's.
    assert np.allclose(g, [1.0, 2.0, 4.0, 4.0])
    assert torch.allclose(exp(torch.tensor([2, 0])), torch.tensor([4.0, 1.0]))


def test_exposure_is_learned_per_frame():
    """The same grey wall seen by two frames, the second at twice the exposure: the learned gains
    take the ratio (the field alone cannot, every ray sees the same wall along the same direction)."""
    n = 2000
    g = np.random.default_rng(0)
    o = np.column_stack([np.full(n, 0.1), g.uniform(0.3, 0.7, n), g.uniform(0.3, 0.7, n)])
    frame = np.arange(n) % 2
    t = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
    rays = N.RayBatch(origins=t(o), dirs=t(np.tile([1.0, 0.0, 0.0], (n, 1))), near=t(np.full(n, 0.01)),
                      far=t(np.full(n, 0.85)), z_per_t=t(np.ones(n)),
                      rgb=t(np.repeat((0.2 + 0.2 * frame)[:, None], 3, 1)),
                      mask=torch.ones(n, dtype=torch.bool), frame=torch.as_tensor(frame))
    torch.manual_seed(0)
    field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
    exp = N.Exposure(2)
    res = N.train_field(field, rays, iterations=200, batch_rays=256, n_samples=16, lr=1e-2, lambda_d=0.0,
                        occupancy=None, generator=torch.Generator().manual_seed(0), exposure=exp)
    ratio = float(torch.exp(exp.log_gain[1] - exp.log_gain[0]).detach())
    assert abs(ratio - 2.0) < 0.1
    assert res.train_psnr > 35.0
    rays.frame = None
    with pytest.raises(ValueError, match="needs rays.frame"):
        N.train_field(field, rays, iterations=1, batch_rays=8, n_samples=4, lr=1e-2, lambda_d=0.0, occupancy=None,
                      generator=torch.Generator().manual_seed(0), exposure=exp)


def test_training_with_light_and_exposure_is_deterministic():
    rays = _toy_rays(800)
    rays.frame = torch.arange(800) % 4

    def train():
        torch.manual_seed(3)
        field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
        exp = N.Exposure(4)
        res = N.train_field(field, rays, iterations=20, batch_rays=128, n_samples=16, lr=1e-2, lambda_d=0.0,
                            occupancy=N.OccupancyGrid(resolution=16), generator=torch.Generator().manual_seed(3),
                            occ_every=8, occ_warmup=8, log_every=10, exposure=exp, lambda_opaque=0.1,
                            light=N.TipLight(power=0.9, t_ref=0.45, t_min=0.045))
        return res.loss, exp.log_gain.detach().clone()

    (l1, g1), (l2, g2) = train(), train()
    assert l1 == l2 and torch.equal(g1, g2)
    assert not torch.equal(g1, torch.zeros(4))  # the gains were trained
