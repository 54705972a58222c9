"""The comparison figure of one case: pCT, viCT and the registered interval CT side by side through the
operated region, with the update's removed voxels and the viCT's disagreement with the interval CT (inside
the evaluation ROI of :func:`vict.evaluate.roi_mask`) on the viCT; on a synthetic specimen also the
protected structures (lamina papyracea, skull base, orbit) and any air the viCT made on them.

The interval CT is brought into the pCT grid through the registration that rule ``register_interval_ct``
wrote (:func:`vict.ctreg.register_ct_files`, the evaluation's alignment), so the figure shows what the
metrics scored; it registers only when called by hand without one.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vict.ct_constants import TAU_HU
from vict.errors import VictError
from vict.io import CT
from vict.report.drawing import (
    FALSE_AIR_RGBA,
    MISSED_RGBA,
    PROTECTED_AIR_RGBA,
    PROTECTED_COLOUR,
    REMOVED_RGBA,
    ROI_COLOUR,
    contour,
    decorate,
    pyplot,
    rgba,
    save_figure,
    scale_bar,
    window_limits,
)
from vict.report.slicing import SliceGrid, axis_aligned, bbox, slice_index, union_box

__all__ = ["disagreement", "comparison_figure"]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike


def disagreement(vict_air: np.ndarray, gt_air: np.ndarray, roi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(false_air, missed)`` inside ``roi``: viCT air where the interval CT has tissue, and viCT tissue
    where the interval CT is air (bool arrays of one shape)."""
    vict_air, gt_air, roi = (np.asarray(a, bool) for a in (vict_air, gt_air, roi))
    return vict_air & ~gt_air & roi, ~vict_air & gt_air & roi


def _read_metrics(metrics_jsons: Mapping[str, PathLike]) -> dict[str, dict]:
    """``{side: record}`` of each side's ``metrics.json`` (:func:`vict.evaluate.evaluate_files`)."""
    records = {}
    for side, path in metrics_jsons.items():
        try:
            records[side] = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise VictError(f"{path}: not a readable metrics.json ({exc}); rerun `vict evaluate`") from exc
    return records


def _interval_transform(T_interval_from_pct: np.ndarray | None, ct_registration: PathLike | None,
                        records: Mapping[str, dict]) -> np.ndarray | None:
    """The interval CT's registration to draw with: the one given, else rule ``register_interval_ct``'s JSON,
    else the copy in the metrics (the evaluation's alignment); None when there is none (register here).

    A stored registration that differs from the metrics' copy means the metrics are of an older
    registration; the figure then shows the stored one, with a warning.
    """
    if T_interval_from_pct is not None:
        return np.asarray(T_interval_from_pct, float)
    scored = next((np.asarray(T, float) for rec in records.values()
                   if (T := rec.get("ct_registration", {}).get("T_interval_from_pct")) is not None), None)
    if ct_registration is None:
        return scored
    from vict.ctreg import read_ct_registration

    T = read_ct_registration(ct_registration)["T_interval_from_pct"]
    if scored is not None and not np.allclose(T, scored, atol=1e-6):
        log.warning("%s: this interval-CT registration is not the one the metrics were scored with; rerun rule "
                    "evaluate", ct_registration)
    return T


def _read_comparison_volumes(pct: PathLike, vict: PathLike, interval_ct: PathLike, removed: PathLike,
                             side_mrecs: Mapping[str, PathLike], T_interval_from_pct: np.ndarray | None,
                             truth_dir: PathLike | None, pct_series_uid: str | None,
                             gt_series_uid: str | None) -> dict[str, CT]:
    """The comparison's volumes on the pCT grid, axis-aligned: ``pct``, ``vict``, ``gt`` (the interval CT
    resampled through ``T_interval_from_pct``, registered here if None: a call by hand), ``valid`` (where
    ``gt`` was measured), ``removed``, ``mrec_<side>`` and, with ``truth_dir``, ``protected``."""
    from vict.ctreg import register_ct, resample_to
    from vict.io import read_ct, read_image

    pct_ct = read_ct(pct, series_uid=pct_series_uid)
    vict_ct = read_ct(vict)
    gt_raw = read_ct(interval_ct, series_uid=gt_series_uid)
    if T_interval_from_pct is None:
        log.info("no interval-CT registration given (register_interval_ct's JSON, metrics or T): registering %s "
                 "to the pCT here", interval_ct)
        T_interval_from_pct = register_ct(pct_ct, gt_raw)["T_interval_from_pct"]
    gt_ct = resample_to(gt_raw, pct_ct, np.asarray(T_interval_from_pct, float))
    ones = CT(hu=np.ones(gt_raw.hu.shape, np.uint8), spacing=gt_raw.spacing, origin=gt_raw.origin,
              direction=gt_raw.direction)
    valid = resample_to(ones, pct_ct, T_interval_from_pct, default_hu=0, interpolation="nearest").hu > 0
    removed_ct = read_image(removed)
    mrecs = {side: read_image(p) for side, p in side_mrecs.items()}
    grids = [("viCT", vict_ct), ("removed mask", removed_ct), *((f"M_rec {s}", m) for s, m in mrecs.items())]
    for name, other in grids:
        if other.hu.shape != pct_ct.hu.shape or not np.allclose(other.origin, pct_ct.origin, atol=1e-3):
            raise VictError(f"{other.source}: the {name} is not on the pCT's grid {pct_ct.hu.shape}; give the "
                            "files that `vict update` wrote from this pCT")

    vols = {"pct": pct_ct, "vict": vict_ct, "gt": gt_ct, "valid": pct_ct.with_values(valid),
            "removed": removed_ct, **{f"mrec_{s}": m for s, m in mrecs.items()}}
    if truth_dir is not None:
        from vict.simulate.specimen import read_protected

        vols["protected"] = pct_ct.with_values(read_protected(truth_dir, like=pct_ct))
    return {k: axis_aligned(v) for k, v in vols.items()}


@dataclass(frozen=True)
class _Comparison:
    """The masks the comparison figure draws ([z, y, x] on the axis-aligned pCT grid) and its crop."""

    grid: SliceGrid
    box: tuple[slice, slice, slice]
    """The views' crop: the union of the sides' ROIs plus the pad."""
    removed: np.ndarray
    truth_change: np.ndarray
    """Interval CT air where the pCT has tissue."""
    roi: np.ndarray
    side_roi: dict[str, np.ndarray]
    false_air: np.ndarray
    missed: np.ndarray
    protected: np.ndarray | None
    protected_air: np.ndarray | None
    """Protected structures that the viCT made air (pCT tissue), anywhere in the grid."""


def _comparison_masks(vols: Mapping[str, CT], sides: Sequence[str], *, tau_hu: float, roi_margin_mm: float,
                      pad_mm: float) -> _Comparison:
    """Each side's evaluation ROI (:func:`vict.evaluate.roi_mask` of its ``M_rec``, where the interval CT was
    measured), the removed voxels and the viCT's disagreement with the interval CT."""
    from vict.evaluate import roi_mask

    grid = SliceGrid(vols["pct"])
    spacing_zyx = tuple(float(v) for v in vols["pct"].spacing[::-1])
    gt_air = vols["gt"].hu <= tau_hu
    vict_air = vols["vict"].hu <= tau_hu

    roi = np.zeros(grid.shape, bool)
    side_roi, boxes = {}, []
    for side in sides:
        m = vols[f"mrec_{side}"].hu != 0
        sub, box = roi_mask(m, spacing_zyx, roi_margin_mm)
        full = np.zeros(grid.shape, bool)
        full[box] = sub
        side_roi[side] = full & vols["valid"].hu.astype(bool)
        roi |= side_roi[side]
        boxes.append(bbox(full))
    box = union_box(*boxes) or tuple(slice(0, n) for n in grid.shape)
    false_air, missed = disagreement(vict_air, gt_air, roi)
    protected = vols["protected"].hu > 0 if "protected" in vols else None
    return _Comparison(
        grid=grid, box=grid.grow(box, pad_mm), removed=vols["removed"].hu != 0,
        truth_change=gt_air & (vols["pct"].hu > tau_hu), roi=roi, side_roi=side_roi, false_air=false_air,
        missed=missed, protected=protected,
        protected_air=None if protected is None else protected & vict_air & (vols["pct"].hu > tau_hu))


def _comparison_rows(cmp: _Comparison, vols: Mapping[str, CT], sides: Sequence[str]
                     ) -> tuple[list[tuple[str, int, str]], tuple[int, int, int], dict[str, int]]:
    """The slices: ``[(view, index, label)]`` (axial, coronal, one sagittal per side), ``index_zyx`` of the
    axial / coronal slices and each side's sagittal ``x`` index."""
    grid = cmp.grid
    k, j, i_mid = slice_index(cmp.removed, fallback=cmp.truth_change & cmp.roi)
    rows = [("axial", k, f"axial, z = {grid.mm(2, k):.1f} mm"),
            ("coronal", j, f"coronal, y = {grid.mm(1, j):.1f} mm")]
    sag = {}
    for side in sides:
        i = slice_index(cmp.removed & (vols[f"mrec_{side}"].hu != 0),
                        fallback=cmp.truth_change & cmp.side_roi[side])[2]
        sag[side] = i
        rows.append(("sagittal", i, f"sagittal {side}, x = {grid.mm(0, i):.1f} mm"))
    return rows, (k, j, i_mid), sag


def _draw_vict_overlays(ax, cmp: _Comparison, view: str, at: int, shape: tuple[int, int],
                        extent: Sequence[float]) -> None:
    """Removed, false air, missed (and protected false air) filled; protected structures and ROI outlined."""
    grid, box = cmp.grid, cmp.box
    layers = [(grid.view(cmp.removed, view, at, box)[0], REMOVED_RGBA),
              (grid.view(cmp.false_air, view, at, box)[0], FALSE_AIR_RGBA),
              (grid.view(cmp.missed, view, at, box)[0], MISSED_RGBA)]
    if cmp.protected_air is not None:
        layers.append((grid.view(cmp.protected_air, view, at, box)[0], PROTECTED_AIR_RGBA))
    ax.imshow(rgba(shape, layers), extent=extent, interpolation="nearest")
    if cmp.protected is not None:
        contour(ax, grid.view(cmp.protected, view, at, box)[0], extent, colors=PROTECTED_COLOUR,
                 linewidths=0.9, linestyles="dotted")
    contour(ax, grid.view(cmp.roi, view, at, box)[0], extent, colors=ROI_COLOUR, linewidths=0.8,
             linestyles="dashed")


def _draw_comparison_panels(plt, cmp: _Comparison, vols: Mapping[str, CT], rows: Sequence[tuple[str, int, str]],
                            window: Sequence[float]):
    """One row per slice, columns pCT, viCT with its overlays, interval CT; returns the figure."""
    grid, box = cmp.grid, cmp.box
    vmin, vmax = window_limits(window)
    columns = [("pct", "pCT"), ("vict", "viCT + update and errors"), ("gt", "interval CT (registered to pCT)")]
    # Row heights follow each view's height / width in mm, so no row is mostly margin.
    aspects = []
    for view, at, _ in rows:
        ext = grid.view(cmp.removed, view, at, box)[1]
        aspects.append(float(np.clip(abs(ext[3] - ext[2]) / abs(ext[1] - ext[0]), 0.3, 1.6)))
    panel_w = 3.6
    fig, axes = plt.subplots(len(rows), 3, figsize=(3 * panel_w + 1.7, panel_w * sum(aspects) + 1.0 * len(rows) + 1.6),
                             squeeze=False, gridspec_kw={"height_ratios": aspects})
    for r, (view, at, label) in enumerate(rows):
        for c, (key, title) in enumerate(columns):
            ax = axes[r, c]
            img, extent = grid.view(vols[key].hu, view, at, box)
            ax.imshow(img, cmap="gray", vmin=vmin, vmax=vmax, extent=extent, interpolation="nearest")
            if key == "vict":
                _draw_vict_overlays(ax, cmp, view, at, img.shape, extent)
            ax.set_title(f"{title}\n{label}", fontsize=9)
            decorate(ax, view, extent)
            if c == 0:
                scale_bar(ax, extent)
    return fig


def _comparison_legend(fig, cmp: _Comparison, roi_margin_mm: float) -> None:
    """The overlays' colours with their volumes (mL) at the bottom of the figure."""
    from matplotlib.patches import Patch

    mm3 = float(np.prod(cmp.grid.spacing))
    legend = [Patch(color=REMOVED_RGBA, label=f"removed by the update ({cmp.removed.sum() * mm3 / 1000:.2f} mL)"),
              Patch(color=FALSE_AIR_RGBA, label=f"false air: viCT air, interval CT tissue "
                                                f"({cmp.false_air.sum() * mm3 / 1000:.2f} mL in ROI)"),
              Patch(color=MISSED_RGBA, label=f"missed: viCT tissue, interval CT air "
                                             f"({cmp.missed.sum() * mm3 / 1000:.2f} mL in ROI)"),
              Patch(facecolor="none", edgecolor=ROI_COLOUR, linestyle="--",
                    label=f"evaluation ROI (M_rec + {roi_margin_mm:g} mm)")]
    if cmp.protected_air is not None:
        legend += [Patch(color=PROTECTED_AIR_RGBA, label=f"false air on protected structures: viCT air on kept "
                                                         f"pCT tissue ({cmp.protected_air.sum() * mm3 / 1000:.3f} mL)"),
                   Patch(facecolor="none", edgecolor=PROTECTED_COLOUR, linestyle=":", linewidth=1.2,
                         label="protected: lamina papyracea, skull base, orbit (truth)")]
    fig.legend(handles=legend, loc="lower center", ncol=2, fontsize=9, frameon=False)


def _comparison_title(fig, records: Mapping[str, dict], specimen: str, interval: str,
                      window: Sequence[float]) -> None:
    """Case, window and, from the metrics, each side's DSC of the viCT and the static pCT."""
    scores = "; ".join(
        f"{s}: DSC viCT {rec['viCT']['dsc']:.3f}, static pCT {rec['static_pCT']['dsc']:.3f}"
        for s, rec in records.items() if "viCT" in rec and "static_pCT" in rec)
    level, width = (float(v) for v in window)
    fig.suptitle(f"{specimen} {interval}: pCT, viCT and interval CT (window L {level:g} / W {width:g} HU; "
                 f"patient left on the image right)" + (f"\n{scores}" if scores else ""), fontsize=11)


def comparison_figure(
    pct: PathLike,
    vict: PathLike,
    interval_ct: PathLike,
    removed: PathLike,
    side_mrecs: Mapping[str, PathLike],
    out: PathLike,
    *,
    metrics_jsons: Mapping[str, PathLike] | None = None,
    ct_registration: PathLike | None = None,
    T_interval_from_pct: np.ndarray | None = None,
    truth_dir: PathLike | None = None,
    specimen: str = "",
    interval: str = "",
    window: Sequence[float] = (400, 2000),
    tau_hu: float = TAU_HU,
    roi_margin_mm: float = 3.0,
    pad_mm: float = 4.0,
    dpi: int = 150,
    pct_series_uid: str | None = None,
    gt_series_uid: str | None = None,
) -> dict[str, Any]:
    """pCT, viCT and interval CT through the operated region, with the update and its errors on the viCT.

    Rows: an axial and a coronal slice through the centroid of the removed voxels (both sides in view),
    and one sagittal slice per side through the centroid of that side's removed voxels; where nothing
    was removed, the centroid of the true change (interval CT air where the pCT has tissue) in the ROI.
    Columns: pCT, viCT with overlays, the interval CT resampled into the pCT grid. The views are cropped
    to the union of the sides' evaluation ROIs plus ``pad_mm``.

    Overlays on the viCT (inside the ROI, where the interval CT was measured): voxels removed by this
    interval's update (cyan), false air (viCT air, interval CT tissue; red), missed (viCT tissue,
    interval CT air; yellow); the ROI outline in green. With ``truth_dir`` (a synthetic specimen) the
    protected structures are outlined (dotted violet) and the viCT's air on them (pCT tissue that the
    viCT made air, anywhere in the grid: ``false_air_protected_ml``) is filled violet over the rest.

    Parameters
    ----------
    pct, vict, interval_ct
        DICOM folders or volumes (:func:`vict.io.read_ct`); the viCT is on the pCT's grid.
    removed
        ``removed.nrrd`` of the update (nonzero = set to air), pCT grid.
    side_mrecs
        ``{side: mrec_<side>.nrrd}``: each side's ``M_rec``, the seed of its ROI.
    out
        PNG to write.
    metrics_jsons
        ``{side: metrics.json}`` of :func:`vict.evaluate.evaluate_files`: the title shows their DSC, and
        without ``ct_registration`` the interval CT's registration is the copy they hold.
    ct_registration
        The interval CT's registration to the pCT as rule ``register_interval_ct`` wrote it
        (``register_ct/<specimen>/<interval>.json``, :func:`vict.ctreg.register_ct_files`): the one the
        evaluation scored with, which the study's rule passes.
    T_interval_from_pct
        The registration (4x4, pCT -> interval CT points), over either of the above. With none of the
        three (a call by hand) the interval CT is registered here (:func:`vict.ctreg.register_ct`).
    truth_dir
        Synthetic specimens: the ``truth/`` folder with the protected structures
        (:func:`vict.simulate.specimen.read_protected`); None for a real specimen.
    tau_hu, roi_margin_mm
        Cavity threshold and ROI margin, as in the evaluation.

    Returns
    -------
    dict
        ``path``, ``index_zyx`` (axial / coronal slice), ``sagittal_x`` per side, and the counts
        ``removed_voxels``, ``false_air_voxels``, ``missed_voxels`` (whole ROI, not only the slices) and,
        with ``truth_dir``, ``protected_false_air_voxels`` (whole grid).
    """
    if not side_mrecs:
        raise VictError("comparison_figure: give at least one side's M_rec (mrec_sides/mrec_<side>.nrrd)")
    records = _read_metrics(metrics_jsons) if metrics_jsons else {}
    T_interval_from_pct = _interval_transform(T_interval_from_pct, ct_registration, records)
    vols = _read_comparison_volumes(pct, vict, interval_ct, removed, side_mrecs, T_interval_from_pct, truth_dir,
                                    pct_series_uid, gt_series_uid)
    sides = list(side_mrecs)
    cmp = _comparison_masks(vols, sides, tau_hu=tau_hu, roi_margin_mm=roi_margin_mm, pad_mm=pad_mm)
    rows, index_zyx, sag = _comparison_rows(cmp, vols, sides)

    plt = pyplot()
    fig = _draw_comparison_panels(plt, cmp, vols, rows, window)
    _comparison_legend(fig, cmp, roi_margin_mm)
    _comparison_title(fig, records, specimen, interval, window)
    fig.tight_layout(rect=(0, 0.045, 1, 0.965))
    save_figure(plt, fig, out, dpi)
    result = {"path": str(out), "index_zyx": index_zyx, "sagittal_x": sag,
              "removed_voxels": int(cmp.removed.sum()), "false_air_voxels": int(cmp.false_air.sum()),
              "missed_voxels": int(cmp.missed.sum()),
              **({"protected_false_air_voxels": int(cmp.protected_air.sum())}
                 if cmp.protected_air is not None else {})}
    log.info("%s %s comparison figure: %s", specimen, interval, result)
    return result
