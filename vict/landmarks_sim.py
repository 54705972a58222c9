"""Simulated landmark clicking on a synthetic reconstruction (the person at 3D Slicer, played by a rule).

On a real specimen someone opens ``recon.stl`` in Slicer and places the named
landmarks of ``landmarks_ct.fcsv`` where they see them. On a synthetic
specimen the truth says where each landmark is in the pCT, and the
reconstruction's frame is tied to the pCT through the cameras: the true
camera centres (``truth/cameras_<interval>_<side>.json``, pCT LPS mm) and the
estimated ones (the SfM's ``cameras.json``, COLMAP units, or the centres of the fuse stage's
``cameras.fcsv``, label = frame name) are the same physical cameras. So

    T_rec_from_ct = umeyama(true cameras -> estimated cameras)   (similarity: p_rec = s R p_ct + t)

over the centres and, given the cameras.json, three points along each camera's axes
(:func:`vict.geometry.pose_similarity`: an endoscope's path is nearly straight, and its centres alone
leave the roll about it free),

maps each landmark into the reconstruction, where it gets isotropic Gaussian
placement noise of ``noise_mm`` (scaled by ``s`` into reconstruction units)
and is snapped onto the reconstructed surface, as a click lands on the
surface under the mouse. Only landmarks of the side, still present at the
interval (anatomy.json ``stages``), seen in the video (given the true depth
maps: some frame sees the landmark's surface point within ``_VISIBLE_MM``; a
reader clicks only what the video showed) and reconstructed (the surface
passes within ``max_snap_mm``, config ``place_landmarks: max_snap_mm``, of the mapped point) are placed; the others are
reported with the reason.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.geometry import camera_centres, pose_similarity, similarity_align
from vict.io import Markups, read_fcsv, read_stl, write_fcsv

__all__ = ["closest_surface_points", "place_landmarks", "seen_in_video"]

log = logging.getLogger(__name__)

#: Name of the camera-origin point in cameras.fcsv (not a camera).
_ORIGIN = "origin"


_CANDIDATES = 32
"""Nearest vertices whose triangles :func:`closest_surface_points` searches (see there)."""
_VISIBLE_MM = 1.0
"""A landmark counts as seen when a frame's true depth at its pixel is within this of its own depth: it lies
on the wall those depth maps see, give or take its voxel, so a larger gap means a fold or wall in front."""


def closest_surface_points(mesh: Any, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (N, 3) on a triangle mesh to ``points`` (N, 3), and their distances (N,).

    Searches the triangles around the ``_CANDIDATES`` nearest vertices of each point (exact unless a
    triangle far larger than its neighbours is closer than all of them), so no spatial-index
    package (rtree) is needed.
    """
    import trimesh
    from scipy.spatial import cKDTree

    points = np.asarray(points, float).reshape(-1, 3)
    vertices = np.asarray(mesh.vertices, float)
    faces = np.asarray(mesh.faces, np.int64)
    k = min(_CANDIDATES, len(vertices))
    _, nearest = cKDTree(vertices).query(points, k=k)
    nearest = np.asarray(nearest).reshape(len(points), k)
    vertex_faces = np.asarray(mesh.vertex_faces)
    out = np.empty_like(points)
    dist = np.empty(len(points))
    for i, p in enumerate(points):
        cand = np.unique(vertex_faces[nearest[i]])
        cand = cand[cand >= 0]
        if len(cand) == 0:  # only isolated vertices around: fall back to the nearest vertex
            out[i] = vertices[nearest[i, 0]]
        else:
            q = trimesh.triangles.closest_point(vertices[faces[cand]], np.repeat(p[None], len(cand), axis=0))
            out[i] = q[np.argmin(np.linalg.norm(q - p, axis=1))]
        dist[i] = np.linalg.norm(out[i] - p)
    return out, dist


def seen_in_video(points: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """For each point (N, 3), the smallest |z - depth at its pixel| over the frames that have it in
    view (mm; inf when no frame does): a point on the surface that a frame sees gives about 0.

    ``cam_from_world`` [F, 4, 4] and the z-depth maps ``depth`` [F, H, W] (NaN = nothing hit) are
    the video's true poses and depth, in mm.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    f, h, w = depth.shape
    best = np.full(len(pts), np.inf)
    for i in range(f):
        cam = pts @ cam_from_world[i, :3, :3].T + cam_from_world[i, :3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam @ np.asarray(K, float).T)[:, :2] / z[:, None]
        col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        ok = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        if ok.any():
            d = np.abs(depth[i, row[ok], col[ok]] - z[ok])
            d = np.where(np.isfinite(d), d, np.inf)
            best[ok] = np.minimum(best[ok], d)
    return best


def _true_poses(path: Path) -> dict[str, np.ndarray]:
    """{frame stem: cam_from_world 4x4 (mm)} of a truth/cameras_<interval>_<side>.json."""
    try:
        cams = json.loads(path.read_text())
        poses = {Path(f["name"]).stem: np.asarray(f["cam_from_world"], float).reshape(4, 4) for f in cams["frames"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{path}: not a cameras.json with frames[name, cam_from_world] ({exc}); pass the "
                        "specimen's truth/cameras_<interval>_<side>.json") from exc
    if cams.get("units", "mm") != "mm":
        raise VictError(f"{path}: true cameras must be in mm (units {cams.get('units')!r}); pass the truth file")
    return poses


def _ct_to_rec(truth_cameras_json: Path, rec_fcsv: Path, rec_cameras_json: Path | None):
    """``(s, R, t, residuals, pairs)`` of ``p_rec = s R p_ct + t`` from the cameras both files name."""
    true_poses = _true_poses(truth_cameras_json)  # COLMAP names frames frame_00012.png, the truth frame_00012
    if rec_cameras_json is not None:
        try:
            rec = {Path(f["name"]).stem: np.asarray(f["cam_from_world"], float).reshape(4, 4)
                   for f in json.loads(rec_cameras_json.read_text())["frames"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise VictError(f"{rec_cameras_json}: not a cameras.json with frames[name, cam_from_world] ({exc}); "
                            "pass the SfM stage's cameras.json") from exc
        pairs = [n for n in rec if n in true_poses]
    else:
        marks = read_fcsv(rec_fcsv)
        pairs = [lab for lab in marks.labels if lab != _ORIGIN and Path(lab).stem in true_poses]
    if len(pairs) < 3:
        raise VictError(f"{rec_cameras_json or rec_fcsv}: only {len(pairs)} camera labels also in "
                        f"{truth_cameras_json}; need >= 3 to tie the reconstruction to the pCT. Pass the cameras "
                        "of the same interval and side")
    if rec_cameras_json is not None:
        return (*pose_similarity(np.array([true_poses[n] for n in pairs]), np.array([rec[n] for n in pairs])),
                len(pairs))
    src = camera_centres(np.array([true_poses[Path(lab).stem] for lab in pairs]))
    return (*similarity_align(src, np.array([marks.point(lab) for lab in pairs])), len(pairs))


def _seen(depth_npz: Path, cameras_json: Path, points: np.ndarray) -> np.ndarray:
    try:
        cams = json.loads(cameras_json.read_text())
        poses = {Path(f["name"]).stem: np.asarray(f["cam_from_world"], float) for f in cams["frames"]}
        with np.load(depth_npz) as z:
            names, depth = [Path(str(n)).stem for n in z["names"]], np.asarray(z["depth_mm"], float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{depth_npz}: not a true depth file with depth_mm and names ({exc}); pass the "
                        "specimen's truth/depth_<interval>_<side>.npz") from exc
    keep = [i for i, n in enumerate(names) if n in poses]
    if not keep:
        raise VictError(f"{depth_npz}: no frame names in common with {cameras_json}")
    return seen_in_video(points, np.asarray(cams["K"], float), np.stack([poses[names[i]] for i in keep]),
                         depth[keep])


def _landmark_table(anatomy_json: Path) -> dict[str, dict]:
    try:
        items = json.loads(anatomy_json.read_text())["landmarks"]
        return {lm["label"]: lm for lm in items}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{anatomy_json}: no landmarks list with label/side/stages ({exc}); pass the "
                        "specimen's truth/anatomy.json") from exc


def place_landmarks(
    landmarks_ct_fcsv: str | os.PathLike,
    anatomy_json: str | os.PathLike,
    truth_cameras_json: str | os.PathLike,
    rec_cameras_fcsv: str | os.PathLike,
    recon_stl: str | os.PathLike,
    out_fcsv: str | os.PathLike,
    *,
    interval: str,
    side: str,
    noise_mm: float = 0.5,
    seed: int = 0,
    max_snap_mm: float = 3.0,
    min_landmarks: int = 3,
    truth_depth_npz: str | os.PathLike | None = None,
    rec_cameras_json: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Place the side's surviving, reconstructed CT landmarks on the reconstruction; write ``out_fcsv``.

    Parameters
    ----------
    landmarks_ct_fcsv
        The pCT landmarks (LPS mm); their labels are kept.
    anatomy_json
        ``truth/anatomy.json``: each landmark's ``side`` and the ``stages`` it survives.
    truth_cameras_json
        ``truth/cameras_<interval>_<side>.json``: true poses in pCT mm, frames named ``frame_XXXXX``.
    rec_cameras_fcsv
        The fuse stage's ``cameras.fcsv`` (reconstruction units; the point ``origin`` is ignored).
    recon_stl
        The reconstructed surface, in the same units and frame.
    out_fcsv
        Output markups (Slicer 5), in reconstruction coordinates.
    interval, side
        Which landmarks apply.
    noise_mm
        Standard deviation of the placement noise per axis, mm (isotropic Gaussian).
    seed
        Seed of the noise.
    max_snap_mm
        A landmark counts as reconstructed when the surface passes within this distance (mm) of its
        mapped position; the noisy click is snapped onto the surface. The study's config key
        ``place_landmarks: max_snap_mm``.
    min_landmarks
        Fewest placed landmarks accepted (a similarity needs 3).
    truth_depth_npz
        ``truth/depth_<interval>_<side>.npz`` (``depth_mm`` [F, H, W], ``names``): a landmark counts
        as seen when a frame's true depth at its pixel is within ``_VISIBLE_MM`` of its depth. None:
        no visibility check.
    rec_cameras_json
        The SfM's ``cameras.json`` (poses in reconstruction units): the pCT is then tied to the
        reconstruction by the cameras' centres and orientations (:func:`vict.geometry.pose_similarity`;
        centres alone leave the roll about a straight path free: 4-9 degrees, up to 90, on the synthetic
        videos). None: the centres of ``rec_cameras_fcsv`` alone.

    Returns
    -------
    dict
        ``placed`` (labels), ``dropped`` ({label: reason}), ``scale`` (reconstruction units per mm),
        ``T_rec_from_ct`` (4x4), ``camera_pairs``, ``camera_residual_mm`` (RMS and max of the centre
        alignment, mm), ``snap_mm`` (per placed label: mapped truth to the surface), ``error_mm``
        (per placed label: placed point to mapped truth), ``noise_mm``, ``seed``.

    Raises
    ------
    VictError
        Fewer than 3 camera pairs, or fewer than ``min_landmarks`` landmarks placed.
    """
    ct_fcsv, rec_fcsv = Path(landmarks_ct_fcsv), Path(rec_cameras_fcsv)
    if noise_mm < 0 or max_snap_mm <= 0:
        raise ValueError(f"noise_mm must be >= 0 and max_snap_mm > 0, got {noise_mm} and {max_snap_mm}")
    ct_marks = read_fcsv(ct_fcsv)
    table = _landmark_table(Path(anatomy_json))
    scale, R, t, residuals, n_pairs = _ct_to_rec(Path(truth_cameras_json), rec_fcsv,
                                                 None if rec_cameras_json is None else Path(rec_cameras_json))
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = t

    dropped: dict[str, str] = {}
    chosen: list[str] = []
    for lab in ct_marks.labels:
        info = table.get(lab)
        if info is None:
            dropped[lab] = "not in anatomy.json"
        elif info.get("side") != side:
            continue  # the other side's landmarks are not this reconstruction's business
        elif interval not in info.get("stages", []):
            dropped[lab] = f"resected by {interval}"
        else:
            chosen.append(lab)
    mesh = read_stl(recon_stl)
    placed: list[str] = []
    points: list[np.ndarray] = []
    snap: dict[str, float] = {}
    snap_all: dict[str, float] = {}
    error: dict[str, float] = {}
    if chosen and truth_depth_npz is not None:
        seen = _seen(Path(truth_depth_npz), Path(truth_cameras_json),
                     np.array([ct_marks.point(lab) for lab in chosen]))
        for lab, d in zip(list(chosen), seen):
            if not d <= _VISIBLE_MM:
                dropped[lab] = ("not seen in the video" if not np.isfinite(d) else
                                f"not seen in the video (nearest view's surface {d:.1f} mm off)")
                chosen.remove(lab)
    if chosen:
        p_ct = np.array([ct_marks.point(lab) for lab in chosen])
        p_rec = p_ct @ T[:3, :3].T + T[:3, 3]
        _, d_truth = closest_surface_points(mesh, p_rec)
        rng = np.random.default_rng(seed)
        clicks = p_rec + rng.normal(scale=noise_mm * scale, size=p_rec.shape)
        on_surface, _ = closest_surface_points(mesh, clicks)
        for i, lab in enumerate(chosen):
            d_mm = d_truth[i] / scale
            snap_all[lab] = float(d_mm)
            if d_mm > max_snap_mm:
                dropped[lab] = f"not reconstructed (surface {d_mm:.1f} mm away > {max_snap_mm} mm)"
                continue
            placed.append(lab)
            points.append(on_surface[i])
            snap[lab] = float(d_mm)
            error[lab] = float(np.linalg.norm(on_surface[i] - p_rec[i]) / scale)
    forced: dict[str, float] = {}
    if len(placed) < min_landmarks:
        # A reader who must register clicks the landmarks the video showed where the reconstruction
        # shows them, even off the true spot: the seen ones nearest the surface make up the minimum.
        near = sorted((snap_all[lab], lab) for lab in chosen if lab not in placed and lab in snap_all)
        for d_mm, lab in near[:min_landmarks - len(placed)]:
            i = chosen.index(lab)
            placed.append(lab)
            points.append(on_surface[i])
            snap[lab] = forced[lab] = float(d_mm)
            error[lab] = float(np.linalg.norm(on_surface[i] - p_rec[i]) / scale)
            dropped.pop(lab, None)
        if forced:
            log.warning("%s: only %d landmarks within %.1f mm of the reconstruction; also placed %s (surface "
                        "%s mm away), the nearest of the others the video showed", recon_stl,
                        len(placed) - len(forced), max_snap_mm, ", ".join(forced),
                        ", ".join(f"{v:.1f}" for v in forced.values()))
    if len(placed) < min_landmarks:
        raise VictError(f"{recon_stl}: only {len(placed)} of the {len(chosen)} surviving {side} landmarks of "
                        f"{ct_fcsv} lie on the reconstruction (need {min_landmarks}; dropped: "
                        f"{'; '.join(f'{k}: {v}' for k, v in dropped.items()) or 'none'}). Check the "
                        "reconstruction's coverage or raise the config's place_landmarks: max_snap_mm")
    write_fcsv(Markups(labels=placed, points_lps=np.array(points),
                       descriptions=[f"simulated click, noise {noise_mm} mm" for _ in placed]), out_fcsv)
    res_mm = residuals / scale
    report = {
        "interval": interval, "side": side, "placed": placed, "dropped": dropped, "scale": float(scale),
        "T_rec_from_ct": T.tolist(), "camera_pairs": n_pairs,
        "alignment": "centres" if rec_cameras_json is None else "poses",
        "camera_residual_mm": {"rms": float(np.sqrt(np.mean(res_mm ** 2))), "max": float(res_mm.max())},
        "snap_mm": snap, "error_mm": error, "noise_mm": noise_mm, "seed": seed,
        "placed_beyond_snap": forced,
    }
    log.info("placed %d landmarks on %s (%s %s), dropped %d; camera alignment %.2f mm RMS", len(placed),
             recon_stl, interval, side, len(dropped), report["camera_residual_mm"]["rms"])
    return report
