"""Benchmark: how much of the NeRF's depth error the SfM already carries (issue 15, "profile first").

The NeRF's depth is trained on the SfM's cameras and its sparse points, so it cannot be more accurate than
the geometry those define. Over every synthetic case of a study's results this sets side by side, against the
simulator's truth (each case's QC, ``results/qc/<specimen>/<interval>_<side>.json``, :func:`vict.qc.recon_qc`;
the ``sfm_points`` measures are :func:`vict.qc.sfm_points_qc`'s):

- the NeRF's final and round-0 depth: median relative error;
- the SfM's sparse points: median relative depth error at their own pixels, and the 10th-90th percentile over
  frames of each frame's median ratio truth / SfM (a frame whose local geometry is scaled wrong shows as a
  ratio away from 1);
- the SfM's tracks: pixel error one frame, and 8-15 frames, after a track's first observation;
- the camera path's local scale: the distance from frame k to k + 3 on the SfM's path (times the similarity
  scale) over the true one, 10th and 90th percentile (computed here from the cameras);
- the correlation over the cases of the NeRF's error with the sparse points'.

If the NeRF's error follows the sparse points' own, the depth is limited by the SfM's geometry, and more
NeRF iterations, samples or resolution cannot remove it.

Usage: ``python bench/bench_depth_floor.py [--results DIR]`` after the study (it reads its QC files; seconds).
Writes ``bench/results/depth_floor.json`` (every case, and the means as rows) and ``bench/results/depth_floor.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

from common import RESULTS, row, write  # noqa: E402

PATH_STEP = 3


def path_scale(results: Path, spec: str, interval: str, side: str) -> tuple[float, float]:
    """10th and 90th percentile of the SfM path's local scale over ``PATH_STEP``-frame steps."""
    from vict.geometry import camera_centres
    from vict.qc import align_to_truth

    _, P_est, P_true, (s, *_rest) = align_to_truth(results / "recon" / spec / f"{interval}_{side}" / "sfm",
                                                   results / "specimens" / spec / "truth", interval, side)
    c_est, c_true = camera_centres(P_est) * s, camera_centres(P_true)
    d_est = np.linalg.norm(c_est[PATH_STEP:] - c_est[:-PATH_STEP], axis=1)
    d_true = np.linalg.norm(c_true[PATH_STEP:] - c_true[:-PATH_STEP], axis=1)
    moving = d_true > 0.1 * np.median(d_true)
    ratio = d_est[moving] / d_true[moving]
    return float(np.percentile(ratio, 10)), float(np.percentile(ratio, 90))


def case_row(results: Path, qc_path: Path) -> dict:
    qc = json.loads(qc_path.read_text())
    sp = qc.get("sfm_points")
    if not sp or "median_rel_depth_error" not in sp:
        raise SystemExit(f"{qc_path}: no sfm_points section; rerun the QC (snakemake --forcerun recon_qc)")
    spec, interval, side = qc_path.parent.name, qc["interval"], qc["side"]
    lo, hi = path_scale(results, spec, interval, side)
    gaps = sp.get("track_px_by_gap", {})
    return {"nerf_rel": qc["depth"]["final"]["median_rel"], "nerf_only_rel": qc["depth"]["nerf_only"]["median_rel"],
            "sparse_rel": sp["median_rel_depth_error"], "frame_ratio_p10": sp["frame_depth_ratio_p10"],
            "frame_ratio_p90": sp["frame_depth_ratio_p90"], "track_px_1": gaps.get("1-1"),
            "track_px_8": gaps.get("8-15"), "path_scale_p10": lo, "path_scale_p90": hi,
            "rotation_mean_deg": qc["pose"]["rotation_mean_deg"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=Path(__file__).resolve().parents[1] / "results")
    args = ap.parse_args(argv)
    paths = sorted((args.results / "qc").glob("*/*_*.json"))
    if not paths:
        raise SystemExit(f"{args.results}/qc: no QC reports; run the study first")
    cases = {f"{p.parent.name}/{p.stem}": case_row(args.results, p) for p in paths}

    def col(key):
        return np.array([c[key] for c in cases.values() if c[key] is not None], float)

    def mean(key):
        return round(float(col(key).mean()), 4)

    corr = float(np.corrcoef(col("sparse_rel"), col("nerf_rel"))[0, 1])
    repo = Path(__file__).resolve().parents[1]
    where = args.results.resolve()
    where = where.relative_to(repo) if where.is_relative_to(repo) else where
    note = f"mean over {len(cases)} cases of {where}"
    rows = [row("NeRF final depth: median relative error", mean("nerf_rel"), note=note),
            row("NeRF round 0 depth: median relative error", mean("nerf_only_rel"), note=note),
            row("SfM sparse points: median relative depth error", mean("sparse_rel"), note=note),
            row("correlation over the cases, NeRF's error with the sparse points'", round(corr, 3), note=note),
            row("SfM sparse points: frames' median depth ratio, 10th percentile", mean("frame_ratio_p10"),
                note=note + "; truth / SfM x scale, 1 = right"),
            row("SfM sparse points: frames' median depth ratio, 90th percentile", mean("frame_ratio_p90"), note=note),
            row("SfM tracks: px error one frame after a track's first", mean("track_px_1"), "px",
                note=note + "; pixels of the SfM's frames"),
            row("SfM tracks: px error 8-15 frames after a track's first", mean("track_px_8"), "px", note=note),
            row(f"SfM path: local scale ({PATH_STEP}-frame steps), 10th percentile", mean("path_scale_p10"), note=note),
            row(f"SfM path: local scale ({PATH_STEP}-frame steps), 90th percentile", mean("path_scale_p90"), note=note)]
    write("depth_floor", rows, cases=cases)
    lines = ["| case | NeRF depth rel. error | SfM points rel. error | frames' ratio p10-p90 | track px, 1 / 8-15 frames on "
             "| path scale p10-p90 | rotation error (deg) |", "|---|---|---|---|---|---|---|"]
    for name, c in cases.items():
        lines.append(f"| {name} | {c['nerf_rel']:.3f} | {c['sparse_rel']:.3f} | {c['frame_ratio_p10']:.2f}-"
                     f"{c['frame_ratio_p90']:.2f} | {c['track_px_1']:.2f} / {c['track_px_8']:.2f} | "
                     f"{c['path_scale_p10']:.2f}-{c['path_scale_p90']:.2f} | {c['rotation_mean_deg']:.2f} |")
    lines.append(f"| mean | {mean('nerf_rel'):.3f} | {mean('sparse_rel'):.3f} | {mean('frame_ratio_p10'):.2f}-"
                 f"{mean('frame_ratio_p90'):.2f} | {mean('track_px_1'):.2f} / {mean('track_px_8'):.2f} | "
                 f"{mean('path_scale_p10'):.2f}-{mean('path_scale_p90'):.2f} | {mean('rotation_mean_deg'):.2f} |")
    lines.append(f"\nCorrelation over the {len(cases)} cases of the NeRF's error with the sparse points': {corr:.2f}.")
    (RESULTS / "depth_floor.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
