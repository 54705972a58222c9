"""Figures of one case: viCT against the interval CT, the ray-based update on a slice, reconstruction QC.

Slices are shown in the radiological convention of 3D Slicer: axial and coronal views have the patient's
left on the viewer's right (LPS +x to the right), axial views anterior at the top, coronal and sagittal
views superior at the top, and sagittal views anterior on the left. Axes are LPS millimetres of the pCT
frame (docs/design.md §5), so anisotropic voxels are drawn to scale. Volumes whose direction matrix is not the
identity are first re-indexed (axes permuted and flipped) so that their index axes run along +x, +y, +z
of LPS; an oblique direction is shown along the nearest axes.

- :func:`comparison_figure`: pCT, viCT and the registered interval CT side by side through the operated
  region, the update's removed voxels and the viCT's disagreement with the interval CT (inside the
  evaluation ROI of :func:`vict.evaluate.roi_mask`) on the viCT; on a synthetic specimen also the
  protected structures (lamina papyracea, skull base, orbit) and any air the viCT made on them.
- :func:`update_rays_figure`: one axial slice of the volume the update carved, the registered camera
  centres and origin near it, some of the update's rays in that plane, the registered surface cut by the
  plane, ``M_rec`` and the removed voxels.
- :func:`recon_qc_figure`: NeRF rounds, SfM numbers and registration residuals of one interval x side.
"""

from __future__ import annotations

import inspect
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
from vict.fsutil import atomic_file
from vict.io import CT

__all__ = ["slice_index", "axis_aligned", "disagreement", "comparison_figure", "update_rays_figure",
           "recon_qc_figure"]

log = logging.getLogger(__name__)

PathLike = str | os.PathLike

# Overlay colours (RGBA); the captions in report/case_*.rst name them.
REMOVED_RGBA = (0.0, 0.85, 1.0, 0.55)    # cyan: set to air by the update
FALSE_AIR_RGBA = (1.0, 0.15, 0.1, 0.85)  # red: viCT air where the interval CT has tissue
MISSED_RGBA = (1.0, 0.85, 0.0, 0.85)     # yellow: tissue left where the interval CT is air
PROTECTED_AIR_RGBA = (0.75, 0.1, 1.0, 0.95)  # violet: false air on protected structures (synthetic truth)
PROTECTED_COLOUR = "#d070ff"             # violet outline of the protected structures
MREC_RGBA = (0.25, 0.45, 1.0, 0.30)      # blue: M_rec, the reconstructed cavity
ROI_COLOUR = "lime"
SIDE_COLOURS = {"L": "magenta", "R": "darkorange"}

_VIEW_LETTERS = {  # (left, right, top, bottom) edge of each view
    "axial": ("R", "L", "A", "P"),
    "coronal": ("R", "L", "S", "I"),
    "sagittal": ("A", "P", "S", "I"),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def slice_index(mask: np.ndarray, *, fallback: np.ndarray | None = None) -> tuple[int, int, int]:
    """Voxel index ``(z, y, x)`` nearest the centroid of ``mask`` (arrays ``[z, y, x]``).

    An empty ``mask`` gives the centroid of ``fallback`` (e.g. the true change when the update removed
    nothing); both empty give the volume's centre.
    """
    for m in (mask, fallback):
        if m is not None and np.any(m):
            idx = np.argwhere(np.asarray(m))
            c = np.rint(idx.mean(axis=0)).astype(int)
            return tuple(int(v) for v in np.clip(c, 0, np.array(np.shape(m)) - 1))
    return tuple(int(n) // 2 for n in np.shape(mask))


def axis_aligned(ct: CT) -> CT:
    """The same volume re-indexed so that its direction is the identity (index x, y, z along LPS +x, +y, +z).

    Axes are permuted and flipped (no resampling); the origin moves to the new first voxel. An oblique
    direction is aligned to its nearest axes, with a warning, and is then only approximately in LPS.
    """
    D = np.asarray(ct.direction, float).reshape(3, 3)
    src = np.argmax(np.abs(D), axis=1)  # src[b]: index axis (x, y, z) that runs along LPS axis b
    if len(set(src.tolist())) != 3:
        raise VictError(f"{ct.source}: direction {D.tolist()} has no axis-aligned reading; resample the volume")
    signs = np.sign(D[np.arange(3), src])
    if not np.allclose(np.abs(D[np.arange(3), src]), 1.0, atol=1e-4):
        log.warning("%s: oblique direction %s shown along its nearest LPS axes", ct.source, D.round(4).tolist())
    if np.allclose(D, np.eye(3), atol=1e-6):
        return ct
    vol_xyz = np.transpose(ct.hu, (2, 1, 0)).transpose(tuple(src))
    n_xyz = np.array(ct.hu.shape[::-1])
    first = np.zeros(3)  # old index (x, y, z) of the new voxel 0
    for b in range(3):
        if signs[b] < 0:
            vol_xyz = np.flip(vol_xyz, axis=b)
            first[src[b]] = n_xyz[src[b]] - 1
    origin = (ct.index_to_lps @ np.append(first, 1.0))[:3]
    spacing = tuple(float(ct.spacing[a]) for a in src)
    return CT(hu=np.ascontiguousarray(vol_xyz.transpose(2, 1, 0)), spacing=spacing, origin=tuple(origin),
              direction=np.eye(3), meta=dict(ct.meta), source=ct.source)


def disagreement(vict_air: np.ndarray, gt_air: np.ndarray, roi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(false_air, missed)`` inside ``roi``: viCT air where the interval CT has tissue, and viCT tissue
    where the interval CT is air (bool arrays of one shape)."""
    vict_air, gt_air, roi = (np.asarray(a, bool) for a in (vict_air, gt_air, roi))
    return vict_air & ~gt_air & roi, ~vict_air & gt_air & roi


class _Grid:
    """LPS mm of an axis-aligned grid's voxel centres and the views' images and extents."""

    def __init__(self, ct: CT):
        self.origin = np.asarray(ct.origin, float)  # x, y, z
        self.spacing = np.asarray(ct.spacing, float)
        self.shape = ct.hu.shape  # z, y, x

    def mm(self, axis_xyz: int, index: float) -> float:
        return float(self.origin[axis_xyz] + self.spacing[axis_xyz] * index)

    def index(self, axis_xyz: int, mm: float) -> int:
        n = self.shape[2 - axis_xyz]
        return int(np.clip(np.rint((mm - self.origin[axis_xyz]) / self.spacing[axis_xyz]), 0, n - 1))

    def _edges(self, axis_xyz: int, sl: slice) -> tuple[float, float]:
        h = self.spacing[axis_xyz] / 2
        return self.mm(axis_xyz, sl.start) - h, self.mm(axis_xyz, sl.stop - 1) + h

    def view(self, vol: np.ndarray, view: str, at: int, box: tuple[slice, slice, slice]
             ) -> tuple[np.ndarray, list[float]]:
        """2-D image (rows top to bottom) of ``vol`` [z, y, x] in ``box``, and its extent in LPS mm."""
        zs, ys, xs = box
        if view == "axial":  # [y, x]: anterior (-y) at the top, patient left (+x) on the right
            (x0, x1), (y0, y1) = self._edges(0, xs), self._edges(1, ys)
            return vol[at, ys, xs], [x0, x1, y1, y0]
        if view == "coronal":  # [z, x], flipped so superior (+z) is up
            (x0, x1), (z0, z1) = self._edges(0, xs), self._edges(2, zs)
            return vol[zs, at, xs][::-1], [x0, x1, z0, z1]
        if view == "sagittal":  # [z, y], flipped so superior is up; anterior (-y) on the left
            (y0, y1), (z0, z1) = self._edges(1, ys), self._edges(2, zs)
            return vol[zs, ys, at][::-1], [y0, y1, z0, z1]
        raise ValueError(f"view must be axial, coronal or sagittal, got {view!r}")

    def grow(self, box: tuple[slice, slice, slice], pad_mm: float) -> tuple[slice, slice, slice]:
        out = []
        for a, sl in enumerate(box):  # a: numpy axis z, y, x
            p = int(np.ceil(pad_mm / self.spacing[2 - a]))
            out.append(slice(max(sl.start - p, 0), min(sl.stop + p, self.shape[a])))
        return tuple(out)


def _bbox(mask: np.ndarray) -> tuple[slice, slice, slice] | None:
    if not np.any(mask):
        return None
    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0) + 1
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))


def _union_box(*boxes) -> tuple[slice, slice, slice] | None:
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    return tuple(slice(min(b[a].start for b in boxes), max(b[a].stop for b in boxes)) for a in range(3))


def _rgba(shape: tuple[int, int], layers: Sequence[tuple[np.ndarray, tuple[float, ...]]]) -> np.ndarray:
    """Masks painted in order (later on top) into one RGBA image."""
    img = np.zeros((*shape, 4))
    for mask, colour in layers:
        img[np.asarray(mask, bool)] = colour
    return img


def _decorate(ax, view: str, extent: Sequence[float]) -> None:
    """Axis labels in LPS mm and the anatomical letters at the image edges."""
    names = {"axial": ("x", "y"), "coronal": ("x", "z"), "sagittal": ("y", "z")}[view]
    ax.set_xlabel(f"{names[0]} (mm, LPS)", fontsize=8)
    ax.set_ylabel(f"{names[1]} (mm, LPS)", fontsize=8)
    ax.tick_params(labelsize=7)
    left, right, top, bottom = _VIEW_LETTERS[view]
    from matplotlib import patheffects

    style = dict(transform=ax.transAxes, color="white", fontsize=9, fontweight="bold",
                 path_effects=[patheffects.withStroke(linewidth=1.5, foreground="black")])
    ax.text(0.02, 0.5, left, ha="left", va="center", **style)
    ax.text(0.98, 0.5, right, ha="right", va="center", **style)
    ax.text(0.5, 0.98, top, ha="center", va="top", **style)
    ax.text(0.5, 0.02, bottom, ha="center", va="bottom", **style)


_SCALE_BAR_MM = 10.0
"""Length of a slice's scale bar, a quarter of the view's width where that is under twice this."""


def _scale_bar(ax, extent: Sequence[float]) -> None:
    x0, x1 = sorted(extent[:2])
    y_lo, y_hi = sorted(extent[2:])
    length_mm = _SCALE_BAR_MM
    if x1 - x0 < 2 * length_mm:
        length_mm = max(round((x1 - x0) / 4), 1)
    # Bottom right, in data units; an axial view's y axis points down (posterior at the bottom).
    y = y_hi - 0.06 * (y_hi - y_lo) if extent[2] > extent[3] else y_lo + 0.06 * (y_hi - y_lo)
    xe = x1 - 0.05 * (x1 - x0)
    from matplotlib import patheffects

    ax.plot([xe - length_mm, xe], [y, y], color="white", lw=2.5, solid_capstyle="butt",
            path_effects=[patheffects.withStroke(linewidth=4.5, foreground="black")])
    ax.annotate(f"{length_mm:g} mm", (xe - length_mm / 2, y), xytext=(0, 3), textcoords="offset points",
                color="white", fontsize=7, ha="center", va="bottom",
                bbox=dict(boxstyle="square,pad=0.1", fc="black", ec="none", alpha=0.6))


def _contour(ax, mask2d: np.ndarray, extent: Sequence[float], **kw) -> None:
    m = np.asarray(mask2d, float)
    if m.min() < 0.5 < m.max():
        ax.contour(m, levels=[0.5], extent=extent, origin="upper", **kw)


def _window(window: Sequence[float]) -> tuple[float, float]:
    level, width = (float(v) for v in window)
    return level - width / 2, level + width / 2


def _read_T(metrics_jsons: Mapping[str, PathLike]) -> tuple[np.ndarray | None, dict[str, dict]]:
    records = {}
    for side, path in metrics_jsons.items():
        try:
            records[side] = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise VictError(f"{path}: not a readable metrics.json ({exc}); rerun `vict evaluate`") from exc
    for rec in records.values():
        T = rec.get("ct_registration", {}).get("T_interval_from_pct")
        if T is not None:
            return np.asarray(T, float), records
    return None, records


def _save(plt, fig, out: PathLike, dpi: int) -> None:
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)


def _read_comparison_volumes(pct: PathLike, vict: PathLike, interval_ct: PathLike, removed: PathLike,
                             side_mrecs: Mapping[str, PathLike], T_interval_from_pct: np.ndarray | None,
                             truth_dir: PathLike | None, pct_series_uid: str | None,
                             gt_series_uid: str | None) -> dict[str, CT]:
    """The comparison's volumes on the pCT grid, axis-aligned: ``pct``, ``vict``, ``gt`` (the interval CT
    resampled through ``T_interval_from_pct``, registered here if None), ``valid`` (where ``gt`` was
    measured), ``removed``, ``mrec_<side>`` and, with ``truth_dir``, ``protected``."""
    from vict.ctreg import register_ct, resample_to
    from vict.io import read_ct, read_image

    pct_ct = read_ct(pct, series_uid=pct_series_uid)
    vict_ct = read_ct(vict)
    gt_raw = read_ct(interval_ct, series_uid=gt_series_uid)
    if T_interval_from_pct is None:
        log.info("no metrics with the interval CT's registration: registering %s to the pCT", interval_ct)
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

    grid: _Grid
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

    grid = _Grid(vols["pct"])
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
        boxes.append(_bbox(full))
    box = _union_box(*boxes) or tuple(slice(0, n) for n in grid.shape)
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
    ax.imshow(_rgba(shape, layers), extent=extent, interpolation="nearest")
    if cmp.protected is not None:
        _contour(ax, grid.view(cmp.protected, view, at, box)[0], extent, colors=PROTECTED_COLOUR,
                 linewidths=0.9, linestyles="dotted")
    _contour(ax, grid.view(cmp.roi, view, at, box)[0], extent, colors=ROI_COLOUR, linewidths=0.8,
             linestyles="dashed")


def _draw_comparison_panels(plt, cmp: _Comparison, vols: Mapping[str, CT], rows: Sequence[tuple[str, int, str]],
                            window: Sequence[float]):
    """One row per slice, columns pCT, viCT with its overlays, interval CT; returns the figure."""
    grid, box = cmp.grid, cmp.box
    vmin, vmax = _window(window)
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
            _decorate(ax, view, extent)
            if c == 0:
                _scale_bar(ax, extent)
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
        ``{side: metrics.json}`` of :func:`vict.evaluate.evaluate_files`: the interval CT's registration
        ``T_interval_from_pct`` is taken from them (the evaluation's alignment), and the titles show DSC.
    T_interval_from_pct
        The registration (4x4, pCT -> interval CT points) when no metrics are given; with neither, the
        interval CT is registered here (:func:`vict.ctreg.register_ct`).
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
    records: dict[str, dict] = {}
    if T_interval_from_pct is None and metrics_jsons:
        T_interval_from_pct, records = _read_T(metrics_jsons)
    vols = _read_comparison_volumes(pct, vict, interval_ct, removed, side_mrecs, T_interval_from_pct, truth_dir,
                                    pct_series_uid, gt_series_uid)
    sides = list(side_mrecs)
    cmp = _comparison_masks(vols, sides, tau_hu=tau_hu, roi_margin_mm=roi_margin_mm, pad_mm=pad_mm)
    rows, index_zyx, sag = _comparison_rows(cmp, vols, sides)

    plt = _plt()
    fig = _draw_comparison_panels(plt, cmp, vols, rows, window)
    _comparison_legend(fig, cmp, roi_margin_mm)
    _comparison_title(fig, records, specimen, interval, window)
    fig.tight_layout(rect=(0, 0.045, 1, 0.965))
    _save(plt, fig, out, dpi)
    result = {"path": str(out), "index_zyx": index_zyx, "sagittal_x": sag,
              "removed_voxels": int(cmp.removed.sum()), "false_air_voxels": int(cmp.false_air.sum()),
              "missed_voxels": int(cmp.missed.sum()),
              **({"protected_false_air_voxels": int(cmp.protected_air.sum())}
                 if cmp.protected_air is not None else {})}
    log.info("%s %s comparison figure: %s", specimen, interval, result)
    return result


def _update_defaults() -> dict[str, Any]:
    from vict.update import update_volume

    return {k: p.default for k, p in inspect.signature(update_volume).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _in_plane_rays(starts: np.ndarray, ends: np.ndarray, z_mm: float, tol_mm: float, *, max_starts: int,
                   per_start: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``per_start`` rays (spread in angle) of up to ``max_starts`` ray starts, both ends within
    ``tol_mm`` of the plane ``z = z_mm``; as ``[(start (3,), ends (n, 3))]``."""
    near = (np.abs(starts[:, 2] - z_mm) <= tol_mm) & (np.abs(ends[:, 2] - z_mm) <= tol_mm)
    if not near.any():
        return []
    starts, ends = starts[near], ends[near]
    uniq, inverse = np.unique(np.round(starts, 6), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(np.abs(uniq[:, 2] - z_mm))[:max_starts]  # the starts nearest the plane
    out = []
    for u in sorted(order):
        e = ends[inverse == u]
        d = e[:, :2] - uniq[u, :2]
        ang = np.arctan2(d[:, 1], d[:, 0])
        pick = np.argsort(ang)[np.unique(np.linspace(0, len(e) - 1, min(per_start, len(e))).round().astype(int))]
        out.append((uniq[u], e[pick]))
    return out


def _read_update_volumes(source: PathLike, removed: PathLike, mrec: PathLike, source_series_uid: str | None
                         ) -> tuple[CT, np.ndarray, np.ndarray]:
    """The volume the update carved, axis-aligned, and its removed and ``M_rec`` masks (checked on its grid)."""
    from vict.io import read_ct, read_image

    src = read_ct(source, series_uid=source_series_uid)
    rem_ct, mrec_ct = read_image(removed), read_image(mrec)
    for name, other in (("removed mask", rem_ct), ("M_rec", mrec_ct)):
        if other.hu.shape != src.hu.shape or not np.allclose(other.origin, src.origin, atol=1e-3):
            raise VictError(f"{other.source}: the {name} is not on the grid of {source}; give the files of "
                            "one `vict update` run")
    src, rem_ct, mrec_ct = (axis_aligned(c) for c in (src, rem_ct, mrec_ct))
    return src, rem_ct.hu != 0, mrec_ct.hu != 0


def _side_rays(folder: Path, z_mm: float, *, mode: str, opts: Mapping[str, Any], plane_tol_mm: float,
               near_mm: float, max_starts: int, rays_per_start: int,
               carved: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """One side's register folder in the plane ``z = z_mm``: ``section`` (the registered surface cut by it),
    ``centres`` of the cameras and the ``near`` ones, the ``origin`` (or None) and the update's ``rays`` in
    the plane (:func:`_in_plane_rays`): ``carved`` (starts, ends) as the update wrote them, else cast again."""
    import trimesh

    from vict.io import read_fcsv, read_stl
    from vict.update import camera_poses, depth_segments

    mesh = read_stl(folder / "registered.stl")
    cams = read_fcsv(folder / "registered_cameras.fcsv")
    is_origin = np.array([lab == "origin" for lab in cams.labels])
    centres = cams.points_lps[~is_origin]
    origin = cams.points_lps[is_origin][0] if is_origin.any() else None
    section = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, z_mm])
    if carved is not None:
        starts, ends = (np.asarray(a, float) for a in carved)
        starts = np.broadcast_to(starts, ends.shape) if len(starts) == 1 else starts
    elif mode == "occlusion":
        # The update's own ray casting (same cameras, pixel grid and depth filter).
        starts, ends, _ = depth_segments(
            np.asarray(mesh.vertices, float), np.asarray(mesh.faces),
            camera_poses(folder / "registered_cameras.json"), max_cameras=int(opts["occlusion_max_cameras"]),
            pixels=tuple(int(n) for n in opts["occlusion_pixels"]),
            depth_filter=int(opts["occlusion_depth_filter"]))
    else:
        if origin is None:
            raise VictError(f"{folder / 'registered_cameras.fcsv'}: no point labelled 'origin' for the "
                            "paper mode's rays")
        ends = np.asarray(mesh.vertices, float)
        starts = np.broadcast_to(origin, ends.shape)
    rays = _in_plane_rays(starts, ends, z_mm, plane_tol_mm, max_starts=1 if mode == "paper" else max_starts,
                          per_start=rays_per_start * (max_starts if mode == "paper" else 1))
    near = np.abs(centres[:, 2] - z_mm) <= near_mm
    return {"section": section, "centres": centres, "near": near, "origin": origin, "rays": rays}


def _rays_crop(grid: _Grid, k: int, mrec_m: np.ndarray, sides: Mapping[str, dict[str, Any]], pad_mm: float
               ) -> tuple[slice, slice, slice]:
    """Crop of slice ``k``: M_rec's box in this slice and the sections and near cameras, plus the margin."""
    xy_pts = []
    for s in sides.values():
        xy_pts += [s["section"].reshape(-1, 3)[:, :2], s["centres"][s["near"], :2]]
    pts = np.concatenate([p for p in xy_pts if len(p)] or [np.zeros((0, 2))])
    mrec_box = _bbox(mrec_m[k:k + 1]) or _bbox(mrec_m)
    ys = [grid.mm(1, mrec_box[1].start), grid.mm(1, mrec_box[1].stop - 1)] if mrec_box else []
    xs = [grid.mm(0, mrec_box[2].start), grid.mm(0, mrec_box[2].stop - 1)] if mrec_box else []
    xs += pts[:, 0].tolist()
    ys += pts[:, 1].tolist()
    if not xs:
        return (slice(k, k + 1), slice(0, grid.shape[1]), slice(0, grid.shape[2]))
    box = (slice(k, k + 1), slice(grid.index(1, min(ys)), grid.index(1, max(ys)) + 1),
           slice(grid.index(0, min(xs)), grid.index(0, max(xs)) + 1))
    return (slice(k, k + 1), *grid.grow(box, pad_mm)[1:])


def _draw_update_slice(plt, grid: _Grid, src: CT, mrec_m: np.ndarray, removed_m: np.ndarray, k: int,
                       box: tuple[slice, slice, slice], window: Sequence[float]):
    """The axial slice ``k`` in ``box`` with M_rec and the removed voxels over it: ``(fig, ax, extent)``."""
    vmin, vmax = _window(window)
    img, extent = grid.view(src.hu, "axial", k, box)
    w_mm, h_mm = abs(extent[1] - extent[0]), abs(extent[2] - extent[3])
    fig_w = 11.0
    fig, ax = plt.subplots(figsize=(fig_w, min(max(fig_w * h_mm / w_mm, 5.0), 14.0) + 1.2))
    ax.imshow(img, cmap="gray", vmin=vmin, vmax=vmax, extent=extent, interpolation="nearest")
    overlay = _rgba(img.shape, [(grid.view(mrec_m, "axial", k, box)[0], MREC_RGBA),
                                (grid.view(removed_m, "axial", k, box)[0], REMOVED_RGBA)])
    ax.imshow(overlay, extent=extent, interpolation="nearest")
    return fig, ax, extent


def _draw_side_rays(ax, side: str, s: Mapping[str, Any], z_mm: float, near_mm: float
                    ) -> tuple[list, dict[str, int]]:
    """One side's section, in-plane rays, camera path and origin; its legend handles and counts."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    colour = SIDE_COLOURS.get(side, "white")
    if len(s["section"]):
        ax.add_collection(LineCollection(s["section"][:, :, :2], colors=colour, linewidths=1.2))
    segs = [np.stack([start[:2], e[:2]]) for start, ends in s["rays"] for e in ends]
    if segs:
        ax.add_collection(LineCollection(segs, colors="gold", linewidths=0.7, alpha=0.9))
    c = s["centres"]
    ax.plot(c[:, 0], c[:, 1], "-", color=colour, lw=0.6, alpha=0.35)
    ax.plot(c[s["near"], 0], c[s["near"], 1], "o", ms=4, mfc=colour, mec="white", mew=0.5)
    for start, _ in s["rays"]:
        ax.plot(start[0], start[1], "o", ms=6, mfc="gold", mec="black", mew=0.6)
    if s["origin"] is not None:
        o = s["origin"]
        ax.plot(o[0], o[1], "*", ms=14, mfc=colour, mec="white", mew=0.8)
        ax.annotate(f"origin {side} ({o[2] - z_mm:+.1f} mm off the plane)", (o[0], o[1]), xytext=(6, 6),
                    textcoords="offset points", color="white", fontsize=8)
    handles = [Line2D([], [], color=colour, lw=1.2, label=f"{side}: registered surface in this plane"),
               Line2D([], [], ls="", marker="o", ms=5, mfc=colour, mec="white",
                      label=f"{side}: camera centres within {near_mm:g} mm ({int(s['near'].sum())}; "
                            "line: whole path, projected)")]
    return handles, {"cameras_near": int(s["near"].sum()), "rays_drawn": len(segs)}


def _update_axes_title(ax, extent: Sequence[float], *, specimen: str, interval: str, mode: str, z_mm: float,
                       source_label: str, window: Sequence[float]) -> None:
    """Limits, LPS labels and letters, scale bar and the title (case, mode, slice, window)."""
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    _decorate(ax, "axial", extent)
    _scale_bar(ax, extent)
    level, width = (float(v) for v in window)
    ax.set_title(f"{specimen} {interval}: ray-based update ({mode} mode) on the axial slice z = {z_mm:.1f} mm\n"
                 f"under: {source_label}; window L {level:g} / W {width:g} HU; patient left on the image right",
                 fontsize=10)


def _update_legend(ax, side_handles: Sequence, mode: str, plane_tol_mm: float) -> None:
    """The overlays, each side's handles, the rays and the origin, under the axes."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ray_text = ("pixel rays of the update's cameras (gold dots) to the first surface hit"
                if mode == "occlusion" else "rays from the origin o_c to mesh vertices")
    handles = [Patch(color=MREC_RGBA, label="M_rec (reconstructed cavity)"),
               Patch(color=REMOVED_RGBA, label="removed: tissue set to air"),
               *side_handles,
               Line2D([], [], color="gold", lw=1, label=f"{ray_text}, within {plane_tol_mm:g} mm of the plane"),
               Line2D([], [], ls="", marker="*", ms=10, mfc="white", mec="black",
                      label="camera origin o_c (its distance from the plane, + superior)")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
              frameon=False)


def update_rays_figure(
    source: PathLike,
    removed: PathLike,
    mrec: PathLike,
    registered: Mapping[str, PathLike],
    out: PathLike,
    *,
    mode: str | None = None,
    update_options: Mapping[str, Any] | None = None,
    specimen: str = "",
    interval: str = "",
    source_label: str = "pCT",
    window: Sequence[float] = (400, 2000),
    plane_tol_mm: float = 1.0,
    near_mm: float = 3.0,
    max_starts: int = 4,
    rays_per_start: int = 9,
    pad_mm: float = 4.0,
    dpi: int = 150,
    source_series_uid: str | None = None,
    rays: PathLike | None = None,
) -> dict[str, Any]:
    """The ray-based update on one axial slice through the centroid of the removed voxels.

    Drawn on the volume the update carved (``source``: the pCT, or the previous interval's viCT in the
    sequential chain): ``M_rec`` (blue) and the removed voxels (cyan); per side, the registered surface
    cut by the slice plane (its contour), the registered camera centres within ``near_mm`` of the plane
    (dots; the rest of the trajectory projected, faint), the camera ``origin`` (star), and some of the
    update's rays that lie in the plane (both ends within ``plane_tol_mm``): in occlusion mode the
    pixel rays of the update's cameras up to the surface they hit (:mod:`vict.update`, same cameras,
    pixel grid and depth filter), in paper mode the rays from the origin to the mesh vertices.

    Parameters
    ----------
    source, removed, mrec
        The updated volume's input and the update's ``removed.nrrd`` and ``mrec.nrrd`` (same grid).
    registered
        ``{side: register folder}`` with ``registered.stl``, ``registered_cameras.fcsv`` and
        ``registered_cameras.json`` (LPS mm).
    rays
        The update's ``rays.npz`` (:func:`vict.update.read_rays`): the rays it carved, drawn as they are
        (the study's figures); None casts them again from the register folders and ``update_options``.
    mode, update_options
        The update's options as rule update got them (``mode``, ``occlusion_max_cameras``,
        ``occlusion_pixels``, ``occlusion_depth_filter``; others are ignored), defaults those of
        :func:`vict.update.update_volume`; ``mode`` overrides the options' mode.

    Returns
    -------
    dict
        ``path``, ``index_zyx`` of the slice, and per side the number of ``cameras_near`` the plane and
        of ``rays_drawn``.
    """
    opts = {**_update_defaults(), **dict(update_options or {})}
    mode = mode or opts["mode"]
    if mode not in ("paper", "occlusion"):
        raise ValueError(f"update_rays_figure: mode must be 'paper' or 'occlusion', got {mode!r}")
    if not registered:
        raise VictError("update_rays_figure: give at least one side's register folder")
    src, removed_m, mrec_m = _read_update_volumes(source, removed, mrec, source_series_uid)
    grid = _Grid(src)
    k = slice_index(removed_m, fallback=mrec_m)[0]
    z_mm = grid.mm(2, k)
    carved = None
    if rays is not None:
        from vict.update import read_rays

        rays_mode, carved = read_rays(rays)
        if rays_mode != mode or len(carved) != len(registered):
            raise VictError(f"{rays}: rays of a {rays_mode}-mode update of {len(carved)} side(s), but the figure "
                            f"draws {mode} mode for {len(registered)}; pass this update's rays.npz")
    sides = {side: _side_rays(Path(folder), z_mm, mode=mode, opts=opts, plane_tol_mm=plane_tol_mm, near_mm=near_mm,
                              max_starts=max_starts, rays_per_start=rays_per_start,
                              carved=None if carved is None else carved[k])
             for k, (side, folder) in enumerate(registered.items())}
    box = _rays_crop(grid, k, mrec_m, sides, pad_mm)

    plt = _plt()
    fig, ax, extent = _draw_update_slice(plt, grid, src, mrec_m, removed_m, k, box, window)
    side_handles, counts = [], {}
    for side, s in sides.items():
        handles, counts[side] = _draw_side_rays(ax, side, s, z_mm, near_mm)
        side_handles += handles
    _update_axes_title(ax, extent, specimen=specimen, interval=interval, mode=mode, z_mm=z_mm,
                       source_label=source_label, window=window)
    _update_legend(ax, side_handles, mode, plane_tol_mm)
    fig.tight_layout()
    _save(plt, fig, out, dpi)
    result = {"path": str(out), "index_zyx": (k, *slice_index(removed_m, fallback=mrec_m)[1:]), "sides": counts}
    log.info("%s %s update figure: %s", specimen, interval, result)
    return result


def _load_json(path: PathLike | None, what: str) -> dict | None:
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        p = p / {"NeRF qc": "qc.json", "SfM report": "sfm_report.json", "registration report":
                 "register_report.json"}[what]
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise VictError(f"{p}: not a readable {what} ({exc}); rerun the stage that writes it") from exc


def _fmt(v: Any) -> str:
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) if len(v) <= 4 else f"{len(v)} items"
    return str(v)


def _round_axis(ax, rounds: Sequence[int]) -> None:
    """Integer ticks at the rounds, half a round of margin either side."""
    ax.set_xticks(list(rounds))
    ax.set_xlim(min(rounds) - 0.5, max(rounds) + 0.5)


def recon_qc_figure(
    nerf_qc: PathLike,
    sfm_report: PathLike,
    register_report: PathLike,
    out: PathLike,
    *,
    specimen: str = "",
    interval: str = "",
    side: str = "",
    dpi: int = 150,
) -> dict[str, Any]:
    """Quality of one reconstruction: NeRF rounds, SfM numbers, registration residuals and LOO TRE.

    Panels: train and held-out PSNR per NeRF round; the median relative depth change between rounds
    (the convergence test, with its tolerance) and, where ``qc.json`` has them, the median depth errors
    against truth (``*depth_error*`` keys: relative in %, ``*_mm`` in mm); the SfM report's numbers; and
    per landmark the registration residual and the leave-one-out TRE, with the FRE.

    Parameters
    ----------
    nerf_qc, sfm_report, register_report
        ``nerf/qc.json``, ``sfm/sfm_report.json`` and ``register_report.json`` (or their folders).

    Returns
    -------
    dict
        ``path``, ``rounds`` (the round numbers drawn), ``depth_error_keys`` found and ``landmarks``.
    """
    qc = _load_json(nerf_qc, "NeRF qc")
    sfm = _load_json(sfm_report, "SfM report")
    reg = _load_json(register_report, "registration report")
    rounds = qc.get("rounds") or []
    if not rounds:
        raise VictError(f"{nerf_qc}: the NeRF qc has no rounds; rerun the nerf stage")
    r = [int(e.get("round", n)) for n, e in enumerate(rounds)]

    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    for key, style, label in (("train_psnr_db", "s--", "training"), ("heldout_psnr_db", "o-", "held-out")):
        y = [e.get(key) for e in rounds]
        if any(v is not None for v in y):
            ax.plot(r, [np.nan if v is None else v for v in y], style, label=label)
    ax.set(xlabel="round", ylabel="PSNR (dB)", title="NeRF: PSNR per round")
    _round_axis(ax, r)
    ax.margins(y=0.15)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    for x, e in zip(r, rounds):
        note = f"{e.get('iterations', '?')} it" + (", depth-sup." if e.get("depth_supervised") else "")
        ax.annotate(note, (x, e.get("train_psnr_db") or np.nan), xytext=(0, 8), textcoords="offset points",
                    ha="center", fontsize=7)

    ax = axes[0, 1]
    keys = sorted({k for e in rounds for k in e if "depth_error" in k})
    rel_keys = [k for k in keys if not k.endswith("_mm")]
    mm_keys = [k for k in keys if k.endswith("_mm")]
    change = [e.get("median_rel_depth_change") for e in rounds]
    if any(v is not None for v in change):
        ax.plot(r, [np.nan if v is None else 100 * v for v in change], "o-", color="k",
                label="median rel. depth change from previous round")
        tol = (qc.get("settings") or {}).get("tol")
        if tol is not None:
            ax.axhline(100 * tol, color="k", ls=":", lw=1, label=f"tolerance {100 * tol:g} %")
        last = change[-1]
        if last is not None:
            verdict = "converged" if tol is not None and last < tol else "not converged"
            ax.annotate(f"{100 * last:.1f} % ({verdict})", (r[-1], 100 * last), xytext=(0, -10),
                        textcoords="offset points", ha="center", va="top", fontsize=8)
    for key in rel_keys:
        ax.plot(r, [np.nan if e.get(key) is None else 100 * e[key] for e in rounds], "s--",
                label=key.replace("median_rel_depth_error_", "median rel. depth error vs truth: "))
    ax.set(xlabel="round", ylabel="relative depth (%)", title="NeRF: depth convergence and error")
    if mm_keys:
        twin = ax.twinx()
        for key in mm_keys:
            twin.plot(r, [np.nan if e.get(key) is None else e[key] for e in rounds], "^-.", label=key)
        twin.set_ylabel("depth error (mm)")
        twin.legend(fontsize=7, loc="lower right")
    if not keys:
        ax.text(0.5, 0.12, "no depth error vs truth in qc.json", transform=ax.transAxes, ha="center",
                fontsize=9, color="0.4")
    if not rel_keys and all(v is None for v in change):
        ax.text(0.5, 0.5, "one round: no depth change", transform=ax.transAxes, ha="center", fontsize=9,
                color="0.4")
    _round_axis(ax, r)
    ax.set_ylim(bottom=0)
    ax.margins(y=0.25)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left")

    ax = axes[1, 0]
    ax.axis("off")
    lines = [("registered / total frames", f"{sfm.get('registered', '?')} / {sfm.get('total', '?')}"),
             ("mean reprojection error", f"{_fmt(sfm.get('mean_reprojection_error_px'))} px"),
             ("mean keypoints per frame", _fmt(sfm.get("mean_keypoints_per_frame"))),
             ("3D points", _fmt(sfm.get("points3D"))),
             ("mean track length", _fmt(sfm.get("mean_track_length"))),
             ("camera model, matching", f"{sfm.get('camera_model', '?')}, {sfm.get('matching', '?')}"),
             ("reconstructions", _fmt(sfm.get("num_reconstructions"))),
             ("unregistered frames", _fmt(sfm.get("unregistered", []) or "none")),
             ("SfM time", f"{_fmt(sfm.get('wall_s'))} s"),
             ("", ""),
             ("NeRF frames (held out)", f"{qc.get('frames', '?')} ({qc.get('held_out', '?')})"),
             ("NeRF render size, device", f"{qc.get('render_width', '?')}x{qc.get('render_height', '?')}, "
                                          f"{qc.get('device', '?')}"),
             ("NeRF time", f"{_fmt(qc.get('seconds'))} s over {len(rounds)} round(s)")]
    ax.set_title("SfM (COLMAP) and NeRF", fontsize=11)
    for n, (name, value) in enumerate(lines):
        ax.text(0.02, 0.95 - n * 0.072, name, transform=ax.transAxes, fontsize=9, va="top")
        ax.text(0.55, 0.95 - n * 0.072, value, transform=ax.transAxes, fontsize=9, va="top", family="monospace")

    ax = axes[1, 1]
    lm = reg.get("landmarks") or {}
    residuals = reg.get("final_residuals_mm") or lm.get("residuals_mm") or {}
    tre = lm.get("loo_tre_mm") or {}
    labels = list(residuals) or list(tre)
    if labels:
        x = np.arange(len(labels))
        width = 0.38
        ax.bar(x - width / 2, [residuals.get(k, np.nan) for k in labels], width, label="residual (fit)")
        ax.bar(x + width / 2, [np.nan if tre.get(k) is None else tre[k] for k in labels], width,
               label="leave-one-out TRE")
        fre = reg.get("fre_mm", lm.get("fre_mm"))
        if fre is not None:
            ax.axhline(fre, color="k", ls="--", lw=1, label=f"FRE {fre:.2f} mm (RMS)")
        ax.set_xticks(x)
        ax.set_xticklabels([k.removeprefix(f"{side}_") for k in labels], rotation=30, ha="right", fontsize=8)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no landmark residuals in register_report.json", transform=ax.transAxes,
                ha="center")
    scale = reg.get("scale")
    ax.set(ylabel="distance (mm)", title=f"registration ({reg.get('mode', '?')}, {len(labels)} landmarks"
                                         + (f", scale {scale:.3g} mm/unit)" if scale is not None else ")"))
    ax.grid(alpha=0.3, axis="y")

    fig.suptitle(f"{specimen} {interval} {side}: reconstruction quality", fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return {"path": str(out), "rounds": r, "depth_error_keys": keys, "landmarks": labels}
