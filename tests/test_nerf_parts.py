"""The NeRF's parts one at a time (vict.recon.nerf.*): each section checks what its part promises on
inputs small enough to know the answer; tests/test_nerf.py checks them together and the stage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import look_at

torch = pytest.importorskip("torch")

from vict.errors import VictError  # noqa: E402
from vict.recon import nerf as N  # noqa: E402
from vict.recon.nerf import renderer, sampler  # noqa: E402


def _t(a):
    return torch.as_tensor(np.asarray(a, np.float32))


# --- encodings ---------------------------------------------------------------------------------


def _hash(seed=0, **kw):
    torch.manual_seed(seed)
    enc = N.HashEncoding(**{"levels": 3, "log2_table_size": 10, "features": 2, "base_resolution": 4,
                            "max_resolution": 24, **kw})
    with torch.no_grad():
        enc.table.uniform_(-1, 1)
    return enc


def test_hash_encoding_returns_the_table_entry_at_a_grid_corner_and_the_mean_at_a_cell_centre():
    enc = _hash()
    res = enc.resolution.long().tolist()
    g = np.random.default_rng(0)
    for lv, n in enumerate(res):
        ijk = torch.as_tensor(g.integers(0, n, size=(5, 3)))
        feats = enc(ijk.float() / n).view(5, enc.levels, enc.features)[:, lv]
        rows = enc.vertex_index(ijk[:, None, :].expand(-1, enc.levels, 3))[:, lv]
        assert torch.allclose(feats, enc.table[rows], atol=1e-5)
        # The centre of the cell with corner ijk weighs its 8 corners 1/8 each.
        corners = torch.stack([ijk + torch.tensor([i, j, k]) for i in (0, 1) for j in (0, 1) for k in (0, 1)], 1)
        rows8 = enc.vertex_index(corners[:, :, None, :].expand(-1, -1, enc.levels, 3))[..., lv]
        mid = enc((ijk.float() + 0.5) / n).view(5, enc.levels, enc.features)[:, lv]
        assert torch.allclose(mid, enc.table[rows8].mean(1), atol=1e-5)


def test_hash_encoding_dense_levels_give_every_vertex_its_own_row():
    enc = _hash(levels=2, log2_table_size=12, base_resolution=6, max_resolution=40)
    assert enc.dense.tolist() == [True, False]  # 7 vertices a side, stride 8: 8^3 <= 4096
    n = int(enc.resolution[0]) + 1
    ijk = torch.stack(torch.meshgrid(*[torch.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
    rows = enc.vertex_index(ijk.expand(-1, 2, 3))
    assert len(torch.unique(rows[:, 0])) == n ** 3
    assert int(rows[:, 1].min()) >= enc.table_size  # level 1 indexes its own part of the table


def test_hash_encoding_matches_the_plain_gather_in_value_and_gradient():
    """The fused forward (embedding_bag) and hand-written backward (index_add_) against autograd
    through the plain formula sum_c w_c table[idx_c]."""
    enc = _hash(seed=2)
    x = torch.rand(64, 3, generator=torch.Generator().manual_seed(2))
    g = torch.randn(64, enc.out_dim, generator=torch.Generator().manual_seed(3))
    (enc(x) * g).sum().backward()
    fused = enc.table.grad.clone()
    enc.table.grad = None
    idx, w = enc.corners(x)
    plain = (enc.table[idx.long()] * w[..., None]).sum(2).reshape(64, -1)
    assert torch.allclose(enc(x), plain, atol=1e-6)
    (plain * g).sum().backward()
    assert torch.allclose(fused, enc.table.grad, atol=1e-5)
    assert torch.allclose(w.sum(-1), torch.ones(64, enc.levels)) and bool((w >= 0).all())


def test_hash_encoding_gradient_in_the_points_is_the_trilinear_one():
    """With points that require a gradient (pose refinement) the encoding is differentiable in them too:
    the same value, and the gradient of the plain gather-and-weigh written with autograd."""
    enc = _hash()
    x = torch.rand(64, 3, generator=torch.Generator().manual_seed(3)) * 0.9 + 0.05
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    fa = enc(xa)
    idx, _ = enc.corners(x)
    fb = (enc.corner_weights(xb)[..., None] * enc.table[idx.long()]).sum(-2).reshape(64, -1)
    assert torch.allclose(fa, fb, atol=1e-6) and torch.allclose(fa, enc(x), atol=1e-6)
    probe = torch.randn_like(fa)
    (fa * probe).sum().backward()
    (fb * probe).sum().backward()
    assert torch.allclose(xa.grad, xb.grad, rtol=1e-4, atol=1e-4) and float(xa.grad.abs().max()) > 0.1
    assert enc(x).requires_grad and not x.requires_grad  # table-only gradient when the points need none


def test_frequency_encoding_and_sh_degree_checks():
    enc = N.FrequencyEncoding(octaves=3)
    x = torch.tensor([[0.25, 0.5, 1.0]])
    y = enc(x)
    assert enc.out_dim == y.shape[1] == 21
    assert torch.allclose(y[0, :3], x[0])
    # sin(2^k pi x) of axis 0 (x = 0.25) for k = 0, 1, 2 come first, then axis 1's, axis 2's, and the cosines.
    assert torch.allclose(y[0, 3:6], torch.tensor([math.sin(math.pi / 4), 1.0, 0.0]), atol=1e-6)
    assert torch.allclose(y[0, 12:15], torch.tensor([math.cos(math.pi / 4), 0.0, -1.0]), atol=1e-6)
    with pytest.raises(ValueError, match="degree must be 1..4"):
        N.sh_encoding(torch.zeros(1, 3), degree=5)


# --- field -------------------------------------------------------------------------------------


def test_field_density_does_not_depend_on_the_direction_and_colour_does():
    torch.manual_seed(0)
    field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)
    with torch.no_grad():
        field.encoder.table.uniform_(-1, 1)
    x = torch.rand(32, 3)
    d1 = torch.nn.functional.normalize(torch.randn(32, 3), dim=1)
    s1, c1 = field(x, d1)
    s2, c2 = field(x, -d1)
    assert torch.equal(s1, s2) and not torch.allclose(c1, c2)
    assert torch.equal(field.density(x), s1)
    assert bool((s1 > 0).all()) and bool(((c1 > 0) & (c1 < 1)).all())
    with pytest.raises(ValueError, match="encoding must be"):
        N.NerfField(encoding="grid")


# --- lighting ----------------------------------------------------------------------------------


def test_exposure_without_trained_frames_keeps_gain_one():
    exp = N.Exposure(3)
    with torch.no_grad():
        exp.log_gain.fill_(2.0)
    assert np.array_equal(exp.gains(np.zeros(3, bool)), np.ones(3))
    assert N.TipLight(power=0.0, t_ref=0.3, t_min=0.01).factor(torch.tensor([0.1, 5.0])).tolist() == [1.0, 1.0]


def test_vignetting_is_one_on_axis_and_its_polynomial_in_sin2_off_axis():
    scale = 0.05  # cube units per world unit: z_per_t = cos(theta) / scale
    vig = N.Vignetting(scale, sin2_max=0.5)
    cos = np.array([1.0, math.sqrt(0.75), math.sqrt(0.5)])  # sin^2 = 0, 0.25, 0.5
    assert np.allclose(vig.gain(cos / scale), 1.0)  # untrained: no dimming
    with torch.no_grad():
        vig.coef.copy_(torch.tensor([-0.2, -0.1, 0.3]))
    s = np.array([0.0, 0.5, 1.0])  # sin^2 over sin2_max
    want = np.exp(-0.2 * s - 0.1 * s ** 2 + 0.3 * s ** 3)
    assert np.allclose(vig.gain(cos / scale), want, atol=1e-6)
    assert np.allclose(vig.profile(np.array([0.0, 0.25, 0.5])), want, atol=1e-6)
    with pytest.raises(ValueError, match="sin2_max"):
        N.Vignetting(scale, sin2_max=0.0)


def test_vignetting_is_learned_from_a_wall_dimmed_off_axis():
    """A grey wall (its depth given by sparse points) seen by five cameras side by side, each image
    darkening as cos^2 of the off-axis angle: one point of the wall is seen at different angles, so
    neither its albedo nor (with the colour independent of the direction, ``sh_degree`` 1) a
    view-dependent colour can take the dimming. The learned radial gain does."""
    n = 3000
    g = np.random.default_rng(1)
    theta = np.arccos(1 - g.uniform(0, 1 - math.cos(math.radians(35)), n))
    phi = g.uniform(0, 2 * math.pi, n)
    d = np.column_stack([np.cos(theta), np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi)])
    o = np.column_stack([np.full(n, 0.1), 0.5 + 0.1 * (np.arange(n) % 5 - 2), np.full(n, 0.5)])
    rays = N.RayBatch(origins=_t(o), dirs=_t(d), near=_t(np.full(n, 0.01)), far=_t(np.full(n, 0.85)),
                      z_per_t=_t(np.cos(theta)), rgb=_t(np.repeat((0.5 * np.cos(theta) ** 2)[:, None], 3, 1)),
                      mask=torch.ones(n, dtype=torch.bool),
                      sparse_depth=_t(np.where(np.arange(n) % 10 == 0, 0.5, np.nan)))  # the wall at x = 0.6

    def fit(vignetting):
        torch.manual_seed(0)
        field = N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8, sh_degree=1)
        return N.train_field(field, rays, iterations=200, batch_rays=256, n_samples=32, lr=1e-2, lambda_d=0.0,
                             lambda_sparse=0.1, occupancy=None, generator=torch.Generator().manual_seed(0),
                             vignetting=vignetting)

    vig = N.Vignetting(1.0, sin2_max=float(np.sin(theta).max() ** 2))
    res = fit(vig)
    cos30 = math.cos(math.radians(30))
    assert abs(vig.gain(np.array([cos30]))[0] - cos30 ** 2) < 0.05  # 0.75 at 30 degrees
    assert res.train_psnr > fit(None).train_psnr + 5.0


# --- poses -------------------------------------------------------------------------------------


def test_so3_exp_is_rodrigues_and_smooth_at_zero():
    import cv2

    rng = np.random.default_rng(0)
    for omega in [*rng.normal(size=(4, 3)), np.array([1e-6, -2e-6, 0.5e-6]), np.zeros(3)]:
        R = N.so3_exp(torch.as_tensor(omega, dtype=torch.float64)).numpy()
        assert np.allclose(R, cv2.Rodrigues(omega)[0], atol=1e-10)
    omega = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    N.so3_exp(omega)[:, 0, 1].sum().backward()  # d R01 / d omega_z = -1 at zero
    assert np.allclose(omega.grad.numpy(), [[0, 0, -1], [0, 0, -1]])


def test_pose_correction_moves_rays_as_the_corrected_camera_and_keeps_its_anchor():
    """The rays that PoseCorrection makes of a camera's pixel rays are the corrected camera's pixel rays."""
    box = N.SceneBox.from_points(np.array([[0.0, 0.0, 0.0], [10.0, 8.0, 6.0]]))
    cams = np.stack([look_at(np.array([5.0, 1.0, 3.0]), np.array([6.0, 7.0, 2.5])),
                     look_at(np.array([4.0, 1.5, 3.0]), np.array([5.0, 7.0, 3.0]))])
    K = np.array([[4.0, 0.0, 2.5], [0.0, 5.0, 1.5], [0.0, 0.0, 1.0]])
    corr = N.PoseCorrection(2, anchor=0)
    with torch.no_grad():
        corr.omega.copy_(torch.tensor([[0.3, 0.0, 0.0], [0.02, -0.05, 0.03]]))
        corr.tau.copy_(torch.tensor([[1.0, 1.0, 1.0], [0.01, 0.02, -0.015]]))
    omega, tau = corr.corrections(np.ones(2, bool))
    assert np.array_equal(omega[0], np.zeros(3)) and np.array_equal(tau[0], np.zeros(3))  # the anchor
    corrected = N.corrected_cam_from_world(cams, omega, tau, box.scale)
    assert np.allclose(corrected[0], cams[0])
    rays = N.pixel_rays(K, cams[1], box, 5, 3, near=0.2)
    o, d = corr(torch.ones(15, dtype=torch.int64), _t(rays["origins"]), _t(rays["dirs"]))
    want = N.pixel_rays(K, corrected[1], box, 5, 3, near=0.2)
    assert np.allclose(o.detach().numpy(), want["origins"], atol=1e-6)
    assert np.allclose(d.detach().numpy(), want["dirs"], atol=1e-6)
    # held-out frames (not trained) take the correction interpolated between their neighbours
    corr3 = N.PoseCorrection(3, anchor=0)
    with torch.no_grad():
        corr3.tau.copy_(torch.tensor([[0.0, 0, 0], [5.0, 5, 5], [0.2, 0.4, 0.6]]))
    assert np.allclose(corr3.corrections(np.array([True, False, True]))[1][1], [0.1, 0.2, 0.3])


# --- occupancy ---------------------------------------------------------------------------------


def test_occupancy_grid_marks_only_cells_with_density_and_never_empties():
    n = 8
    visible = torch.ones((n,) * 3, dtype=torch.bool)
    visible[6:] = False  # never seen: stays empty whatever the field says there

    def density(x):
        return torch.where(x[:, 0] > 0.5, 10.0, 0.0)

    occ = N.OccupancyGrid(resolution=n, visible=visible)
    assert torch.equal(occ.occupied, visible)  # before the first update: every visible cell
    occ.update(density, generator=torch.Generator().manual_seed(0), threshold=1.0, all_cells=True)
    expected = torch.zeros((n,) * 3, dtype=torch.bool)
    expected[4:6] = True
    assert torch.equal(occ.occupied, expected)
    assert occ.occupied_fraction == 2 / 8
    # A threshold above every density falls back to the mean: the grid keeps the dense cells.
    occ.update(density, generator=torch.Generator().manual_seed(1), threshold=1e9, all_cells=True)
    assert torch.equal(occ.occupied, expected)
    pts = torch.tensor([[0.6, 0.5, 0.5], [0.2, 0.5, 0.5], [0.8, 0.5, 0.5], [1.2, 0.5, 0.5], [-0.1, 0.5, 0.5]])
    assert occ.lookup(pts).tolist() == [True, False, False, False, False]


def test_visible_cells_are_the_cells_a_ray_crosses():
    o, d = torch.tensor([[0.0, 0.55, 0.3]]), torch.tensor([[1.0, 0.0, 0.0]])
    near, far = torch.tensor([0.0]), torch.tensor([1.0])
    vis = N.visible_cells(o, d, near, far, resolution=10, dilate=0)
    expected = torch.zeros((10,) * 3, dtype=torch.bool)
    expected[:, 5, 3] = True
    assert torch.equal(vis, expected)
    assert int(N.visible_cells(o, d, near, far, resolution=10, dilate=1).sum()) == 10 * 9


# --- sampler -----------------------------------------------------------------------------------


def _x_rays(r=4):
    o = torch.tensor([[0.05, 0.5, 0.5]]).repeat(r, 1)
    return o, torch.tensor([[1.0, 0.0, 0.0]]).repeat(r, 1), torch.full((r,), 0.0), torch.full((r,), 0.9)


def test_sampler_without_a_grid_takes_uniform_strata():
    o, d, near, far = _x_rays()
    t, delta = sampler.sample_along(o, d, near, far, 9, None, None, False, 90)
    assert torch.allclose(t, (torch.arange(9) + 0.5).repeat(4, 1) * 0.1, atol=1e-6)
    assert torch.allclose(delta, torch.full((4, 9), 0.1), atol=1e-6)
    jitter = torch.rand(4, 9, generator=torch.Generator().manual_seed(0))
    tj, _ = sampler.sample_with_jitter(o, d, near, far, 9, None, jitter, 90)
    assert bool(((tj >= t - 0.05 - 1e-6) & (tj <= t + 0.05 + 1e-6)).all())  # each within its stratum


def test_sampler_skips_empty_cells_and_prefers_the_first_occupied_stretch():
    o, d, near, far = _x_rays()
    occ = N.OccupancyGrid(resolution=8)
    occ.occupied[:] = False
    occ.occupied[4:6] = True  # x in [0.5, 0.75): t in [0.45, 0.70)
    t, _ = sampler.sample_along(o, d, near, far, 640, occ, None, False, 128)
    bin_w = 0.9 / 128  # a candidate bin counts as occupied by its middle: its ends may stick out
    inside = (t >= 0.45 - bin_w) & (t <= 0.70 + bin_w)
    # all but the uniform share; that share spreads over [near, far] (0.9 long, 0.25 of it occupied)
    uniform = sampler._UNIFORM_SHARE
    assert abs(float(inside.float().mean()) - (1 - uniform + uniform * 0.25 / 0.9)) < 0.01
    # Two occupied cells, x in [0.25, 0.375) and [0.625, 0.75): the second sits behind one occupied
    # cell, transmittance exp(-1/c) of the first (c = _OCC_DEPTH_CELLS), so it gets 1 / (1 + e^{1/c})
    # of the occupancy-guided samples.
    occ.occupied[:] = False
    occ.occupied[2] = True
    occ.occupied[5] = True
    t, _ = sampler.sample_along(o, d, near, far, 2560, occ, None, False, 128)
    share_second = float(((t > 0.5) & (t < 0.75)).float().mean())
    guided = 1.0 / (1.0 + math.exp(1.0 / sampler._OCC_DEPTH_CELLS))
    assert abs(share_second - ((1 - uniform) * guided + uniform * 0.25 / 0.9)) < 0.01


# --- renderer ----------------------------------------------------------------------------------


def test_volume_weights_sum_to_one_minus_the_final_transmittance():
    g = torch.Generator().manual_seed(0)
    sigma = torch.rand(5, 12, generator=g) * 4
    delta = torch.rand(5, 12, generator=g) * 0.2
    w, trans = N.volume_weights(sigma, delta)
    t_final = torch.exp(-(sigma * delta).sum(1))
    assert torch.allclose(w.sum(1), 1.0 - t_final, atol=1e-6)
    assert torch.equal(trans[:, 0], torch.ones(5)) and bool((trans[:, 1:] <= trans[:, :-1]).all())
    assert bool((w >= 0).all())


def test_composite_applies_the_light_per_sample_and_the_gain_per_ray():
    w = torch.tensor([[0.5, 0.25]])
    rgb = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    t = torch.tensor([[0.5, 1.0]])
    assert torch.allclose(renderer.composite(w, rgb, t, None, None), torch.tensor([[0.5, 0.25, 0.0]]))
    light = N.TipLight(power=2.0, t_ref=0.5, t_min=0.1)  # factors 1 and 1/4
    out = renderer.composite(w, rgb, t, light, torch.tensor([2.0]))
    assert torch.allclose(out, torch.tensor([[1.0, 0.125, 0.0]]))


class _Slab(torch.nn.Module):
    """An opaque slab x > 0.6 of colour 0.25, with a parameter so that render_image finds the device."""

    def __init__(self):
        super().__init__()
        self.unused = torch.nn.Parameter(torch.zeros(1))

    def forward(self, x, d):
        return torch.where(x[:, 0] > 0.6, 1e3, 0.0), torch.full((x.shape[0], 3), 0.25)


def test_render_image_is_the_same_in_any_chunks_and_a_wall_is_sharp():
    r = 7
    rays = {"origins": np.tile([0.1, 0.5, 0.5], (r, 1)).astype(np.float32),
            "dirs": np.tile([1.0, 0.0, 0.0], (r, 1)).astype(np.float32),
            "near": np.full(r, 0.01, np.float32), "far": np.full(r, 0.9, np.float32),
            "z_per_t": np.full(r, 2.0, np.float32), "gain": np.linspace(1, 2, r).astype(np.float32)}
    one = N.render_image(_Slab(), rays, n_samples=256, occupancy=None)
    chunked = N.render_image(_Slab(), rays, n_samples=256, occupancy=None, chunk_points=2 * 256)
    assert one.keys() == chunked.keys() == {"rgb", "depth", "depth_median", "opacity", "spread"}
    for k in one:
        assert np.array_equal(one[k], chunked[k]), k
    assert np.allclose(one["depth_median"], 1.0, atol=8e-3)  # t = 0.5, times z_per_t = 2
    assert np.allclose(one["rgb"][:, 0], 0.25 * rays["gain"], atol=1e-3)
    assert (one["spread"] < 0.02).all()


# --- rays --------------------------------------------------------------------------------------


def test_pixel_rays_are_unit_through_their_pixels_and_z_per_t_gives_camera_depth():
    box = N.SceneBox.from_points(np.array([[0.0, 0.0, 0.0], [10.0, 8.0, 6.0]]))
    cam = look_at(np.array([5.0, 1.0, 3.0]), np.array([6.0, 7.0, 2.5]))
    w, h = 5, 3
    K = np.array([[4.0, 0.0, 2.5], [0.0, 5.0, 1.5], [0.0, 0.0, 1.0]])  # principal point at pixel (2, 1)'s centre
    rays = N.pixel_rays(K, cam, box, w, h, near=0.2)
    assert rays["dirs"].shape == (w * h, 3)
    assert np.allclose(np.linalg.norm(rays["dirs"], axis=1), 1.0, atol=1e-6)
    centre = -cam[:3, :3].T @ cam[:3, 3]
    assert np.allclose(rays["origins"], (centre - box.lo) * box.scale, atol=1e-5)
    assert np.allclose(rays["dirs"][1 * w + 2], cam[2, :3], atol=1e-6)  # the optical axis
    assert np.isclose(rays["z_per_t"][1 * w + 2], 1.0 / box.scale)
    # A point at t along each ray, back in the world: camera depth t * z_per_t, projected onto its pixel.
    t = 0.3
    pts = box.lo + (rays["origins"] + t * rays["dirs"]) / box.scale
    pc = pts @ cam[:3, :3].T + cam[:3, 3]
    assert np.allclose(pc[:, 2], t * rays["z_per_t"], rtol=1e-5)
    uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    assert np.allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-4)
    # near in world units; far where the ray leaves the unit cube (the camera is inside it).
    assert np.allclose(rays["near"], 0.2 * box.scale)
    exit_ = rays["origins"] + rays["far"][:, None] * rays["dirs"]
    assert np.allclose(np.minimum(exit_, 1.0 - exit_).min(1), 0.0, atol=1e-5)


def test_scene_box_holds_the_points_with_its_margin():
    pts = np.array([[1.0, 2.0, 3.0], [3.0, 2.5, 3.5], [2.0, 4.0, 3.0]])
    box = N.SceneBox.from_points(pts, margin=0.1)
    unit = (pts - box.lo) * box.scale
    assert np.isclose(box.scale, 1.0 / 2.4)  # the longest side, 2, plus 10% each end
    assert np.allclose(unit.min(0) + unit.max(0), 1.0)  # centred
    assert np.isclose((unit.max(0) - unit.min(0)).max(), 1.0 / 1.2)
    with pytest.raises(VictError, match="cannot bound the scene"):
        N.SceneBox.from_points(np.ones((4, 3)))


# --- trainer -----------------------------------------------------------------------------------


def test_psnr_of_known_errors():
    a = np.zeros((2, 2, 3))
    assert N.psnr(a, a) == float("inf")
    assert math.isclose(N.psnr(a, np.full_like(a, 0.1)), 20.0)
    b = a.copy()
    b[0, 0] = 1.0
    assert N.psnr(a, b, mask=np.array([[False, True], [True, True]])) == float("inf")


def _wall_rays(n=1500, depth=None):
    g = np.random.default_rng(0)
    o = np.column_stack([np.full(n, 0.1), g.uniform(0.3, 0.7, n), g.uniform(0.3, 0.7, n)])
    return N.RayBatch(origins=_t(o), dirs=_t(np.tile([1.0, 0.0, 0.0], (n, 1))), near=_t(np.full(n, 0.01)),
                      far=_t(np.full(n, 0.85)), z_per_t=_t(np.ones(n)), rgb=_t(np.full((n, 3), 0.4)),
                      mask=torch.ones(n, dtype=torch.bool), depth=None if depth is None else _t(np.full(n, depth)))


def _tiny_field():
    torch.manual_seed(0)
    return N.NerfField(levels=4, log2_table_size=10, max_resolution=32, hidden=8)


def test_training_in_rounds_continues_exactly_where_it_stopped():
    """Two rounds (the optimiser, generator and grid carried over, ``start_iteration`` set) give the
    field one run of their length gives: the stage's rounds lose nothing."""
    rays = _wall_rays(600)
    kw = dict(batch_rays=64, n_samples=8, lr=1e-2, lambda_d=0.0, occ_every=4, occ_warmup=4, log_every=5)

    def run(splits):
        field, occ, gen = _tiny_field(), N.OccupancyGrid(resolution=8), torch.Generator().manual_seed(1)
        opt, start, losses = None, 0, []
        for n in splits:
            res = N.train_field(field, rays, iterations=n, occupancy=occ, generator=gen, optimizer=opt,
                                start_iteration=start, **kw)
            opt, start, losses = res.optimizer, start + n, losses + res.loss
        return field, losses

    (f1, l1), (f2, l2) = run([20]), run([10, 10])
    assert l1 == l2 and len(l1) == 4
    for a, b in zip(f1.parameters(), f2.parameters(), strict=True):
        assert torch.equal(a, b)


def test_train_field_reduces_the_loss_and_the_depth_term_places_a_wall():
    """Colour alone cannot place a uniformly grey wall; a target depth (relative error term) can."""
    rays = _wall_rays(depth=0.5)
    field = _tiny_field()
    res = N.train_field(field, rays, iterations=60, batch_rays=256, n_samples=32, lr=1e-2, lambda_d=1.0,
                        occupancy=None, generator=torch.Generator().manual_seed(0), log_every=10)
    assert res.iterations == 60 and len(res.loss) == 6
    assert res.loss[-1] < 0.1 * res.loss[0]  # about 0.21 -> 0.008
    assert res.train_psnr > 25.0
    with torch.no_grad():
        out = N.render_rays(field, rays.origins[:100], rays.dirs[:100], rays.near[:100], rays.far[:100],
                            n_samples=64)
    assert abs(float(out.depth.median()) - 0.5) < 0.05  # 0.36 without the depth term
