"""Benchmark: the NeRF stage on a synthetic specimen's video with true poses and depth.

The default study's size (make_phantom(1), 0.5 mm, 320x240, 80 frames, interval "maxillary",
side L) with the ``default`` preset, and the test specimen's size (make_phantom(7), 1 mm,
240x180, 40 frames) with the ``tiny`` preset. Poses are the renderer's (mm), and cameras.json
carries sparse points from the true depth, as the SfM's sparse model would, so depth errors are
in mm; each frame also lists its 200 points' pixels and depth as "observations" (the sparse depth the
SfM's model gives the stage), with 1% relative noise, about what COLMAP's points showed against truth
on synth01 (median 0.85%). Reports iterations/s, held-out PSNR and wall time per round, time to 28 dB (if reached),
NeRF-only (round 0) and final median absolute depth error (mm) against truth, total wall time,
and the same model with NeRF's frequency encoding instead of the hash grid trained for the same
wall time (the baseline).
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import peak_rss_mb, row, timer, write  # noqa: E402

from vict.fsutil import atomic_dir  # noqa: E402
from vict.recon.nerf_stage import NerfConfig, preset, run_nerf_stage  # noqa: E402


def make_scene(root: Path, *, seed: int, spacing_mm: float, width: int, height: int, n_frames: int,
               stage: str = "maxillary", side: str = "L") -> np.ndarray:
    """Render one specimen video as vict.simulate.specimen does; write root/frames/images and
    root/sfm/cameras.json (true poses, mm, 200 sparse points a frame from the true depth).

    Returns the true z-depth [N, H, W] in mm (NaN where a ray hits nothing).
    """
    import cv2

    from vict.simulate.endoscopy import render_video
    from vict.simulate.phantom import make_phantom

    ph = make_phantom(seed, spacing_mm=spacing_mm)
    video = render_video(ph.air_fraction(stage), ph.origin_lps, ph.spacing_mm, ph.scope_waypoints(stage, side),
                         ph.view_targets(stage, side), width=width, height=height, n_frames=n_frames,
                         fov_deg=90.0, look="textured", clearance_mm=2.0, seed=seed * 100, texture_seed=seed)
    depth = np.where(np.isfinite(video.depth), video.depth, np.nan).astype(np.float32)
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    Kinv = np.linalg.inv(video.K)
    pts, frames, observations = [], [], []
    for i in range(n_frames):
        sel = rng.choice(width * height, 200, replace=False)
        z = depth[i].reshape(-1)[sel]
        ok = np.isfinite(z)
        cam = (np.stack([u.reshape(-1)[sel], v.reshape(-1)[sel], np.ones(len(sel))], 1) @ Kinv.T) * z[:, None]
        R, t = video.cam_from_world[i, :3, :3], video.cam_from_world[i, :3, 3]
        pts.append(((cam - t) @ R)[ok])
        z_obs = z[ok] * (1.0 + 0.01 * rng.standard_normal(int(ok.sum())))
        observations.append(np.column_stack([u.reshape(-1)[sel][ok], v.reshape(-1)[sel][ok], z_obs]).round(4))
    with atomic_dir(root / "frames") as tmp:
        (tmp / "images").mkdir()
        for i, img in enumerate(video.frames):
            name = f"frame_{i:05d}"
            cv2.imwrite(str(tmp / "images" / f"{name}.png"), img[:, :, ::-1])
            frames.append({"name": name, "cam_from_world": video.cam_from_world[i].tolist(),
                           "observations": observations[i].tolist()})
    with atomic_dir(root / "sfm") as tmp:
        (tmp / "cameras.json").write_text(json.dumps(
            {"width": width, "height": height, "K": video.K.tolist(), "units": "mm", "frames": frames,
             "points": np.concatenate(pts).round(4).tolist()}))
    return depth


def _abs_err_mm(depth: np.ndarray, truth: np.ndarray, names_idx: np.ndarray | None = None) -> float:
    ok = np.isfinite(depth) & np.isfinite(truth)
    if names_idx is not None:
        ok &= names_idx
    return float(np.median(np.abs(depth[ok] - truth[ok])))


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "default"
        truth = make_scene(root, seed=1, spacing_mm=0.5, width=320, height=240, n_frames=80)
        cfg = preset("default")
        with timer() as t:
            rep = run_nerf_stage(root / "frames", root / "sfm", root / "out", config=cfg, truth_depth=truth)
        out = np.load(root / "out" / "depth.npz")
        # Both on the final valid pixels (the ones fusion uses), so the two are comparable.
        err_nerf = _abs_err_mm(out["depth_nerf"], truth, out["valid"])
        err_final = _abs_err_mm(out["depth"], truth, out["valid"])
        err_stereo = _abs_err_mm(out["depth_stereo"], truth)
        r0 = rep["rounds"][0]
        it_s = r0["iterations"] / r0["train_seconds"]
        reached = [e for e in rep["rounds"] if (e["heldout_psnr_db"] or 0) >= 28.0]
        rows += [
            row("nerf default: stage wall time (320x240, 80 frames)", round(t(), 1), "s", target=300,
                note=f"{len(rep['rounds'])} rounds, renders and stereo included; trained at "
                     f"{rep['render_width']}x{rep['render_height']}"),
            row("nerf default: iterations/s (round 0, hash grid)", round(it_s, 2), "it/s",
                note=f"{cfg.batch_rays} rays x {cfg.samples} samples, {cfg.threads} thread(s)"),
            row("nerf default: held-out PSNR after round 0", r0["heldout_psnr_db"], "dB", target=28.0),
            row("nerf default: held-out PSNR final", rep["rounds"][-1]["heldout_psnr_db"], "dB", target=28.0),
            row("nerf default: time to 28 dB held-out", reached[0]["seconds"] if reached else None, "s",
                note="not reached" if not reached else ""),
            row("nerf default: median |depth error|, NeRF only (round 0)", round(err_nerf, 3), "mm",
                note=f"median true depth {np.nanmedian(truth):.2f} mm; median relative error per round: "
                     f"{[e['median_rel_depth_error_nerf'] for e in rep['rounds']]} (all pixels)"),
            row("nerf default: median |depth error|, final (stereo-refined)", round(err_final, 3), "mm",
                baseline=round(err_nerf, 3), note="baseline = NeRF only; ratio > 1 means refinement helps"),
            row("nerf default: median |depth error|, stereo maps", round(err_stereo, 3), "mm",
                note=f"valid fraction {float(np.isfinite(out['depth_stereo']).mean()):.3f}"),
        ]
        for e in rep["rounds"]:
            rows.append(row(f"nerf default: round {e['round']} wall", e["seconds"], "s",
                            note=f"train {e['train_seconds']} s, render {e['render_seconds']} s, stereo "
                                 f"{e.get('stereo_seconds', 0)} s, held-out PSNR {e['heldout_psnr_db']} dB, "
                                 f"occupied {e['occupied_fraction']}"))
        # Baseline: frequency encoding, same wall time as round 0's training, colour only.
        base_cfg = replace(cfg, encoding="frequency", hidden=64, max_rounds=1)
        rep_b = _run_for(root, base_cfg, r0["train_seconds"], truth)
        b0 = rep_b["rounds"][0]
        out_b = np.load(root / "out_pe" / "depth.npz")
        rows += [
            row("nerf baseline (frequency encoding, 64-wide): held-out PSNR, same train time",
                b0["heldout_psnr_db"], "dB", note=f"{b0['iterations']} iterations in {b0['train_seconds']} s"),
            row("nerf: held-out PSNR, hash grid minus baseline", round(r0["heldout_psnr_db"] - b0["heldout_psnr_db"], 2),
                "dB"),
            row("nerf: iterations/s, hash grid / baseline", round(it_s / (b0["iterations"] / b0["train_seconds"]), 2),
                "x"),
            row("nerf baseline: median |depth error|", round(_abs_err_mm(out_b["depth_nerf"], truth), 3), "mm"),
        ]
        root = Path(tmp) / "tiny"
        truth = make_scene(root, seed=7, spacing_mm=1.0, width=240, height=180, n_frames=40)
        with timer() as t:
            rep = run_nerf_stage(root / "frames", root / "sfm", root / "out", config=preset("tiny"),
                                 truth_depth=truth)
        out = np.load(root / "out" / "depth.npz")
        rows += [
            row("nerf tiny: stage wall time (240x180, 40 frames)", round(t(), 1), "s", target=60),
            row("nerf tiny: held-out PSNR final", rep["rounds"][-1]["heldout_psnr_db"], "dB"),
            row("nerf tiny: median |depth error|, final", round(_abs_err_mm(out["depth"], truth, out["valid"]), 3),
                "mm", baseline=round(_abs_err_mm(out["depth_nerf"], truth, out["valid"]), 3),
                note="baseline = NeRF only, same (valid) pixels"),
            row("nerf tiny: valid depth fraction", round(float(out["valid"].mean()), 3), ""),
        ]
    rows.append(row("peak RSS", round(peak_rss_mb()), "MB"))
    write("nerf", rows)


def _run_for(root: Path, cfg: NerfConfig, seconds: float, truth: np.ndarray) -> dict:
    """Run the baseline with as many iterations as fit in ``seconds`` (measured on a short probe)."""
    probe = replace(cfg, iterations=20)
    rep = run_nerf_stage(root / "frames", root / "sfm", root / "out_pe", config=probe, truth_depth=truth)
    per_it = rep["rounds"][0]["train_seconds"] / 20
    return run_nerf_stage(root / "frames", root / "sfm", root / "out_pe",
                          config=replace(cfg, iterations=max(20, int(seconds / per_it))), truth_depth=truth)


if __name__ == "__main__":
    main()
