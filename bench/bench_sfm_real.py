"""Benchmark: SfM on real sinus endoscopy against the published trajectory.

Runs the frames stage and the SfM stage with the study's defaults (config/config.yaml's
``frames`` and ``sfm`` blocks) and the sequence's intrinsics on
``../shared/reference/endoscopy/jhu_sinus_seq01`` (381 real frames, 960x540), then compares the
registered camera centres with the published ones (Liu et al., CVPR 2020; all 381 registered
there, with a learned dense descriptor) after a similarity alignment (Umeyama), as a fraction of
the published path's length, and the camera orientations after the same alignment.

Targets (issue 11): at least 95% of the 381 frames registered, camera centres within 1% of the
path, under 5 minutes on 2 cores (frames + SfM).

Usage: ``python bench/bench_sfm_real.py [--sift] [--twice] [--width W]``: ``--sift`` also runs
COLMAP's SIFT front end as the baseline, ``--twice`` reruns the default with the mapper seeds one
after another (``workers=1``) to check that the model is the same and to time the parallel mappers
against it, ``--width`` overrides the working width.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import row, timer, write  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SEQ = ROOT.parent / "shared" / "reference" / "endoscopy" / "jhu_sinus_seq01"


def study_config() -> dict:
    """The study's config.yaml with the schema's defaults filled in."""
    import yaml

    from vict.config import validate_config

    return validate_config(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()),
                           ROOT / "config" / "schemas" / "config.schema.yaml")


def study_defaults() -> tuple[dict, dict]:
    """The ``frames`` and ``sfm`` blocks of the study's config."""
    cfg = study_config()
    return dict(cfg["frames"]), dict(cfg["sfm"])


def plausible_reference(published) -> np.ndarray:
    """Which published poses are plausible: bool [N].

    The published camera's median distance to its own sparse points in its field of view stays
    near 5-6 units for frames 0-355, then over the last 25 frames grows to 24 (the camera recedes
    by 1.2 units a frame, 15 times its median step, until the whole cloud fits in the view),
    while those frames show mucosa at close range (a withdrawal sweeping over the walls). A pose
    is plausible where that distance is under twice the sequence's median.
    """
    intr = published.intrinsics
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
    dist = []
    for T in published.cam_from_world:
        cam = published.points @ T[:3, :3].T + T[:3, 3]
        cam = cam[cam[:, 2] > 0]
        uv = cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < intr["width"]) & (uv[:, 1] >= 0) & (uv[:, 1] < intr["height"])
        dist.append(np.median(cam[inside, 2]) if inside.any() else np.inf)
    dist = np.array(dist)
    return dist < 2.0 * np.median(dist)


def compare(cameras_json: Path, published, keep: np.ndarray | None = None) -> dict:
    """Centre and rotation errors of cameras.json's frames against the published poses (those in ``keep``)."""
    from vict.geometry import camera_centres, similarity_align
    from vict.qc import rotation_errors_deg

    cams = json.loads(cameras_json.read_text())
    by_index = {int(i): k for k, i in enumerate(published.frame_indices)}
    est, ref, R_est, R_ref = [], [], [], []
    for fr in cams["frames"]:
        k = by_index.get(int(Path(fr["name"]).stem))
        if k is None or (keep is not None and not keep[k]):
            continue
        T = np.asarray(fr["cam_from_world"])
        est.append(camera_centres(T[None])[0])
        ref.append(published.centres[k])
        R_est.append(T[:3, :3])
        R_ref.append(published.cam_from_world[k, :3, :3])
    _, _, _, residuals = similarity_align(np.array(est), np.array(ref))
    # Orientation without a world alignment: a nearly straight path leaves the roll about it
    # loose in a centre-only fit, so compare the rotation between frames 10 apart instead.
    R_est, R_ref = np.array(R_est), np.array(R_ref)
    rel_est = np.einsum("nij,nkj->nik", R_est[10:], R_est[:-10])
    rel_ref = np.einsum("nij,nkj->nik", R_ref[10:], R_ref[:-10])
    rot = rotation_errors_deg(rel_est, rel_ref, np.eye(3))
    centres = published.centres if keep is None else published.centres[keep]
    path = float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum())
    return {"compared": len(est), "mean_pct": 100 * residuals.mean() / path,
            "rms_pct": 100 * np.sqrt(np.mean(residuals**2)) / path, "max_pct": 100 * residuals.max() / path,
            "rot_median_deg": float(np.median(rot)), "rot_max_deg": float(rot.max())}


def run(tmp: Path, frames_opts: dict, sfm_opts: dict, tag: str) -> tuple[dict, dict, float, float]:
    from vict.recon.frames import extract_frames
    from vict.recon.sfm import run_sfm_on_frames

    with timer() as t_frames:
        frames = extract_frames(SEQ / "frames", tmp / f"frames_{tag}", **frames_opts)
    with timer() as t_sfm:
        report = run_sfm_on_frames(tmp / f"frames_{tag}", tmp / f"sfm_{tag}", intrinsics_path=SEQ / "intrinsics.json",
                                   **sfm_opts)
    return frames, report, t_frames(), t_sfm()


def main() -> None:
    from vict.errors import VictError
    from vict.io.published_sfm import read_published_sfm

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sift", action="store_true", help="also run the SIFT front end (baseline)")
    parser.add_argument("--twice", action="store_true",
                        help="rerun the default with the mappers one after another; compare models and times")
    parser.add_argument("--width", default=None, help="working width (default: the study's)")
    args = parser.parse_args()
    if not SEQ.is_dir():
        sys.exit(f"bench_sfm_real: {SEQ} is absent; this benchmark needs ../shared/reference")
    published = read_published_sfm(SEQ)
    frames_opts, sfm_opts = study_defaults()
    if args.width is not None:
        frames_opts["working_width"] = args.width if args.width == "auto" else int(args.width)
    rows = []
    with tempfile.TemporaryDirectory(prefix="vict-bench-sfm-real-") as tmp:
        tmp = Path(tmp)
        frames, report, t_frames, t_sfm = run(tmp, frames_opts, sfm_opts, "default")
        err = compare(tmp / "sfm_default" / "cameras.json", published)
        plausible = plausible_reference(published)
        err_p = compare(tmp / "sfm_default" / "cameras.json", published, plausible)
        what = f"{frames['width']}x{frames['height']}, {report['features']}"
        rows += [
            row("frames registered", report["registered"], f"of {frames['total']}", target=">= 95%",
                note=f"{what}; published: 381 of 381 (learned dense descriptor)"),
            row("camera centres vs published, mean", round(err["mean_pct"], 3), "% of path", target=1.0,
                note=f"RMS {err['rms_pct']:.3f}%, max {err['max_pct']:.2f}%, after a similarity fit"),
            row("camera centres vs published where it is plausible, mean", round(err_p["mean_pct"], 3), "% of path",
                target=1.0, note=f"{err_p['compared']} frames (the published camera recedes implausibly over the "
                                 f"last {int((~plausible).sum())}); RMS {err_p['rms_pct']:.3f}%, "
                                 f"max {err_p['max_pct']:.2f}%"),
            row("relative rotation over 10 frames vs published, median", round(err["rot_median_deg"], 3), "deg",
                note=f"max {err['rot_max_deg']:.2f} deg"),
            row("mean reprojection error", round(report["mean_reprojection_error_px"], 3), "px",
                note=f"{report['points3D']} points, track length {report['mean_track_length']:.1f}"),
            row("wall, frames + SfM", round(t_frames + t_sfm, 1), "s", target=300,
                note=f"frames {t_frames:.1f} s, SfM stages {report['stage_s']}"),
        ]
        if args.twice:
            _, again, _, t_again = run(tmp, frames_opts, {**sfm_opts, "workers": 1}, "again")
            same = ((tmp / "sfm_default" / "cameras.json").read_bytes()
                    == (tmp / "sfm_again" / "cameras.json").read_bytes())
            rows.append(row("same model twice (mappers in parallel, then one after another)", int(same), "bool",
                            target=1, note=f"cameras.json byte-identical; points {report['points3D']} / "
                                           f"{again['points3D']}"))
            rows.append(row("SfM wall, mapper seeds in parallel", round(t_sfm, 1), "s", baseline=round(t_again, 1),
                            note=f"one after another (workers=1) {t_again:.1f} s in the same run; mapping "
                                 f"{report['stage_s']['mapping']:.0f} s against {again['stage_s']['mapping']:.0f} s"))
        if args.sift:
            try:
                _, sift, _, t_sift = run(tmp, frames_opts, {**sfm_opts, "features": "sift"}, "sift")
                sift_err = compare(tmp / "sfm_sift" / "cameras.json", published)
                sift_p = compare(tmp / "sfm_sift" / "cameras.json", published, plausible)
                rows.append(row("SIFT baseline: frames registered", sift["registered"], f"of {frames['total']}",
                                note=f"centres {sift_err['mean_pct']:.3f}% of path ({sift_p['mean_pct']:.3f}% where "
                                     f"plausible); SfM {t_sift:.0f} s"))
            except VictError as exc:
                rows.append(row("SIFT baseline: frames registered", None, "", note=f"failed: {exc}"[:200]))
    write("sfm_real", rows)


if __name__ == "__main__":
    main()
