"""Benchmark: NeRF depth on the realistic synthetic video (the study's default look), true poses.

The study's default look (round field stop, auto-exposure, tip-light falloff, motion blur, noise;
``vict.simulate.endoscopy``, 960x540, 80 frames of make_phantom(1), interval "maxillary", side L)
goes through the frames stage (640x360, field-stop and specular masks, as the study works it);
cameras.json carries the renderer's poses (mm) and per frame 200 sparse observations from the
true depth with 1% relative noise (about COLMAP's points against truth on synth01), so the NeRF's
errors are its own, not the SfM's. The NeRF runs twice: with the stage's defaults and with the
static-radiance model of before (no tip light, no per-frame exposure, no opacity term, stereo depth
and rays ungated), the latter also scored with the spread gate alone. Reported over the pixels the stage marks valid (those fusion uses): median, 90th
percentile and median signed z-depth error (mm, negative = seen too close), the same for the
NeRF-only round 0, held-out PSNR, rounds and the stage's wall time.

Usage: ``python bench/bench_nerf_realistic.py [--work DIR]``; with ``--work`` the rendered scene is
kept in DIR and reused, and so is a NeRF output there whose settings are the same.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import row, true_sparse_views, write  # noqa: E402

# The stage's settings before the tip light, exposure, opacity term, stereo gate and spread gate.
STATIC = {"light_falloff": 0.0, "exposure": False, "lambda_opaque": 0.0, "stereo_max_rel_diff": float("inf"),
          "max_depth_spread": float("inf")}


def make_scene(root: Path, *, seed: int = 1, stage: str = "maxillary", side: str = "L") -> np.ndarray:
    """Render the realistic video, run the frames stage, write root/sfm/cameras.json; truth z-depth [N, H, W] mm."""
    import cv2

    from vict.recon.frames import extract_frames
    from vict.simulate.endoscopy import render_video
    from vict.simulate.phantom import make_phantom

    if (root / "truth.npz").is_file():
        return np.load(root / "truth.npz")["depth"]
    ph = make_phantom(seed, spacing_mm=0.5)
    video = render_video(ph.air_fraction(stage), ph.origin_lps, ph.spacing_mm, ph.scope_waypoints(stage, side),
                         ph.view_targets(stage, side), width=960, height=540, n_frames=80, clearance_mm=2.0,
                         seed=seed * 100, texture_seed=seed)
    src = root / "src"
    src.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(video.frames):
        cv2.imwrite(str(src / f"frame_{i:05d}.png"), img[:, :, ::-1])
    fr = extract_frames(src, root / "frames")
    w, h = fr["width"], fr["height"]
    K = np.diag([w / 960, h / 540, 1.0]) @ video.K
    depth_src = np.where(np.isfinite(video.depth), video.depth, np.nan).astype(np.float32)
    kept = [(Path(e["name"]).stem, e["source_index"]) for e in fr["frames"] if e["kept"]]
    truth = np.stack([cv2.resize(depth_src[j], (w, h), interpolation=cv2.INTER_NEAREST) for _, j in kept])
    masks = np.stack([cv2.imread(str(root / "frames" / "masks" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 127
                      for name, _ in kept])
    frames, pts = true_sparse_views([name for name, _ in kept], truth, masks,
                                    [video.cam_from_world[j] for _, j in kept], K)
    (root / "sfm").mkdir(exist_ok=True)
    (root / "sfm" / "cameras.json").write_text(json.dumps(
        {"width": w, "height": h, "K": K.tolist(), "units": "mm", "frames": frames,
         "points": pts.round(4).tolist()}))
    np.savez_compressed(root / "truth.npz", depth=truth)
    return truth


def depth_errors(depth: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> dict:
    """Median, p90 and median signed z-depth error (mm) over ``valid`` pixels with a finite truth."""
    ok = valid & np.isfinite(truth) & np.isfinite(depth)
    err = depth[ok] - truth[ok]
    return {"median": float(np.median(np.abs(err))), "p90": float(np.percentile(np.abs(err), 90)),
            "signed": float(np.median(err)), "pixels": int(ok.sum())}


def run_case(root: Path, tag: str, cfg, truth: np.ndarray, gate_spread: float) -> dict:
    from vict.recon.nerf_stage import run_nerf_stage

    out_dir = root / f"out_{tag}"
    qc = out_dir / "qc.json"
    if qc.is_file() and json.loads(qc.read_text())["settings"] == json.loads(json.dumps(asdict(cfg))):
        rep = json.loads(qc.read_text())  # the same settings ran here before (deterministic on the CPU)
        wall = rep["seconds"]
    else:
        t0 = time.perf_counter()
        rep = run_nerf_stage(root / "frames", root / "sfm", out_dir, config=cfg, truth_depth=truth)
        wall = time.perf_counter() - t0
    out = np.load(out_dir / "depth.npz")
    gated = out["valid"] & (out["spread"] < gate_spread)
    return {"final": depth_errors(out["depth"], truth, out["valid"]),
            "final_gated": depth_errors(out["depth"], truth, gated), "gated_fraction": float(gated.mean()),
            "nerf_only": depth_errors(out["depth_nerf"], truth, out["valid"]),
            "valid_fraction": float(out["valid"].mean()), "psnr": rep["rounds"][-1]["heldout_psnr_db"],
            "rounds": len(rep["rounds"]), "change": rep["rounds"][-1].get("median_rel_depth_change"),
            "seconds": wall}


def main() -> None:
    import torch

    from vict.recon.nerf_stage import NerfConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=None, help="keep the rendered scene here and reuse it")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="vict-bench-nerf-realistic-") as scratch:
        root = Path(args.work or scratch)
        root.mkdir(parents=True, exist_ok=True)
        truth = make_scene(root)
        gate = NerfConfig().max_depth_spread
        new = run_case(root, "default", NerfConfig(), truth, gate)
        old = run_case(root, "static", replace(NerfConfig(), **STATIC), truth, gate)
    rows = []
    for key, label in (("final", "final"), ("nerf_only", "NeRF only (round 0)")):
        for stat, unit in (("median", "mm"), ("p90", "mm"), ("signed", "mm")):
            rows.append(row(f"realistic: {stat} depth error, {label}", round(new[key][stat], 3), unit,
                            baseline=round(old[key][stat], 3) if stat != "signed" else None,
                            note=f"static radiance: {old[key][stat]:.3f} mm" + (
                                "; negative = too close" if stat == "signed" else "")))
    g = old["final_gated"]
    rows.append(row("realistic: static radiance with the spread gate alone, final median / p90 / signed",
                    round(g["median"], 3), "mm", note=f"p90 {g['p90']:.3f} mm, signed {g['signed']:.3f} mm over "
                                                      f"{old['gated_fraction']:.3f} of the pixels (the colour model's "
                                                      "share of the change)"))
    rows += [
        row("realistic: valid depth fraction (fused pixels)", round(new["valid_fraction"], 3), "",
            note=f"static radiance: {old['valid_fraction']:.3f}"),
        row("realistic: held-out PSNR, final", new["psnr"], "dB", note=f"static radiance: {old['psnr']} dB"),
        row("realistic: rounds", new["rounds"], "", note=f"last median rel. change {new['change']}; static radiance "
                                                         f"{old['rounds']} rounds, {old['change']}"),
        row("realistic: NeRF stage wall time", round(new["seconds"], 1), "s", target=300,
            note=f"static radiance {old['seconds']:.0f} s; 80 frames, trained at 80x45, 1 thread"),
    ]
    write("nerf_realistic", rows)


if __name__ == "__main__":
    main()
