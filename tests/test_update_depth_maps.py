"""The update's free space from the cameras' own depth maps (vict.update.depth_map_segments): what a fused mesh
loses (a thin plate seen from both sides, a hole) is no path for the rays; the file-level update reads a NeRF
stage's depth.npz in the reconstruction's units."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_update import _box_sdf, _centres_lps, _look_at, _mesh_of

from vict.errors import VictError
from vict.update import UpdateConfig, depth_map_segments, read_depth_maps, update_ct_files, update_volume

K90 = np.array([[32.0, 0.0, 32.0], [0.0, 32.0, 32.0], [0.0, 0.0, 1.0]])  # 90 degrees, 64 x 64 pixels


def _render_depth(verts, faces, poses, K, width, height):
    """z-depth maps of a mesh seen by the cameras (Open3D ray casting; inf where a ray hits nothing)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
    out = []
    for pose in poses:
        R, t = pose[:3, :3], pose[:3, 3]
        dirs = rays_cam @ R  # R^T d
        norm = np.linalg.norm(dirs, axis=1, keepdims=True)
        o = np.broadcast_to(-R.T @ t, dirs.shape)
        hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, dirs / norm], 1).astype(np.float32)))
        out.append((hit["t_hit"].numpy() / norm[:, 0]).reshape(height, width))
    return np.array(out)


def _two_cells():
    """Two box cavities (x 4..20 and 21.6..38 mm) parted by a 1.6 mm plate, cameras in the first looking at the
    plate, and a mesh of both cavities with a hole punched through the plate (as a TSDF loses a thin plate seen
    from both sides): a ray through the hole reaches the second cell's far wall from the air side."""
    a = (np.array([4.0, 4.0, 4.0]), np.array([20.0, 16.0, 16.0]))
    b = (np.array([21.6, 4.0, 4.0]), np.array([38.0, 16.0, 16.0]))

    def sdf(p):
        return np.minimum(_box_sdf(p, *a), _box_sdf(p, *b))

    verts, faces = _mesh_of(sdf, np.full(3, 2.0), np.array([40.0, 18.0, 18.0]))
    centroid = verts[faces].mean(1)
    hole = (centroid[:, 0] > 19.0) & (centroid[:, 0] < 22.6) & (np.abs(centroid[:, 1] - 10) < 4) \
        & (np.abs(centroid[:, 2] - 10) < 4)
    spacing, shape = (0.4, 0.4, 0.4), (50, 50, 105)
    pts = _centres_lps(shape, np.zeros(3), spacing, np.eye(3))
    plate = (pts[..., 0] > 20.3) & (pts[..., 0] < 21.3) & (np.abs(pts[..., 1] - 10) < 3) & (np.abs(pts[..., 2] - 10) < 3)
    cell_a = sdf(pts) < -0.5
    cell_a &= (pts[..., 0] > 12.5) & (pts[..., 0] < 19.5)  # in front of every camera, inside the first one's view
    centres = np.column_stack([np.linspace(6.0, 12.0, 4), np.full(4, 10.0), np.full(4, 10.0)])
    poses = _look_at(centres, np.tile([1.0, 0.0, 0.0], (4, 1)))
    return np.full(shape, 50, np.int16), spacing, verts, faces, faces[~hole], plate, cell_a, (poses, K90, 64, 64)


def test_depth_maps_do_not_carve_through_what_the_mesh_lost():
    hu, spacing, verts, faces, holed, plate, cell_a, cams = _two_cells()
    depth = _render_depth(verts, faces, *cams)  # what the cameras saw: the intact plate
    kw = dict(origin_xyz=np.zeros(3), spacing_xyz=spacing, direction=np.eye(3), meshes_vertices_lps=[verts],
              mode="occlusion", camera_poses=[cams], occlusion_pixels=(64, 64), closing_mm=0.0, fill_holes=False)
    assert plate.sum() > 100
    mesh = update_volume(hu, **kw, meshes_faces=[holed])
    maps = update_volume(hu, **kw, meshes_faces=[holed], depth_maps=[depth])
    intact = update_volume(hu, **kw, meshes_faces=[faces])
    assert mesh.removed[plate].mean() > 0.5  # the rays through the hole carve the plate
    assert not maps.removed[plate].any()
    # Where the mesh is whole, the maps carve what its rays carve.
    assert maps.removed[cell_a].mean() > 0.95
    inter = np.count_nonzero(maps.removed & intact.removed)
    assert 2 * inter / (maps.removed.sum() + intact.removed.sum()) > 0.97
    assert maps.stats["n_cameras_used"] == 4 and maps.stats["n_free_rays"] == np.isfinite(depth).sum()


def test_depth_map_segments_reads_maps_of_another_resolution_and_skips_rays_without_depth():
    poses = _look_at([[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    depth = np.full((1, 32, 32), 10.0)  # half the cameras' 64 x 64 pixels, a plane 10 mm ahead
    depth[0, :, :16] = np.nan  # no depth on the left half
    starts, ends, info = depth_map_segments(depth, (poses, K90, 64, 64), max_cameras=8, pixels=(16, 16),
                                            depth_filter=1)
    cam = ends @ poses[0][:3, :3].T + poses[0][:3, 3]
    np.testing.assert_allclose(cam[:, 2], 10.0)
    assert len(ends) == 16 * 8 and (cam[:, 0] > 0).all()  # only rays right of the centre
    assert info["n_pixel_rays"] == 256 and (info["camera_of_ray"] == 0).all()
    with pytest.raises(VictError, match="depth maps for 1 cameras"):
        depth_map_segments(np.ones((2, 8, 8)), (poses, K90, 64, 64), max_cameras=8, pixels=(4, 4), depth_filter=1)


def test_update_ct_files_reads_a_nerf_depth_npz_in_reconstruction_units(tmp_path):
    import trimesh

    from vict.io import CT, read_image, write_ct_nrrd, write_stl

    hu, spacing, verts, faces, holed, plate, cell_a, (poses, K, w, h) = _two_cells()
    depth = _render_depth(verts, faces, poses, K, w, h)
    pct = write_ct_nrrd(CT(hu=hu, spacing=spacing, origin=(0.0, 0.0, 0.0)), tmp_path / "pct.nrrd")
    write_stl(trimesh.Trimesh(vertices=verts, faces=holed, process=False), tmp_path / "registered.stl")
    frames = [{"name": f"frame_{k:03d}.png", "cam_from_world": p.tolist()} for k, p in enumerate(poses)]
    cams = {"width": w, "height": h, "K": K.tolist(), "units": "mm", "frames": frames, "depth_scale": 2.0}
    (tmp_path / "registered_cameras.json").write_text(json.dumps(cams))
    # The NeRF's maps are in the reconstruction's units (here half a mm) and name the frames in another order.
    np.savez(tmp_path / "depth.npz", names=np.array([f"frame_{k:03d}" for k in (3, 2, 1, 0)]),
             depth=(depth[::-1] / 2.0).astype(np.float32))
    np.testing.assert_allclose(read_depth_maps(tmp_path / "depth.npz", tmp_path / "registered_cameras.fcsv"), depth,
                               rtol=1e-6)
    opts = dict(meshes=[tmp_path / "registered.stl"], cameras=[tmp_path / "registered_cameras.json"],
                occlusion_pixels=(64, 64), min_views=1, margin_rel=0.0, closing_mm=0.0, fill_holes=False)
    rep = update_ct_files(pct, tmp_path / "v", depths=[tmp_path / "depth.npz"], **opts)
    assert rep["free_space"] == ["depth maps"]
    assert not read_image(rep["removed"]).hu.astype(bool)[plate].any()
    assert update_ct_files(pct, tmp_path / "m", **opts)["free_space"] == ["mesh"]
    with pytest.raises(VictError, match="one depth.npz per mesh"):
        update_ct_files(pct, tmp_path / "x", depths=[tmp_path / "depth.npz"] * 2, **opts)
    del cams["depth_scale"]
    (tmp_path / "registered_cameras.json").write_text(json.dumps(cams))
    with pytest.raises(VictError, match="no depth_scale"):
        read_depth_maps(tmp_path / "depth.npz", tmp_path / "registered_cameras.json")
    (tmp_path / "rec_to_ct.json").write_text(json.dumps({"scale": 2.0}))  # a registration of before
    np.testing.assert_allclose(read_depth_maps(tmp_path / "depth.npz", tmp_path / "registered_cameras.json"), depth,
                               rtol=1e-6)
    np.savez(tmp_path / "other.npz", names=np.array(["x"]), depth=np.ones((1, 8, 8), np.float32))
    with pytest.raises(VictError, match="none of the 4 registered cameras"):
        read_depth_maps(tmp_path / "other.npz", tmp_path / "registered_cameras.json")


def test_update_ct_files_finds_the_depth_maps_the_registration_recorded(tmp_path):
    import trimesh

    from vict.io import CT, write_ct_nrrd, write_stl

    hu, spacing, verts, faces, holed, plate, cell_a, (poses, K, w, h) = _two_cells()
    pct = write_ct_nrrd(CT(hu=hu, spacing=spacing, origin=(0.0, 0.0, 0.0)), tmp_path / "pct.nrrd")
    reg, nerf = tmp_path / "register", tmp_path / "nerf"
    reg.mkdir()
    nerf.mkdir()
    write_stl(trimesh.Trimesh(vertices=verts, faces=holed, process=False), reg / "registered.stl")
    frames = [{"name": f"frame_{k:03d}", "cam_from_world": p.tolist()} for k, p in enumerate(poses)]
    cams = {"width": w, "height": h, "K": K.tolist(), "units": "mm", "frames": frames, "depth_scale": 1.0,
            "depth_maps": "../nerf/depth.npz"}
    (reg / "registered_cameras.json").write_text(json.dumps(cams))
    opts = dict(meshes=[reg / "registered.stl"], cameras=[reg / "registered_cameras.fcsv"], occlusion_pixels=(64, 64),
                min_views=1, margin_rel=0.0, closing_mm=0.0, fill_holes=False)
    with pytest.raises(VictError, match="depth maps ../nerf/depth.npz .* are not there"):
        update_ct_files(pct, tmp_path / "a", **opts)
    np.savez(nerf / "depth.npz", names=np.array([f["name"] for f in frames]),
             depth=_render_depth(verts, faces, poses, K, w, h).astype(np.float32))
    rep = update_ct_files(pct, tmp_path / "b", **opts)
    assert rep["free_space"] == ["depth maps"] and rep["removed_voxels"] > 1000
    # None for a side, or the setting free_space="mesh", asks for the mesh's rays even where maps are recorded.
    assert update_ct_files(pct, tmp_path / "c", depths=[None], **opts)["free_space"] == ["mesh"]
    mesh = update_ct_files(pct, tmp_path / "d", free_space="mesh", **opts)
    assert mesh["free_space"] == ["mesh"] and mesh["config"]["free_space"] == "mesh"
    with pytest.raises(VictError, match="free_space 'mesh'"):
        update_ct_files(pct, tmp_path / "e", free_space="mesh", depths=[nerf / "depth.npz"], **opts)
    with pytest.raises(VictError, match="free_space"):
        UpdateConfig(free_space="rays")
