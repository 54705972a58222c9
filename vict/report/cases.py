"""The per-case summary: one row per specimen x interval x side, with or without an interval CT.

What a reader checks before trusting a case's viCT, read from what the rules wrote: how the reconstruction
went (frames registered, camera given or estimated, fused surface, depth usable), how it was registered
(method, landmarks used, FRE, leave-one-out TRE, the checks against the pCT), what the update removed on
that side, and the time each stage took. A case waiting for landmarks (a data specimen's first run) has
its reconstruction columns and ``registration = "awaiting landmarks"``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["CaseFiles", "case_row", "case_summary", "write_case_summary", "CASE_COLUMNS"]

CASE_COLUMNS = ("specimen", "interval", "side", "frames_registered", "frames_total", "camera", "fused_faces",
                "valid_depth_fraction", "registration", "landmarks_used", "fre_mm", "loo_tre_mean_mm",
                "loo_tre_max_mm", "cameras_in_air", "surface_median_mm", "warnings", "removed_ml",
                "recon_s", "update_s")
_RECON_STEPS = ("frames", "sfm", "nerf", "fuse")


@dataclass(frozen=True)
class CaseFiles:
    """Where one case's outputs lie (None: not made, e.g. a case waiting for landmarks)."""

    specimen: str
    interval: str
    side: str
    sfm: Path | None = None
    fuse: Path | None = None
    register: Path | None = None
    update: Path | None = None
    benchmarks: Mapping[str, Path] = field(default_factory=dict)
    """Snakemake benchmark file per step (frames, sfm, nerf, fuse, update)."""


def _json(path: Path | None) -> dict[str, Any]:
    if path is None or not Path(path).is_file():
        return {}
    return json.loads(Path(path).read_text(encoding="utf-8"))


def _seconds(path: Path | None) -> float:
    if path is None or not Path(path).is_file():
        return math.nan
    bench = pd.read_csv(path, sep="\t")
    return float(pd.to_numeric(bench["s"], errors="coerce").median()) if "s" in bench else math.nan


def _removed_on_side(update_dir: Path, side: str) -> float:
    """mL the update set to air on this side: the removed voxels inside the side's M_rec."""
    from vict.io import read_image

    removed_path, mrec_path = update_dir / "removed.nrrd", update_dir / "mrec_sides" / f"mrec_{side}.nrrd"
    if not removed_path.is_file() or not mrec_path.is_file():
        return math.nan
    removed, mrec = read_image(removed_path), read_image(mrec_path)
    voxel_ml = float(np.prod(removed.spacing)) / 1000.0
    return float(np.count_nonzero((np.asarray(removed.hu) > 0) & (np.asarray(mrec.hu) > 0))) * voxel_ml


def case_row(files: CaseFiles) -> dict[str, Any]:
    """The summary row of one case (NaN / "" where the case has no such output)."""
    sfm = _json(files.sfm / "sfm_report.json" if files.sfm else None)
    fuse = _json(files.fuse / "fuse_report.json" if files.fuse else None)
    reg = _json(files.register / "register_report.json" if files.register else None)
    lm = reg.get("landmarks") or {}
    checks = reg.get("checks") or {}
    cams = checks.get("cameras") or {}
    row = {
        "specimen": files.specimen, "interval": files.interval, "side": files.side,
        "frames_registered": sfm.get("registered", math.nan), "frames_total": sfm.get("total", math.nan),
        "camera": sfm.get("camera", ""), "fused_faces": fuse.get("faces", math.nan),
        "valid_depth_fraction": fuse.get("valid_depth_fraction", math.nan),
        "registration": reg.get("method", "awaiting landmarks" if files.register is None else ""),
        "landmarks_used": lm.get("n_landmarks", math.nan), "fre_mm": reg.get("fre_mm", math.nan),
        "loo_tre_mean_mm": lm.get("loo_tre_mean_mm", math.nan), "loo_tre_max_mm": lm.get("loo_tre_max_mm", math.nan),
        "cameras_in_air": cams.get("in_air_fraction", math.nan),
        "surface_median_mm": (checks.get("surface") or {}).get("median_mm", math.nan),
        "warnings": "; ".join(reg.get("warnings", [])),
        "removed_ml": _removed_on_side(files.update, files.side) if files.update else math.nan,
        "recon_s": sum(_seconds(files.benchmarks.get(s)) for s in _RECON_STEPS),
        "update_s": _seconds(files.benchmarks.get("update")),
    }
    return {k: (math.nan if v is None else v) for k, v in row.items()}


def case_summary(cases: Iterable[CaseFiles]) -> pd.DataFrame:
    """One row per case, columns :data:`CASE_COLUMNS`."""
    return pd.DataFrame([case_row(c) for c in cases], columns=list(CASE_COLUMNS))


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def write_case_summary(table: pd.DataFrame, csv: str | Path, md: str | Path) -> None:
    """The summary as CSV (every column) and as a Markdown table (the columns a reader scans)."""
    table.to_csv(csv, index=False)
    cols = ["specimen", "interval", "side", "frames_registered", "frames_total", "camera", "registration",
            "landmarks_used", "fre_mm", "loo_tre_mean_mm", "cameras_in_air", "removed_ml", "recon_s"]
    head = ["specimen", "interval", "side", "frames", "of", "camera", "registration", "landmarks", "FRE mm",
            "LOO TRE mm", "cameras in air", "removed mL", "recon s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_cell(r[c]) for c in cols) + " |" for _, r in table.iterrows()]
    warned = table[table["warnings"].astype(str) != ""]
    notes = [f"- {r.specimen} {r.interval} {r.side}: {r.warnings}" for r in warned.itertuples()]
    Path(md).write_text("\n".join(lines + ([""] + notes if notes else [])) + "\n", encoding="utf-8")
