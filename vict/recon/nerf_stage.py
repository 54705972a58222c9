"""The NeRF stage: NeRF training and virtual-stereo depth in rounds (docs/design.md §6 "NeRF", "Virtual stereo").

Round 0 trains the field on colour and, where the SfM's sparse points are seen, on their depth
(DS-NeRF's sparse depth supervision, on in every round; ``lambda_sparse`` = 0 turns it off). After every round the field renders every registered
view (colour, depth); the held-out views give PSNR. Unless the depth maps changed by less than
``tol`` (median relative change against the previous round, over the pixels that fusion keeps in both
rounds: inside the field stop, opaque and with a narrow weight spread) or the round limit is reached,
each training view gets a virtual-stereo depth map (:mod:`vict.recon.stereo`) at a baseline that
grows by ``baseline_growth`` per round, and the next round trains with the depth term on.
Colour is rendered with the endoscope's light at the camera (a falloff with each sample's
distance, ``light_falloff``) and a learned exposure gain per frame (``exposure``), so that walls
that brighten as the scope nears them are not explained by fog in front of it (:mod:`vict.recon.nerf`).
A stereo depth supervises only where it is within ``stereo_max_rel_diff`` of the field's depth, and
rays whose weights spread over more than ``max_depth_spread`` of their depth are marked invalid.
The stage's depth maps are the field's (dense) depth after the last round; ``depth_nerf`` keeps
round 0's and ``depth_stereo`` the last stereo maps, so the refinement can be judged.
Training and rendering run at ``render_width`` (or ``image_scale`` of the frames' resolution; K scaled to match);
every map in depth.npz is written at the frames' resolution (nearest-neighbour upsampling).

Inputs: FRAMES/images/<name>.png (RGB), optional FRAMES/masks/<name>.png (255 = valid), and
SFM/cameras.json ({"width","height","K","units","frames":[{"name","cam_from_world"}]}; an
optional "points" list of (x, y, z) SfM points bounds the scene, else the camera path does). The
sparse depth comes from the COLMAP model in SFM/sparse (each frame's 2D points with a 3D point of
``sparse_min_track`` or more observations and a mean reprojection error of at most
``sparse_max_error_px``), or from an optional per-frame "observations" list of
(u, v, z): pixel coordinates at the frames' resolution (centres at u + 0.5) and z-depth.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir

__all__ = ["NerfConfig", "preset", "run_nerf_stage", "load_views", "sparse_depth_maps"]

log = logging.getLogger(__name__)

_MIN_FRAMES = 8


@dataclass(frozen=True)
class NerfConfig:
    """Settings of the NeRF stage."""

    iterations: int = 400
    """Training iterations of round 0 (colour only)."""
    iterations_refine: int = 150
    """Training iterations of each depth-supervised round (continuing the same field)."""
    batch_rays: int = 1024
    """Rays per iteration."""
    levels: int = 12
    """Hash-grid levels L."""
    log2_table_size: int = 15
    """log2 of the hash-table size T per level."""
    features: int = 2
    """Features per hash-table entry F."""
    max_resolution: int = 256
    """Finest hash-grid resolution over the unit cube."""
    hidden: int = 16
    """Width of the density and colour MLPs."""
    layers: int = 1
    """Hidden layers of the density MLP (the colour MLP has one more): instant-NGP's one. The frequency
    baseline (``encoding``) would want more, as NeRF's MLP of 8 layers."""
    sh_degree: int = 1
    """Spherical-harmonics bands of the view direction (fewer: less view-dependent colour, which
    leaves less room to explain the images with wrong geometry)."""
    encoding: Literal["hash", "frequency"] = "hash"
    """Position encoding: the hash grid, or NeRF's frequency encoding (baseline, slower to learn)."""
    samples: int = 32
    """Field evaluations per ray (placed in occupied space by the occupancy grid)."""
    occupancy_resolution: int = 64
    """Cells per axis of the occupancy grid."""
    lr: float = 3e-3
    """Adam learning rate."""
    lr_final_fraction: float = 1.0
    """Fraction of ``lr`` (and ``pose_lr``) left at the end of each round: the rate decays exponentially
    within a round and starts again from ``lr`` in the next. 1 keeps it constant (the default). Measured on
    synth02 ethmoid R (study's SfM), 0.1 with ``max_rounds`` 3 against the default: rounds still
    unconverged (median change 3.0% then 2.7% on the kept pixels), round 0's held-out PSNR 22.2 against
    25.5 dB (400 iterations decayed leave the field undertrained), final depth median 1.38 against
    1.17 mm, p90 5.84 against 6.75 mm, signed -1.14 against -0.39 mm, 33% of pixels kept against 44%."""
    lambda_d: float = 0.1
    """Weight of the depth term (mean relative L1 z-depth error against the stereo depth)."""
    lambda_sparse: float = 0.1
    """Weight of the sparse depth term (rays through the SfM's points: weights at the point's depth and
    an opaque ray there); 0 trains on colour (and stereo depth) alone."""
    sparse_rays: Literal["exact", "pixel"] = "exact"
    """Where the sparse depth supervises: ``exact``, a ray of its own through each observation's position
    (colourless: it carries the depth and opacity terms only); ``pixel``, the ray of the working pixel the
    observation falls in (several points in one pixel give their median)."""
    sparse_min_track: int = 5
    """SfM points seen in fewer frames than this do not supervise depth. On run 7's synth01 maxillary L the
    observations of points seen in 3-4 frames were 47% off the true depth (median, 7% of the observations),
    5-8 frames 13%, 9 or more 6%."""
    sparse_max_error_px: float | None = 1.0
    """SfM points whose mean reprojection error (COLMAP's, after the SfM's robust final bundle adjustment) is
    larger than this do not supervise depth; None = all. The error tells a point that a slid track placed wrong:
    on run 10's synth01 ethmoid L the observations of points under 0.4 px were about 2.5% off the true depth
    (median), 0.7-1 px 6.1%, 1-2 px 8.8%, over 2 px 12.5% (synth04 maxillary R: about 4.5%, 9.5%, 13.1%, 29.1%).
    With 1 px (a third of the points left out) the NeRF's depth on 4 study cases went from 0.93 to 0.87 mm median
    and from 7.5 to 7.0 mm p90 beside the final bundle adjustment alone (README "The SfM's final bundle
    adjustment, and the points the NeRF trusts"). On the real sequence it leaves out 30% of the points (their
    median error is 0.65 px) and the depth error rose from 9.09% to 9.2%, within the NeRF seed's 0.5 point."""
    baseline_fraction: float = 0.08
    """Stereo baseline of the first stereo round as a fraction of the median scene depth."""
    baseline_growth: float = 1.5
    """Factor applied to the baseline at each further round."""
    angles: int = 8
    """Coarse in-plane angles of the ZNCC baseline-direction search."""
    search_width: int = 24
    """Width (px) of the low-resolution renders of the angle search."""
    depth_estimator: Literal["expected", "median"] = "median"
    """Depth of a ray: expected distance under the weights, or where they reach half the opacity.
    The median is the default: final (stereo-refined) median |depth error| 2.00 vs 2.19 mm at the
    default size and 2.31 vs 2.89 mm at the tiny one (true poses, synthetic specimen)."""
    tol: float = 0.01
    """Stop when the median relative depth change between rounds is below this, over the pixels kept for
    fusion in both rounds (qc.json also gives the change over every pixel, which counts the black
    surround of a round field stop and the fog that fusion drops)."""
    max_rounds: int = 2
    """Most rounds, the colour-only round 0 included."""
    holdout_every: int = 8
    """Every k-th registered frame is held out of training to measure PSNR."""
    near_fraction: float = 0.002
    """Near plane as a fraction of the scene cube's side."""
    seed: int = 0
    """Seeds the initialisation, ray batches and sample jitter."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """auto = CUDA when torch sees it, else CPU."""
    compile: bool = False
    """torch.compile the field. Off by default: on 2 shared CPU cores it was not faster (see the bench)
    and its first step costs about a minute."""
    image_scale: float = 0.25
    """Train and render at this fraction of the frames' resolution (K scaled to match) when
    ``render_width`` is None; the depth maps are written at the frames' resolution
    (nearest-neighbour upsampling)."""
    render_width: int | None = 80
    """Train and render at this width (aspect kept, never above the frames'), whatever the frames'
    size: the stage's time goes with the render size, and the frames stage now works 16:9 video
    at 640 x 360 for the SfM's sake (80 x 45 here, as the 80 x 60 of the earlier 320 x 240 frames)."""
    depth_render_width: int | None = None
    """Render the final depth maps (and their opacity, spread and validity) at this width instead of the
    training width (aspect kept, never above the frames'): the trained field has detail finer than its
    training pixels, and a map at 80 x 45 puts one depth on 8 x 8 frame pixels, wrong wherever the wall
    runs steeply away from the camera. None: the training width. Measured at 160 on three study cases
    (run 10's SfM; synth01 ethmoid L, synth03 complete L, synth02 maxillary R): median depth error
    0.987 / 0.961 / 0.973 -> 0.970 / 0.937 / 0.958 mm, p90 4.51 / 5.59 / 11.99 -> 4.39 / 5.47 / 11.93 mm,
    surface within 1 mm 0.612 / 0.482 / 0.490 -> 0.623 / 0.496 / 0.512; on the real sequence 8.10 -> 7.97%
    against the published points. The final render took 48-61 s on one core, against 11-14 s for a
    round's at 80: not the default on the CPU (the study would pass its hour); cheap on a GPU."""
    stereo_every: int = 2
    """Virtual-stereo depth for every k-th training view only (the others train on colour alone)."""
    stereo_max_rel_diff: float = 0.05
    """A stereo depth supervises the next round only where it is within this fraction of the
    field's own depth at the pixel (|z_stereo - z_nerf| <= this z_nerf): a mismatch of the
    rendered view gives stereo depths far off, which the depth term would pull the field to. Ungated,
    the stereo round made the realistic synthetic video's depth worse (median 1.53 -> 1.80 mm, without
    the opacity term); at 0.05 it helps (1.47 -> 1.32 mm), and on the real sequence the stereo maps'
    error at the SfM's points fell from 31.9% to 6.8%. inf turns the gate off."""
    max_depth_spread: float = 0.25
    """Depth is kept for fusion only where the interquartile spread of the ray's weights, over its
    median depth, is below this (rays through a fog of low density carry no surface; they are
    marked invalid in depth.npz and fusion skips them). inf keeps every opaque ray. 0.25 kept 88%
    of the realistic synthetic video's opaque rays and 68% of the real sequence's."""
    light_falloff: float = 2.0 / 2.2
    """Exponent p of the tip light's falloff in the frames' values: each sample's colour is lit by
    (t_ref / t)^p at its distance t from the camera (t_ref: the median depth of the sparse points).
    2 / 2.2 (the default) is an inverse-square light seen through a display gamma of 2.2; 0 turns it
    off (a static radiance field, which can explain a wall that brightens as the scope nears it only
    with fog in front of the camera). With it and ``exposure``, on the realistic synthetic video
    (bench/bench_nerf_realistic.py) round 0's median depth error fell from 2.34 to 1.53 mm."""
    exposure: bool = True
    """Learn an exposure gain per training frame (auto-exposure); a held-out frame takes the gain
    interpolated between its neighbours."""
    vignetting: bool = True
    """Learn the image's radial gain (the light's angular spread and the optics' vignetting,
    :class:`~vict.recon.nerf.Vignetting`), shared by every frame: without it a wall at the image's rim,
    dimmed by the optics, can only be explained as farther away."""
    lambda_opaque: float = 0.1
    """Weight of the opacity term, mean (1 - opacity) over the masked training rays: in a closed cavity
    every pixel sees tissue. With the tip light a thin fog near the camera, lit more brightly, could
    stand in for an opaque wall (the small test tube after 60 iterations: 62% of rays opaque without
    the term, 99% with it); 0 turns it off."""
    refine_poses: bool = False
    """Optimise a rigid correction of every training camera with the field (BARF-style pose
    refinement, :mod:`vict.recon.nerf.poses`); the corrected cameras render the depth maps and are
    written to OUT/cameras.json for fusion and registration. Off by default: on a realistic
    synthetic video with COLMAP's poses (3.00 degrees mean rotation error, centres 0.75 mm RMS
    after a similarity fit) it moved the cameras away from the truth (3.24 degrees, 1.67 mm at
    ``pose_lr`` 1e-3; 3.05 degrees, 1.04 mm at 3e-4) and lowered the held-out PSNR (20.7 and 19.9
    against 21.1 dB), with the median depth error 5.31 -> 4.94 mm: the field at 80 x 45 px absorbs
    its own errors into the poses."""
    pose_lr: float = 1e-3
    """Adam learning rate of the pose corrections (radians and cube units)."""
    pose_start: int = 100
    """Training iteration from which the cameras are corrected: the field first takes a coarse shape."""
    threads: int = 1
    """CPU threads of torch; 0 leaves torch's default (all cores). One by default: when another job
    shares the 2 cores, torch's two OpenMP threads ran 3-6x slower than one (measured)."""


def preset(name: Literal["tiny", "default"]) -> NerfConfig:
    """``tiny``: a short run for tests and the test specimen (240x180, 40 frames: well under a
    minute on 2 CPU cores; its short training leaves a fog, spread about 1 on the test tube, so it
    keeps every opaque ray); ``default``: the study's settings, sized so that one interval x side at
    the default size (320x240, 80 frames) takes under 5 minutes on 2 CPU cores."""
    if name == "default":
        return NerfConfig()
    if name == "tiny":
        return NerfConfig(iterations=150, iterations_refine=50, batch_rays=512, levels=8, log2_table_size=13,
                          max_resolution=128, samples=24, occupancy_resolution=32, holdout_every=4, angles=6,
                          device="cpu", max_depth_spread=float("inf"))
    raise ValueError(f"unknown NeRF preset {name!r}; use 'tiny' or 'default'")


def load_views(frames_dir: str | Path, sfm_dir: str | Path, *, min_track: int = 3,
               max_error_px: float | None = None) -> dict:
    """Read cameras.json and the registered frames' images and masks.

    Returns a dict with ``names`` (list), ``images`` float32 [N, H, W, 3] in [0, 1], ``masks`` bool
    [N, H, W], ``K`` (3, 3), ``cam_from_world`` [N, 4, 4], ``points`` (M, 3) or None, and
    ``observations``: per frame (u, v, z) [M_i, 3] of the sparse points it sees, or None, and
    ``cameras``: cameras.json as read.
    """
    import cv2

    frames_dir, sfm_dir = Path(frames_dir), Path(sfm_dir)
    cam_path = sfm_dir / "cameras.json"
    try:
        cams = json.loads(cam_path.read_text())
        w, h, K = int(cams["width"]), int(cams["height"]), np.asarray(cams["K"], np.float64)
        frames = cams["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VictError(f"{cam_path}: cannot read cameras ({exc}); run `vict sfm` to write it") from exc
    if len(frames) < _MIN_FRAMES:
        raise VictError(f"{cam_path}: only {len(frames)} registered frames, the NeRF stage needs at least "
                        f"{_MIN_FRAMES}; extract more frames or improve matching in the SfM stage")
    names, images, masks, poses = [], [], [], []
    for fr in frames:
        name = str(fr["name"])
        stem = Path(name).stem
        img_path = frames_dir / "images" / f"{stem}.png"
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None:
            raise VictError(f"{img_path}: missing or unreadable image of registered frame {name!r}; "
                            f"rerun `vict frames`")
        if img.shape[:2] != (h, w):
            raise VictError(f"{img_path}: image is {img.shape[1]}x{img.shape[0]}, cameras.json says {w}x{h}")
        mask_path = frames_dir / "masks" / f"{stem}.png"
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) if mask_path.exists() else None
        names.append(name)
        images.append(img[:, :, ::-1].astype(np.float32) / 255.0)
        masks.append(np.ones((h, w), bool) if mask is None else mask > 127)
        poses.append(np.asarray(fr["cam_from_world"], np.float64))
    pts = cams.get("points")
    if pts is None and (sfm_dir / "sparse").is_dir():
        pts = _sparse_points(sfm_dir / "sparse")
    if all("observations" in fr for fr in frames):
        obs = [np.asarray(fr["observations"], float).reshape(-1, 3) for fr in frames]
    elif (sfm_dir / "sparse").is_dir():
        obs = _sparse_observations(sfm_dir / "sparse", names, np.stack(poses), min_track=min_track,
                                   max_error_px=max_error_px)
    else:
        obs = None
    return {"names": names, "images": np.stack(images), "masks": np.stack(masks), "K": K,
            "cam_from_world": np.stack(poses), "points": None if pts is None else np.asarray(pts, float),
            "observations": obs, "cameras": cams}


def _sparse_observations(model_dir: Path, names: list[str], poses: np.ndarray, *, min_track: int = 3,
                         max_error_px: float | None = None) -> list[np.ndarray] | None:
    """Per frame (u, v, z) [M, 3] of the COLMAP model's 2D points that have a 3D point seen in at
    least ``min_track`` frames (and with a mean reprojection error of at most ``max_error_px``); z from the
    frame's pose in cameras.json. None if unreadable."""
    try:
        import pycolmap

        rec = pycolmap.Reconstruction(str(model_dir))
        by_name = {im.name: im for im in rec.images.values()}
        xyz = {pid: p.xyz for pid, p in rec.points3D.items()
               if p.track.length() >= min_track and (max_error_px is None or p.error <= max_error_px)}
    except Exception as exc:  # noqa: BLE001 - sparse depth is an aid; without it the stage trains on colour
        log.warning("%s: cannot read the sparse model's observations (%s); no sparse depth supervision",
                    model_dir, exc)
        return None
    out = []
    for name, P in zip(names, poses):
        im = by_name.get(name) or by_name.get(f"{Path(name).stem}.png")
        rows = []
        if im is not None:
            for p2 in im.points2D:
                if p2.has_point3D() and p2.point3D_id in xyz:
                    z = float(P[2, :3] @ xyz[p2.point3D_id] + P[2, 3])
                    if z > 0:
                        rows.append((p2.xy[0], p2.xy[1], z))
        out.append(np.asarray(rows, float).reshape(-1, 3))
    return out


def sparse_depth_maps(observations: list[np.ndarray], width: int, height: int, full_width: int,
                      full_height: int) -> np.ndarray:
    """[N, height, width] z-depth of the sparse observations at a working resolution (NaN elsewhere).

    (u, v) are pixel coordinates at the full resolution (pixel corners at integers); several points
    falling into one working pixel give their median depth.
    """
    out = np.full((len(observations), height, width), np.nan, np.float32)
    sx, sy = width / full_width, height / full_height
    for i, ob in enumerate(observations):
        if len(ob) == 0:
            continue
        col = np.floor(ob[:, 0] * sx).astype(np.int64)
        row = np.floor(ob[:, 1] * sy).astype(np.int64)
        ok = (col >= 0) & (col < width) & (row >= 0) & (row < height) & np.isfinite(ob[:, 2])
        pix, z = row[ok] * width + col[ok], ob[ok, 2]
        order = np.lexsort((z, pix))
        pix, z = pix[order], z[order]
        starts = np.flatnonzero(np.r_[True, pix[1:] != pix[:-1]])
        counts = np.diff(np.r_[starts, len(pix)])
        med = 0.5 * (z[starts + (counts - 1) // 2] + z[starts + counts // 2])
        out[i].reshape(-1)[pix[starts]] = med
    return out


def _sparse_points(model_dir: Path) -> np.ndarray | None:
    """xyz (M, 3) of the SfM's sparse points (a COLMAP model folder), None if unreadable."""
    try:
        import pycolmap

        rec = pycolmap.Reconstruction(str(model_dir))
        pts = np.array([p.xyz for p in rec.points3D.values()], float)
    except Exception as exc:  # noqa: BLE001 - the points only tighten the scene box
        log.warning("%s: cannot read sparse points (%s); bounding the scene by the camera path", model_dir, exc)
        return None
    return pts if len(pts) else None


def _scene_box(poses: np.ndarray, points: np.ndarray | None):
    from vict.recon.nerf import SceneBox

    centres = -np.einsum("nji,nj->ni", poses[:, :3, :3], poses[:, :3, 3])
    if points is not None and len(points) >= 10:
        lo, hi = np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)
        return SceneBox.from_points(np.concatenate([centres, lo[None], hi[None]]))
    # No points: assume the scene lies within one path extent of the cameras.
    ext = float((centres.max(0) - centres.min(0)).max())
    return SceneBox.from_points(np.concatenate([centres - ext, centres + ext]))


def _renderer(model, occ, light, box, near: float, cfg: NerfConfig, vignetting=None):
    """``render_many(K, cams, w, h, gains)``: several cameras rendered in one batch, each at its exposure gain
    (1 without the exposure model) -> rgb [C, h, w, 3], z-depth [C, h, w], opacity, weight spread."""
    from vict.recon import nerf as N

    def render_many(K_, cams, ww, hh, gains):
        rays = [N.pixel_rays(K_, c, box, ww, hh, near=near) for c in cams]
        for r, g in zip(rays, gains):
            r["gain"] = np.full(len(r["dirs"]), g, np.float32)
            if vignetting is not None:
                r["gain"] *= vignetting.gain(r["z_per_t"])
        out = N.render_image(model, {k: np.concatenate([r[k] for r in rays]) for k in rays[0]},
                             n_samples=cfg.samples, occupancy=occ, light=light)
        if not np.all(np.isfinite(out["rgb"])):
            raise VictError("NeRF rendering produced NaN values; training diverged: lower NerfConfig.lr")
        z = out["depth" if cfg.depth_estimator == "expected" else "depth_median"]
        c = len(cams)
        return (out["rgb"].reshape(c, hh, ww, 3), z.reshape(c, hh, ww), out["opacity"].reshape(c, hh, ww),
                out["spread"].reshape(c, hh, ww))

    return render_many


def _depth_change(depth: np.ndarray, prev_depth: np.ndarray, used: np.ndarray) -> tuple[float, float]:
    """Median relative depth change against the previous round over the pixels ``used`` (inside the
    field stop and kept for fusion in both rounds), and over every pixel."""
    rel = np.abs(depth - prev_depth) / np.maximum(prev_depth, 1e-12)
    on_used = float(np.median(rel[used])) if used.any() else float("inf")
    return on_used, float(np.median(rel))


def _round_entry(rnd: int, res, t_train: float, t_render: float, rgb_all, images, masks, held, occ, depth,
                 prev_depth, used, stereo, baseline, stereo_views, truth_depth, full_size
                 ) -> tuple[dict, float | None]:
    """One round's qc.json entry (timings, PSNR, occupancy, depth change and, with truth, depth errors) and
    the median relative depth change against the previous round (None in round 0) on the ``used`` pixels."""
    from vict.recon import nerf as N

    psnr_held = [N.psnr(rgb_all[i], images[i], masks[i]) for i in np.flatnonzero(held)]
    entry = {"round": rnd, "iterations": res.iterations, "train_seconds": round(t_train, 2),
             "render_seconds": round(t_render, 2), "train_psnr_db": round(res.train_psnr, 3),
             "heldout_psnr_db": round(float(np.mean(psnr_held)), 3) if psnr_held else None,
             "occupied_fraction": round(occ.occupied_fraction, 4), "depth_supervised": stereo is not None}
    if stereo is not None:
        entry["baseline"] = float(baseline)
    change = None
    if prev_depth is not None:
        change, change_all = _depth_change(depth, prev_depth, used)
        entry["median_rel_depth_change"] = round(change, 5)
        entry["median_rel_depth_change_all_pixels"] = round(change_all, 5)
        entry["change_pixels_fraction"] = round(float(used.mean()), 4)
    if truth_depth is not None:
        entry["median_rel_depth_error_nerf"] = _rel_err(full_size(depth), truth_depth)
        if stereo is not None:
            entry["median_rel_depth_error_stereo"] = _rel_err(full_size(stereo), truth_depth)
            entry["stereo_valid_fraction"] = round(float(np.isfinite(stereo[stereo_views]).mean()), 4)
    return entry, change


def run_nerf_stage(frames_dir: str | Path, sfm_dir: str | Path, out_dir: str | Path, *,
                   config: NerfConfig | None = None, truth_depth: np.ndarray | None = None) -> dict:
    """Train the NeRF with virtual-stereo depth rounds and write OUT/depth.npz, qc.json, qc.png.

    Parameters
    ----------
    frames_dir, sfm_dir, out_dir
        The frames and SfM folders, and the output folder (written atomically).
    config
        Stage settings; :class:`NerfConfig` defaults when None.
    truth_depth
        Optional float [N, H, W] true z-depth of the registered frames in SfM units (synthetic
        specimens): each round then reports median relative depth errors.

    Returns
    -------
    dict
        The qc report (also in qc.json).

    Raises
    ------
    VictError
        Too few registered frames, unreadable inputs, or diverged training.
    """
    import cv2
    import torch

    from vict.recon import nerf as N
    cfg = config or NerfConfig()
    if not 0.0 < cfg.image_scale <= 1.0:
        raise ValueError(f"image_scale must be in (0, 1], got {cfg.image_scale}")
    if cfg.render_width is not None and cfg.render_width < 8:
        raise ValueError(f"render_width must be >= 8 or None, got {cfg.render_width}")
    t_start = time.perf_counter()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    views = load_views(frames_dir, sfm_dir, min_track=cfg.sparse_min_track, max_error_px=cfg.sparse_max_error_px)
    names, images_full, masks_full, K_full, poses = (views[k] for k in ("names", "images", "masks", "K",
                                                                         "cam_from_world"))
    n, h_full, w_full = images_full.shape[:3]
    if truth_depth is not None and np.shape(truth_depth) != (n, h_full, w_full):
        raise ValueError(f"truth_depth must be [N, H, W] = {(n, h_full, w_full)}, got {np.shape(truth_depth)}")
    images, masks, K, (w, h) = _render_inputs(images_full, masks_full, K_full, cfg)
    device = N.resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    box = _scene_box(poses, views["points"])
    near = cfg.near_fraction / box.scale
    held = _held_out(n, cfg.holdout_every)
    train = np.flatnonzero(~held)
    log.info("NeRF stage: %d frames (%d held out), %dx%d trained at %dx%d, device %s, scene cube side %.4g units",
             n, int(held.sum()), w_full, h_full, w, h, device, 1.0 / box.scale)

    batch, sparse_info = _ray_batch(views["observations"], images, masks, K, poses, box, near, train, cfg,
                                    (w_full, h_full), device)
    log.info("sparse depth supervision: %s", sparse_info)
    model, occ = _field_and_grid(batch, cfg, device)
    light = _tip_light(views["observations"], views["points"], poses, box, cfg)
    exposure = N.Exposure(n, device=device) if cfg.exposure else None
    vignetting = _vignetting(batch, box, device) if cfg.vignetting else None
    pose_corr = N.PoseCorrection(n, anchor=int(train[0]), device=device) if cfg.refine_poses else None
    poses_sfm = poses
    # Low-resolution camera of the angle search.
    s_small = cfg.search_width / w
    sw, sh = cfg.search_width, max(int(round(h * s_small)), 8)
    K_small = np.diag([sw / w, sh / h, 1.0]) @ K

    render_many = _renderer(model, occ, light, box, near, cfg, vignetting)

    def full_size(a):
        return a if (w, h) == (w_full, h_full) else np.stack(
            [cv2.resize(x, (w_full, h_full), interpolation=cv2.INTER_NEAREST) for x in a])

    rounds, optimizer, it0 = [], None, 0
    prev_depth, prev_keep, depth_nerf, stereo, baseline, converged = None, None, None, None, None, False
    depth = np.zeros((n, h, w), np.float32)
    opacity = np.zeros((n, h, w), np.float32)
    spread = np.zeros((n, h, w), np.float32)
    rgb_all = np.zeros_like(images)
    stereo_views = train[::max(cfg.stereo_every, 1)]
    for rnd in range(cfg.max_rounds):
        t_round = time.perf_counter()
        if stereo is not None:
            d = torch.as_tensor(stereo[train].reshape(-1)).to(device)
            extra = batch.origins.shape[0] - d.shape[0]  # the sparse observations' own rays have none
            batch.depth = torch.cat([d, torch.full((extra,), float("nan"), device=device)]) if extra else d
        iters = cfg.iterations if rnd == 0 else cfg.iterations_refine
        res = N.train_field(model, batch, iterations=iters, batch_rays=cfg.batch_rays, n_samples=cfg.samples,
                            lr=cfg.lr, lambda_d=cfg.lambda_d if stereo is not None else 0.0, occupancy=occ,
                            lambda_sparse=cfg.lambda_sparse,
                            generator=gen, optimizer=optimizer, start_iteration=it0,
                            occ_warmup=min(256, cfg.iterations // 4), light=light, exposure=exposure,
                            lambda_opaque=cfg.lambda_opaque, poses=pose_corr, pose_lr=cfg.pose_lr,
                            pose_start=cfg.pose_start, lr_final_fraction=cfg.lr_final_fraction,
                            vignetting=vignetting)
        optimizer, it0 = res.optimizer, it0 + res.iterations
        if pose_corr is not None:
            poses = N.corrected_cam_from_world(poses_sfm, *pose_corr.corrections(~held), box.scale)
        t_train = time.perf_counter() - t_round
        gains = exposure.gains(~held) if exposure is not None else np.ones(n)
        for i0 in range(0, n, 8):
            sl = slice(i0, min(i0 + 8, n))
            rgb_all[sl], depth[sl], opacity[sl], spread[sl] = render_many(K, poses[sl], w, h, gains[sl])
        t_render = time.perf_counter() - t_round - t_train
        if not np.all(np.isfinite(depth)):
            raise VictError(f"NeRF depth is NaN after round {rnd}; training diverged: lower NerfConfig.lr")
        keep = _kept(depth, opacity, spread, masks, cfg)
        entry, change = _round_entry(rnd, res, t_train, t_render, rgb_all, images, masks, held, occ, depth,
                                     prev_depth, keep & prev_keep if prev_keep is not None else None, stereo,
                                     baseline, stereo_views, truth_depth, full_size)
        if rnd == 0:
            depth_nerf = depth.copy()
        prev_depth, prev_keep = depth.copy(), keep
        converged = change is not None and change < cfg.tol
        done = rnd + 1 >= cfg.max_rounds or converged
        if not done:
            t_st = time.perf_counter()
            stereo, baseline, thetas = _virtual_stereo(render_many, images, masks, K, K_small, (sw, sh), poses,
                                                       depth, train, stereo_views, cfg, rnd, gains)
            entry["stereo_seconds"] = round(time.perf_counter() - t_st, 2)
            entry["next_baseline"] = float(baseline)
            entry["stereo_angles_deg"] = [round(math.degrees(a), 1) for a in thetas]
        entry["seconds"] = round(time.perf_counter() - t_round, 2)
        log.info("round %d: %s", rnd, {k: v for k, v in entry.items() if k != "stereo_angles_deg"})
        rounds.append(entry)
        if done:
            break

    final_size, final = _final_maps(render_many, masks_full, K_full, poses, gains, cfg,
                                    (depth, opacity, spread, masks), full_size, rounds[-1])
    stereo = full_size(stereo) if stereo is not None else np.full((n, h_full, w_full), np.nan, np.float32)
    report = {"frames": n, "held_out": int(held.sum()), "width": w_full, "height": h_full,
              "render_width": w, "render_height": h, "depth_width": final_size[0], "depth_height": final_size[1],
              "device": str(device), "rounds": rounds, "converged": bool(converged), "tol": cfg.tol,
              "seconds": round(time.perf_counter() - t_start, 2), "sparse_depth": sparse_info,
              "scene_cube_side": float(1.0 / box.scale), "settings": asdict(cfg),
              "light_reference_distance": None if light is None else float(light.t_ref / box.scale),
              "exposure_gains": None if exposure is None else [round(float(g), 4) for g in gains],
              "vignetting": None if vignetting is None else _vignetting_summary(vignetting),
              "pose_refinement": _pose_summary(poses_sfm, poses, depth, masks) if pose_corr is not None else None}
    cameras = _cameras_of_depth_maps(views["cameras"], names, poses, refined=pose_corr is not None)
    _write_stage(out_dir, names, {**final, "depth_nerf": full_size(depth_nerf), "depth_stereo": stereo}, report,
                 cameras)
    return report


def _final_maps(render_many, masks_full: np.ndarray, K_full: np.ndarray, poses: np.ndarray, gains: np.ndarray,
                cfg: NerfConfig, last_round: tuple[np.ndarray, ...], full_size, entry: dict
                ) -> tuple[tuple[int, int], dict]:
    """The final depth, spread, opacity and validity at the frames' size (nearest neighbour), and the size they
    were rendered at: the last round's maps (``last_round``: depth, opacity, spread and masks at the training
    size; ``full_size`` brings them up), or a new render at ``depth_render_width`` when that is wider (its
    seconds go to the last round's ``entry`` as ``final_render_seconds``)."""
    import cv2

    t0 = time.perf_counter()
    depth, opacity, spread, masks = last_round
    h, w = depth.shape[1:]
    if cfg.depth_render_width is None or cfg.depth_render_width <= w:
        return (w, h), {"depth": full_size(depth), "spread": full_size(spread), "opacity": full_size(opacity),
                        "valid": full_size(_kept(depth, opacity, spread, masks, cfg).astype(np.uint8)) > 0}
    n, h_full, w_full = masks_full.shape
    w2 = min(int(cfg.depth_render_width), w_full)
    h2 = max(int(round(h_full * w2 / w_full)), 8)
    K2 = np.diag([w2 / w_full, h2 / h_full, 1.0]) @ K_full
    masks2 = np.stack([cv2.resize(m.astype(np.uint8), (w2, h2), interpolation=cv2.INTER_NEAREST) > 0
                       for m in masks_full])
    depth2 = np.zeros((n, h2, w2), np.float32)
    opacity2, spread2 = np.zeros_like(depth2), np.zeros_like(depth2)
    step = max(1, 8 * (80 * 45) // (w2 * h2))  # about as many rays a batch as the rounds' renders
    for i0 in range(0, n, step):
        sl = slice(i0, min(i0 + step, n))
        _, depth2[sl], opacity2[sl], spread2[sl] = render_many(K2, poses[sl], w2, h2, gains[sl])
    if not np.all(np.isfinite(depth2)):
        raise VictError("NeRF depth is NaN in the final render; training diverged: lower NerfConfig.lr")
    # full_size brings a map of any size to the frames' (nearest neighbour; one already at their size stays).
    valid = full_size(_kept(depth2, opacity2, spread2, masks2, cfg).astype(np.uint8)) > 0
    entry["final_render_seconds"] = round(time.perf_counter() - t0, 2)
    return (w2, h2), {"depth": full_size(depth2), "spread": full_size(spread2), "opacity": full_size(opacity2),
                      "valid": valid}


def _held_out(n: int, every: int) -> np.ndarray:
    """bool [n]: every ``every``-th frame (the last of each group) is held out of training; none when ``every`` <= 1."""
    return np.array([(i % every) == every - 1 for i in range(n)]) if every > 1 else np.zeros(n, bool)


def _vignetting(batch, box, device):
    """The :class:`~vict.recon.nerf.Vignetting` of the training rays (its s = 1 at the widest of them)."""
    from vict.recon import nerf as N

    cos_max = float((batch.z_per_t.min() * box.scale).clamp(max=1.0))
    return N.Vignetting(box.scale, max(1.0 - cos_max ** 2, 1e-6), device=device)


def _cameras_of_depth_maps(cameras: dict, names: list[str], poses: np.ndarray, *, refined: bool) -> dict:
    """cameras.json (as read) with every frame's pose replaced by the one its depth map was rendered from."""
    by_name = {name: P for name, P in zip(names, poses)}
    for fr in cameras["frames"]:
        fr["cam_from_world"] = np.asarray(by_name[str(fr["name"])]).tolist()
    cameras["pose_refinement"] = "nerf" if refined else None
    return cameras


def _vignetting_summary(vignetting) -> dict:
    """The learned radial gain: its coefficients and the gain at a quarter, half and all of the widest angle."""
    s_max = vignetting.sin2_max
    return {"coefficients": [round(float(c), 5) for c in vignetting.coef.detach().cpu().numpy()],
            "widest_angle_deg": round(math.degrees(math.asin(math.sqrt(min(s_max, 1.0)))), 2),
            "gain_at_fraction_of_widest_sin2": {str(f): round(float(vignetting.profile(np.array([f * s_max]))[0]), 4)
                                               for f in (0.25, 0.5, 1.0)}}


def _kept(depth: np.ndarray, opacity: np.ndarray, spread: np.ndarray, masks: np.ndarray, cfg: NerfConfig
          ) -> np.ndarray:
    """Pixels whose depth fusion keeps: inside the field stop, opaque, and with a narrow weight spread."""
    return np.isfinite(depth) & (opacity > 0.5) & (spread < cfg.max_depth_spread) & masks


def _pose_summary(before: np.ndarray, after: np.ndarray, depth: np.ndarray, masks: np.ndarray) -> dict:
    """How far the refinement moved the cameras: rotation (degrees) and centre (world units and
    fraction of the median depth), median and max over the frames."""
    from vict.geometry import camera_centres, rotation_angle_deg

    rot = rotation_angle_deg(after[:, :3, :3] @ np.transpose(before[:, :3, :3], (0, 2, 1)))
    move = np.linalg.norm(camera_centres(after) - camera_centres(before), axis=1)
    med_depth = float(np.median(depth[masks & np.isfinite(depth)])) if (masks & np.isfinite(depth)).any() else 1.0
    return {"rotation_deg_median": round(float(np.median(rot)), 4), "rotation_deg_max": round(float(rot.max()), 4),
            "centre_median": float(np.median(move)), "centre_max": float(move.max()),
            "centre_median_of_depth": round(float(np.median(move)) / med_depth, 5)}


def _render_inputs(images_full: np.ndarray, masks_full: np.ndarray, K_full: np.ndarray, cfg: NerfConfig
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """Images, masks and K at the render size (``render_width``, or ``image_scale``), and (w, h)."""
    import cv2

    h_full, w_full = images_full.shape[1:3]
    scale = cfg.image_scale if cfg.render_width is None else min(1.0, cfg.render_width / w_full)
    w, h = max(int(round(w_full * scale)), 8), max(int(round(h_full * scale)), 8)
    # Pixel coordinates (corner at 0, centres at u + 0.5) scale with the image: K' = diag(sx, sy, 1) K.
    K = np.diag([w / w_full, h / h_full, 1.0]) @ K_full
    if (w, h) == (w_full, h_full):
        return images_full, masks_full, K, (w, h)
    images = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in images_full])
    masks = np.stack([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
                      for m in masks_full])
    return images, masks, K, (w, h)


def _ray_batch(observations, images: np.ndarray, masks: np.ndarray, K: np.ndarray, poses: np.ndarray, box, near: float,
               train: np.ndarray, cfg: NerfConfig, full_size: tuple[int, int], device):
    """The training views' rays, colours, masks and sparse SfM depth as one batch; the sparse depth's summary."""
    import torch

    from vict.recon import nerf as N

    h, w = images.shape[1:3]
    rays_np = [N.pixel_rays(K, poses[i], box, w, h, near=near) for i in train]

    def tensor(key):
        return torch.as_tensor(np.concatenate([r[key] for r in rays_np])).to(device)

    batch = N.RayBatch(origins=tensor("origins"), dirs=tensor("dirs"), near=tensor("near"), far=tensor("far"),
                       z_per_t=tensor("z_per_t"),
                       rgb=torch.as_tensor(images[train].reshape(-1, 3)).to(device),
                       mask=torch.as_tensor(masks[train].reshape(-1)).to(device),
                       frame=torch.as_tensor(np.repeat(train, h * w)).to(device))
    sparse_info = {"frames_with_points": 0, "pixels": 0}
    if observations is not None and cfg.lambda_sparse > 0 and cfg.sparse_rays == "exact":
        return _with_exact_sparse_rays(batch, observations, masks, K, poses, box, near, train, full_size), \
            {"frames_with_points": int(sum(len(observations[i]) > 0 for i in train)),
             "rays": int(torch.isfinite(batch.sparse_depth).sum()) if batch.sparse_depth is not None else 0}
    if observations is not None and cfg.lambda_sparse > 0:
        sparse = sparse_depth_maps(observations, w, h, *full_size)
        sparse[~masks] = np.nan
        batch.sparse_depth = torch.as_tensor(sparse[train].reshape(-1)).to(device)
        sparse_info = {"frames_with_points": int(sum(len(o) > 0 for o in observations)),
                       "pixels": int(np.isfinite(sparse[train]).sum()),
                       "pixel_fraction": round(float(np.isfinite(sparse[train]).mean()), 4)}
    return batch, sparse_info


def _with_exact_sparse_rays(batch, observations, masks: np.ndarray, K: np.ndarray, poses: np.ndarray, box,
                            near: float, train: np.ndarray, full_size: tuple[int, int]):
    """``batch`` with one more ray per sparse observation of a training view, cast through the observation's own
    (sub-pixel) position, carrying its depth and no colour (a working pixel's centre ray can miss the
    surface the point lies on by up to half a working pixel, several frame pixels, which at an occluding
    contour is the far side)."""
    import torch

    from vict.recon import nerf as N

    h, w = masks.shape[1:3]
    sx, sy = w / full_size[0], h / full_size[1]
    K_inv = np.linalg.inv(K)
    cols = {k: [] for k in ("origins", "dirs", "near", "far", "z_per_t", "sparse", "frame")}
    for i in train:
        ob = observations[i]
        if ob is None or not len(ob):
            continue
        u, v = ob[:, 0] * sx, ob[:, 1] * sy
        col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        ok = (col >= 0) & (col < w) & (row >= 0) & (row < h) & np.isfinite(ob[:, 2]) & (ob[:, 2] > 0)
        ok[ok] &= masks[i][row[ok], col[ok]]
        if not ok.any():
            continue
        rays_cam = (K_inv @ np.stack([u[ok], v[ok], np.ones(int(ok.sum()))])).T
        r = N.camera_rays(rays_cam, poses[i], box, near=near)
        for k in ("origins", "dirs", "near", "far", "z_per_t"):
            cols[k].append(r[k])
        cols["sparse"].append(ob[ok, 2].astype(np.float32))
        cols["frame"].append(np.full(int(ok.sum()), i, np.int64))
    n_pix = batch.origins.shape[0]
    if not cols["dirs"]:
        return batch
    dev = batch.origins.device
    extra = {k: torch.as_tensor(np.concatenate(v)).to(dev) for k, v in cols.items()}
    m = extra["dirs"].shape[0]
    batch.origins = torch.cat([batch.origins, extra["origins"]])
    batch.dirs = torch.cat([batch.dirs, extra["dirs"]])
    batch.near = torch.cat([batch.near, extra["near"]])
    batch.far = torch.cat([batch.far, extra["far"]])
    batch.z_per_t = torch.cat([batch.z_per_t, extra["z_per_t"]])
    batch.rgb = torch.cat([batch.rgb, torch.zeros(m, 3, dtype=batch.rgb.dtype, device=dev)])
    batch.mask = torch.cat([batch.mask, torch.zeros(m, dtype=batch.mask.dtype, device=dev)])
    batch.frame = torch.cat([batch.frame, extra["frame"]])
    batch.sparse_depth = torch.cat([torch.full((n_pix,), float("nan"), device=dev), extra["sparse"]])
    return batch


def _virtual_stereo(render_many, images: np.ndarray, masks: np.ndarray, K: np.ndarray, K_small: np.ndarray,
                    small_size: tuple[int, int], poses: np.ndarray, depth: np.ndarray, train: np.ndarray,
                    stereo_views: np.ndarray, cfg: NerfConfig, rnd: int, gains: np.ndarray
                    ) -> tuple[np.ndarray, float, list[float]]:
    """One round's virtual-stereo depth of ``stereo_views`` (NaN elsewhere), its baseline and angles;
    a view's virtual neighbours are rendered at its exposure ``gains[i]``."""
    import cv2

    from vict.recon.stereo import best_baseline_angle, stereo_depth_rotated, virtual_camera

    n, h, w = depth.shape
    sw, sh = small_size
    med = float(np.median(depth[train][masks[train]]))
    baseline = cfg.baseline_fraction * med * cfg.baseline_growth ** rnd
    stereo = np.full((n, h, w), np.nan, np.float32)
    # Search disparities up to 1.5x that of the nearest surfaces (2nd percentile depth).
    d_max = 1.5 * K[0, 0] * baseline / max(float(np.percentile(depth[train][masks[train]], 2)), 1e-12)
    n_disp = int(min(max(16 * math.ceil(d_max / 16), 16), 256))
    angles = np.arange(cfg.angles) * (2.0 * math.pi / cfg.angles)
    thetas = []
    for i in stereo_views:
        small = cv2.resize(images[i], (sw, sh), interpolation=cv2.INTER_AREA)
        theta = best_baseline_angle(
            lambda th, i=i: render_many(K_small, [virtual_camera(poses[i], baseline, a) for a in th],
                                        sw, sh, [gains[i]] * len(th))[0], small, angles, refine_iters=1)
        novel = render_many(K, [virtual_camera(poses[i], baseline, theta)], w, h, [gains[i]])[0][0]
        stereo[i] = stereo_depth_rotated(images[i], novel, K, baseline, theta, mask=masks[i],
                                         num_disparities=n_disp)
        far_off = np.abs(stereo[i] - depth[i]) > cfg.stereo_max_rel_diff * depth[i]
        stereo[i][far_off] = np.nan
        thetas.append(theta)
    return stereo, baseline, thetas


def _tip_light(observations, points, poses: np.ndarray, box, cfg: NerfConfig):
    """The :class:`~vict.recon.nerf.TipLight` of ``cfg.light_falloff`` in cube units, or None when off.

    Its reference distance is the median depth of the sparse observations (else of the scene's
    points in front of the cameras, else a quarter of the scene cube); distances under a tenth of
    it count as a tenth, so the factor stays finite.
    """
    from vict.recon import nerf as N

    if cfg.light_falloff <= 0:
        return None
    if observations is not None:
        z = np.concatenate([o[:, 2] for o in observations])
    elif points is not None:
        z = (np.asarray(points, float) @ poses[:, 2, :3].T + poses[:, 2, 3]).ravel()
        z = z[z > 0]
    else:
        z = np.empty(0)
    t_ref = float(np.median(z)) * box.scale if len(z) else 0.25
    return N.TipLight(power=cfg.light_falloff, t_ref=t_ref, t_min=0.1 * t_ref)


def _field_and_grid(batch, cfg: NerfConfig, device):
    """The NeRF field (compiled when asked) and its occupancy grid over the cells training rays cross."""
    import torch

    from vict.recon import nerf as N

    field = N.NerfField(encoding=cfg.encoding, levels=cfg.levels, log2_table_size=cfg.log2_table_size,
                        features=cfg.features, max_resolution=cfg.max_resolution, hidden=cfg.hidden,
                        layers=cfg.layers, sh_degree=cfg.sh_degree).to(device)
    model = torch.compile(field) if cfg.compile else field
    # Cells no training ray crosses stay empty; a sparse subset of rays, dilated, finds them.
    sub = torch.arange(0, batch.origins.shape[0], max(1, batch.origins.shape[0] // 60000), device=device)
    visible = N.visible_cells(batch.origins[sub], batch.dirs[sub], batch.near[sub], batch.far[sub],
                              resolution=cfg.occupancy_resolution)
    occ = N.OccupancyGrid(resolution=cfg.occupancy_resolution, device=device, visible=visible)
    return model, occ


def _write_stage(out_dir, names: list[str], maps: dict[str, np.ndarray], report: dict, cameras: dict) -> None:
    """depth.npz (depth NaN where not valid), cameras.json (the cameras the depth maps belong to),
    qc.json and qc.png into ``out_dir``, atomically."""
    with atomic_dir(out_dir) as tmp:
        (tmp / "cameras.json").write_text(json.dumps(cameras))
        np.savez_compressed(tmp / "depth.npz", names=np.array(names),
                            depth=np.where(maps["valid"], maps["depth"], np.nan), depth_nerf=maps["depth_nerf"],
                            valid=maps["valid"], depth_stereo=maps["depth_stereo"], spread=maps["spread"],
                            opacity=maps["opacity"])
        (tmp / "qc.json").write_text(json.dumps(report, indent=2))
        _plot_qc(report["rounds"], tmp / "qc.png")


def _rel_err(depth: np.ndarray, truth: np.ndarray) -> float | None:
    ok = np.isfinite(depth) & np.isfinite(truth) & (truth > 0)
    return round(float(np.median(np.abs(depth[ok] - truth[ok]) / truth[ok])), 5) if ok.any() else None


def _plot_qc(rounds: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = [e["round"] for e in rounds]
    fig, ax = plt.subplots(1, 2, figsize=(6, 2.4))
    ax[0].plot(r, [e["heldout_psnr_db"] or np.nan for e in rounds], "o-", label="held-out")
    ax[0].plot(r, [e["train_psnr_db"] for e in rounds], "s--", label="training")
    ax[0].set(xlabel="round", ylabel="PSNR (dB)")
    ax[0].legend(fontsize=7)
    ax[1].plot(r, [e.get("median_rel_depth_change", np.nan) for e in rounds], "o-")
    ax[1].set(xlabel="round", ylabel="median rel. depth change")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
