"""Benchmark: the NeRF stage on a synthetic tube cavity with true poses and depth (160x120).

Reports iterations/s, held-out PSNR, time to 28 dB, NeRF-only and virtual-stereo-refined median
absolute depth error (mm) against truth, wall time per round, and the same model with NeRF's
frequency encoding instead of the hash grid trained for the same wall time (the baseline).
Set VICT_BENCH_NERF_SCALE (default 1.0) to scale iterations for a quicker run.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import peak_rss_mb, row, timer, write  # noqa: E402

from vict.fsutil import atomic_dir  # noqa: E402
from vict.recon.nerf_stage import NerfConfig, run_nerf_stage  # noqa: E402


def make_scene(root: Path, *, n_frames: int = 48, width: int = 160, height: int = 120) -> np.ndarray:
    """Render the tube cavity; write root/frames/images, root/sfm/cameras.json (true poses, mm).

    cameras.json carries sparse "points" from the true depth, as an SfM point cloud would.
    Returns the true z-depth [N, H, W] (NaN where a ray hits nothing).
    """
    import cv2

    from vict.simulate.endoscopy import render_video, tube_cavity

    scene = tube_cavity(spacing_mm=0.5, seed=0)
    video = render_video(scene.air_fraction, scene.origin_lps, scene.spacing_mm, scene.waypoints_lps,
                         scene.targets_lps, width=width, height=height, n_frames=n_frames, seed=1)
    depth = np.where(np.isfinite(video.depth), video.depth, np.nan).astype(np.float32)
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    Kinv = np.linalg.inv(video.K)
    pts = []
    for i in range(n_frames):
        sel = rng.choice(width * height, 200, replace=False)
        z = depth[i].reshape(-1)[sel]
        ok = np.isfinite(z)
        cam = (np.stack([u.reshape(-1)[sel], v.reshape(-1)[sel], np.ones(len(sel))], 1) @ Kinv.T) * z[:, None]
        R, t = video.cam_from_world[i, :3, :3], video.cam_from_world[i, :3, 3]
        pts.append(((cam - t) @ R)[ok])
    frames = []
    with atomic_dir(root / "frames") as tmp:
        (tmp / "images").mkdir()
        for i, img in enumerate(video.frames):
            name = f"frame_{i:04d}"
            cv2.imwrite(str(tmp / "images" / f"{name}.png"), img[:, :, ::-1])
            frames.append({"name": name, "cam_from_world": video.cam_from_world[i].tolist()})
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
    scale = float(os.environ.get("VICT_BENCH_NERF_SCALE", "1.0"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        truth = make_scene(root, n_frames=int(os.environ.get("VICT_BENCH_NERF_FRAMES", "16")))
        # On 2 shared CPU cores a 160x120 render costs seconds per view, so the CPU run is cut
        # down (fewer samples and iterations, 2 rounds); on a GPU run it with NerfConfig's defaults.
        cfg = NerfConfig(device="auto", samples=24, iterations=300, iterations_refine=100, max_rounds=2,
                         holdout_every=4)
        cfg = replace(cfg, iterations=int(cfg.iterations * scale), iterations_refine=int(cfg.iterations_refine * scale))
        with timer() as t:
            rep = run_nerf_stage(root / "frames", root / "sfm", root / "out", config=cfg, truth_depth=truth)
        out = np.load(root / "out" / "depth.npz")
        held = np.array([(i % cfg.holdout_every) == cfg.holdout_every - 1 for i in range(len(truth))])
        train_m = np.broadcast_to(~held[:, None, None], truth.shape)
        err_nerf = _abs_err_mm(out["depth_nerf"], truth)
        err_final = _abs_err_mm(out["depth"], truth)
        err_stereo = _abs_err_mm(out["depth_stereo"], truth, train_m)
        r0 = rep["rounds"][0]
        it_s = r0["iterations"] / r0["train_seconds"]
        rows += [
            row("nerf: iterations/s (round 0, hash grid)", round(it_s, 2), "it/s",
                note=f"{cfg.batch_rays} rays x {cfg.samples} samples, eager, 2 shared cores"),
            row("nerf: held-out PSNR after round 0", r0["heldout_psnr_db"], "dB", target=28.0,
                note=f"{r0['iterations']} iterations, {r0['train_seconds']} s"),
            row("nerf: held-out PSNR final", rep["rounds"][-1]["heldout_psnr_db"], "dB", target=28.0),
            row("nerf: median |depth error|, NeRF only (round 0)", round(err_nerf, 4), "mm",
                note=f"median true depth {np.nanmedian(truth):.2f} mm"),
            row("nerf: median |depth error|, after virtual-stereo rounds", round(err_final, 4), "mm",
                baseline=round(err_nerf, 4), note="baseline = NeRF only; ratio > 1 means refinement helps"),
            row("nerf: median |depth error|, last stereo maps (training views)", round(err_stereo, 4), "mm",
                note=f"valid fraction {float(np.isfinite(out['depth_stereo'][~held]).mean()):.3f}"),
            row("nerf: stage wall time", round(t(), 1), "s", note=f"{len(rep['rounds'])} rounds"),
        ]
        for e in rep["rounds"]:
            rows.append(row(f"nerf: round {e['round']} wall", e["seconds"], "s",
                            note=f"train {e['train_seconds']} s, stereo {e.get('stereo_seconds', 0)} s, "
                                 f"depth change {e.get('median_rel_depth_change')}, baseline {e.get('baseline')}"))
        # Baseline: frequency encoding, wider MLP, same wall time as round 0's training.
        base_cfg = replace(cfg, encoding="frequency", hidden=64, max_rounds=1)
        rep_b = _run_for(root, base_cfg, r0["train_seconds"], truth)
        b0 = rep_b["rounds"][0]
        out_b = np.load(root / "out_pe" / "depth.npz")
        rows += [
            row("nerf baseline (frequency encoding, 64-wide): held-out PSNR, same train time", b0["heldout_psnr_db"],
                "dB", note=f"{b0['iterations']} iterations in {b0['train_seconds']} s"),
            row("nerf: held-out PSNR gain of hash grid over baseline", round(r0["heldout_psnr_db"] - b0["heldout_psnr_db"], 2),
                "dB"),
            row("nerf baseline: median |depth error|", round(_abs_err_mm(out_b["depth_nerf"], truth), 4), "mm",
                baseline=None),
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
