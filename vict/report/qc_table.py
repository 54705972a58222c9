"""The study's reconstruction QC in one table: every synthetic case's poses, NeRF rounds, depth, surface and
registration against the truth (the per-case results/qc/<specimen>/<interval>_<side>.json of
:func:`vict.qc.recon_qc`), and a summary over the cases.

The per-case table has one row per case and one column per measure (:data:`QC_COLUMNS`); the summary has one row
per measure with its mean, median, min and max over the cases, and for the convergence flag the number of cases
that converged. A measure a case's report lacks (an older report, or a case without a fused surface) is NaN and
left out of that measure's summary; ``n`` counts the cases that have it.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from vict.errors import VictError

__all__ = ["QC_COLUMNS", "qc_row", "qc_table", "qc_summary", "write_qc_tables"]

#: Column, label and where in the report it is (a key path).
QC_COLUMNS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("rotation_mean_deg", "camera rotation error, mean (deg)", ("pose", "rotation_mean_deg")),
    ("centre_rms_percent_of_path", "camera centres, RMS (% of path)", ("pose", "centre_rms_percent_of_path")),
    ("nerf_rounds", "NeRF rounds", ("nerf", "rounds")),
    ("nerf_converged", "NeRF rounds converged (1 = yes)", ("nerf", "converged")),
    ("nerf_depth_change", "last round's median relative depth change", ("nerf", "depth_change")),
    ("heldout_psnr_db", "held-out PSNR, last round (dB)", ("nerf", "heldout_psnr_final_db")),
    ("nerf_seconds", "NeRF stage (s)", ("nerf", "seconds")),
    ("depth_median_mm", "depth error, median (mm)", ("depth", "final", "median_abs_mm")),
    ("depth_p90_mm", "depth error, 90th percentile (mm)", ("depth", "final", "p90_abs_mm")),
    ("depth_signed_mm", "depth error, median signed (mm; < 0: too close)", ("depth", "final", "median_signed_mm")),
    ("depth_median_rel", "depth error, median relative", ("depth", "final", "median_rel")),
    ("depth_valid_fraction", "pixels with depth kept for fusion", ("depth", "final", "pixel_fraction")),
    ("sfm_points_median_rel", "SfM sparse points' depth error, median relative (bounds the NeRF's)",
     ("sfm_points", "median_rel_depth_error")),
    ("sfm_track_px_1", "SfM tracks against the truth one frame on (px)", ("sfm_points", "track_px_by_gap", "1-1")),
    ("sfm_track_px_8", "SfM tracks against the truth 8-15 frames on (px)", ("sfm_points", "track_px_by_gap", "8-15")),
    ("surface_within_1mm", "fused surface within 1 mm of the truth", ("surface", "fraction_within_1mm")),
    ("surface_median_mm", "fused surface to the truth, median (mm)", ("surface", "accuracy_mm", "median")),
    ("fre_mm", "registration FRE (mm)", ("registration", "fre_mm")),
    ("tre_mean_mm", "true TRE, mean over the side's landmarks (mm)", ("registration", "tre_mean_mm")),
    ("tre_max_mm", "true TRE, worst landmark (mm)", ("registration", "tre_max_mm")),
    ("tre_clicked_max_mm", "true TRE, worst of the landmarks clicked on the reconstruction (mm)",
     ("registration", "tre_clicked_max_mm")),
    ("tre_not_clicked_max_mm", "true TRE, worst of the landmarks beyond the reconstruction (mm)",
     ("registration", "tre_not_clicked_max_mm")),
)


def _get(report: dict, keys: tuple[str, ...]) -> Any:
    for k in keys:
        if not isinstance(report, dict) or k not in report:
            return None
        report = report[k]
    return report


def qc_row(report: dict, *, specimen: str) -> dict[str, Any]:
    """One case's row of the QC table from its report (:func:`vict.qc.recon_qc`)."""
    row: dict[str, Any] = {"specimen": specimen, "interval": report.get("interval"), "side": report.get("side")}
    for col, _, keys in QC_COLUMNS:
        v = _get(report, keys)
        row[col] = float(v) if isinstance(v, (int, float, bool)) else np.nan
    return row


def qc_table(paths: Iterable[str | Path]) -> pd.DataFrame:
    """The per-case QC table of the reports at ``paths`` (results/qc/<specimen>/<interval>_<side>.json)."""
    import json

    rows = []
    for path in map(Path, paths):
        try:
            report = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise VictError(f"{path}: cannot read the QC report ({exc})") from exc
        rows.append(qc_row(report, specimen=path.parent.name))
    if not rows:
        raise VictError("no QC reports to tabulate: the study has no synthetic cases")
    return pd.DataFrame(rows, columns=["specimen", "interval", "side", *(c for c, _, _ in QC_COLUMNS)])


def qc_summary(table: pd.DataFrame) -> pd.DataFrame:
    """One row per measure: n (cases that have it), mean, median, min, max over the cases."""
    rows = []
    for col, label, _ in QC_COLUMNS:
        v = table[col].dropna().to_numpy(float)
        rows.append({"measure": col, "label": label, "n": int(v.size),
                     "mean": float(v.mean()) if v.size else np.nan,
                     "median": float(np.median(v)) if v.size else np.nan,
                     "min": float(v.min()) if v.size else np.nan, "max": float(v.max()) if v.size else np.nan})
    return pd.DataFrame(rows)


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "–"
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def write_qc_tables(paths: Iterable[str | Path], *, csv: str | Path, summary_csv: str | Path,
                    summary_md: str | Path) -> pd.DataFrame:
    """Write the per-case table (CSV) and its summary (CSV, and Markdown with the convergence count)."""
    from vict.fsutil import atomic_file
    from vict.report.tables import markdown_table

    table = qc_table(paths)
    summ = qc_summary(table)
    with atomic_file(csv) as tmp:
        table.to_csv(tmp, index=False)
    with atomic_file(summary_csv) as tmp:
        summ.to_csv(tmp, index=False)
    display = pd.DataFrame({"measure": summ["label"], "cases": summ["n"].astype(str),
                            **{k: [_fmt(x) for x in summ[k]] for k in ("mean", "median", "min", "max")}})
    conv = table["nerf_converged"].dropna()
    note = (f"{len(table)} synthetic cases. NeRF rounds converged in {int(conv.sum())} of {len(conv)} cases "
            "(median relative depth change under the tolerance, on the pixels kept for fusion). "
            "Errors are against the simulator's truth after the similarity that maps the SfM's cameras onto the true ones.")
    with atomic_file(summary_md) as tmp:
        tmp.write_text(markdown_table(display) + f"\n{note}\n", encoding="utf-8")
    return table
