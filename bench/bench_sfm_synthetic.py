"""Benchmark: is the rendered endoscopic video good enough for structure from motion?

Renders a default-preset video (its size and look, 80 frames) of the synthetic phantom (stage
``complete``, side ``L``, 0.5 mm; the package's tube cavity if the phantom cannot be made),
writes the frames as PNG, runs :func:`vict.recon.sfm.run_sfm` with the true intrinsics and
compares the recovered camera centres with the truth after a similarity alignment.

Targets: at least 95 % of the frames registered; camera-centre RMS error under 1 % of the
path length. Also reported: mean SIFT keypoints per frame, mean reprojection error, wall
times of rendering and SfM.

Usage: ``python bench/bench_sfm_synthetic.py [--seed N] [--no-intrinsics]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import row, timer, write  # noqa: E402

from vict.geometry import camera_centres, similarity_align  # noqa: E402
from vict.simulate.endoscopy import render_video, tube_cavity  # noqa: E402
from vict.simulate.presets import get_preset  # noqa: E402


def scene(seed: int):
    """(air_fraction, origin, spacing, waypoints, targets, description) of the benchmark's scene."""
    preset = get_preset("default")
    try:
        from vict.simulate.phantom import make_phantom

        ph = make_phantom(seed, spacing_mm=preset.spacing_mm)
        return (ph.air_fraction("complete"), ph.origin_lps, ph.spacing_mm, ph.scope_waypoints("complete", "L"),
                ph.view_targets("complete", "L"), f"phantom seed {seed}, complete L")
    except Exception as exc:  # the phantom is optional here: fall back to the built-in cavity
        print(f"phantom unavailable ({exc!r}); using the tube cavity", file=sys.stderr)
        tube = tube_cavity(spacing_mm=preset.spacing_mm, seed=seed)
        return (tube.air_fraction, tube.origin_lps, tube.spacing_mm, tube.waypoints_lps, tube.targets_lps,
                f"tube cavity seed {seed}")


def main() -> None:
    import cv2

    from vict.recon.sfm import run_sfm

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-intrinsics", action="store_true", help="let COLMAP estimate the camera")
    args = parser.parse_args()
    preset = get_preset("default")
    air, origin, spacing, waypoints, targets, what = scene(args.seed)

    with timer() as t_render:
        video = render_video(air, origin, spacing, waypoints, targets, width=preset.video_width,
                             height=preset.video_height, n_frames=preset.n_frames, fov_deg=preset.fov_deg,
                             clearance_mm=preset.scope_diameter_mm / 2, seed=args.seed, texture_seed=args.seed)
    K = video.K
    intrinsics = None if args.no_intrinsics else {
        "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": preset.video_width,
        "height": preset.video_height, "dist": [0.0, 0.0, 0.0, 0.0]}
    with tempfile.TemporaryDirectory() as tmp:
        frames_dir = Path(tmp) / "frames"
        frames_dir.mkdir()
        for i, frame in enumerate(video.frames):
            cv2.imwrite(str(frames_dir / f"frame_{i:04d}.png"), frame[:, :, ::-1])
        with timer() as t_sfm:
            report = run_sfm(frames_dir, Path(tmp) / "sfm", intrinsics=intrinsics)
        import json

        cameras = json.loads((Path(tmp) / "sfm" / "cameras.json").read_text())

    index = [int(f["name"][6:10]) for f in cameras["frames"]]
    est = camera_centres(np.array([f["cam_from_world"] for f in cameras["frames"]]))
    true_all = camera_centres(video.cam_from_world)
    path_mm = float(np.linalg.norm(np.diff(true_all, axis=0), axis=1).sum())
    _, _, _, residuals = similarity_align(est, true_all[index])
    rms_pct = 100.0 * float(np.sqrt(np.mean(residuals ** 2))) / path_mm
    max_pct = 100.0 * float(residuals.max()) / path_mm
    cam = "true intrinsics (PINHOLE, fixed)" if intrinsics else "intrinsics estimated (SIMPLE_RADIAL)"
    note = f"{what}; {preset.video_width}x{preset.video_height}, {preset.n_frames} frames; {cam}"
    rows = [
        row("registered frames", report["registered"], f"of {report['total']}",
            target=round(0.95 * report["total"], 1), note=note),
        row("registered fraction", round(report["fraction"], 3), "", target=0.95),
        row("camera-centre RMS error / path length", round(rms_pct, 3), "%", target=1.0,
            note=f"after similarity alignment; path {path_mm:.1f} mm; max {max_pct:.3f} %"),
        row("mean SIFT keypoints per frame", round(report["mean_keypoints_per_frame"], 1), ""),
        row("mean reprojection error", round(report["mean_reprojection_error_px"], 3), "px"),
        row("sparse points", report["points3D"], ""),
        row("render wall", round(t_render(), 2), "s", target=5.0, note="one video, default size"),
        row("SfM wall", round(t_sfm(), 2), "s", note="SIFT + sequential matching + incremental mapping, 2 threads"),
    ]
    write("sfm_synthetic", rows)


if __name__ == "__main__":
    main()
