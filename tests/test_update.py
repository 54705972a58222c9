"""The viCT update rule (vict.update): hand-made cases with known answers, the whole-volume reference,
occlusion, both sides, direction matrices, and the file-level update that never touches the pCT."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest

from vict.errors import VictError
from vict.update import structuring_element, update_ct_files, update_volume
from vict.update_reference import reference_update_volume

SHAPE = (40, 64, 60)  # z, y, x
SPACING = (0.55, 0.6, 0.8)  # x, y, z mm
TISSUE_LO = np.array([6.0, 5.0, 4.0])  # the tissue block, LPS mm relative to the volume's centre region


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def _centres_lps(shape_zyx, origin, spacing, direction):
    """LPS position of every voxel centre, (z, y, x, 3)."""
    k, j, i = np.meshgrid(*[np.arange(n) for n in shape_zyx], indexing="ij")
    idx = np.stack([i, j, k], axis=-1).astype(float)
    return np.asarray(origin) + idx @ (np.asarray(direction) @ np.diag(spacing)).T


def _dsc(a, b):
    return 2 * np.count_nonzero(a & b) / (np.count_nonzero(a) + np.count_nonzero(b))


def _sphere_vertices(centre, radius):
    import trimesh

    return trimesh.creation.icosphere(subdivisions=4, radius=radius).vertices + centre


def _sphere_case(direction, dtype=np.int16, seed=0):
    """A tissue block (noisy HU) in air, a -700 HU pocket and a -300 HU shell inside a 9 mm ball to carve."""
    rng = np.random.default_rng(seed)
    origin = np.array([-12.3, 20.1, -5.7])
    pts = _centres_lps(SHAPE, origin, SPACING, direction)
    middle = pts.reshape(-1, 3).mean(0)
    rel = pts - middle
    hu = np.full(SHAPE, -1000.0)
    block = np.all(np.abs(rel) < np.array([14.0, 15.0, 13.0]), axis=-1)
    hu[block] = rng.integers(0, 80, size=int(block.sum()))
    centre = middle + np.array([0.31, -0.47, 0.23])
    dist = np.linalg.norm(pts - centre, axis=-1)
    hu[np.linalg.norm(pts - (centre + [2.0, 1.0, 0.0]), axis=-1) < 2.0] = -700
    hu[(dist > 5.0) & (dist < 5.8)] = -300  # exactly tau: not tissue, so it keeps its value
    if dtype == np.float32:
        hu[hu >= 0] += rng.uniform(0.0, 0.4, size=int(np.count_nonzero(hu >= 0)))
    cam_origin = centre + np.array([1.3, -0.7, 0.4])
    return hu.astype(dtype), origin, pts, centre, cam_origin


@pytest.mark.parametrize("dtype", [np.int16, np.float32])
def test_sphere_cavity_matches_analytic_and_leaves_other_voxels(dtype):
    direction = _rotation([1.0, 2.0, 0.5], 25.0)
    hu, origin, pts, centre, cam_origin = _sphere_case(direction, dtype)
    radius = 9.0
    res = update_volume(hu, origin_xyz=origin, spacing_xyz=SPACING, direction=direction,
                        meshes_vertices_lps=[_sphere_vertices(centre, radius)], origins_lps=[cam_origin],
                        mode="paper", surface_offset_mm=0.0)  # the paper's rays, t in [0, l_m]
    # Analytic M_rec: the voxels whose cell meets the ball (rays filling the ball hit exactly those).
    q = np.abs((centre - pts) @ np.linalg.inv(direction @ np.diag(SPACING)).T)
    cell_meets_ball = np.linalg.norm(np.maximum(q - 0.5, 0) * np.array(SPACING), axis=-1) < radius
    assert _dsc(res.m_rec, cell_meets_ball) > 0.95
    assert not (res.m_rec & ~cell_meets_ball).any()
    assert res.hu.dtype == hu.dtype and res.hu.shape == hu.shape
    tissue = hu > -300
    np.testing.assert_array_equal(res.removed, res.m_rec & tissue)
    assert np.all(res.hu[res.removed] == -1000)
    # Every voxel not removed keeps its exact value: air, the -700 pocket, the -300 shell, outside the ROI.
    np.testing.assert_array_equal(res.hu[~res.removed], hu[~res.removed])
    pocket = hu == -700
    assert np.all(res.m_rec[pocket]) and np.all(res.hu[pocket] == -700)
    assert np.count_nonzero(res.m_rec & (hu == -300)) > 100
    z0, z1, y0, y1, x0, x1 = res.roi_bbox
    inside = np.zeros(SHAPE, bool)
    inside[z0:z1, y0:y1, x0:x1] = True
    assert not res.m_rec[~inside].any() and inside.sum() < 0.6 * inside.size
    vox_ml = np.prod(SPACING) / 1000
    assert res.stats["removed_voxels"] == np.count_nonzero(res.removed)
    assert res.stats["removed_ml"] == pytest.approx(np.count_nonzero(res.removed) * vox_ml)
    # A sample maps to its nearest voxel centre, up to half a voxel diagonal away: M_rec lies between
    # the balls of radius r -/+ that half diagonal.
    half_diag = 0.5 * np.linalg.norm(SPACING)
    dist = np.linalg.norm(pts - centre, axis=-1)
    assert np.all(res.m_rec[dist <= radius - half_diag]) and not res.m_rec[dist > radius + half_diag].any()
    assert res.stats["n_rays"] == 2562


def test_rays_stopping_short_of_the_surface_do_not_erode_walls():
    # A flat tissue wall seen from a camera: with the default offset (half a voxel) no voxel whose
    # centre lies in the wall is carved; the paper's rays to the surface carve half a voxel of it.
    spacing = (0.5, 0.5, 0.5)
    hu = np.full((20, 40, 40), -1000, np.int16)
    hu[:, :, 25:] = 40  # tissue for voxel centres x >= 12.5 mm
    wall_x = 12.3  # the true surface, between voxel centres x = 12.0 (air) and 12.5 (tissue)
    yy, zz = np.meshgrid(np.linspace(4, 16, 60), np.linspace(2, 8, 30))
    verts = np.column_stack([np.full(yy.size, wall_x), yy.ravel(), zz.ravel()])
    kw = dict(origin_xyz=(0, 0, 0), spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts],
              origins_lps=[np.array([3.0, 10.0, 5.0])], dilation_mm=0.0, closing_mm=0.0, fill_holes=False,
              mode="paper")
    paper = update_volume(hu, **kw, surface_offset_mm=0.0)
    default = update_volume(hu, **kw)
    assert paper.stats["removed_voxels"] > 300
    assert default.stats["removed_voxels"] == 0
    assert default.m_rec[:, :, 24].sum() > 300  # the air next to the wall is still carved


@pytest.mark.parametrize("case", ["inside", "crosses_border", "two_sides"])
def test_roi_result_identical_to_whole_volume_reference(case):
    direction = _rotation([0.3, -1.0, 0.8], 40.0)
    hu, origin, pts, centre, cam_origin = _sphere_case(direction)
    meshes = [_sphere_vertices(centre, 7.0)]
    origins = [cam_origin]
    if case == "crosses_border":
        corner = pts[0, 0, 0] + (pts[0, 0, 1] - pts[0, 0, 0]) * 3
        meshes, origins = [_sphere_vertices(corner, 8.0)], [corner + [0.2, 0.1, -0.3]]
    elif case == "two_sides":
        meshes.append(_sphere_vertices(centre + [9.0, -6.0, 4.0], 5.0))
        origins.append(centre + [9.2, -6.1, 3.9])
    kw = dict(origin_xyz=origin, spacing_xyz=SPACING, direction=direction, meshes_vertices_lps=meshes,
              origins_lps=origins, dilation_mm=0.7, closing_mm=1.6)
    res = update_volume(hu, **kw, mode="paper")
    ref_hu, ref_mrec = reference_update_volume(hu, **kw)
    assert np.count_nonzero(ref_mrec) > 800
    np.testing.assert_array_equal(res.m_rec, ref_mrec)
    np.testing.assert_array_equal(res.hu, ref_hu)


def test_both_sides_combined_is_the_union():
    hu, origin, pts, centre, cam_origin = _sphere_case(np.eye(3))
    # Two cavities 1.2 mm apart: a joint closing would bridge them, the union of the sides' masks does not.
    left = dict(vertices=_sphere_vertices(centre - [4.6, 0, 0], 4.0), origin=centre - [4.5, 0.1, 0])
    right = dict(vertices=_sphere_vertices(centre + [4.6, 0, 0], 4.0), origin=centre + [4.4, 0.1, 0.1])
    kw = dict(origin_xyz=origin, spacing_xyz=SPACING, direction=np.eye(3), closing_mm=2.0, mode="paper")
    r_l = update_volume(hu, **kw, meshes_vertices_lps=[left["vertices"]], origins_lps=[left["origin"]])
    r_r = update_volume(hu, **kw, meshes_vertices_lps=[right["vertices"]], origins_lps=[right["origin"]])
    both = update_volume(hu, **kw, meshes_vertices_lps=[left["vertices"], right["vertices"]],
                         origins_lps=[left["origin"], right["origin"]])
    np.testing.assert_array_equal(both.m_rec, r_l.m_rec | r_r.m_rec)
    np.testing.assert_array_equal(both.removed, r_l.removed | r_r.removed)
    np.testing.assert_array_equal(both.hu, np.where(both.removed, np.int16(-1000), hu))
    assert both.stats["removed_voxels"] == np.count_nonzero(r_l.removed | r_r.removed)
    assert both.stats["n_rays"] == r_l.stats["n_rays"] + r_r.stats["n_rays"]
    assert not (r_l.m_rec & r_r.m_rec).any()
    assert len(both.stats["side_bboxes"]) == 2
    # each side's own M_rec (its evaluation ROI) is that side's result alone
    np.testing.assert_array_equal(both.side_m_rec(0), r_l.m_rec)
    np.testing.assert_array_equal(both.side_m_rec(1), r_r.m_rec)


def test_flipped_and_permuted_direction_gives_the_same_physical_result():
    hu1, origin1, pts1, centre, cam_origin = _sphere_case(np.eye(3))
    nz, ny, nx = SHAPE
    # Grid 2: its x axis runs along -y, its y axis along +x (spacings swap); the same voxel centres.
    d2 = np.column_stack([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    spacing2 = (SPACING[1], SPACING[0], SPACING[2])
    origin2 = origin1 + np.array([0.0, (ny - 1) * SPACING[1], 0.0])

    def to2(a):
        return np.ascontiguousarray(np.swapaxes(a[:, ::-1], 1, 2))

    hu2 = to2(hu1)
    np.testing.assert_allclose(_centres_lps(hu2.shape, origin2, spacing2, d2), to2(pts1), atol=1e-9)
    mesh = [_sphere_vertices(centre, 8.0)]
    r1 = update_volume(hu1, origin_xyz=origin1, spacing_xyz=SPACING, direction=np.eye(3),
                       meshes_vertices_lps=mesh, origins_lps=[cam_origin], dilation_mm=0.8, mode="paper")
    r2 = update_volume(hu2, origin_xyz=origin2, spacing_xyz=spacing2, direction=d2,
                       meshes_vertices_lps=mesh, origins_lps=[cam_origin], dilation_mm=0.8, mode="paper")
    assert np.count_nonzero(r1.removed) > 5000
    np.testing.assert_array_equal(r2.m_rec, to2(r1.m_rec))
    np.testing.assert_array_equal(r2.hu, to2(r1.hu))


def _look_at(centres, forwards):
    """cam_from_world (K, 4, 4) of OpenCV cameras at ``centres`` looking along ``forwards``."""
    poses = []
    for c, f in zip(np.atleast_2d(centres), np.atleast_2d(forwards)):
        z = np.asarray(f, float) / np.linalg.norm(f)
        helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        R = np.vstack([x, np.cross(z, x), z])
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, -R @ np.asarray(c, float)
        poses.append(pose)
    return np.array(poses)


def _box_sdf(p, lo, hi):
    q = np.abs(p - (np.asarray(lo) + hi) / 2) - (np.asarray(hi) - lo) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def _mesh_of(sdf, lo, hi, h=0.4):
    from skimage import measure

    axes = [lo[a] + h * np.arange(int((hi[a] - lo[a]) / h) + 1) for a in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    verts, faces, _, _ = measure.marching_cubes(sdf(g), level=0.0, spacing=(h, h, h))
    return verts + np.asarray(lo), faces


#: A pinhole camera with a 116 degree field of view, 64 x 64 pixels.
WIDE = (np.array([[20.0, 0.0, 32.0], [0.0, 20.0, 32.0], [0.0, 0.0, 1.0]]), 64, 64)


def _l_cavity():
    """An L-shaped cavity in a tissue slab, its marching-cubes mesh, a paper origin and camera poses."""
    spacing, shape = (0.6, 0.55, 0.8), (20, 64, 64)
    origin = np.zeros(3)
    arm_a = (np.array([4.0, 4.0, 4.0]), np.array([34.0, 12.0, 12.0]))
    arm_b = (np.array([26.0, 4.0, 4.0]), np.array([34.0, 31.0, 12.0]))

    def sdf(p):
        return np.minimum(_box_sdf(p, *arm_a), _box_sdf(p, *arm_b))

    verts, faces = _mesh_of(sdf, np.full(3, 2.0), np.full(3, 36.0))
    pts = _centres_lps(shape, origin, spacing, np.eye(3))
    cavity = sdf(pts) <= 0
    hidden = (sdf(pts) > 2.0) & (pts[..., 0] < 24.0) & (pts[..., 1] > 14.0) & (np.abs(pts[..., 2] - 8) < 4)
    path_a = np.column_stack([np.linspace(6, 30, 9), np.full(9, 8.0), np.full(9, 8.0)])
    path_b = np.column_stack([np.full(9, 30.0), np.linspace(10, 28, 9), np.full(9, 8.0)])
    # Each camera looks both ways along its arm, as a scope going in and coming back.
    centres = np.vstack([path_a, path_a, path_b, path_b])
    forwards = np.repeat([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]], 9, axis=0)
    hu = np.full(shape, 50, np.int16)
    return hu, origin, spacing, verts, faces, cavity, hidden, np.array([6.1, 8.05, 7.9]), \
        (_look_at(centres, forwards), *WIDE)


def test_occlusion_mode_keeps_tissue_hidden_behind_a_surface():
    hu, origin, spacing, verts, faces, cavity, hidden, cam_origin, cams = _l_cavity()
    kw = dict(origin_xyz=origin, spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts])
    paper = update_volume(hu, **kw, origins_lps=[cam_origin], mode="paper")
    occ = update_volume(hu, **kw, mode="occlusion", meshes_faces=[faces], camera_poses=[cams],
                        occlusion_max_cameras=36, occlusion_pixels=(32, 32))
    assert hidden.sum() > 2000
    # Rays from the end of one arm to the far end of the other cut through the L's inner corner.
    assert np.count_nonzero(paper.removed & hidden) > 500
    assert np.count_nonzero(occ.removed & hidden) == 0
    assert _dsc(occ.m_rec, cavity) > 0.9
    assert occ.stats["n_cameras_used"] == 36 and occ.stats["n_pixel_rays"] == 36 * 32 * 32
    assert occ.stats["n_back_face_hits"] == 0  # a closed mesh seen from inside
    assert 0.8 * occ.stats["n_pixel_rays"] < occ.stats["n_free_rays"] <= occ.stats["n_hits"]
    np.testing.assert_array_equal(occ.hu, np.where(occ.removed, np.int16(-1000), hu))
    fewer = update_volume(hu, **kw, mode="occlusion", meshes_faces=[faces], camera_poses=[cams],
                          occlusion_max_cameras=9, occlusion_pixels=(16, 8))
    assert fewer.stats["n_cameras_used"] == 9 and fewer.stats["n_pixel_rays"] == 9 * 16 * 8


def _open_box_case():
    """A box cavity (x 4..40 mm) whose mesh lacks two pieces of tissue inside it: a plate at x 8..10
    behind every camera, and a plug behind a baffle (x 30..32, y < 9) that the cameras see from the front.
    """
    spacing, shape = (0.8, 0.8, 0.8), (23, 23, 56)
    box, baffle = (np.array([4.0, 4.0, 4.0]), np.array([40.0, 14.0, 14.0])), \
        (np.array([30.0, 3.0, 3.0]), np.array([32.0, 9.0, 15.0]))

    def sdf(p):  # the reconstructed cavity: the box minus the baffle (plate and plug were never seen)
        return np.maximum(_box_sdf(p, *box), -_box_sdf(p, *baffle))

    verts, faces = _mesh_of(sdf, np.full(3, 2.0), np.array([42.0, 16.0, 16.0]))
    pts = _centres_lps(shape, np.zeros(3), spacing, np.eye(3))
    plate = (sdf(pts) < -0.5) & (pts[..., 0] > 8.0) & (pts[..., 0] < 10.0)
    plug = (sdf(pts) < -0.5) & (pts[..., 0] > 32.4) & (pts[..., 0] < 33.6) & (pts[..., 1] < 6.5)
    seen = (sdf(pts) < -0.5) & (pts[..., 0] > 20.0) & (pts[..., 0] < 29.0)
    xs = np.linspace(14.0, 26.0, 7)
    centres = np.vstack([np.column_stack([xs, np.full(7, y), np.full(7, 9.0)]) for y in (7.0, 11.0)])
    K = np.array([[32.0, 0.0, 32.0], [0.0, 32.0, 32.0], [0.0, 0.0, 1.0]])  # 90 degrees
    cams = (_look_at(centres, np.tile([1.0, 0.0, 0.0], (len(centres), 1))), K, 64, 64)
    return np.full(shape, 50, np.int16), spacing, verts, faces, plate, plug, seen, cams


def test_occlusion_mode_does_not_carve_unseen_tissue_missing_from_an_open_mesh():
    hu, spacing, verts, faces, plate, plug, seen, cams = _open_box_case()
    kw = dict(origin_xyz=np.zeros(3), spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts])
    assert plate.sum() > 100 and plug.sum() > 20
    paper = update_volume(hu, **kw, origins_lps=[np.array([20.0, 9.0, 9.0])], mode="paper")
    occ = update_volume(hu, **kw, mode="occlusion", meshes_faces=[faces], camera_poses=[cams],
                        occlusion_pixels=(32, 32))
    # Rays to every vertex cross what the mesh lacks; the cameras' own rays never reach it.
    assert paper.removed[plate].mean() > 0.9 and paper.removed[plug].mean() > 0.5
    assert not occ.removed[plate].any() and not occ.removed[plug].any()
    assert occ.removed[seen].mean() > 0.95


def _axis_voxels(removed, spacing, x_lo, x_hi, y=11.5, z=9.0, r=1.0):
    """``removed`` at the voxels within ``r`` mm of the line (y, z) with x in [x_lo, x_hi] (mm)."""
    pts = _centres_lps(removed.shape, np.zeros(3), spacing, np.eye(3))
    near = (np.hypot(pts[..., 1] - y, pts[..., 2] - z) < r) & (pts[..., 0] >= x_lo) & (pts[..., 0] <= x_hi)
    return removed[near]


def test_margin_grows_with_depth():
    hu, spacing, verts, faces, *_ = _open_box_case()
    K = np.array([[32.0, 0.0, 32.0], [0.0, 32.0, 32.0], [0.0, 0.0, 1.0]])
    cams = (_look_at([[14.0, 11.5, 9.0]], [[1.0, 0.0, 0.0]]), K, 64, 64)  # 26 mm from the far wall (x = 40)
    kw = dict(origin_xyz=np.zeros(3), spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts],
              mode="occlusion", meshes_faces=[faces], camera_poses=[cams], occlusion_pixels=(64, 64))
    plain = update_volume(hu, **kw)
    short = update_volume(hu, **kw, margin_rel=0.1)
    assert _axis_voxels(plain.removed, spacing, 37.9, 39.5).mean() > 0.9  # voxel centres at x = 38.4, 39.2
    # The central rays stop 0.1 x 26 mm (+ the half-voxel offset) short of the wall: at x = 37.0.
    assert not _axis_voxels(short.removed, spacing, 37.9, 40.0).any()
    assert _axis_voxels(short.removed, spacing, 20.0, 35.5).mean() > 0.9
    # Shorter rays sample other points, which may clip another voxel corner: a handful at most.
    assert np.count_nonzero(short.removed & ~plain.removed) < 0.01 * np.count_nonzero(short.removed)


def test_min_views_carves_only_where_cameras_agree(caplog):
    hu, spacing, verts, faces, *_ = _open_box_case()
    K = np.array([[32.0, 0.0, 32.0], [0.0, 32.0, 32.0], [0.0, 0.0, 1.0]])
    # Two cameras look along +x (their views overlap beyond x = 20), one back along -x, alone in its view;
    # all beside the baffle (y < 9).
    cams = (_look_at([[14.0, 11.5, 9.0], [20.0, 11.5, 9.0], [14.0, 11.5, 9.0]],
                     [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), K, 64, 64)
    kw = dict(origin_xyz=np.zeros(3), spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts],
              mode="occlusion", meshes_faces=[faces], camera_poses=[cams], occlusion_pixels=(64, 64),
              occlusion_max_cameras=3)
    one, two = update_volume(hu, **kw), update_volume(hu, **kw, min_views=2)
    assert _axis_voxels(one.removed, spacing, 5.5, 12.0).mean() > 0.9  # seen by the backward camera alone
    assert not _axis_voxels(two.removed, spacing, 5.5, 12.0).any()
    assert _axis_voxels(two.removed, spacing, 22.0, 38.0).mean() > 0.9  # seen by both forward cameras
    assert np.count_nonzero(two.removed & ~one.removed) < 0.01 * np.count_nonzero(two.removed)
    with caplog.at_level(logging.WARNING, logger="vict.update"):
        assert not update_volume(hu, **kw, min_views=4).removed.any()
    assert "3 cameras but min_views 4: no voxel can be carved" in caplog.text


def test_structuring_element_is_anisotropic():
    se = structuring_element(1.0, (0.8, 0.5, 0.5))
    # z = 0: lattice points with ky^2 + kx^2 <= 4 (13); z = +-1: ky^2 + kx^2 <= 1.44 (5 each).
    assert se.shape == (3, 5, 5) and se.sum() == 23
    assert structuring_element(0.4, (0.8, 0.5, 0.5)).sum() == 1
    assert structuring_element(0.0, (1.0, 1.0, 1.0)).shape == (1, 1, 1)


def test_bad_arguments_raise():
    hu = np.zeros((8, 8, 8), np.int16)
    geo = dict(origin_xyz=(0, 0, 0), spacing_xyz=(1, 1, 1), direction=np.eye(3))
    paper = dict(geo, mode="paper")
    v = [np.random.default_rng(0).uniform(1, 6, (20, 3))]
    with pytest.raises(ValueError, match="one origin per mesh"):
        update_volume(hu, **paper, meshes_vertices_lps=v, origins_lps=None)
    with pytest.raises(ValueError, match="occlusion mode needs"):
        update_volume(hu, **geo, meshes_vertices_lps=v)  # occlusion, the default
    with pytest.raises(ValueError, match="does not fit"):
        update_volume(hu.astype(np.uint8), **paper, meshes_vertices_lps=v, origins_lps=[np.ones(3)])
    with pytest.raises(ValueError, match="mode must be"):
        update_volume(hu, **geo, meshes_vertices_lps=v, origins_lps=[np.ones(3)], mode="fast")
    far = update_volume(hu, **paper, meshes_vertices_lps=[v[0] + 100], origins_lps=[np.full(3, 100.0)])
    assert far.roi_bbox == (0, 0, 0, 0, 0, 0) and not far.m_rec.any() and np.array_equal(far.hu, hu)


def _tree_hash(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("fmt", ["nrrd", "dicom"])
def test_update_ct_files_writes_derived_series_and_never_the_pct(tmp_path, fmt):
    import pydicom
    import trimesh

    from vict.io import CT, Markups, read_ct, read_image, write_ct_dicom, write_ct_nrrd, write_fcsv, write_stl

    direction = _rotation([0.0, 0.0, 1.0], 90.0)  # a right-handed, non-identity direction
    hu, origin, pts, centre, cam_origin = _sphere_case(direction)
    pct_ct = CT(hu=hu, spacing=SPACING, origin=tuple(origin), direction=direction)
    pct = write_ct_nrrd(pct_ct, tmp_path / "pct.nrrd") if fmt == "nrrd" else \
        write_ct_dicom(pct_ct, tmp_path / "pct", description="pCT")
    before = _tree_hash(pct)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=8.0)
    write_stl(trimesh.Trimesh(vertices=sphere.vertices + centre, faces=sphere.faces), tmp_path / "recon.stl")
    write_fcsv(Markups(labels=["cam1", "origin", "cam2"],
                       points_lps=[centre + 1, cam_origin, centre - 1]), tmp_path / "cameras.fcsv")
    out = tmp_path / "vict" / "interval"
    # the rule itself (UpdateConfig's margin off), compared with update_volume's
    report = update_ct_files(pct, out, meshes=[tmp_path / "recon.stl"], cameras=[tmp_path / "cameras.fcsv"],
                             mode="paper", margin_rel=0.0)

    assert _tree_hash(pct) == before
    source = read_ct(pct)
    expected = update_volume(source.hu, origin_xyz=source.origin, spacing_xyz=source.spacing,
                             direction=source.direction, meshes_vertices_lps=[sphere.vertices + centre],
                             origins_lps=[cam_origin], mode="paper")
    vict = read_ct(out)
    np.testing.assert_allclose(vict.spacing, SPACING, atol=1e-6)
    np.testing.assert_allclose(vict.origin, origin, atol=1e-6)
    np.testing.assert_allclose(vict.direction, direction, atol=1e-6)
    np.testing.assert_array_equal(vict.hu, expected.hu)
    assert report["removed_voxels"] == np.count_nonzero(expected.removed) > 5000
    assert set(report["timings"]) >= {"read_s", "compute_s", "write_s", "total_s"}
    np.testing.assert_array_equal(read_image(report["mrec"]).hu.astype(bool), expected.m_rec)
    np.testing.assert_array_equal(read_image(report["removed"]).hu.astype(bool), expected.removed)
    first = pydicom.dcmread(sorted(out.glob("*.dcm"))[0])
    assert list(first.ImageType)[0] == "DERIVED"
    if fmt == "dicom":
        src = pydicom.dcmread(sorted(pct.glob("*.dcm"))[0])
        assert first.SeriesInstanceUID != src.SeriesInstanceUID and first.SOPInstanceUID != src.SOPInstanceUID
        assert first.StudyInstanceUID == src.StudyInstanceUID
        assert first.ReferencedSeriesSequence[0].SeriesInstanceUID == src.SeriesInstanceUID


def test_update_ct_files_refuses_bad_inputs(tmp_path):
    import trimesh

    from vict.io import CT, Markups, write_ct_dicom, write_fcsv, write_stl

    hu = np.zeros((6, 8, 8), np.int16)
    pct = write_ct_dicom(CT(hu=hu, spacing=(1, 1, 1), origin=(0, 0, 0)), tmp_path / "pct")
    before = _tree_hash(pct)
    write_stl(trimesh.creation.icosphere(subdivisions=1, radius=2.0), tmp_path / "m.stl")
    write_fcsv(Markups(labels=["cam1"], points_lps=[[0.0, 0.0, 0.0]]), tmp_path / "c.fcsv")
    with pytest.raises(VictError, match="'origin'"):
        update_ct_files(pct, tmp_path / "out", meshes=[tmp_path / "m.stl"], cameras=[tmp_path / "c.fcsv"],
                        mode="paper")
    for target in (pct, pct / "sub", tmp_path):
        with pytest.raises(VictError, match="pCT is never written"):
            update_ct_files(pct, target, meshes=[tmp_path / "m.stl"], cameras=[tmp_path / "c.fcsv"])
    assert _tree_hash(pct) == before


def test_update_ct_files_occlusion_reads_registered_cameras_json(tmp_path):
    import json

    import trimesh

    from vict.io import CT, Markups, read_image, write_ct_nrrd, write_fcsv, write_stl

    hu, spacing, verts, faces, plate, plug, seen, (poses, K, width, height) = _open_box_case()
    pct = write_ct_nrrd(CT(hu=hu, spacing=spacing, origin=(0.0, 0.0, 0.0)), tmp_path / "pct.nrrd")
    write_stl(trimesh.Trimesh(vertices=verts, faces=faces, process=False), tmp_path / "registered.stl")
    fcsv = tmp_path / "registered_cameras.fcsv"
    write_fcsv(Markups(labels=["origin"], points_lps=[[20.0, 9.0, 9.0]]), fcsv)
    opts = dict(meshes=[tmp_path / "registered.stl"], mode="occlusion", occlusion_pixels=(32, 32), min_views=1,
                margin_rel=0.0)  # the rule itself, as update_volume's defaults
    with pytest.raises(VictError, match="registered_cameras.json"):
        update_ct_files(pct, tmp_path / "a", cameras=[fcsv], **opts)
    cams = {"width": width, "height": height, "K": K.tolist(), "units": "mm",
            "frames": [{"name": f"f{k}", "cam_from_world": p.tolist()} for k, p in enumerate(poses)]}
    (tmp_path / "registered_cameras.json").write_text(json.dumps(cams))
    by_fcsv = update_ct_files(pct, tmp_path / "a", cameras=[fcsv], **opts)
    by_json = update_ct_files(pct, tmp_path / "b", cameras=[tmp_path / "registered_cameras.json"], **opts)
    expected = update_volume(hu, origin_xyz=(0, 0, 0), spacing_xyz=spacing, direction=np.eye(3),
                             meshes_vertices_lps=[verts], mode="occlusion", meshes_faces=[faces],
                             camera_poses=[(poses, K, width, height)], occlusion_pixels=(32, 32))
    assert by_fcsv["removed_voxels"] == by_json["removed_voxels"] == expected.stats["removed_voxels"] > 1000
    np.testing.assert_array_equal(read_image(by_json["removed"]).hu.astype(bool), expected.removed)
    # Paper mode still reads the fcsv's origin, given either file.
    paper = update_ct_files(pct, tmp_path / "c", meshes=opts["meshes"],
                            cameras=[tmp_path / "registered_cameras.json"], mode="paper")
    assert read_image(paper["removed"]).hu.astype(bool)[plate].all()
    cams["units"] = "colmap"
    (tmp_path / "registered_cameras.json").write_text(json.dumps(cams))
    with pytest.raises(VictError, match="units 'colmap'"):
        update_ct_files(pct, tmp_path / "d", cameras=[fcsv], **opts)


def test_open3d_is_imported_without_its_plotting_front_end_until_asked():
    # Occlusion mode casts rays with open3d; its dash/plotly front end (40% of the import) is left out,
    # and a later `import open3d.visualization` still gets the real package.
    import subprocess
    import sys

    code = ("import sys; from vict.update import _open3d; o3d = _open3d(); "
            "assert 'dash' not in sys.modules and 'plotly' not in sys.modules, 'plotting imported'; "
            "o3d.t.geometry.RaycastingScene(); import open3d.visualization as vis; "
            "assert hasattr(vis, 'draw_plotly') and 'dash' in sys.modules; print('ok')")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
