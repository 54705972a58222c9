"""Benchmark: TSDF fusion of 80 truth depth maps (320x240) of a synthetic cavity: wall time and accuracy.

The scene is `vict.simulate.endoscopy.tube_cavity` (a bumpy tube of air, radius about 5 mm),
filmed by `render_video` along its scope path; the depth maps are its exact z-depth, poses in
mm. Accuracy is the distance of the fused vertices to the true wall (the same marching-cubes
surface the renderer ray casts) and the coverage of the seen wall, at the automatic voxel size
and at a finer one.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import peak_rss_mb, row, timer, write  # noqa: E402

from vict.io import read_stl  # noqa: E402
from vict.recon.fuse import fuse_depth  # noqa: E402
from vict.simulate.endoscopy import render_video, tube_cavity  # noqa: E402

N_FRAMES, WIDTH, HEIGHT = 80, 320, 240


def _raycaster(vertices, faces):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene


def _seen_points(video) -> np.ndarray:
    """World points (LPS mm) of every 7th valid truth depth pixel."""
    K, pts = video.K, []
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH] + 0.5
    for d, T in zip(video.depth, video.cam_from_world):
        ok = np.isfinite(d)
        z = d[ok]
        x_cam = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * z, (v[ok] - K[1, 2]) / K[1, 1] * z, z], 1)
        pts.append((x_cam - T[:3, 3]) @ T[:3, :3])
    return np.concatenate(pts)[::7]


def main() -> None:
    from skimage.measure import marching_cubes

    tube = tube_cavity(spacing_mm=0.5, seed=0)
    video = render_video(tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps,
                         tube.targets_lps, width=WIDTH, height=HEIGHT, n_frames=N_FRAMES, seed=0, look="textured")
    verts_zyx, faces, _, _ = marching_cubes(tube.air_fraction, 0.5, spacing=(tube.spacing_mm,) * 3)
    truth = _raycaster(verts_zyx[:, ::-1] + tube.origin_lps, faces)
    seen = _seen_points(video).astype(np.float32)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        names = [f"frame_{k:05d}" for k in range(N_FRAMES)]
        np.savez(tmp / "depth.npz", names=np.array(names), depth=video.depth.astype(np.float32))
        cams = {"width": WIDTH, "height": HEIGHT, "K": video.K.tolist(), "units": "mm",
                "frames": [{"name": n, "cam_from_world": T.tolist()} for n, T in zip(names, video.cam_from_world)]}
        (tmp / "cameras.json").write_text(json.dumps(cams))
        for label, voxel in (("auto voxel", None), ("voxel 0.2 mm", 0.2)):
            out = tmp / f"out_{voxel}"
            with timer() as t:
                rep = fuse_depth(tmp / "depth.npz", tmp / "cameras.json", out, voxel_size=voxel)
            mesh = read_stl(out / "recon.stl")
            d = truth.compute_distance(np.asarray(mesh.vertices, np.float32)).numpy()
            cover = _raycaster(mesh.vertices, mesh.faces).compute_distance(seen).numpy()
            recon_cover = float((cover < 1.5 * rep["voxel_size"]).mean())
            vox = rep["voxel_size"]
            note = f"{N_FRAMES} maps {WIDTH}x{HEIGHT}, voxel {vox:.3f} mm"
            rows += [
                row(f"fuse {label}: wall", round(t(), 2), "s",
                    note=f"{note}; integrate {rep['timing_s']['integrate']} s"),
                row(f"fuse {label}: mean distance to truth", round(float(d.mean()), 4), "mm",
                    note=f"{d.mean() / vox:.2f} voxel"),
                row(f"fuse {label}: p95 distance to truth", round(float(np.percentile(d, 95)), 4), "mm",
                    note=f"{np.percentile(d, 95) / vox:.2f} voxel"),
                row(f"fuse {label}: vertices", rep["vertices"], "", note=f"{rep['components_kept']} of "
                    f"{rep['components_found']} components kept"),
                row(f"fuse {label}: seen wall covered", round(100 * recon_cover, 2), "%",
                    note="truth depth points within 1.5 voxel of the mesh"),
            ]
    rows.append(row("peak RSS", round(peak_rss_mb()), "MB"))
    write("fuse", rows)


if __name__ == "__main__":
    main()
