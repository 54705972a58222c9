"""Tests of vict.register: landmark pairing, Umeyama fits, reports, ITK files, ICP and automatic mode."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from vict.errors import VictError
from vict.io import CT, Markups, read_fcsv, read_stl, write_fcsv, write_stl
from vict.register import (
    apply_transform,
    cameras_to_ct,
    ct_surface,
    estimate_transform,
    pair_landmarks,
    refine_icp,
    register_automatic,
    register_files,
    registration_report,
    write_itk_transform,
)
from vict.register.surface import point_cloud, surface_points
from vict.register.transforms import transform_scale

LABELS = ["nasion", "ANS", "L-MO", "R-MO", "L-EB", "R-EB", "sella", "PNS"]


def similarity(scale: float, rotvec_deg: list[float], t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = scale * Rotation.from_rotvec(rotvec_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


@pytest.fixture
def case() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8 reconstruction landmarks (COLMAP-like units), the true rec_to_ct and noisy CT landmarks."""
    rng = np.random.default_rng(7)
    moving = rng.uniform(-3.0, 3.0, size=(8, 3))
    T_true = similarity(12.3, [20.0, -35.0, 50.0], [-10.0, 25.0, 40.0])
    fixed = apply_transform(T_true, moving) + rng.normal(scale=0.2, size=(8, 3))
    return moving, fixed, T_true


def bumpy_surface(subdivisions: int = 5):
    """An asymmetric closed surface, about 40 x 32 x 26 mm: no pose of it is ambiguous."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = sphere.vertices
    r = (20 + 3 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 2.5 * v[:, 2] ** 3
         + 4 * np.exp(-8 * ((v - [0.6, 0.5, 0.6]) ** 2).sum(axis=1)))
    return trimesh.Trimesh(v * r[:, None] * [1.0, 0.8, 0.65], sphere.faces, process=False)


def test_similarity_recovered_with_fre_and_loo(case):
    moving, fixed, T_true = case
    T, scale = estimate_transform(moving, fixed)
    assert scale == pytest.approx(12.3, rel=0.01)
    assert np.abs(T[:3, :3] - T_true[:3, :3]).max() < 0.1  # entries are ~12
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.5
    report = registration_report(LABELS, fixed, moving, T)
    # 0.2 mm per axis: RMS residual ~ 0.2 * sqrt(3 - 7 / 8) ~ 0.29 mm for a 7-parameter fit of 8 points.
    assert 0.15 < report["fre_mm"] < 0.5
    residuals = np.linalg.norm(apply_transform(T, moving) - fixed, axis=1)
    assert report["residuals_mm"]["sella"] == pytest.approx(residuals[6])
    assert report["fre_mm"] == pytest.approx(np.sqrt(np.mean(residuals ** 2)))
    keep = np.arange(8) != 2
    T_wo, _ = estimate_transform(moving[keep], fixed[keep])
    by_hand = np.linalg.norm(apply_transform(T_wo, moving[2]) - fixed[2])
    assert report["loo_tre_mm"]["L-MO"] == pytest.approx(by_hand)
    assert report["loo_tre_mm"]["L-MO"] > residuals[2]  # a left-out point fits worse than a fitted one
    assert report["loo_tre_max_mm"] == pytest.approx(max(report["loo_tre_mm"].values()))
    assert report["scale"] == pytest.approx(scale)


def test_transform_scale_is_the_similarity_scale():
    assert transform_scale(similarity(12.3, [20.0, -35.0, 50.0], [-10.0, 25.0, 40.0])) == pytest.approx(12.3, rel=1e-12)
    assert transform_scale(similarity(1.0, [0.0, 90.0, 0.0], [5.0, 0.0, 0.0])) == pytest.approx(1.0, rel=1e-12)


def test_exact_and_rigid_cases():
    rng = np.random.default_rng(3)
    moving = rng.normal(size=(6, 3)) * 20
    T_true = similarity(1.0, [-70.0, 10.0, 100.0], [5.0, -3.0, 2.0])
    fixed = apply_transform(T_true, moving)
    T, scale = estimate_transform(moving, fixed, mode="rigid")
    assert scale == 1.0
    np.testing.assert_allclose(T, T_true, atol=1e-9)
    noisy = fixed + rng.normal(scale=0.1, size=fixed.shape)
    T, scale = estimate_transform(moving, noisy, mode="rigid")
    assert scale == 1.0 and np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    T_exact, scale = estimate_transform(moving / 12.3, fixed)  # similarity on exact data
    assert scale == pytest.approx(12.3, rel=1e-12)


def test_reflection_is_not_returned():
    rng = np.random.default_rng(4)
    moving = rng.normal(size=(5, 3))
    mirrored = moving * [-1.0, 1.0, 1.0]
    T, scale = estimate_transform(moving, mirrored)
    R = T[:3, :3] / scale
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_pairing_by_stripped_case_sensitive_label():
    fixed = Markups(["A", "B", "C", "D"], [[10.0, 0, 0], [0, 10, 0], [0, 0, 10], [1, 1, 1]])
    moving_pts = np.array([[1.0, 2, 3], [4, -5, 6], [7, 8, -9], [0, 1, 1]])
    labels, f, m = pair_landmarks(fixed, Markups([" D", "C ", "b", "A"], moving_pts))
    assert labels == ["A", "C", "D"]  # "b" is not "B"
    np.testing.assert_array_equal(f, fixed.points_lps[[0, 2, 3]])
    np.testing.assert_array_equal(m, moving_pts[[3, 1, 0]])


def test_fewer_than_three_shared_labels_names_them():
    fixed = Markups(["A", "B", "C"], np.eye(3))
    moving = Markups(["A", "B", "c", "E"], np.eye(4, 3) + 1)
    with pytest.raises(VictError, match=r"only 2 labels shared between landmarks_ct.fcsv and "
                                        r"landmarks_rec_ethmoid_L.fcsv: A, B \(unmatched in fixed: C, "
                                        r"in moving: E, c\); place at least 3 of the same labels"):
        pair_landmarks(fixed, moving, fixed_name="landmarks_ct.fcsv",
                       moving_name="landmarks_rec_ethmoid_L.fcsv")


@pytest.mark.parametrize("bad, pattern", [
    ("collinear", r"P1, P2, P3, P4 are collinear"),
    ("duplicate_point", r"same position \(P2 = P4\)"),
    ("duplicate_label", r"label 'P2' is used twice"),
    ("nan", r"P3 have non-finite"),
])
def test_bad_landmarks(bad, pattern):
    labels = ["P1", "P2", "P3", "P4"]
    good = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    moving = good.copy()
    if bad == "collinear":
        moving = np.outer(np.arange(4.0), [1.0, 2.0, 3.0]) + [[0, 0, 0], [0, 1e-6, 0], [0, 0, 0], [0, 0, 0]]
    elif bad == "duplicate_point":
        moving[3] = moving[1]
    elif bad == "duplicate_label":
        labels = ["P1", "P2", "P3", "P2 "]
    elif bad == "nan":
        moving[2, 1] = np.nan
    with pytest.raises(VictError, match=pattern):
        pair_landmarks(Markups(["P1", "P2", "P3", "P4"], good), Markups(labels, moving))


def test_itk_file_maps_ct_to_rec(tmp_path):
    import SimpleITK as sitk

    T = similarity(12.3, [30.0, 0.0, -60.0], [1.0, 2.0, 3.0])
    path = write_itk_transform(T, tmp_path / "rec_to_ct.tfm")
    assert path.read_text().splitlines()[0] == "#Insight Transform File V1.0"
    tx = sitk.ReadTransform(str(path))
    p_rec = np.array([0.4, -1.5, 2.0])
    p_ct = apply_transform(T, p_rec)[0]
    np.testing.assert_allclose(tx.TransformPoint(p_ct.tolist()), p_rec, atol=1e-12)
    np.testing.assert_allclose(tx.GetInverse().TransformPoint(p_rec.tolist()), p_ct, atol=1e-9)


def write_inputs(tmp_path, T_true, *, anatomical=False):
    """Landmarks, unit-sphere mesh and cameras of a reconstruction; ``anatomical``: the landmarks on the
    sphere and the cameras just outside it, as on an airway's wall and in its air (for the pCT checks)."""
    import trimesh

    rng = np.random.default_rng(11)
    mesh_rec = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    moving = rng.uniform(-2, 2, size=(6, 3))
    cameras = [[0, 0, -3.0], [0.5, 0, -3.0], [0.2, 0, -3.5]]
    if anatomical:
        moving /= np.linalg.norm(moving, axis=1, keepdims=True)
        cameras = [[0, 0, -1.3], [0.1, 0, -1.3], [0.05, 0, -1.35]]
    labels = LABELS[:6]
    write_fcsv(Markups(labels, apply_transform(T_true, moving) + rng.normal(scale=0.1, size=(6, 3))),
               tmp_path / "landmarks_ct.fcsv")
    write_fcsv(Markups(labels[::-1], moving[::-1]), tmp_path / "landmarks_rec_maxillary_L.fcsv")
    write_stl(mesh_rec, tmp_path / "recon.stl")
    write_fcsv(Markups(["frame_0001", "frame_0002", "origin"], cameras), tmp_path / "cameras.fcsv")
    return mesh_rec


def test_register_files_end_to_end(tmp_path):
    import SimpleITK as sitk

    T_true = similarity(12.3, [10.0, 80.0, -20.0], [-30.0, 12.0, 55.0])
    write_inputs(tmp_path, T_true)
    out = tmp_path / "reg"
    report = register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                            tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    meta = json.loads((out / "rec_to_ct.json").read_text())
    T = np.array(meta["matrix"])
    assert meta["direction"] == "rec -> ct" and meta["mode"] == "similarity"
    assert meta["scale"] == pytest.approx(12.3, rel=0.02)
    assert meta["fre_mm"] == pytest.approx(report["landmarks"]["fre_mm"]) and meta["fre_mm"] < 0.3
    mesh_in = read_stl(tmp_path / "recon.stl")
    registered = read_stl(out / "registered.stl")
    expected = apply_transform(T, mesh_in.vertices)
    assert len(registered.vertices) == len(expected)
    assert cKDTree(registered.vertices).query(expected)[0].max() < 1e-3  # float32 STL
    cams = read_fcsv(out / "registered_cameras.fcsv")
    assert cams.labels == ["frame_0001", "frame_0002", "origin"]
    np.testing.assert_allclose(cams.point("origin"), apply_transform(T, [0.2, 0, -3.5])[0], atol=1e-9)
    np.testing.assert_allclose(cams.point("origin"), apply_transform(T_true, [0.2, 0, -3.5])[0], atol=0.5)
    tx = sitk.ReadTransform(str(out / "rec_to_ct.tfm"))
    np.testing.assert_allclose(tx.TransformPoint(cams.point("origin").tolist()), [0.2, 0, -3.5], atol=1e-9)
    saved = json.loads((out / "register_report.json").read_text())
    assert saved["landmarks"]["n_landmarks"] == 6 and set(saved["landmarks"]["loo_tre_mm"]) == set(LABELS[:6])

    with pytest.raises(VictError, match="need the pCT"):
        register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                       tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, icp=True)
    with pytest.raises(VictError, match="needs both"):
        register_files(tmp_path / "landmarks_ct.fcsv", None, tmp_path / "recon.stl", tmp_path / "cameras.fcsv",
                       out)


def _project(K: np.ndarray, cam_from_world: np.ndarray, point: np.ndarray) -> np.ndarray:
    x = cam_from_world[:3, :3] @ point + cam_from_world[:3, 3]
    uvw = K @ x
    return uvw[:2] / uvw[2]


def test_registered_cameras_json_poses_in_ct_mm(tmp_path, caplog):
    T_true = similarity(12.3, [10.0, 80.0, -20.0], [-30.0, 12.0, 55.0])
    write_inputs(tmp_path, T_true)
    K = [[300.0, 0.0, 160.0], [0.0, 310.0, 120.0], [0.0, 0.0, 1.0]]
    rng = np.random.default_rng(3)
    poses = []
    for _ in range(3):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        pose[:3, 3] = rng.normal(size=3)
        poses.append(pose)
    cameras = {"width": 320, "height": 240, "K": K, "units": "colmap",
               "frames": [{"name": f"frame_{k:04d}", "index": k, "cam_from_world": p.tolist()}
                          for k, p in enumerate(poses)]}
    sfm = tmp_path / "sfm"
    sfm.mkdir()
    (sfm / "cameras.json").write_text(json.dumps(cameras))
    out = tmp_path / "reg"
    # No cameras.json beside cameras.fcsv: no registered_cameras.json, the rest as before.
    register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                   tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out)
    assert (out / "registered_cameras.fcsv").is_file() and not (out / "registered_cameras.json").exists()
    with pytest.raises(VictError, match="not found"):
        register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                       tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, cameras_json=tmp_path / "no.json")
    register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                   tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, cameras_json=sfm / "cameras.json")
    T = np.array(json.loads((out / "rec_to_ct.json").read_text())["matrix"])
    mapped = json.loads((out / "registered_cameras.json").read_text())
    assert mapped["units"] == "mm" and mapped["K"] == K and mapped["width"] == 320
    assert [f["name"] for f in mapped["frames"]] == ["frame_0000", "frame_0001", "frame_0002"]
    assert mapped["frames"][2]["index"] == 2
    scale = np.cbrt(np.linalg.det(T[:3, :3]))
    assert mapped["depth_scale"] == pytest.approx(scale, rel=1e-9)  # the depth maps' unit -> mm
    assert "depth_maps" not in mapped  # no fuse_report.json beside the mesh tells where they are
    points_rec = rng.normal(size=(5, 3)) * 2.0
    for pose, frame in zip(poses, mapped["frames"]):
        pose_ct = np.array(frame["cam_from_world"])
        np.testing.assert_allclose(pose_ct[:3, :3] @ pose_ct[:3, :3].T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(pose_ct[3], [0, 0, 0, 1])
        # The camera centre maps like any scene point.
        centre_rec = -pose[:3, :3].T @ pose[:3, 3]
        centre_ct = -pose_ct[:3, :3].T @ pose_ct[:3, 3]
        np.testing.assert_allclose(centre_ct, apply_transform(T, centre_rec)[0], atol=1e-9)
        for p in points_rec:
            p_ct = apply_transform(T, p)[0]
            np.testing.assert_allclose(_project(np.array(K), pose_ct, p_ct), _project(np.array(K), pose, p),
                                       atol=1e-8)
            # Camera coordinates are metric: depth scales by s.
            depth_ct = (pose_ct[:3, :3] @ p_ct + pose_ct[:3, 3])[2]
            assert depth_ct == pytest.approx(scale * (pose[:3, :3] @ p + pose[:3, 3])[2], rel=1e-9)
    # The fusion's report names its depth maps: the registered cameras point to them, relative to their folder.
    (tmp_path / "nerf").mkdir()
    np.savez(tmp_path / "nerf" / "depth.npz", names=np.array(["frame_0000"]), depth=np.ones((1, 4, 4)))
    (tmp_path / "fuse_report.json").write_text(json.dumps({"depth": str(tmp_path / "nerf" / "depth.npz")}))
    register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                   tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, cameras_json=sfm / "cameras.json")
    mapped = json.loads((out / "registered_cameras.json").read_text())
    assert mapped["depth_maps"] == "../nerf/depth.npz"
    # A fusion run from another folder named its maps relative to that folder: the report's own relative path
    # finds them wherever the registration runs, and one that finds nothing says so.
    (tmp_path / "fuse_report.json").write_text(json.dumps({"depth": "elsewhere/nerf/depth.npz",
                                                           "depth_from_report": "nerf/depth.npz"}))
    register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                   tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, cameras_json=sfm / "cameras.json")
    assert json.loads((out / "registered_cameras.json").read_text())["depth_maps"] == "../nerf/depth.npz"
    (tmp_path / "fuse_report.json").write_text(json.dumps({"depth": "elsewhere/nerf/depth.npz"}))
    with caplog.at_level(logging.WARNING, logger="vict"):
        register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                       tmp_path / "recon.stl", tmp_path / "cameras.fcsv", out, cameras_json=sfm / "cameras.json")
    assert "depth_maps" not in json.loads((out / "registered_cameras.json").read_text())
    assert "elsewhere/nerf/depth.npz) are not there" in caplog.text
    # A pure scale of 2 keeps the rotation and doubles the translation.
    pose = np.eye(4)
    pose[:3, 3] = [1.0, -2.0, 0.5]
    doubled = cameras_to_ct({"frames": [{"name": "a", "cam_from_world": pose.tolist()}]}, np.diag([2, 2, 2, 1.0]))
    np.testing.assert_allclose(np.array(doubled["frames"][0]["cam_from_world"])[:3, 3], [2.0, -4.0, 1.0])


def ball_ct(direction: np.ndarray) -> tuple[CT, np.ndarray]:
    """A CT of a tissue ball (surface at radius 11.6 mm at -300 HU) in air; returns it and the centre (LPS)."""
    spacing, origin, shape = (0.8, 0.9, 1.2), (-10.0, 20.0, 5.0), (30, 40, 38)
    k, j, i = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    ijk = np.stack([i, j, k], axis=-1).reshape(-1, 3).astype(float)
    lps = ijk @ (direction @ np.diag(spacing)).T + origin
    centre = lps.mean(axis=0)
    r = np.linalg.norm(lps - centre, axis=1)
    hu = np.clip(-500.0 * (r - 11.0), -1000.0, 0.0).reshape(shape).astype(np.float32)
    return CT(hu=hu, spacing=spacing, origin=origin, direction=direction), centre


@pytest.mark.parametrize("direction", [np.eye(3), np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])])
def test_ct_surface_in_lps_with_outward_normals(direction):
    ct, centre = ball_ct(direction)
    mesh = ct_surface(ct.hu, ct.origin, ct.spacing, ct.direction)
    radius = np.linalg.norm(mesh.vertices - centre, axis=1)
    assert abs(radius.mean() - 11.6) < 0.05 and radius.std() < 0.05
    outward = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center - centre)
    assert (outward > 0).all()
    cropped = ct_surface(ct.hu, ct.origin, ct.spacing, ct.direction, around_lps=centre + [[11.6, 0, 0]],
                         margin_mm=4.0)
    assert 0 < len(cropped.vertices) < len(mesh.vertices) / 5
    assert np.abs(cropped.vertices - (centre + [11.6, 0, 0])).max() < 4.0 + 1.2


def test_surface_points_and_point_cloud_keep_points_and_normals():
    """A mesh gives its vertices and unit vertex normals, bare points no normals; Open3D's cloud keeps both."""
    surface = bumpy_surface(subdivisions=2)
    pts, normals = surface_points(surface)
    np.testing.assert_array_equal(pts, surface.vertices)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    bare, none = surface_points(np.asarray(surface.vertices).ravel().tolist())
    assert none is None and np.array_equal(bare, pts)
    pcd = point_cloud(pts, normals)
    np.testing.assert_array_equal(np.asarray(pcd.points), pts)
    np.testing.assert_array_equal(np.asarray(pcd.normals), normals)
    assert not point_cloud(pts).has_normals()


@pytest.mark.parametrize("mode", ["rigid", "similarity"])
def test_icp_recovers_small_offset(mode):
    import trimesh

    surface = bumpy_surface()
    points, _ = trimesh.sample.sample_surface(surface, 3000, seed=3)
    offset = similarity(1.0, [0.6, 1.6, 1.0], [0.6, -0.5, 0.6])  # 2 degrees, 1 mm
    moved = apply_transform(offset, points)
    T_delta, fitness, rmse = refine_icp(moved, surface, mode=mode)
    assert fitness == 1.0 and rmse < 0.3  # points against the target's vertices, ~0.7 mm apart
    assert np.linalg.norm(apply_transform(T_delta, moved) - points, axis=1).max() < 0.05


def test_automatic_recovers_similarity():
    import trimesh

    surface = bumpy_surface()
    points, _ = trimesh.sample.sample_surface(surface, 3000, seed=5)
    ct_to_rec = similarity(1 / 12.3, [70.0, -40.0, 120.0], [3.0, -1.0, 2.0])
    rec = apply_transform(ct_to_rec, points)
    T, fitness = register_automatic(rec, surface, voxel_mm=2.0)
    assert fitness > 0.95
    assert np.cbrt(np.linalg.det(T[:3, :3])) == pytest.approx(12.3, rel=0.01)
    assert np.linalg.norm(apply_transform(T, rec) - points, axis=1).max() < 0.2


def test_register_files_with_icp(tmp_path):
    T_true = similarity(12.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    ct, centre = ball_ct(np.eye(3))
    T_true[:3, 3] = centre
    write_inputs(tmp_path, T_true, anatomical=True)  # unit sphere: at scale 12 its radius is 12 mm, the ball's 11.6
    report = register_files(tmp_path / "landmarks_ct.fcsv", tmp_path / "landmarks_rec_maxillary_L.fcsv",
                            tmp_path / "recon.stl", tmp_path / "cameras.fcsv", tmp_path / "reg", icp=True,
                            pct=ct, margin_mm=10.0)
    assert report["method"] == "landmarks+icp" and report["icp"]["fitness"] > 0.9
    radius = np.linalg.norm(read_stl(tmp_path / "reg" / "registered.stl").vertices - centre, axis=1)
    assert abs(radius.mean() - 11.6) < 0.1  # ICP corrected the landmarks' scale
    assert report["scale"] == pytest.approx(11.6, rel=0.01)
    # checked against the pCT: landmarks on its surface, cameras in its air, the surface on its boundary
    checks = report["checks"]
    assert max(checks["ct_landmarks_surface_mm"].values()) < 1.5
    assert checks["cameras"]["passed"] and checks["cameras"]["in_air_fraction"] == 1.0
    assert checks["surface"]["median_mm"] < 1.0 and "warnings" not in report


def _ball_case(tmp_path):
    T_true = similarity(12.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    ct, centre = ball_ct(np.eye(3))
    T_true[:3, 3] = centre
    write_inputs(tmp_path, T_true, anatomical=True)
    return ct, centre


def _register(tmp_path, ct, fixed="landmarks_ct.fcsv", cameras="cameras.fcsv"):
    return register_files(tmp_path / fixed, tmp_path / "landmarks_rec_maxillary_L.fcsv", tmp_path / "recon.stl",
                          tmp_path / cameras, tmp_path / "reg", pct=ct)


def test_ras_numbers_under_an_lps_header_are_refused(tmp_path):
    """Landmarks saved as RAS numbers but read as LPS lie outside the pCT: refused, and the message says why."""
    ct, _ = _ball_case(tmp_path)
    assert _register(tmp_path, ct)["checks"]["cameras"]["passed"]
    lps = read_fcsv(tmp_path / "landmarks_ct.fcsv")
    write_fcsv(Markups(lps.labels, lps.points_lps * [-1.0, -1.0, 1.0]), tmp_path / "ras_as_lps.fcsv")
    with pytest.raises(VictError, match=r"ras_as_lps.fcsv: 6 of 6 landmarks lie outside the pCT volume .*"
                                        r"With x and y negated they would lie inside: .*RAS under an LPS header"):
        _register(tmp_path, ct, fixed="ras_as_lps.fcsv")


def test_landmarks_away_from_the_airway_wall_are_refused(tmp_path):
    ct, centre = _ball_case(tmp_path)
    lps = read_fcsv(tmp_path / "landmarks_ct.fcsv")
    inner = centre + 0.3 * (lps.points_lps - centre)  # deep inside the tissue ball, 8 mm from its surface
    write_fcsv(Markups(lps.labels, inner), tmp_path / "deep.fcsv")
    with pytest.raises(VictError, match=r"deep.fcsv: 6 of 6 landmarks lie more than 3 mm from the pCT's "
                                        r"air/tissue surface"):
        _register(tmp_path, ct, fixed="deep.fcsv")


def test_cameras_registered_into_tissue_are_refused(tmp_path):
    ct, _ = _ball_case(tmp_path)
    write_fcsv(Markups(["frame_0001", "frame_0002", "origin"], [[0, 0, -0.2], [0.1, 0, -0.2], [0, 0, -0.1]]),
               tmp_path / "inside.fcsv")  # 2.4 mm from the centre, 9 mm inside the tissue (8.5 to voxel centres)
    # Given the pCT, the default refines robustly after the landmarks (register_files' refine="auto").
    with pytest.raises(VictError, match=r"registration refused \(landmarks\+robust\): the registered cameras lie "
                                        r"inside tissue \(median [89]\.\d mm from the pCT's air"):
        _register(tmp_path, ct, cameras="inside.fcsv")


def test_icp_schedule_ignores_a_region_that_moved_away():
    """Coarse-to-fine distances: a patch pushed 1.6 mm off the surface (as a resection moves the
    reconstructed wall behind the pCT's) is dropped at the 1 mm stage, so the rest aligns exactly."""
    import trimesh

    surface = bumpy_surface()
    points, faces = trimesh.sample.sample_surface(surface, 4000, seed=4)
    normals = surface.face_normals[faces]
    patch = np.linalg.norm(points[:, :2] - points[:, :2].mean(0), axis=1) < 6.0
    changed = points + 1.6 * normals * patch[:, None]
    offset = similarity(1.0, [0.5, 1.0, 0.8], [0.4, -0.3, 0.2])
    moved = apply_transform(offset, changed)
    T_one, _, _ = refine_icp(moved, surface, mode="rigid", max_distance_mm=2.5)
    T_two, _, _ = refine_icp(moved, surface, mode="rigid", max_distance_mm=[2.5, 1.0])
    err = lambda T: np.linalg.norm(apply_transform(T, moved[~patch]) - points[~patch], axis=1).mean()  # noqa: E731
    assert err(T_two) < 0.05 and err(T_one) > 2 * err(T_two), (err(T_one), err(T_two))
    with pytest.raises(ValueError, match="positive"):
        refine_icp(moved, surface, max_distance_mm=[1.0, 0.0])


def test_resection_aware_refinement_ignores_a_wall_that_moved_behind_the_pct():
    """A patch pushed 1.6 mm into the pCT's tissue (against the normals, which point into air), as a resection
    leaves the wall behind the pCT's surface: the symmetric kernel pulls the fit toward it, ``behind_mm`` 1
    drops those pairs and recovers the offset of the rest."""
    import trimesh

    from vict.register import RobustRefine, refine_anchored

    surface = bumpy_surface()
    points, faces = trimesh.sample.sample_surface(surface, 4000, seed=5)
    patch = np.linalg.norm(points[:, :2] - points[:, :2].mean(0), axis=1) < 8.0
    changed = points - 1.6 * surface.face_normals[faces] * patch[:, None]
    offset = similarity(1.0, [0.02, -0.03, 0.01], [0.5, -0.4, 0.3])
    moved = apply_transform(offset, changed)
    lm = points[[0, 500, 1000, 1500]]
    args = (moved, surface, apply_transform(offset, lm), lm)

    def err(settings):
        T, info = refine_anchored(*args, settings=settings)
        assert info["accepted"]
        return np.linalg.norm(apply_transform(T, moved[~patch]) - points[~patch], axis=1).mean(), info

    e_sym, _ = err(RobustRefine(landmark_share=0.05))
    e_aware, info = err(RobustRefine(landmark_share=0.05, behind_mm=1.0))
    assert info["behind_mm"] == 1.0
    assert e_aware < 0.1 and e_aware < 0.6 * e_sym, (e_sym, e_aware)


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    """A held-out registration check on the phantom: the post-operative surface the endoscope sees (within
    12 mm of the scope's path, on its side) with a reconstruction's errors (0.3 mm noise, a smooth 0.8 mm
    warp, a 4 mm blob of wrong depth), in a reconstruction frame at scale 0.2, and four anterior clicks with
    0.5 mm noise; the pCT is pre-operative, so the resected walls moved. Returns what register_files needs
    and the true landmarks."""
    import trimesh
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from vict.simulate.phantom import make_phantom

    tmp = tmp_path_factory.mktemp("heldout")
    ph = make_phantom(0, spacing_mm=1.0)
    spacing, origin = (1.0, 1.0, 1.0), tuple(float(v) for v in ph.origin_lps)
    pct = CT(hu=ph.ct_hu("pre"), spacing=spacing, origin=origin)
    marks = [m for m in ph.landmarks() if m["side"] == "L" and "complete" in m["stages"]]
    P = np.array([m["xyz_lps"] for m in marks])
    labels = [m["label"] for m in marks]
    surf = ct_surface(ph.ct_hu("complete"), origin, spacing, np.eye(3), around_lps=P, margin_mm=8.0)
    cams = ph.scope_waypoints("complete", "L")
    v, n = np.asarray(surf.vertices), np.asarray(surf.vertex_normals)
    seen = (cKDTree(cams).query(v)[0] < 12) & (v[:, 0] > 0)
    v, n = v[seen], n[seen]
    rng = np.random.default_rng(1)
    err = rng.normal(0, 0.3, len(v)) + 0.8 * np.sin(v[:, 0] / 9.0) * np.cos(v[:, 1] / 13.0)
    err[np.linalg.norm(v - v[rng.integers(len(v))], axis=1) < 6] += 4.0
    T = np.eye(4)
    T[:3, :3] = 0.2 * Rotation.from_euler("xyz", [20, -30, 50], degrees=True).as_matrix()
    T[:3, 3] = [1.0, 2.0, 3.0]
    clicked = np.argsort(P[:, 1])[:4]
    write_fcsv(Markups(labels, P), tmp / "landmarks_ct.fcsv")
    write_fcsv(Markups([labels[k] for k in clicked], apply_transform(T, P[clicked] + rng.normal(0, 0.5, (4, 3)))),
               tmp / "landmarks_rec.fcsv")
    rec = apply_transform(T, v - err[:, None] * n)
    write_stl(trimesh.Trimesh(vertices=rec, faces=np.repeat(np.arange(len(rec))[:, None], 3, axis=1), process=False),
              tmp / "recon.stl")
    names = [f"frame_{k:04d}" for k in range(len(cams))] + ["origin"]
    write_fcsv(Markups(names, apply_transform(T, np.vstack([cams, cams.mean(0)]))), tmp / "cameras.fcsv")
    return tmp, pct, P, T


def _true_tre(report, P, T):
    return np.linalg.norm(apply_transform(np.array(report["rec_to_ct"]), apply_transform(T, P)) - P, axis=1)


def test_heldout_robust_refinement_beats_the_landmarks(heldout):
    tmp, pct, P, T = heldout
    runs = {}
    for refine in ("none", "robust"):
        runs[refine] = register_files(tmp / "landmarks_ct.fcsv", tmp / "landmarks_rec.fcsv", tmp / "recon.stl",
                                      tmp / "cameras.fcsv", tmp / refine, pct=pct, refine=refine,
                                      icp_near_factor=None)
    before, after = _true_tre(runs["none"], P, T), _true_tre(runs["robust"], P, T)
    assert runs["robust"]["method"] == "landmarks+robust" and runs["robust"]["refine"]["accepted"]
    assert before.mean() > 0.45  # four anterior clicks leave the posterior landmarks off (0.54 mm measured)
    assert after.mean() < 0.8 * before.mean() and after.max() < 0.7, (before, after)
    assert runs["robust"]["refine"]["landmark_moved_max_mm"] < 1.0
    assert runs["robust"]["checks"]["cameras"]["passed"]


def _heldout_refine_inputs(heldout, name: str):
    """The held-out check's landmark fit and the inputs of :func:`refine_anchored` under it: ``T_lm``, the pCT
    surface, the clicks mapped by ``T_lm``, their pCT positions and the reconstruction's vertices mapped by it."""
    tmp, pct, P, _ = heldout
    base = register_files(tmp / "landmarks_ct.fcsv", tmp / "landmarks_rec.fcsv", tmp / "recon.stl",
                          tmp / "cameras.fcsv", tmp / name, pct=pct, refine="none")
    T_lm = np.array(base["rec_to_ct"])
    surface = ct_surface(pct.hu, pct.origin, pct.spacing, np.eye(3), around_lps=P, margin_mm=8.0)
    lm_rec = read_fcsv(tmp / "landmarks_rec.fcsv")
    fixed = read_fcsv(tmp / "landmarks_ct.fcsv")
    moving = apply_transform(T_lm, np.array([lm_rec.point(lab) for lab in lm_rec.labels]))
    fixed_pts = np.array([fixed.point(lab) for lab in lm_rec.labels])
    points = apply_transform(T_lm, np.asarray(read_stl(tmp / "recon.stl").vertices, float))
    return T_lm, surface, moving, fixed_pts, points


def test_heldout_landmarks_share_a_fifth_of_the_refinement(heldout):
    """Half the weight on four anterior clicks held their rotation error (the study: true TRE 0.905 -> 0.821 mm
    on run 12's 24 cases at a fifth); on the held-out check too, the default fifth beats half."""
    from vict.register import RobustRefine, refine_anchored

    _, _, P, T = heldout
    T_lm, surface, moving, fixed_pts, points = _heldout_refine_inputs(heldout, "share")
    assert RobustRefine().landmark_share == 0.2
    tre = {}
    for share in (0.5, 0.2):
        delta, info = refine_anchored(points, surface, moving, fixed_pts,
                                      settings=RobustRefine(landmark_share=share, start_deg=0.0))
        assert info["starts"] == 1 and info["start"] == 0
        assert info["accepted"]
        tre[share] = np.linalg.norm(apply_transform(delta @ T_lm, apply_transform(T, P)) - P, axis=1)
    # measured with the foot-point steps (the default until 2026-12-25): 0.358 mm mean (0.518 max) at half, 0.298
    # (0.432) at a fifth
    assert tre[0.2].mean() < 0.9 * tre[0.5].mean() and tre[0.2].max() < tre[0.5].max(), tre
    # The default's seven starts about the clicks: a wrong start that fits the surface worse is not kept.
    delta, info = refine_anchored(points, surface, moving, fixed_pts)
    assert info["accepted"] and info["starts"] == 7 and info["surface_cost"] is not None
    multi = np.linalg.norm(apply_transform(delta @ T_lm, apply_transform(T, P)) - P, axis=1)
    assert multi.mean() < tre[0.2].mean() + 0.02, (multi, tre[0.2])
    # A landmark fit turned by 6 degrees about the clicks' centroid (as four anterior clicks' noise can turn it):
    # this phantom surface holds the rotation well enough for one start too (0.300 mm mean against 0.298 with
    # seven; the study's reconstructions, which hold it less, gained more: README, run 14); the seven must not
    # do worse.
    from scipy.spatial.transform import Rotation

    c = moving.mean(0)
    W = np.eye(4)
    W[:3, :3] = Rotation.from_rotvec(np.radians(6.0) * np.array([0.0, 0.6, 0.8])).as_matrix()
    W[:3, 3] = c - W[:3, :3] @ c
    out = {}
    for deg in (0.0, 6.0):
        delta, info = refine_anchored(apply_transform(W, points), surface, apply_transform(W, moving), fixed_pts,
                                      settings=RobustRefine(start_deg=deg))
        out[deg] = np.linalg.norm(apply_transform(delta @ W @ T_lm, apply_transform(T, P)) - P, axis=1)
    assert out[6.0].mean() <= out[0.0].mean() + 0.01 and out[6.0].max() < 0.6, out


def test_refinement_that_moves_the_clicks_is_refused(heldout):
    from vict.register import RobustRefine, refine_anchored

    tmp, pct, P, T = heldout
    mesh = read_stl(tmp / "recon.stl")
    lm_rec = read_fcsv(tmp / "landmarks_rec.fcsv")
    fixed = read_fcsv(tmp / "landmarks_ct.fcsv")
    fixed_pts = np.array([fixed.point(lab) for lab in lm_rec.labels])
    T0, _ = estimate_transform(lm_rec.points_lps, fixed_pts)
    surface = ct_surface(pct.hu, pct.origin, pct.spacing, np.eye(3), around_lps=P, margin_mm=20.0)
    args = (apply_transform(T0, mesh.vertices), surface, apply_transform(T0, lm_rec.points_lps), fixed_pts)
    T_ok, info = refine_anchored(*args)
    assert info["accepted"] and not np.allclose(T_ok, np.eye(4))
    T_no, info = refine_anchored(*args, settings=RobustRefine(guard_mm=0.01))
    assert not info["accepted"] and np.array_equal(T_no, np.eye(4)) and info["landmark_moved_max_mm"] > 0.01


def test_heldout_gauss_newton_refinement_reaches_the_converged_fit(heldout):
    """The Gauss-Newton solver (the default) reaches the optimum that the foot-point iterations reach only after
    many more iterations, and from a start turned by 6 degrees too (run 15's 24 cases, one start: foot points
    0.798 mm true TRE at 40 iterations and 0.759 at 400, Gauss-Newton 0.764 at 40)."""
    from scipy.spatial.transform import Rotation

    from vict.register import RobustRefine, refine_anchored

    _, _, P, T = heldout
    T_lm, surface, moving, fixed_pts, points = _heldout_refine_inputs(heldout, "gn")
    c = moving.mean(0)
    W = np.eye(4)
    W[:3, :3] = Rotation.from_rotvec(np.radians(6.0) * np.array([0.0, 0.6, 0.8])).as_matrix()
    W[:3, 3] = c - W[:3, :3] @ c

    def tre(settings, turn=None):
        turn = np.eye(4) if turn is None else turn
        delta, info = refine_anchored(apply_transform(turn, points), surface, apply_transform(turn, moving),
                                      fixed_pts, settings=settings)
        assert info["accepted"] and info["solver"] == settings.solver
        return np.linalg.norm(apply_transform(delta @ turn @ T_lm, apply_transform(T, P)) - P, axis=1), info

    landmarks = np.linalg.norm(apply_transform(T_lm, apply_transform(T, P)) - P, axis=1)
    assert RobustRefine().solver == "gauss-newton"
    long_fp, _ = tre(RobustRefine(start_deg=0.0, iterations=400, solver="foot-points"))
    gn, info = tre(RobustRefine(start_deg=0.0))
    gn_turned, _ = tre(RobustRefine(start_deg=0.0), W)
    # measured: landmarks 0.536 mm mean, foot points at 400 iterations 0.2984, Gauss-Newton 0.2983 in 11
    # iterations, from the turned start 0.2983
    assert info["iterations"] < RobustRefine().iterations
    assert gn.mean() < 0.8 * landmarks.mean(), (gn, landmarks)
    assert abs(gn.mean() - long_fp.mean()) < 0.02 and abs(gn_turned.mean() - gn.mean()) < 0.02, (gn, long_fp, gn_turned)
    with pytest.raises(ValueError, match="solver"):
        refine_anchored(points, surface, moving, fixed_pts, settings=RobustRefine(solver="newton"))
