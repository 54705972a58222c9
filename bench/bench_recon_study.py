"""Benchmark: reconstruction quality and stage wall times over the default study's synthetic specimens.

Reads what `make study` measured (it runs nothing itself, so run the study first): every case's
``results/qc/<specimen>/<interval>_<side>.json`` (rule recon_qc: poses, NeRF-only and refined depth
error, fused-surface distance and the registration's true errors, all against the specimen's truth),
``results/recon/.../sfm/sfm_report.json`` and the rules' benchmark files for the wall time of each
stage on this machine. Usage: ``python bench/bench_recon_study.py [RESULTS_DIR]`` (default results/).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import row, write  # noqa: E402

STAGES = ("frames", "sfm", "nerf", "fuse")


def _bench_seconds(path: Path) -> float | None:
    try:
        with path.open() as fh:
            rows = list(csv.DictReader(fh, delimiter="\t"))
        return float(rows[-1]["s"]) if rows else None
    except (OSError, KeyError, ValueError):
        return None


def main(results: Path) -> int:
    qc_files = sorted(results.glob("qc/*/*.json"))
    if not qc_files:
        print(f"{results}/qc holds no QC reports: run the study first (make study)", file=sys.stderr)
        return 2
    qcs = [json.loads(p.read_text()) for p in qc_files]
    cases = [(p.parent.name, p.stem) for p in qc_files]
    reg, tot = [], []
    for spec, case in cases:
        rep = json.loads((results / "recon" / spec / case / "sfm" / "sfm_report.json").read_text())
        reg.append(rep["registered"])
        tot.append(rep["total"])
    frac = np.array(reg) / np.array(tot)

    def vals(*keys):
        out = []
        for q in qcs:
            v = q
            for k in keys:
                v = v.get(k) if isinstance(v, dict) else None
            out.append(np.nan if v is None else float(v))
        return np.array(out)

    psnr = np.array([q["nerf"]["heldout_psnr_db"][-1] for q in qcs], float)
    d_nerf, d_final = vals("depth", "nerf_only", "median_abs_mm"), vals("depth", "final", "median_abs_mm")
    n = len(qcs)
    rows = [
        row("cases (specimen x interval x side)", n, "", note=", ".join(sorted({s for s, _ in cases}))),
        row("frames registered by SfM (all cases)", round(float(np.sum(reg) / np.sum(tot)), 4), "fraction",
            target=0.95, note=f"lowest case {frac.min():.3f}; {int(np.sum(reg))}/{int(np.sum(tot))} frames"),
        row("camera centre error after similarity alignment (mean of cases)",
            round(float(np.nanmean(vals("pose", "centre_rms_mm"))), 3), "mm RMS",
            note=f"max case {np.nanmax(vals('pose', 'centre_rms_mm')):.3f} mm; rotation "
                 f"{np.nanmean(vals('pose', 'rotation_mean_deg')):.2f} deg mean"),
        row("held-out PSNR, final round (mean of cases)", round(float(np.nanmean(psnr)), 2), "dB", target=28.0,
            note=f"range {np.nanmin(psnr):.1f}-{np.nanmax(psnr):.1f} dB; trained at the NeRF's image_scale"),
        row("median |depth error|, NeRF only (mean of cases)", round(float(np.nanmean(d_nerf)), 3), "mm",
            note=f"range {np.nanmin(d_nerf):.2f}-{np.nanmax(d_nerf):.2f} mm; EndoPerfect reports 0.125 +- 0.443 mm"),
        row("median |depth error|, virtual-stereo refined (mean of cases)", round(float(np.nanmean(d_final)), 3),
            "mm", baseline=round(float(np.nanmean(d_nerf)), 3),
            note=f"baseline = NeRF only; refinement lowered it in {int(np.sum(d_final < d_nerf))}/{n} cases"),
        row("median signed depth error, refined (mean of cases)",
            round(float(np.nanmean(vals("depth", "final", "median_signed_mm"))), 3), "mm",
            note="negative = surfaces seen too close (the update then carves less, never more)"),
        row("fused surface to true visible surface, mean (mean of cases)",
            round(float(np.nanmean(vals("surface", "accuracy_mm", "mean"))), 3), "mm",
            note=f"median of cases' medians {np.nanmedian(vals('surface', 'accuracy_mm', 'median')):.3f} mm; "
                 f"within 1 mm: {np.nanmean(vals('surface', 'fraction_within_1mm')):.2f} of vertices"),
        row("true visible surface to fused surface (completeness), median (mean of cases)",
            round(float(np.nanmean(vals("surface", "completeness_mm", "median"))), 3), "mm"),
        row("registration: true TRE at the side's landmarks (mean of cases)",
            round(float(np.nanmean(vals("registration", "tre_mean_mm"))), 3), "mm", target=1.0,
            note=f"max case mean {np.nanmax(vals('registration', 'tre_mean_mm')):.2f} mm, worst landmark "
                 f"{np.nanmax(vals('registration', 'tre_max_mm')):.2f} mm; FRE "
                 f"{np.nanmean(vals('registration', 'fre_mm')):.2f} mm mean"),
        row("registration: registered surface displacement from the truth (mean of cases)",
            round(float(np.nanmean(vals("registration", "surface_displacement_mm", "mean"))), 3), "mm"),
    ]
    per_case = []
    for spec, case in cases:
        secs = [_bench_seconds(results / "benchmarks" / st / f"{spec}_{case}.tsv") for st in STAGES]
        per_case.append(secs)
    per_case = np.array([[np.nan if s is None else s for s in secs] for secs in per_case], float)
    for j, st in enumerate(STAGES):
        col = per_case[:, j]
        if np.isfinite(col).any():
            rows.append(row(f"wall time per case: {st}", round(float(np.nanmedian(col)), 1), "s",
                            note=f"median of {int(np.isfinite(col).sum())} jobs, max {np.nanmax(col):.1f} s "
                                 "(two jobs shared the 2 cores)"))
    total = np.nansum(per_case, axis=1)
    rows.append(row("wall time per case: reconstruction (frames + sfm + nerf + fuse)",
                    round(float(np.median(total)), 1), "s", target=300,
                    note=f"max {total.max():.1f} s; the paper: under 10 min on GPUs"))
    write("recon_study", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results")))
