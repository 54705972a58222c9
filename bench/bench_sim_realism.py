"""Benchmark: does the synthetic endoscopic video look as hard as real sinus endoscopy?

Real in-vivo frames (``shared/reference/endoscopy/jhu_sinus_seq01``, 960x540) and one
synthetic video per look (``realistic``, the default, and ``textured``, the old one) of the
default preset (phantom seed ``--seed``, stage ``complete``, side ``L``, written as the
specimen's H.264 mp4) go through the project's frames stage
(:func:`vict.recon.frames.extract_frames`) at working widths 320 and 640. On up to 40
evenly spaced kept frames of each, over the valid pixels:

- SIFT density: OpenCV SIFT keypoints (``cv2.SIFT_create()`` defaults, detected inside the
  frame's mask, as SfM sees them) per kilopixel of that mask;
- gray level mean and standard deviation, Sobel gradient magnitude (mean, median, 90th
  percentile) and the fraction of saturated pixels (gray >= 235: the real video clips at 240),
  over the field of view (the union of the frames' masks, which includes the specular
  highlights, eroded by 3 pixels so the stop's edge is no gradient);
- sensor noise: Immerkaer's estimate (:func:`vict.recon.frames.noise_sigma`) over each frame's mask, median
  over the frames;
- what the SfM's optical-flow tracker (:func:`vict.recon.tracks.track_features` with
  :class:`vict.recon.sfm.SfmConfig`'s settings) meets on the first ``TRACK_FRAMES`` consecutive kept frames: the
  fraction of a frame's tracks that continue into the next, the median motion of those in pixels a frame, and the
  mean track length in frames.

Target: SIFT density of the realistic look within 0.5-2x of the real frames' at both widths. The noise and
the tracking statistics have no target of the issue's; they say where the synthetic video is harder or easier
than the real one for the tracker that the SfM uses.
Writes ``bench/results/sim_realism.json`` (rows for the README table, all numbers under
``table``) and ``bench/results/sim_realism.md``.

``--videos results/specimens/*/video_*.mp4`` also measures the SIFT density of those videos (the study's own,
say) at both widths and gives the mean, median and range of their ratios to the real frames: one rendered
video is one draw of the anatomy and the path.

Usage: ``python bench/bench_sim_realism.py [--seed N] [--frames N] [--looks realistic,textured] [--videos MP4 ...]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import RESULTS, row, write  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "reference" / "endoscopy" / "jhu_sinus_seq01" / "frames"
WIDTHS = (320, 640)
N_SAMPLE = 40
TRACK_FRAMES = 60
METRICS = (("sift_per_kpx", "SIFT keypoints per valid kpx"), ("gray_mean", "gray mean"), ("gray_std", "gray std"),
           ("grad_mean", "Sobel magnitude mean"), ("grad_median", "Sobel magnitude median"),
           ("grad_p90", "Sobel magnitude p90"), ("saturated", "saturated fraction (gray >= 235)"),
           ("rim_to_centre", "gray at the rim (0.8-0.95 R) / centre (< 0.2 R)"),
           ("noise_sigma", "noise sigma (Immerkaer), gray levels"),
           ("track_survival", "tracks continuing one frame"), ("flow_median", "tracks' median motion, px a frame"),
           ("track_length", "mean track length, frames"))


def tracking_statistics(frames_dir: Path, report: dict, n_frames: int = TRACK_FRAMES) -> dict:
    """The SfM tracker's survival, motion and track length on the first ``n_frames`` consecutive kept frames."""
    import cv2

    from vict.recon.sfm import SfmConfig
    from vict.recon.tracks import track_features

    names = [r["name"] for r in report["frames"] if r["kept"]][:n_frames]
    grays = [cv2.imread(str(frames_dir / "images" / f"{n}.png"), cv2.IMREAD_GRAYSCALE) for n in names]
    masks = [cv2.imread(str(frames_dir / "masks" / f"{n}.png"), cv2.IMREAD_GRAYSCALE) > 0 for n in names]
    tracks = track_features(grays, masks, config=SfmConfig().tracker_config())
    survived, moved = [], []
    for k in range(len(names) - 1):
        _, a, b = np.intersect1d(tracks.track_ids[k], tracks.track_ids[k + 1], return_indices=True)
        survived.append(len(a) / max(len(tracks.track_ids[k]), 1))
        moved.append(np.linalg.norm(tracks.keypoints[k + 1][b] - tracks.keypoints[k][a], axis=1))
    moved = np.concatenate(moved) if moved else np.zeros(0)
    return {"track_frames": len(names), "track_survival": float(np.mean(survived)) if survived else float("nan"),
            "flow_median": float(np.median(moved)) if moved.size else float("nan"),
            "track_length": tracks.mean_track_length()}


def rim_to_centre(grays: list[np.ndarray], masks: list[np.ndarray]) -> float:
    """Mean gray of the ring at 0.8-0.95 of the field's radius over that within 0.2 of it, over all frames.

    The field is the union of the masks; its centre and radius R come from its horizontal extent (a 16:9
    sensor may clip a round stop's top and bottom). A wall's brightness there depends on the scene too,
    so this compares the look of the light's and optics' fall-off, not the fall-off itself.
    """
    fov = np.any(np.stack(masks) > 0, axis=0)
    ys, xs = np.nonzero(fov)
    cx, cy, radius = (xs.min() + xs.max() + 1) / 2.0, (ys.min() + ys.max() + 1) / 2.0, (xs.max() + 1 - xs.min()) / 2.0
    yy, xx = np.mgrid[:fov.shape[0], :fov.shape[1]]
    r = np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) / radius

    def mean_gray(ring: np.ndarray) -> float:
        total = sum(float(g[(m > 0) & ring].sum()) for g, m in zip(grays, masks, strict=True))
        count = sum(int(((m > 0) & ring).sum()) for m in masks)
        return total / max(count, 1)

    return mean_gray((r >= 0.8) & (r < 0.95)) / max(mean_gray(r < 0.2), 1e-9)


def _sample(frames_dir: Path, report: dict, n_sample: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Gray images and masks of ``n_sample`` evenly spaced kept frames of a frames-stage folder."""
    import cv2

    kept = [r["name"] for r in report["frames"] if r["kept"]]
    names = [kept[k] for k in np.unique(np.round(np.linspace(0, len(kept) - 1, min(n_sample, len(kept)))).astype(int))]
    grays = [cv2.imread(str(frames_dir / "images" / f"{n}.png"), cv2.IMREAD_GRAYSCALE) for n in names]
    masks = [cv2.imread(str(frames_dir / "masks" / f"{n}.png"), cv2.IMREAD_GRAYSCALE) for n in names]
    return grays, masks


def sift_density(grays: list[np.ndarray], masks: list[np.ndarray]) -> float:
    """OpenCV SIFT keypoints (defaults, inside each frame's mask) per kilopixel of the masks."""
    import cv2

    sift = cv2.SIFT_create()
    n_kp = sum(len(sift.detect(g, m)) for g, m in zip(grays, masks, strict=True))
    return n_kp / (sum(int((m > 0).sum()) for m in masks) / 1000.0)


def frame_statistics(frames_dir: Path, report: dict, n_sample: int = N_SAMPLE) -> dict:
    """The realism statistics of a frames-stage folder (see the module doc), from ``n_sample`` kept frames."""
    import cv2

    from vict.recon.frames import noise_sigma

    grays, masks = _sample(frames_dir, report, n_sample)
    fov = np.any(np.stack(masks) > 0, axis=0).astype(np.uint8)
    fov = cv2.erode(fov, np.ones((7, 7), np.uint8)) > 0
    gray = np.stack([g[fov] for g in grays]).astype(np.float64)
    grad = np.concatenate([
        np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))[fov] for g in grays])
    return {"frames": len(grays), "kept": report["kept"], "total": report["total"], "border": report["border"],
            "fov_fraction": round(float(fov.mean()), 4),
            "sift_per_kpx": sift_density(grays, masks), "gray_mean": float(gray.mean()), "gray_std": float(gray.std()),
            "grad_mean": float(grad.mean()), "grad_median": float(np.median(grad)),
            "grad_p90": float(np.percentile(grad, 90)), "saturated": float((gray >= 235).mean()),
            "rim_to_centre": rim_to_centre(grays, masks),
            "noise_sigma": float(np.median([noise_sigma(g, m > 0) for g, m in zip(grays, masks, strict=True)])),
            **tracking_statistics(frames_dir, report)}


def measure(source: Path, work: Path, width: int) -> dict:
    """Frames stage on ``source`` at ``width`` (defaults of the study's config), then its statistics."""
    from vict.recon.frames import extract_frames

    out = work / f"frames_{source.stem}_{width}"
    report = extract_frames(source, out, working_width=width)
    return frame_statistics(out, report)


def video_density(source: Path, work: Path, width: int) -> float:
    """Frames stage on ``source`` at ``width``, then the SIFT density alone (of the frames ``measure`` samples)."""
    from vict.recon.frames import extract_frames

    out = work / f"frames_{source.stem}_{width}"
    return sift_density(*_sample(out, extract_frames(source, out, working_width=width), N_SAMPLE))


def render(look: str, seed: int, n_frames: int, work: Path) -> tuple[Path, float, tuple[int, int]]:
    """One default-preset video of ``look`` as the specimen's mp4; its path, seconds per frame and size."""
    from vict.simulate.endoscopy import render_video, write_mp4
    from vict.simulate.phantom import make_phantom
    from vict.simulate.presets import get_preset

    preset = get_preset("default")
    ph = make_phantom(seed, spacing_mm=preset.spacing_mm)
    air, waypoints, targets = ph.air_fraction("complete"), ph.scope_waypoints("complete", "L"), ph.view_targets(
        "complete", "L")
    t0 = time.perf_counter()
    video = render_video(air, ph.origin_lps, ph.spacing_mm, waypoints, targets, width=preset.video_width,
                         height=preset.video_height, n_frames=n_frames, look=look,
                         clearance_mm=preset.scope_diameter_mm / 2, seed=seed * 100 + 20, texture_seed=seed)
    per_frame = (time.perf_counter() - t0) / n_frames
    path = work / f"synthetic_{look}.mp4"
    write_mp4(video.frames, path, fps=preset.fps)
    return path, per_frame, (preset.video_width, preset.video_height)


def markdown(table: dict, looks: list[str]) -> str:
    """The comparison as a Markdown table: real, each look, and each look's ratio to real."""
    head = "| width | metric | real | " + " | ".join(f"{lk} | {lk} / real" for lk in looks) + " |"
    lines = [head, "|" + "---|" * (3 + 2 * len(looks))]
    for width in WIDTHS:
        real = table["real"][str(width)]
        for key, label in METRICS:
            cells = [str(width), label, f"{real[key]:.4g}"]
            for lk in looks:
                v = table[lk][str(width)][key]
                cells += [f"{v:.4g}", f"{v / real[key]:.2f}" if real[key] else ""]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    from vict.simulate.presets import get_preset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--frames", type=int, default=get_preset("default").n_frames)
    parser.add_argument("--looks", default="realistic,textured")
    parser.add_argument("--videos", nargs="*", default=[], type=Path,
                        help="also the SIFT density of these videos (e.g. the study's results/specimens/*/video_*.mp4)")
    args = parser.parse_args()
    looks = args.looks.split(",")
    table: dict = {"real": {}}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for width in WIDTHS:
            table["real"][str(width)] = measure(REAL, work, width)
        for look in looks:
            path, per_frame, (w, h) = render(look, args.seed, args.frames, work)
            table[look] = {str(width): measure(path, work, width) for width in WIDTHS}
            table[look]["render_s_per_frame"] = per_frame
            rows.append(row(f"{look}: render time per frame", round(per_frame, 3), "s",
                            note=f"{w}x{h}, one process; x{args.frames} frames = {per_frame * args.frames:.0f} s a video"))
        table["videos"] = {str(v): {str(width): video_density(v, work / f"video{k}", width) for width in WIDTHS}
                           for k, v in enumerate(args.videos)}
    for width in WIDTHS if args.videos else ():
        real = table["real"][str(width)]["sift_per_kpx"]
        ratios = np.array([d[str(width)] / real for d in table["videos"].values()])
        rows.append(row(f"{len(ratios)} given videos @ {width} px: SIFT density synthetic / real, mean",
                        round(float(ratios.mean()), 2), "", target="0.5-2",
                        note=f"median {np.median(ratios):.2f}, range {ratios.min():.2f}-{ratios.max():.2f}; "
                             f"real {real:.3g} keypoints per valid kpx"))
    for look in looks:
        for width in WIDTHS:
            synth, real = table[look][str(width)], table["real"][str(width)]
            ratio = synth["sift_per_kpx"] / real["sift_per_kpx"]
            rows.append(row(f"{look} @ {width} px: SIFT density synthetic / real", round(ratio, 2), "",
                            target="0.5-2" if look == "realistic" else None,
                            note=f"{synth['sift_per_kpx']:.3g} vs {real['sift_per_kpx']:.3g} keypoints per valid kpx; "
                                 f"gray mean {synth['gray_mean']:.0f} vs {real['gray_mean']:.0f}, "
                                 f"Sobel median {synth['grad_median']:.1f} vs {real['grad_median']:.1f}; "
                                 f"border {synth['border']}"))
            rows.append(row(f"{look} @ {width} px: noise sigma synthetic / real",
                            round(synth["noise_sigma"] / real["noise_sigma"], 2), "",
                            note=f"{synth['noise_sigma']:.2f} vs {real['noise_sigma']:.2f} gray levels (Immerkaer)"))
            rows.append(row(f"{look} @ {width} px: tracks continuing one frame, synthetic vs real",
                            round(synth["track_survival"], 3), "", baseline=round(real["track_survival"], 3),
                            note=f"median motion {synth['flow_median']:.2f} vs {real['flow_median']:.2f} px a frame; "
                                 f"mean track length {synth['track_length']:.1f} vs {real['track_length']:.1f} "
                                 f"frames (the first {synth['track_frames']} kept frames)"))
    md = markdown(table, looks)
    note = (f"Real: {REAL.parent.name} ({table['real']['320']['total']} frames, 960x540). Synthetic: default preset, "
            f"phantom seed {args.seed}, complete L, {args.frames} frames. Frames stage at each width, "
            f"{N_SAMPLE} evenly spaced kept frames.\n\n")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sim_realism.md").write_text("# Synthetic vs real endoscopy (`bench/bench_sim_realism.py`)\n\n" + note + md)
    print(md)
    write("sim_realism", rows, table=json.loads(json.dumps(table)))


if __name__ == "__main__":
    main()
