"""Benchmark: NeRF depth and fusion on real sinus endoscopy, against the published sparse points.

A real video has no CT to compare with, so the reference is the published SfM of
``../shared/reference/endoscopy/jhu_sinus_seq01`` (Liu et al., CVPR 2020): its sparse points
(structure.ply), projected with its own poses into each frame, give a z-depth at some pixels, and
the same pixels of vict's depth maps see the same surface in other units. One global scale fit
(median ratio) maps the units, then :func:`vict.qc.depth_against_points` gives the median
relative depth error over all compared points and the fraction of frames whose depth map is
usable (median relative error at most 10% over at least 20 points).

The chain is the study's, with its defaults (config/config.yaml): frames, SfM with the
sequence's intrinsics, NeRF on every ``--step``-th registered frame (the study's videos have 80
frames; all 381 would take five times as long), fusion. The fused surface is drawn into
bench/results/real_fused_surface.png (and docs/images/ with ``--docs``).

Target (issue 11): median relative depth error under 3%.

Which part of the error is the SfM's and which the NeRF's: the NeRF runs a second time on the
published poses, its sparse depth from a random half of the published points (A; each frame's
visible ones, projected with the published poses), and both NeRFs are scored on the other half (B),
which neither saw. The published points' own consistency bounds what any depth map can reach on
this metric: each B point's depth predicted by the median of its 3 nearest A points in the image.

Visibility: the sparse cloud covers the whole sequence, so in any one frame most of it lies behind the
walls. The points each published camera can see are found by hidden point removal (Katz et al.,
SIGGRAPH 2007); the nearest point in each 8-pixel cell is compared. The table gives the plain
nearest-per-cell comparison as well.

Usage: ``python bench/bench_real_depth.py [--step 4] [--docs] [--swap] [--work DIR]``; with ``--work`` the stage
outputs stay in DIR and a rerun reuses the ones already there.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from bench_sfm_real import SEQ, run, study_config, study_defaults  # noqa: E402
from common import RESULTS, row, timer, write  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def subset_sfm(sfm: Path, out: Path, step: int) -> int:
    """An SfM folder holding every ``step``-th registered frame of ``sfm`` (sparse/ linked)."""
    cams = json.loads((sfm / "cameras.json").read_text())
    cams["frames"] = cams["frames"][::step]
    out.mkdir()
    (out / "cameras.json").write_text(json.dumps(cams))
    (out / "sparse").symlink_to((sfm / "sparse").resolve())
    return len(cams["frames"])


def against_own_points(frames_dir: Path, sfm_dir: Path, depth: np.lib.npyio.NpzFile, key: str) -> float:
    """Median relative error of depth maps ``key`` at the SfM's own points seen in 3 or more frames (the NeRF's
    sparse supervision takes those seen in ``sparse_min_track``, 5, or more), in the reconstruction's units."""
    from vict.recon.nerf_stage import load_views

    views = load_views(frames_dir, sfm_dir, min_track=3)
    maps = depth[key]
    rel = []
    for i, ob in enumerate(views["observations"] or []):
        col, row = np.floor(ob[:, 0]).astype(int), np.floor(ob[:, 1]).astype(int)
        ok = (col >= 0) & (col < maps.shape[2]) & (row >= 0) & (row < maps.shape[1])
        z = maps[i, row[ok], col[ok]]
        good = np.isfinite(z)
        rel.append(np.abs(z[good] - ob[ok, 2][good]) / ob[ok, 2][good])
    return float(np.median(np.concatenate(rel))) if rel else float("nan")


def project_points(points: np.ndarray, P: np.ndarray, K: np.ndarray, size: tuple[int, int]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (M, 2) and z-depths (M,) of the ``points`` in front of camera ``P`` (cam_from_world)
    that fall inside its ``size`` (w, h) image."""
    w, h = size
    cam = points @ P[:3, :3].T + P[:3, 3]
    cam = cam[cam[:, 2] > 0]
    uv = cam @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return uv[ok], cam[ok, 2]


def projected_sfm(out: Path, cams: dict, poses: np.ndarray, points: np.ndarray, visible: list[np.ndarray]) -> None:
    """An SfM folder (cameras.json) of the same frames on ``poses``, whose sparse observations are the ``points``
    of ``visible`` (indices, per frame), projected with those poses into the frames' pixels."""
    K = np.asarray(cams["K"], float)
    w, h = int(cams["width"]), int(cams["height"])
    frames = []
    for fr, P, idx in zip(cams["frames"], poses, visible, strict=True):
        uv, z = project_points(points[idx], P, K, (w, h))
        frames.append({"name": fr["name"], "cam_from_world": np.asarray(P).tolist(),
                       "observations": np.column_stack([uv, z]).tolist()})
    out.mkdir(parents=True)
    (out / "cameras.json").write_text(json.dumps({"width": w, "height": h, "K": K.tolist(), "frames": frames,
                                                  "points": points[np.unique(np.concatenate(visible))].tolist()}))


def sfm_points(sfm_dir: Path, names: list[str], min_track: int, max_error_px: float | None
               ) -> tuple[np.ndarray, list[np.ndarray]]:
    """The SfM's sparse points that the NeRF's sparse depth takes (seen in ``min_track`` frames or more, mean
    reprojection error at most ``max_error_px``) and, per frame of ``names``, the indices of those it observes."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(sfm_dir / "sparse"))
    ids = [pid for pid, p in rec.points3D.items()
           if p.track.length() >= min_track and (max_error_px is None or p.error <= max_error_px)]
    index = {pid: i for i, pid in enumerate(ids)}
    by_name = {im.name: im for im in rec.images.values()}
    seen = []
    for name in names:
        im = by_name.get(name) or by_name.get(f"{Path(name).stem}.png")
        seen.append(np.array(sorted({index[p.point3D_id] for p in im.points2D
                                     if p.has_point3D() and p.point3D_id in index}), int))
    return np.array([rec.points3D[pid].xyz for pid in ids]).reshape(-1, 3), seen


def swap_frames(P_vict: np.ndarray, P_pub: np.ndarray, points_pub: np.ndarray, points_vict: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The published points in vict's world and vict's points in the published world, by the similarity of the two
    SfMs' cameras of the same frames (:func:`vict.geometry.pose_similarity`: centres and orientations)."""
    from vict.geometry import pose_similarity

    s, R, t, _ = pose_similarity(P_vict, P_pub)  # x_published = s R x_vict + t
    return (np.asarray(points_pub, float) - t) @ R / s, s * np.asarray(points_vict, float) @ R.T + t


def swapped_nerfs(tmp: Path, cams: dict, published, ref: list[int], vis_a: list[np.ndarray], nerf_cfg, times: dict
                  ) -> dict[str, np.ndarray]:
    """The NeRF on vict's poses with the published points of half A (brought into vict's frame by the similarity
    of the two SfMs' cameras), and on the published poses with vict's own sparse points (brought into the
    published frame): which of vict's poses and points holds the SfM's share. Their final depth maps."""
    from vict.recon.nerf_stage import run_nerf_stage

    P_vict = np.array([f["cam_from_world"] for f in cams["frames"]], float)
    P_pub = published.cam_from_world[ref]
    names = [str(f["name"]) for f in cams["frames"]]
    pts_vict, seen = sfm_points(tmp / "sfm_sub", names, nerf_cfg.sparse_min_track, nerf_cfg.sparse_max_error_px)
    pub_in_vict, vict_in_pub = swap_frames(P_vict, P_pub, published.points, pts_vict)
    variants = {"vict poses, published points": (P_vict, pub_in_vict, vis_a),
                "published poses, vict points": (P_pub, vict_in_pub, seen)}
    maps = {}
    for k, (label, (poses, points, visible)) in enumerate(variants.items()):
        out = tmp / f"nerf_swap{k + 1}"
        if not (out / "qc.json").is_file():
            if not (tmp / f"sfm_swap{k + 1}").is_dir():
                projected_sfm(tmp / f"sfm_swap{k + 1}", cams, poses, points, visible)
            with timer() as t_run:
                run_nerf_stage(tmp / "frames_default", tmp / f"sfm_swap{k + 1}", out, config=nerf_cfg)
            times[f"NeRF on {label}"] = t_run()
        maps[label] = np.load(out / "depth.npz")["depth"]
    return maps


def points_consistency(published, poses: np.ndarray, K: np.ndarray, size: tuple[int, int],
                       visible_a: list[np.ndarray], visible_b: list[np.ndarray], radius_px: float) -> float:
    """Median relative error of each B point's depth predicted by the median of its 3 nearest A points
    within ``radius_px`` in the frame (frames' pixels): the published points' own agreement."""
    from scipy.spatial import cKDTree

    rel = []
    for P, ia, ib in zip(poses, visible_a, visible_b, strict=True):
        (ua, za), (ub, zb) = (project_points(published.points[i], P, K, size) for i in (ia, ib))
        if len(ua) < 3 or len(ub) == 0:
            continue
        dist, j = cKDTree(ua).query(ub, k=3, distance_upper_bound=radius_px)
        ok = np.isfinite(dist).all(1)
        rel.append(np.abs(np.median(za[j[ok]], axis=1) - zb[ok]) / zb[ok])
    return float(np.median(np.concatenate(rel))) if rel else float("nan")


def draw_surface(stl: Path, png: Path, title: str) -> None:
    """The fused mesh seen from its mean camera direction, shaded by the surface normal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    mesh = trimesh.load(stl, force="mesh")
    faces = mesh.faces
    if len(faces) > 60000:  # matplotlib draws every polygon: keep the figure quick
        faces = faces[np.random.default_rng(0).choice(len(faces), 60000, replace=False)]
    tris = mesh.vertices[faces]
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    light = np.array([0.3, -0.5, -0.8])
    shade = 0.25 + 0.75 * np.abs(normal @ (light / np.linalg.norm(light)))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(tris, facecolors=plt.cm.copper(shade), linewidths=0))
    lo, hi = np.percentile(mesh.vertices, 2, axis=0), np.percentile(mesh.vertices, 98, axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set(xlim=(c[0] - r, c[0] + r), ylim=(c[1] - r, c[1] + r), zlim=(c[2] - r, c[2] + r))
    ax.view_init(elev=-70, azim=-90)
    ax.set_box_aspect((1, 1, 1), zoom=1.9)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=130, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    from vict.geometry import camera_centres, similarity_align
    from vict.io.published_sfm import read_published_sfm
    from vict.qc import depth_against_points, visible_points
    from vict.recon.fuse import fuse_depth
    from vict.recon.nerf_stage import run_nerf_stage
    from vict.workflow import nerf_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=int, default=4, help="NeRF on every step-th registered frame")
    parser.add_argument("--docs", action="store_true", help="also write docs/images/real_fused_surface.png")
    parser.add_argument("--swap", action="store_true",
                        help="also train the NeRF on vict's poses with the published points, and on the published "
                             "poses with vict's points (two more NeRF runs): which of the SfM's outputs costs the error")
    parser.add_argument("--work", default=None, help="keep the stage outputs here and reuse them (default: temporary)")
    args = parser.parse_args()
    if not SEQ.is_dir():
        sys.exit(f"bench_real_depth: {SEQ} is absent; this benchmark needs ../shared/reference")
    cfg = study_config()
    published = read_published_sfm(SEQ)
    frames_opts, sfm_opts = study_defaults()
    with tempfile.TemporaryDirectory(prefix="vict-bench-real-depth-") as scratch:
        tmp = Path(args.work or scratch)
        tmp.mkdir(parents=True, exist_ok=True)
        times = {}
        if (tmp / "sfm_default" / "sfm_report.json").is_file():
            frames = json.loads((tmp / "frames_default" / "frames.json").read_text())
            sfm_report = json.loads((tmp / "sfm_default" / "sfm_report.json").read_text())
        else:
            frames, sfm_report, t_frames, t_sfm = run(tmp, frames_opts, sfm_opts, "default")
            times["frames + SfM"] = t_frames + t_sfm
        if not (tmp / "sfm_sub").is_dir():
            subset_sfm(tmp / "sfm_default", tmp / "sfm_sub", args.step)
        n_sub = len(json.loads((tmp / "sfm_sub" / "cameras.json").read_text())["frames"])
        if (tmp / "nerf" / "qc.json").is_file():
            nerf = json.loads((tmp / "nerf" / "qc.json").read_text())
        else:
            with timer() as t_nerf:
                nerf = run_nerf_stage(tmp / "frames_default", tmp / "sfm_sub", tmp / "nerf",
                                      config=nerf_config(cfg["nerf"]))
            times["NeRF"] = t_nerf()
        if (tmp / "fuse" / "fuse_report.json").is_file():
            fuse = json.loads((tmp / "fuse" / "fuse_report.json").read_text())
        else:
            with timer() as t_fuse:
                fuse = fuse_depth(tmp / "nerf" / "depth.npz", tmp / "sfm_sub" / "cameras.json", tmp / "fuse",
                                  **cfg["fuse"])
            times["fuse"] = t_fuse()
        depth = np.load(tmp / "nerf" / "depth.npz")
        cams = json.loads((tmp / "sfm_sub" / "cameras.json").read_text())
        by_index = {int(i): k for k, i in enumerate(published.frame_indices)}
        ref = [by_index[int(Path(str(nm)).stem)] for nm in depth["names"]]
        ref_poses = published.cam_from_world[ref]
        visible = [visible_points(published.points, published.centres[k]) for k in ref]
        K = np.asarray(cams["K"])
        # The camera paths' similarity gives the units' ratio without looking at depth.
        est_centres = camera_centres(np.array([f["cam_from_world"] for f in cams["frames"]]))
        path_scale = similarity_align(est_centres, published.centres[ref])[0]
        final = depth_against_points(depth["depth"], K, ref_poses, published.points, visible=visible)
        at_path_scale = depth_against_points(depth["depth"], K, ref_poses, published.points, visible=visible,
                                             scale=path_scale)
        nerf_only = depth_against_points(depth["depth_nerf"], K, ref_poses, published.points, visible=visible)
        plain = depth_against_points(depth["depth"], K, ref_poses, published.points)
        own = {k: against_own_points(tmp / "frames_default", tmp / "sfm_sub", depth, k)
               for k in ("depth_nerf", "depth", "depth_stereo")}
        # The split: the NeRF on the published poses and half (A) of the published points, both NeRFs
        # scored on the other half (B).
        half_a = np.random.default_rng(0).random(len(published.points)) < 0.5
        vis_a, vis_b = [v[half_a[v]] for v in visible], [v[~half_a[v]] for v in visible]
        if not (tmp / "nerf_published" / "qc.json").is_file():
            if not (tmp / "sfm_published").is_dir():
                projected_sfm(tmp / "sfm_published", cams, ref_poses, published.points, vis_a)
            with timer() as t_pub:
                run_nerf_stage(tmp / "frames_default", tmp / "sfm_published", tmp / "nerf_published",
                               config=nerf_config(cfg["nerf"]))
            times["NeRF on the published poses"] = t_pub()
        depth_pub = np.load(tmp / "nerf_published" / "depth.npz")
        held = {"published poses": depth_against_points(depth_pub["depth"], K, ref_poses, published.points,
                                                          visible=vis_b),
                "vict": depth_against_points(depth["depth"], K, ref_poses, published.points, visible=vis_b)}
        fitted_on_a = depth_against_points(depth_pub["depth"], K, ref_poses, published.points, visible=vis_a)
        swapped = {}
        if args.swap:
            for label, maps in swapped_nerfs(tmp, cams, published, ref, vis_a, nerf_config(cfg["nerf"]), times).items():
                swapped[label] = depth_against_points(maps, K, ref_poses, published.points, visible=vis_b)
        psnr = {d.name: json.loads((d / "qc.json").read_text())["rounds"][-1].get("heldout_psnr_db")
                for d in sorted(tmp.glob("nerf*")) if (d / "qc.json").is_file()}
        consistency = {r: points_consistency(published, ref_poses, K, (int(cams["width"]), int(cams["height"])),
                                             vis_a, vis_b, r) for r in (4.0, 8.0)}
        png = RESULTS / "real_fused_surface.png"
        RESULTS.mkdir(parents=True, exist_ok=True)
        draw_surface(tmp / "fuse" / "recon.stl", png,
                     f"jhu_sinus_seq01: fused surface of {n_sub} real frames (vict defaults)")
        if args.docs:
            shutil.copy(png, ROOT / "docs" / "images" / "real_fused_surface.png")
    rounds = nerf["rounds"]
    rows = [
        row("frames for the NeRF", n_sub, f"of {sfm_report['registered']} registered",
            note=f"every {args.step}th; {frames['width']}x{frames['height']} frames, NeRF at "
                 f"{nerf['render_width']}x{nerf['render_height']}"),
        row("median relative depth error, final", round(100 * final["median_rel_error"], 2), "%", target=3.0,
            note=f"p90 {100 * final['p90_rel_error']:.1f}%, {final['compared_points']} points vs published structure.ply, "
                 "one scale fit"),
        row("median relative depth error, NeRF only (round 0)", round(100 * nerf_only["median_rel_error"], 2), "%",
            note=f"p90 {100 * nerf_only['p90_rel_error']:.1f}%"),
        row("median relative depth error, final, at the camera paths' scale", round(100 * at_path_scale["median_rel_error"], 2),
            "%", note=f"scale {path_scale:.4g} from the camera centres' similarity, against {final['scale']:.4g} "
                      "fitted to the depths: at its own path's scale the NeRF sees the walls "
                      f"{abs(path_scale / final['scale'] - 1):.0%} too {'far' if path_scale > final['scale'] else 'close'}"),
        row("median relative depth error, final, without the visibility test", round(100 * plain["median_rel_error"], 2),
            "%", note=f"{plain['compared_points']} points; scale {plain['scale']:.4g} vs {final['scale']:.4g}"),
        row("median relative depth error at vict's own SfM points, final", round(100 * own["depth"], 2), "%",
            note=f"NeRF only {100 * own['depth_nerf']:.1f}%, stereo maps {100 * own['depth_stereo']:.1f}% (points seen "
                 "in 3+ frames; the sparse depth loss takes 5+)"),
        row("held-out half of the published points: NeRF on the published poses and the other half",
            round(100 * held["published poses"]["median_rel_error"], 2), "%",
            note=f"p90 {100 * held['published poses']['p90_rel_error']:.1f}%, usable frames "
                 f"{100 * held['published poses']['usable_fraction']:.1f}%; at the half it was given "
                 f"{100 * fitted_on_a['median_rel_error']:.2f}%: the NeRF's own share of the error"),
        row("held-out half of the published points: NeRF on vict's SfM", round(100 * held["vict"]["median_rel_error"], 2),
            "%", note=f"p90 {100 * held['vict']['p90_rel_error']:.1f}%: this bench's NeRF (vict's SfM, its own points) on the "
                      "same held-out points; the difference to the row above is the SfM's share"),
        *[row(f"held-out half of the published points: NeRF on {label}", round(100 * r["median_rel_error"], 2), "%",
              note=f"p90 {100 * r['p90_rel_error']:.1f}%, usable frames {100 * r['usable_fraction']:.1f}%, held-out PSNR "
                   f"{psnr.get(f'nerf_swap{k + 1}')} dB (vict's SfM {psnr.get('nerf')}, published "
                   f"{psnr.get('nerf_published')}); `--swap`")
          for k, (label, r) in enumerate(swapped.items())],
        row("published points' own consistency: a held-out point's depth from its 3 nearest given points",
            round(100 * consistency[4.0], 2), "%",
            note=f"within 4 px; {100 * consistency[8.0]:.2f}% within 8 px (a NeRF pixel is 8 frame pixels wide): "
                 "what a depth map that honours the given points could reach"),
        row("frames with a usable depth map", round(100 * final["usable_fraction"], 1), "%",
            note="median relative error <= 10% over >= 20 points"),
        row("NeRF rounds", len(rounds), "", note=f"last median rel. change {rounds[-1].get('median_rel_depth_change')}; "
                                                f"held-out PSNR {rounds[-1].get('heldout_psnr_db')} dB"),
        row("fused surface", fuse.get("vertices", 0), "vertices", note=f"{fuse.get('faces', '')} faces"),
        row("wall of the stages run", round(sum(times.values()), 1), "s",
            note=", ".join(f"{k} {v:.0f} s" for k, v in times.items()) or "all reused from --work"),
    ]
    write("real_depth", rows)


if __name__ == "__main__":
    main()
