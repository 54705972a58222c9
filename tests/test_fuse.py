"""Fuse stage: TSDF fusion of exact (ray-cast) depth maps reproduces the true surface."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import look_at

from vict.errors import VictError
from vict.geometry import camera_centres
from vict.io import read_fcsv, read_stl
from vict.recon.fuse import fuse_depth

W, H = 80, 60


def _bumpy_sphere():
    """Triangles of a sphere of radius 20 with bumps of +-2 (the cavity wall)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=80)
    v = np.asarray(m.vertices)
    r = 20.0 + 2.0 * np.sin(3 * np.pi * v[:, 0]) * np.cos(2 * np.pi * v[:, 1]) * np.sin(2 * np.pi * v[:, 2] + 0.3)
    return (v * r[:, None]).astype(np.float32), np.asarray(m.triangles).astype(np.uint32)


def _raycaster(vertices, faces):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Truth depth (z-depth, pixel centres at u + 0.5) of 20 cameras inside the cavity."""
    import open3d as o3d

    tmp = tmp_path_factory.mktemp("fuse")
    truth = _raycaster(*_bumpy_sphere())
    rng = np.random.default_rng(0)
    f = W / 2 / np.tan(np.radians(35.0))
    K = np.array([[f, 0.0, W / 2], [0.0, f, H / 2], [0.0, 0.0, 1.0]])
    poses, depth = [], []
    for _ in range(20):
        target = rng.normal(size=3)
        T = look_at(rng.normal(size=3) * 4.0, 20.0 * target / np.linalg.norm(target))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(T), W, H)
        depth.append(truth.cast_rays(rays)["t_hit"].numpy())
        poses.append(T)
    names = [f"frame_{k:05d}" for k in range(20)]
    depth = np.stack(depth).astype(np.float32)
    np.savez(tmp / "depth.npz", names=np.array(names), depth=depth)
    cams = {"width": W, "height": H, "K": K.tolist(), "units": "mm",
            "frames": [{"name": n, "cam_from_world": T.tolist()} for n, T in zip(names, poses)]}
    (tmp / "cameras.json").write_text(json.dumps(cams))
    return {"dir": tmp, "truth": truth, "K": K, "poses": np.stack(poses), "depth": depth, "names": names,
            "cams": cams}


@pytest.fixture(scope="module")
def fused(scene):
    out = scene["dir"] / "out"
    return fuse_depth(scene["dir"] / "depth.npz", scene["dir"] / "cameras.json", out), out


def _seen_points(scene):
    """World points of every truth depth pixel (the seen part of the surface)."""
    K, pts = scene["K"], []
    v, u = np.mgrid[0:H, 0:W] + 0.5
    for d, T in zip(scene["depth"], scene["poses"]):
        x_cam = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], -1).reshape(-1, 3)
        pts.append((x_cam - T[:3, 3]) @ T[:3, :3])
    return np.concatenate(pts)[::3]


def test_fused_surface_matches_truth(scene, fused):
    rep, out = fused
    voxel = rep["voxel_size"]
    assert 0.2 < voxel < 0.4  # auto: about 44 / 150
    mesh = read_stl(out / "recon.stl")
    assert len(mesh.faces) == rep["faces"] > 10_000
    d = scene["truth"].compute_distance(np.asarray(mesh.vertices, np.float32)).numpy()
    assert d.mean() < 0.5 * voxel
    assert np.percentile(d, 95) < 1.5 * voxel
    # Coverage: every seen truth point has fused surface within 1.5 voxels.
    recon = _raycaster(mesh.vertices, mesh.faces)
    seen = _seen_points(scene)
    assert (recon.compute_distance(seen.astype(np.float32)).numpy() < 1.5 * voxel).mean() > 0.97
    assert rep["components_kept"] == rep["components_found"] and rep["frames_fused"] == 20  # every piece kept
    assert rep["normals_toward_cameras"] > 0.95
    assert rep["units"] == "mm"


def test_cameras_fcsv(scene, fused):
    rep, out = fused
    m = read_fcsv(out / "cameras.fcsv")
    assert m.labels == [*scene["names"], "origin"]
    centres = camera_centres(scene["poses"])
    np.testing.assert_allclose(m.points_lps[:-1], centres, atol=1e-9)
    k = int(np.argmin(np.linalg.norm(centres - centres.mean(0), axis=1)))
    np.testing.assert_allclose(m.point("origin"), centres[k], atol=1e-9)
    assert rep["origin"]["frame"] == scene["names"][k]
    saved = json.loads((out / "fuse_report.json").read_text())
    assert saved["vertices"] == rep["vertices"] and saved["timing_s"]["total"] > 0
    # the depth maps fused, found from the report's own folder (as `vict register` reads it, from any folder)
    assert (out / saved["depth_from_report"]).resolve() == Path(saved["depth"]).resolve()
    # the cameras fused with, beside cameras.fcsv, where `vict register` looks for them
    assert (out / "cameras.json").read_bytes() == (scene["dir"] / "cameras.json").read_bytes()


def test_depth_at_other_resolution_and_subset(scene, tmp_path):
    """Cameras calibrated at 160x120, depth at 80x60; two cameras without depth stay in the FCSV."""
    cams = dict(scene["cams"], width=2 * W, height=2 * H, K=(np.diag([2.0, 2.0, 1.0]) @ scene["K"]).tolist())
    extra = [{"name": f"nodepth_{k}", "cam_from_world": np.eye(4).tolist()} for k in range(2)]
    cams["frames"] = cams["frames"][:12] + extra
    (tmp_path / "cameras.json").write_text(json.dumps(cams))
    rep = fuse_depth(scene["dir"] / "depth.npz", tmp_path / "cameras.json", tmp_path / "out", voxel_size=0.4)
    assert rep["frames_fused"] == 12 and rep["voxel_size"] == 0.4
    mesh = read_stl(tmp_path / "out" / "recon.stl")
    d = scene["truth"].compute_distance(np.asarray(mesh.vertices, np.float32)).numpy()
    assert d.mean() < 0.5 * 0.4 and np.percentile(d, 95) < 1.5 * 0.4
    assert read_fcsv(tmp_path / "out" / "cameras.fcsv").labels[-3:] == ["nodepth_0", "nodepth_1", "origin"]


@pytest.mark.parametrize("case", ["nan", "masked", "no_common", "empty_mesh"])
def test_errors_leave_nothing(scene, tmp_path, case):
    depth, names, opts = scene["depth"], scene["names"], {}
    extra = {}
    if case == "nan":
        depth = np.full_like(depth, np.nan)
    elif case == "masked":
        extra["valid"] = np.zeros(depth.shape, bool)
    elif case == "no_common":
        names = [f"other_{k}" for k in range(len(names))]
    else:
        opts["min_observations"] = 100
    np.savez(tmp_path / "depth.npz", names=np.array(names), depth=depth, **extra)
    out = tmp_path / "out"
    with pytest.raises(VictError, match="depth|mesh"):
        fuse_depth(tmp_path / "depth.npz", scene["dir"] / "cameras.json", out, **opts)
    assert not out.exists() and list(tmp_path.glob(".out*")) == []


def test_a_depth_map_without_valid_pixels_is_skipped(scene, tmp_path):
    """The NeRF marks unsure rays NaN; a frame where it marked every ray must not stop the fusion (Open3D
    refuses an image that touches no block): that frame is skipped, the others fused."""
    depth = np.array(scene["depth"], np.float32)
    depth[3] = np.nan
    depth[7] = 0.0
    np.savez(tmp_path / "depth.npz", names=np.array(scene["names"]), depth=depth)
    rep = fuse_depth(tmp_path / "depth.npz", scene["dir"] / "cameras.json", tmp_path / "out", voxel_size=0.4)
    assert rep["frames_fused"] == 18 and rep["faces"] > 1000


def test_canonical_mesh_order_is_independent_of_the_order_it_was_listed_in():
    """Open3D lists marching cubes' vertices in its hash map's order, which varies from run to run; the
    canonical order makes the same mesh the same arrays (and recon.stl the same bytes), winding kept."""
    from vict.recon.fuse import canonical_mesh_order

    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(40, 3))
    faces = np.array([rng.choice(40, 3, replace=False) for _ in range(60)])
    normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    v_a, f_a = canonical_mesh_order(vertices, faces)
    perm = rng.permutation(40)  # the same mesh, vertices listed in another order, faces rotated and shuffled
    inv = np.argsort(perm)
    other = np.roll(inv[faces], 1, axis=1)[rng.permutation(60)]
    v_b, f_b = canonical_mesh_order(vertices[perm], other)
    np.testing.assert_array_equal(v_a, v_b)
    np.testing.assert_array_equal(f_a, f_b)
    assert np.all(np.diff(v_a[:, 0]) >= 0) and np.all(f_a[:, 0] < f_a[:, 1:].min(axis=1))
    # every face is still there, wound the same way
    n_a = np.cross(v_a[f_a[:, 1]] - v_a[f_a[:, 0]], v_a[f_a[:, 2]] - v_a[f_a[:, 0]])
    key = lambda v, n: {tuple(np.round(np.r_[v.mean(0), nn], 9)) for v, nn in zip(v, n)}  # noqa: E731
    assert key(v_a[f_a], n_a) == key(vertices[faces], normals)
