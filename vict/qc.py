"""Quality of one reconstruction against a synthetic specimen's truth (issue 3's per-stage QC).

A synthetic specimen knows every camera pose (``truth/cameras_<interval>_<side>.json``, pCT LPS mm)
and the true z-depth of every video frame (``truth/depth_<interval>_<side>.npz``). The
reconstruction lives in COLMAP's frame and units, so everything is compared after the similarity
that best maps the estimated camera centres onto the true ones (Umeyama). The cameras are those of the
depth maps (NERF/cameras.json: the SfM's, or the NeRF's refined ones), as fusion and registration use them:

- pose: camera-centre residuals after that alignment (RMS and max, mm and % of the path length) and
  the rotation error of each camera (degrees);
- depth: the NeRF-only depth (round 0) and the final, stereo-refined depth against the true depth,
  converted to mm with the alignment's scale; median absolute error, median signed error (bias;
  positive = the reconstruction sees the surface too far away, which makes the update carve tissue),
  both on the pixels fusion used;
- surface: the fused surface mapped into the pCT against the true visible surface (the points the
  true depth maps see): accuracy (reconstruction to truth) and completeness (truth to reconstruction),
  mean and 95th percentile, mm;
- sfm_points: the SfM model's own geometry, which bounds the NeRF's depth (it trains on the model's cameras
  and points): its tracks' pixel error against the truth by frame gap and its sparse points' relative depth
  error (:func:`sfm_points_qc`);
- the NeRF's held-out PSNR, rounds, whether they converged, and its time, from its qc.json;
- registration (when the register folder is given): the registered transform against the true one
  (the same camera alignment): target registration error at every CT landmark of the side (placed
  or not) and the displacement of the registered surface's vertices, mm.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.geometry import backproject, camera_centres, pose_similarity, rotation_angle_deg

__all__ = ["recon_qc", "recon_qc_files", "align_to_truth", "rotation_errors_deg", "depth_against_points", "resample_depth",
           "visible_points", "sfm_points_qc"]

# The definition of the depth measure against a reference's sparse points (:func:`depth_against_points`,
# bench/bench_real_depth.py): fixed, so that its numbers compare from run to run.
_CELL_PX = 8
"""The nearest reference point in each 8-pixel square of a frame is compared: points farther behind it are
most likely hidden from that view."""
_USABLE_REL_ERROR = 0.1
_MIN_POINTS = 20
"""A frame's depth map is usable when the median relative error of its at least 20 compared points is at
most 10%."""
_HPR_RADIUS_FACTOR = 100.0
"""Radius of :func:`visible_points`' spherical flip, times the cloud's extent: large, as sparse clouds want."""


def rotation_errors_deg(R_est: np.ndarray, R_true: np.ndarray, R_align: np.ndarray) -> np.ndarray:
    """Angle (degrees) between each true rotation and the estimated one after the alignment.

    ``R_est``/``R_true`` are cam_from_world rotations [N, 3, 3]; the alignment maps estimated world
    coordinates to true ones (``x_true = s R_align x_est + t``), so the estimated camera's
    rotation in the true world is ``R_est R_align^T``.
    """
    return rotation_angle_deg(np.einsum("nij,kj,nlk->nil", R_est, R_align, R_true))  # (R_est R_align^T) R_true^T


def resample_depth(truth: np.ndarray, shape: tuple[int, int]) -> np.ndarray | None:
    """[N, H, W] true z-depth brought to the depth maps' [h, w] grid (same field of view).

    When the video is an integer multiple f of the working frames, each working pixel covers an
    f x f block of video pixels and gets the block's median (depth edges stay sharp, an inf from
    beyond the field stop wins only where most of the block is beyond it). Otherwise each
    working pixel takes the video pixel under its centre. None when the aspect ratios differ.
    """
    n, H, W = truth.shape
    h, w = shape
    if abs(H / W - h / w) > 0.02:
        return None
    if H % h == 0 and W % w == 0 and H // h == W // w:
        f = H // h
        blocks = truth.reshape(n, h, f, w, f).transpose(0, 1, 3, 2, 4).reshape(n, h, w, f * f)
        return np.median(blocks, axis=-1).astype(truth.dtype)
    rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(int), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(int), W - 1)
    return truth[:, rows][:, :, cols]


def _stem(name: str) -> str:
    return Path(str(name)).stem


def _load_json(path: Path, what: str) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise VictError(f"{path}: cannot read the {what} ({exc})") from exc


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "median": None, "p95": None, "max": None}
    return {"mean": float(x.mean()), "median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "max": float(x.max())}


def align_to_truth(sfm_dir: str | os.PathLike, truth_dir: str | os.PathLike, interval: str, side: str):
    """The SfM's cameras against the simulator's: the shared frame names, both poses, and the similarity
    ``(s, R, t, residuals)`` mapping the SfM's cameras onto the true ones (mm; centres and orientations,
    :func:`vict.geometry.pose_similarity`), the frame of every true error.

    Raises :class:`VictError` with fewer than 3 shared frames or centres that cannot be aligned.
    """
    sfm_dir, truth_dir = Path(sfm_dir), Path(truth_dir)
    est = _load_json(sfm_dir / "cameras.json", "SfM cameras")
    true = _load_json(truth_dir / f"cameras_{interval}_{side}.json", "true cameras")
    true_by = {_stem(f["name"]): np.asarray(f["cam_from_world"], float) for f in true["frames"]}
    est_by = {_stem(f["name"]): np.asarray(f["cam_from_world"], float) for f in est["frames"]}
    names = [n for n in est_by if n in true_by]
    if len(names) < 3:
        raise VictError(f"{sfm_dir / 'cameras.json'}: only {len(names)} frames also in the truth; "
                        "pass the cameras of the same interval and side")
    P_est = np.array([est_by[n] for n in names])
    P_true = np.array([true_by[n] for n in names])
    try:
        sim = pose_similarity(P_est, P_true)  # est -> true (mm), from centres and orientations
    except ValueError as exc:
        raise VictError(f"{sfm_dir / 'cameras.json'}: cannot align the cameras to the truth ({exc})") from exc
    return names, P_est, P_true, sim


def recon_qc(sfm_dir: str | os.PathLike, nerf_dir: str | os.PathLike, fuse_dir: str | os.PathLike,
             truth_dir: str | os.PathLike, *, interval: str, side: str,
             register_dir: str | os.PathLike | None = None, landmarks_ct: str | os.PathLike | None = None,
             surface_step: int = 4) -> dict[str, Any]:
    """QC of one interval x side's reconstruction against truth; returns the report (see module doc).

    Parameters
    ----------
    sfm_dir, nerf_dir, fuse_dir
        The stage folders (cameras.json; depth.npz and qc.json; recon.stl).
    truth_dir
        The specimen's ``truth/`` folder.
    interval, side
        Which truth files apply.
    register_dir, landmarks_ct
        Optional: the register stage's folder (rec_to_ct.json) and the pCT landmarks
        (landmarks_ct.fcsv) for the registration's true errors.
    surface_step
        Pixel stride, in pixels of a 320-wide frame, of the true depth maps sampled for the true
        visible surface.
    """
    import trimesh
    from scipy.spatial import cKDTree

    sfm_dir, nerf_dir, fuse_dir, truth_dir = map(Path, (sfm_dir, nerf_dir, fuse_dir, truth_dir))
    # The cameras of the depth maps (the NeRF's, refined or the SfM's as they were), as fusion and
    # registration use them; an older NeRF folder without cameras.json: the SfM's.
    cams_dir = nerf_dir if (nerf_dir / "cameras.json").is_file() else sfm_dir
    names, P_est, P_true, (s, R, t, res) = align_to_truth(cams_dir, truth_dir, interval, side)
    c_true = camera_centres(P_true)
    true = _load_json(truth_dir / f"cameras_{interval}_{side}.json", "true cameras")  # K, every true pose
    true_by = {_stem(f["name"]): np.asarray(f["cam_from_world"], float) for f in true["frames"]}
    path_mm = float(np.linalg.norm(np.diff(c_true, axis=0), axis=1).sum())
    rot = rotation_errors_deg(P_est[:, :3, :3], P_true[:, :3, :3], R)
    report: dict[str, Any] = {
        "interval": interval, "side": side,
        "pose": {"frames_compared": len(names), "scale_mm_per_unit": float(s), "path_length_mm": path_mm,
                 "centre_rms_mm": float(np.sqrt(np.mean(res ** 2))), "centre_max_mm": float(res.max()),
                 "centre_rms_percent_of_path": float(100 * np.sqrt(np.mean(res ** 2)) / max(path_mm, 1e-9)),
                 "rotation_mean_deg": float(rot.mean()), "rotation_max_deg": float(rot.max()),
                 "cameras": "nerf" if cams_dir == nerf_dir else "sfm"},
    }

    nerf_qc_path = nerf_dir / "qc.json"
    if nerf_qc_path.is_file():
        nerf_qc = _load_json(nerf_qc_path, "NeRF qc.json")
        rounds = nerf_qc.get("rounds", [])
        report["nerf"] = {"heldout_psnr_db": [r.get("heldout_psnr_db") for r in rounds],
                          "train_psnr_db": [r.get("train_psnr_db") for r in rounds],
                          "heldout_psnr_final_db": rounds[-1].get("heldout_psnr_db") if rounds else None,
                          "rounds": len(rounds), "converged": nerf_qc.get("converged"),
                          "depth_change": rounds[-1].get("median_rel_depth_change") if rounds else None,
                          "seconds": nerf_qc.get("seconds")}

    truth_depth = np.load(truth_dir / f"depth_{interval}_{side}.npz")
    tdepth = {_stem(n): i for i, n in enumerate(truth_depth["names"])}
    td = truth_depth["depth_mm"]
    with np.load(nerf_dir / "depth.npz") as d:
        dnames = [_stem(n) for n in d["names"]]
        maps = {k: d[k] for k in ("depth", "depth_nerf", "depth_stereo") if k in d.files}
        valid = d["valid"] if "valid" in d.files else None
    idx = [(i, tdepth[n]) for i, n in enumerate(dnames) if n in tdepth]
    if not idx:
        raise VictError(f"{nerf_dir / 'depth.npz'}: no frame names in common with the truth depth")
    ei, ti = map(np.array, zip(*idx))
    truth = td[ti]
    depth_report: dict[str, Any] = {"frames": len(idx)}
    if truth.shape[1:] != maps["depth"].shape[1:]:
        truth = resample_depth(truth, maps["depth"].shape[1:])
    if truth is None:
        depth_report["note"] = f"depth maps {maps['depth'].shape[1:]} vs truth {td.shape[1:]}: not compared"
    else:
        mask = valid[ei].astype(bool) if valid is not None else np.ones(truth.shape, bool)
        mask &= np.isfinite(truth)
        for key, label in (("depth_nerf", "nerf_only"), ("depth", "final"), ("depth_stereo", "stereo")):
            if key not in maps:
                continue
            est_mm = maps[key][ei] * s
            ok = (mask if key != "depth_stereo" else np.isfinite(truth)) & np.isfinite(est_mm)
            err = est_mm[ok] - truth[ok]
            depth_report[label] = {
                "median_abs_mm": float(np.median(np.abs(err))) if err.size else None,
                "median_signed_mm": float(np.median(err)) if err.size else None,
                "p90_abs_mm": float(np.percentile(np.abs(err), 90)) if err.size else None,
                "median_rel": float(np.median(np.abs(err) / truth[ok])) if err.size else None,
                "pixels": int(ok.sum()), "pixel_fraction": float(ok.mean())}
    report["depth"] = depth_report
    if (sfm_dir / "sparse").is_dir():
        s_sfm = s if cams_dir == sfm_dir else align_to_truth(sfm_dir, truth_dir, interval, side)[3][0]
        report["sfm_points"] = sfm_points_qc(sfm_dir, {n: td[j] for n, j in tdepth.items()}, np.asarray(true["K"], float),
                                             true_by, s_sfm)

    stl = fuse_dir / "recon.stl"
    if stl.is_file():
        mesh = trimesh.load(stl, force="mesh")
        v = np.asarray(mesh.vertices, float) * s @ R.T + t
        K = np.asarray(true["K"], float)
        # The stride is in pixels of a 320-wide frame, so the truth sampled is the same at any video size.
        step = max(1, round(surface_step * td.shape[2] / 320))
        pts = np.concatenate([backproject(td[j], K, true_by[n], step=step)
                              for n, j in tdepth.items() if n in true_by])
        d_acc, _ = cKDTree(pts).query(v)
        d_com, _ = cKDTree(v).query(pts)
        report["surface"] = {"accuracy_mm": _stats(d_acc), "completeness_mm": _stats(d_com),
                             "vertices": int(len(v)), "truth_points": int(len(pts)),
                             "fraction_within_1mm": float((d_acc <= 1.0).mean())}
    if register_dir is not None:
        report["registration"] = _registration_qc(Path(register_dir), landmarks_ct, truth_dir, side, s, R, t,
                                                  mesh_vertices=np.asarray(mesh.vertices) if stl.is_file() else None)
    return report


def sfm_points_qc(sfm_dir: str | os.PathLike, truth_depth: dict[str, np.ndarray], K_true: np.ndarray,
                  true_by: dict[str, np.ndarray], scale: float) -> dict[str, Any]:
    """The SfM model's own geometry against the truth, which bounds the NeRF's depth (trained on its cameras
    and points): its tracks' pixel error and its sparse points' depth error.

    - Tracks: each 3D point's first observation (video order) is lifted with the true depth and the true
      camera and projected into the point's later frames; the distance to the observation there, in pixels
      of the SfM's frames, median by gap (1, 2-3, 4-7, 8-15 frames).
    - Points: each observation's z-depth in its frame (SfM units x ``scale``, the similarity of
      :func:`align_to_truth`) against the true depth at its pixel: the median relative error, and the 10th and
      90th percentile over frames of each frame's median ratio truth / SfM (a frame whose local geometry
      is scaled wrong gives a ratio away from 1).

    ``truth_depth``: true z-depth (mm) by frame stem; ``true_by``: true cam_from_world by stem (video order).
    """
    import pycolmap

    rec = pycolmap.Reconstruction(str(Path(sfm_dir) / "sparse"))
    cam = next(iter(rec.cameras.values()))
    any_map = next(iter(truth_depth.values()))
    f = any_map.shape[1] / cam.width  # truth pixels per SfM pixel
    K_inv = np.linalg.inv(K_true)
    images = {i: im for i, im in rec.images.items() if im.has_pose and _stem(im.name) in truth_depth}
    stem = {i: _stem(im.name) for i, im in images.items()}
    est = {stem[i]: im.cam_from_world().matrix() for i, im in images.items()}
    order = {n: k for k, n in enumerate(true_by)}

    def z_true(n: str, xy) -> float:
        d = truth_depth[n]
        u, v = int(xy[0] * f), int(xy[1] * f)
        return float(d[v, u]) if 0 <= v < d.shape[0] and 0 <= u < d.shape[1] else float("nan")

    px, gap, ratio, frame = [], [], [], []
    for p in rec.points3D.values():
        obs = sorted(((stem[e.image_id], np.asarray(images[e.image_id].points2D[e.point2D_idx].xy))
                      for e in p.track.elements if e.image_id in images), key=lambda o: order.get(o[0], -1))
        for n, xy in obs:
            z, zt = (float(est[n][2, :3] @ p.xyz + est[n][2, 3]) * scale), z_true(n, xy)
            if z > 0 and zt > 0:  # NaN compares False
                ratio.append(zt / z)
                frame.append(n)
        if len(obs) < 2:
            continue
        n0, xy0 = obs[0]
        z0 = z_true(n0, xy0)
        if not z0 > 0:
            continue
        T0 = true_by[n0]
        X = T0[:3, :3].T @ (K_inv @ np.array([xy0[0] * f, xy0[1] * f, 1.0]) * z0 - T0[:3, 3])
        for n, xy in obs[1:]:
            y = K_true @ (true_by[n][:3, :3] @ X + true_by[n][:3, 3])
            px.append(float(np.hypot(y[0] / y[2] / f - xy[0], y[1] / y[2] / f - xy[1])))
            gap.append(order[n] - order[n0])
    if not ratio:
        return {"observations": 0}
    px, gap, ratio, frame = map(np.asarray, (px, gap, ratio, frame))
    per_frame = [float(np.median(ratio[frame == n])) for n in np.unique(frame) if (frame == n).sum() >= 10]
    out: dict[str, Any] = {
        "observations": int(len(ratio)),
        "median_rel_depth_error": float(np.median(np.abs(ratio - 1.0))),
        "frame_depth_ratio_p10": float(np.percentile(per_frame, 10)) if per_frame else None,
        "frame_depth_ratio_p90": float(np.percentile(per_frame, 90)) if per_frame else None,
    }
    if px.size:
        out["track_px_median"] = float(np.median(px))
        out["track_px_by_gap"] = {f"{g}-{2 * g - 1}": float(np.median(px[(gap >= g) & (gap < 2 * g)]))
                                  for g in (1, 2, 4, 8) if ((gap >= g) & (gap < 2 * g)).any()}
    return out


def _registration_qc(register_dir: Path, landmarks_ct: str | os.PathLike | None, truth_dir: Path, side: str,
                     s: float, R: np.ndarray, t: np.ndarray, *, mesh_vertices: np.ndarray | None) -> dict[str, Any]:
    from vict.io import read_fcsv

    reg = _load_json(register_dir / "rec_to_ct.json", "registration")
    T = np.asarray(reg["matrix"], float)
    out: dict[str, Any] = {"method": reg.get("method"), "fre_mm": reg.get("fre_mm"),
                           "scale_error_percent": float(100 * (reg.get("scale", s) / s - 1.0))}
    if landmarks_ct is not None:
        marks = read_fcsv(landmarks_ct)
        table = {}
        anatomy = truth_dir / "anatomy.json"
        if anatomy.is_file():
            table = {lm["label"]: lm.get("side") for lm in _load_json(anatomy, "anatomy").get("landmarks", [])}
        labels = [lab for lab in marks.labels if table.get(lab, side) == side]
        if labels:
            p_ct = np.array([marks.point(lab) for lab in labels])
            p_rec = (p_ct - t) @ R / s  # the true position of each landmark in the reconstruction's frame
            err = np.linalg.norm(p_rec @ T[:3, :3].T + T[:3, 3] - p_ct, axis=1)
            out["tre_mm"] = {lab: float(e) for lab, e in zip(labels, err)}
            out["tre_mean_mm"] = float(err.mean())
            out["tre_max_mm"] = float(err.max())
            # The landmarks clicked on the reconstruction lie where the scope saw (what the update can
            # change); the others the registration extrapolates to, beyond the reconstruction.
            clicked = _clicked_labels(register_dir)
            if clicked is not None:
                inside = np.array([lab in clicked for lab in labels])
                for key, sel in (("clicked", inside), ("not_clicked", ~inside)):
                    out[f"tre_{key}_landmarks"] = int(sel.sum())
                    out[f"tre_{key}_mean_mm"] = float(err[sel].mean()) if sel.any() else None
                    out[f"tre_{key}_max_mm"] = float(err[sel].max()) if sel.any() else None
    if mesh_vertices is not None and len(mesh_vertices):
        v = np.asarray(mesh_vertices, float)
        disp = np.linalg.norm((v @ T[:3, :3].T + T[:3, 3]) - (s * v @ R.T + t), axis=1)
        out["surface_displacement_mm"] = _stats(disp)
    return out


def _clicked_labels(register_dir: Path) -> set[str] | None:
    """Labels of the reconstruction's landmarks the registration used (register_report.json), None if unknown."""
    path = register_dir / "register_report.json"
    if not path.is_file():
        return None
    labels = _load_json(path, "registration report").get("landmarks", {}).get("labels")
    return set(labels) if labels is not None else None


def recon_qc_files(out_json: str | os.PathLike, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """:func:`recon_qc`, written to ``out_json`` (atomically); returns the report."""
    from vict.fsutil import atomic_file

    report = recon_qc(*args, **kwargs)
    with atomic_file(out_json) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    return report


def visible_points(points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Indices of ``points`` [P, 3] visible from ``centre`` (Katz, Tal and Basri, "Direct visibility
    of point sets", SIGGRAPH 2007, through Open3D's hidden_point_removal; the spherical flip's
    radius is ``_HPR_RADIUS_FACTOR`` x the cloud's extent)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    extent = float(np.linalg.norm(np.ptp(points, axis=0)))
    _, idx = cloud.hidden_point_removal(np.asarray(centre, float), _HPR_RADIUS_FACTOR * extent)
    return np.asarray(sorted(idx), np.int64)


def depth_against_points(depth: np.ndarray, K: np.ndarray, cam_from_world_ref: np.ndarray, points_ref: np.ndarray,
                         *, visible: list[np.ndarray] | None = None, scale: float | None = None) -> dict[str, Any]:
    """Depth maps of a reconstruction against a reference's sparse points, after one scale fit.

    Where a real video has no CT, a published SfM is the reference: its points, projected with
    its own poses into each frame, give a z-depth at some pixels; the same pixels of the
    reconstruction's depth map see the same surface, in other units. One global scale
    ``s = median(z_ref / z_rec)`` maps the reconstruction's units onto the reference's.

    Parameters
    ----------
    depth
        [N, H, W] z-depth of the reconstruction (NaN where invalid), frames in the order of
        ``cam_from_world_ref``.
    K
        3x3 intrinsics of the depth maps' pixel grid (pixel centres at u + 0.5).
    cam_from_world_ref
        [N, 4, 4] the reference's poses of the same frames.
    points_ref
        [P, 3] the reference's sparse points, in its world frame.
    visible
        Optional, per frame, the indices of the reference points that frame can see (e.g.
        :func:`visible_points`); a sparse cloud seen through a wall would otherwise be compared
        wherever no visible point falls in a cell.
    scale
        Reference units per reconstruction unit, e.g. from aligning the two camera paths; None fits
        it as ``median(z_ref / z_rec)``, which absorbs a uniform depth bias.

    Returns
    -------
    dict
        ``scale``, ``median_rel_error``, ``p90_rel_error`` (over all compared points),
        ``usable_fraction`` (of frames), ``compared_points``, ``frames``, ``per_frame`` (median
        relative error of each frame, None with fewer than ``_MIN_POINTS`` points). The nearest point
        in each ``_CELL_PX`` square of a frame is compared; a frame is usable as ``_USABLE_REL_ERROR``
        says.
    """
    depth = np.asarray(depth, float)
    n, h, w = depth.shape
    if len(cam_from_world_ref) != n:
        raise ValueError(f"{n} depth maps but {len(cam_from_world_ref)} reference poses")
    z_ref_all, z_rec_all, frame_of = [], [], []
    pts = np.asarray(points_ref, float)
    for i in range(n):
        sub = pts if visible is None else pts[visible[i]]
        cam = sub @ cam_from_world_ref[i, :3, :3].T + cam_from_world_ref[i, :3, 3]
        cam = cam[cam[:, 2] > 0]
        uv = cam @ np.asarray(K, float).T
        col, row = np.floor(uv[:, 0] / uv[:, 2]).astype(np.int64), np.floor(uv[:, 1] / uv[:, 2]).astype(np.int64)
        ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        col, row, z = col[ok], row[ok], cam[ok, 2]
        cell = (row // _CELL_PX) * (w // _CELL_PX + 1) + col // _CELL_PX
        order = np.lexsort((z, cell))  # nearest point first in every cell
        first = np.ones(len(order), bool)
        first[1:] = cell[order][1:] != cell[order][:-1]
        keep = order[first]
        z_rec = depth[i, row[keep], col[keep]]
        good = np.isfinite(z_rec) & (z_rec > 0)
        z_ref_all.append(z[keep][good])
        z_rec_all.append(z_rec[good])
        frame_of.append(np.full(int(good.sum()), i))
    z_ref, z_rec, frame_of = (np.concatenate(a) for a in (z_ref_all, z_rec_all, frame_of))
    if len(z_ref) == 0:
        raise ValueError("no reference point falls on a valid depth pixel")
    scale = float(np.median(z_ref / z_rec)) if scale is None else float(scale)
    rel = np.abs(scale * z_rec - z_ref) / z_ref
    per_frame = []
    for i in range(n):
        r = rel[frame_of == i]
        per_frame.append(float(np.median(r)) if len(r) >= _MIN_POINTS else None)
    usable = [p is not None and p <= _USABLE_REL_ERROR for p in per_frame]
    return {"scale": scale, "median_rel_error": float(np.median(rel)), "p90_rel_error": float(np.percentile(rel, 90)),
            "usable_fraction": float(np.mean(usable)), "compared_points": int(len(rel)), "frames": n,
            "per_frame": per_frame}
