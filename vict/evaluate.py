"""Evaluate a viCT against the registered interval CT inside one side's ROI (docs/design.md §6 "Evaluate", §7).

Cavity masks are ``HU <= tau`` (air). The ROI is the side's ``M_rec`` dilated by
``roi_margin_mm`` with an ellipsoidal structuring element that respects
anisotropic voxels. Inside it the viCT's cavity is compared with the interval
CT's (the ground truth) by :func:`vict.metrics.compare_masks`, and so is the
unchanged pCT's: the static-navigation baseline shown beside viCT.

What the update removed is scored by :func:`vict.metrics.resection_metrics`
over the side's half of the head (:func:`side_region`, split at the pCT's
sagittal midline), not the ROI: the ROI grows from the reconstruction itself,
so tissue removed where no camera looked would fall outside it and never count
as missed.

All volumes share the pCT grid (arrays ``[z, y, x]``). A real interval CT lies
in its own scanner frame, so :func:`evaluate_files` first registers it to the
pCT (:func:`vict.ctreg.register_ct`) and resamples it into the pCT grid.
"""

from __future__ import annotations

import json
import logging
import os
import time
from typing import Any

import numpy as np
from scipy import ndimage

from vict.ct_constants import TAU_HU
from vict.errors import VictError
from vict.fsutil import atomic_file
from vict.io import CT
from vict.metrics import RESECTION_KEYS, compare_masks, metrics_json, resection_metrics
from vict.update import structuring_element

__all__ = ["roi_mask", "side_region", "evaluate_case", "evaluate_files"]

log = logging.getLogger(__name__)

_METRIC_KEYS = ("dsc", "jaccard", "hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2", *RESECTION_KEYS)
#: False air deeper than this into the interval CT's tissue is ``false_air_deep_ml`` (mm).
DEEP_MM = 0.5


def _spacing_zyx(ct: CT) -> tuple[float, float, float]:
    return tuple(float(v) for v in ct.spacing[::-1])


def _same_grid(a: CT, b: CT) -> bool:
    return (a.hu.shape == b.hu.shape and np.allclose(a.spacing, b.spacing, atol=1e-4)
            and np.allclose(a.origin, b.origin, atol=1e-3)
            and np.allclose(np.asarray(a.direction, float), np.asarray(b.direction, float), atol=1e-5))


def roi_mask(m_rec: np.ndarray, spacing_zyx: tuple[float, float, float], margin_mm: float
             ) -> tuple[np.ndarray, tuple[slice, slice, slice]]:
    """``M_rec`` dilated by ``margin_mm`` (ellipsoid in mm), inside its bounding box.

    Returns the dilated mask cropped to ``box`` and ``box``, the slices of the full grid it covers
    (M_rec's bounding box grown by the margin and clipped to the grid). An empty ``M_rec`` gives an
    empty box.
    """
    m_rec = np.asarray(m_rec, bool)
    footprint = structuring_element(margin_mm, spacing_zyx)
    if not m_rec.any():
        return np.zeros((0, 0, 0), bool), (slice(0, 0),) * 3
    half = [(n - 1) // 2 for n in footprint.shape]
    box = []
    for axis in range(3):
        hit = np.flatnonzero(m_rec.any(axis=tuple(a for a in range(3) if a != axis)))
        box.append(slice(max(int(hit[0]) - half[axis], 0), min(int(hit[-1]) + half[axis] + 1, m_rec.shape[axis])))
    box_t = tuple(box)
    return ndimage.binary_dilation(m_rec[box_t], structure=footprint), box_t


def side_region(ct: CT, side: str, *, midline_x_lps: float | None = None) -> tuple[np.ndarray, float]:
    """The voxels of one side of the head: bool ``[z, y, x]`` on ``ct``'s grid, and the midline used.

    The head is split by the sagittal plane ``x_LPS = midline_x_lps`` (LPS +x is the patient's left):
    ``L`` holds the voxel centres with ``x >= midline``, ``R`` those with ``x < midline``, so each voxel
    belongs to exactly one side. The default midline is the LPS x of the grid's centre (a head CT is
    centred on the head; the synthetic heads are built symmetric about it, x = 0).
    """
    if side not in ("L", "R"):
        raise VictError(f"side must be 'L' or 'R', got {side!r}")
    n_xyz = np.array(ct.hu.shape[::-1], float)
    A = ct.index_to_lps
    if midline_x_lps is None:
        midline_x_lps = float((A @ np.append((n_xyz - 1) / 2, 1.0))[0])
    # x_LPS of voxel (i, j, k) = origin_x + sum over index axes of A[0, axis] * index
    x = float(A[0, 3]) - midline_x_lps
    x = x + sum(A[0, a] * np.arange(int(n_xyz[a])).reshape([-1 if b == 2 - a else 1 for b in range(3)])
                for a in range(3))
    x = np.broadcast_to(x, ct.hu.shape)
    return (x >= 0) if side == "L" else (x < 0), float(midline_x_lps)


def evaluate_case(
    vict_ct: CT,
    gt_ct_in_pct_grid: CT,
    m_rec: np.ndarray,
    *,
    pct: CT | None = None,
    tau_hu: float = TAU_HU,
    roi_margin_mm: float = 3.0,
    valid: np.ndarray | None = None,
    distance_spacing: str = "exact",
    side: str | None = None,
    midline_x_lps: float | None = None,
    protected: np.ndarray | None = None,
) -> dict[str, Any]:
    """Metrics of viCT (and of the static pCT) against ground truth in the ROI of one side.

    With ``pct``, also what the update removed (:func:`vict.metrics.resection_metrics`, tissue =
    ``HU > tau_hu``) over the side's half of the head (:func:`side_region`) inside ``valid``.

    Parameters
    ----------
    vict_ct
        The updated CT, in the pCT grid.
    gt_ct_in_pct_grid
        The interval CT, already registered and resampled into the same grid.
    m_rec
        bool ``[z, y, x]``, this side's reconstructed-cavity mask from the update, same grid.
    pct
        The unchanged pCT (same grid) for the static-navigation baseline; None skips it.
    tau_hu
        Cavity threshold: a voxel is cavity (air) where ``HU <= tau_hu``.
    roi_margin_mm
        Dilation of ``m_rec`` that makes the ROI, in mm (ellipsoid on anisotropic grids).
    valid
        Optional bool ``[z, y, x]``: voxels where the ground truth was measured (inside the interval
        CT's field of view); the ROI is restricted to them.
    distance_spacing
        Passed to :func:`vict.metrics.compare_masks` (``"exact"`` or the paper's ``"mean"``).
    side, midline_x_lps
        The side (``"L"`` / ``"R"``) whose half of the head the resection metrics count over, and the
        midline of :func:`side_region`; ``side=None`` counts over the whole grid.
    protected
        Optional bool ``[z, y, x]``: structures the surgery keeps (synthetic truth); gives
        ``false_air_protected_ml`` (else it is ``nan``, not measured).

    Returns
    -------
    dict
        ``{"viCT": metrics, "static_pCT": metrics (only with pct), "roi_voxels": n}``, the metrics as
        :func:`vict.metrics.compare_masks` returns them (``inf`` where a mask is empty) and, with
        ``pct``, those of :func:`vict.metrics.resection_metrics` (``nan`` where undefined: the static
        pCT removes nothing, so its ``removed_precision`` is undefined) and ``resection_region`` (how
        they were counted); with ``valid`` also ``roi_voxels_outside_fov``, the ROI voxels it removed.

    Raises
    ------
    VictError
        The volumes are not on one grid, or ``m_rec`` is empty.
    """
    m_rec = np.asarray(m_rec)
    others = {"interval CT": gt_ct_in_pct_grid, **({"pCT": pct} if pct is not None else {})}
    for name, other in others.items():
        if not _same_grid(vict_ct, other):
            raise VictError(f"the {name} {other.source or ''} is not on the viCT's grid (shape {other.hu.shape} vs "
                            f"{vict_ct.hu.shape}, spacing {tuple(other.spacing)} vs {tuple(vict_ct.spacing)}, "
                            f"origin {tuple(other.origin)} vs {tuple(vict_ct.origin)}); resample it first "
                            "(vict.ctreg.resample_to)")
    for name, arr in (("M_rec", m_rec), ("valid", valid), ("protected", protected)):
        if arr is not None and np.shape(arr) != vict_ct.hu.shape:
            raise VictError(f"the {name} mask has shape {np.shape(arr)}, the viCT {vict_ct.hu.shape}; "
                            "give the mask that the update wrote for this viCT")
    if not m_rec.any():
        raise VictError("M_rec is empty: the update removed nothing on this side, so there is no ROI to "
                        "evaluate; check the reconstruction and registration of this side")
    spacing = _spacing_zyx(vict_ct)
    roi, box = roi_mask(m_rec.astype(bool), spacing, roi_margin_mm)
    n_roi = int(roi.sum())
    if valid is not None:
        roi &= np.asarray(valid, bool)[box]
    gt = (gt_ct_in_pct_grid.hu[box] <= tau_hu) & roi
    out: dict[str, Any] = {"viCT": compare_masks((vict_ct.hu[box] <= tau_hu) & roi, gt, spacing,
                                                 distance_spacing=distance_spacing)}
    if pct is not None:
        out["static_pCT"] = compare_masks((pct.hu[box] <= tau_hu) & roi, gt, spacing,
                                          distance_spacing=distance_spacing)
        region, midline = (None, None) if side is None else side_region(pct, side, midline_x_lps=midline_x_lps)
        pct_tissue, gt_tissue = pct.hu > tau_hu, gt_ct_in_pct_grid.hu > tau_hu
        for key, pred in (("viCT", vict_ct.hu > tau_hu), ("static_pCT", pct_tissue)):
            out[key].update(resection_metrics(pct_tissue, pred, gt_tissue, spacing, region=region, gt_known=valid,
                                              protected=protected, deep_mm=DEEP_MM))
        out["resection_region"] = {
            "side": side, "midline_x_lps": midline, "deep_mm": DEEP_MM, "protected": protected is not None,
            "counted": ("the whole grid" if side is None else
                        f"voxel centres with x_LPS {'>=' if side == 'L' else '<'} {midline:.3f} mm")
                       + (", inside the interval CT's field of view" if valid is not None else ""),
        }
    out["roi_voxels"] = int(roi.sum())
    if valid is not None:
        out["roi_voxels_outside_fov"] = n_roi - out["roi_voxels"]
        if out["roi_voxels_outside_fov"]:
            log.warning("%d ROI voxels lie outside the interval CT's field of view and are not evaluated",
                        out["roi_voxels_outside_fov"])
    return out


def evaluate_files(
    vict_path: str | os.PathLike,
    gt_path: str | os.PathLike,
    pct_path: str | os.PathLike | None,
    mrec_path: str | os.PathLike,
    out_json: str | os.PathLike,
    *,
    specimen: str,
    interval: str,
    side: str,
    rescan_truth_json: str | os.PathLike | None = None,
    truth_dir: str | os.PathLike | None = None,
    tau_hu: float = TAU_HU,
    roi_margin_mm: float = 3.0,
    register: bool = True,
    distance_spacing: str = "exact",
    gt_series_uid: str | None = None,
    pct_series_uid: str | None = None,
    ct_registration_json: str | os.PathLike | None = None,
    **ctreg_options: Any,
) -> dict[str, Any]:
    """Register the interval CT, evaluate one side, write ``metrics.json``; return what was written.

    ``gt_series_uid`` / ``pct_series_uid`` pick the series of the interval CT / pCT when their DICOM
    folder holds several (the sheet's ``*_series`` columns in the study). ``ct_registration_json``: the
    interval CT's registration to the pCT as :func:`vict.ctreg.register_ct_files` wrote it (the study's
    rule ``register_interval_ct``, one per interval for both sides); None registers here.

    Parameters
    ----------
    vict_path, gt_path, pct_path
        viCT, interval CT (ground truth) and pCT: DICOM folders or volumes (:func:`vict.io.read_ct`).
        Without ``pct_path`` the interval CT is registered to the viCT and no baseline is computed.
    mrec_path
        This side's ``M_rec`` volume from the update (nonzero = reconstructed cavity), pCT grid.
    out_json
        Where to write the metrics (atomically).
    specimen, interval, side
        Identity written into the record; ``side`` (``L`` / ``R``) also picks the half of the head the
        resection metrics count over (empty: the whole grid).
    rescan_truth_json
        Synthetic specimens: ``truth/rescan_<interval>.json``; the CT registration's residual against
        its ``T_scan_from_world`` is reported.
    truth_dir
        Synthetic specimens: the ``truth/`` folder, whose protected structures
        (:func:`vict.simulate.specimen.read_protected`) give ``false_air_protected_ml``; without it
        (a real specimen) that metric is null.
    tau_hu, roi_margin_mm, distance_spacing
        As in :func:`evaluate_case`.
    register
        False when the interval CT is already in the pCT's frame (it is still resampled to the grid).
    **ctreg_options
        Passed to :func:`vict.ctreg.register_ct`.

    Returns
    -------
    dict
        The JSON record: ``specimen``, ``interval``, ``side``, ``roi_voxels``, the viCT metrics at the
        top level (docs/design.md §5), ``viCT`` and ``static_pCT`` sub-records (ROI and resection
        metrics), ``resection_region``, ``ct_registration`` (``T``, its
        direction, metric, time and, with truth, ``residual_vs_truth``) and ``settings``. Infinite
        distances are ``None`` (JSON null).
    """
    from vict.ctreg import (
        read_ct_registration,
        read_rescan_truth,
        register_ct,
        resample_to,
        roi_sample_points,
        transform_residual,
    )
    from vict.io import read_ct, read_image

    t0 = time.perf_counter()
    vict_ct = read_ct(vict_path)
    gt_raw = read_ct(gt_path, series_uid=gt_series_uid)
    pct = read_ct(pct_path, series_uid=pct_series_uid) if pct_path is not None else None
    m_rec = read_image(mrec_path)
    fixed = pct if pct is not None else vict_ct
    if not _same_grid(m_rec, fixed) or (pct is not None and not _same_grid(vict_ct, pct)):
        raise VictError(f"{mrec_path} / {vict_path}: M_rec and the viCT must be on the pCT's grid; pass the "
                        "files that `vict update` wrote from this pCT")

    if register and ct_registration_json is not None:
        if pct is None:
            raise VictError("a stored interval-CT registration maps the pCT; pass the pCT too")
        reg = read_ct_registration(ct_registration_json)
        T = reg.pop("T_interval_from_pct")
        reg = {k: v for k, v in reg.items() if k not in ("inputs", "residual_vs_truth")}
        reg["from"] = str(ct_registration_json)
    elif register:
        reg = register_ct(fixed, gt_raw, **ctreg_options)
        T = reg["T_interval_from_pct"]
    else:
        reg, T = {"direction": "pct -> interval", "note": "not registered (register=False)"}, np.eye(4)
    gt = resample_to(gt_raw, fixed, T)
    # Where the pCT grid maps outside the interval CT's field of view there is no ground truth.
    ones = CT(hu=np.ones(gt_raw.hu.shape, np.uint8), spacing=gt_raw.spacing, origin=gt_raw.origin,
              direction=gt_raw.direction)
    valid = resample_to(ones, fixed, T, default_hu=0, interpolation="nearest").hu > 0

    m_rec_bool = m_rec.hu != 0
    protected = None
    if truth_dir is not None:
        from vict.simulate.specimen import read_protected

        protected = read_protected(truth_dir, like=fixed) > 0
    result = evaluate_case(vict_ct, gt, m_rec_bool, pct=pct, tau_hu=tau_hu, roi_margin_mm=roi_margin_mm,
                           valid=valid, distance_spacing=distance_spacing, side=side or None, protected=protected)

    ct_registration: dict[str, Any] = {"T_interval_from_pct": np.asarray(T).tolist(),
                                       **{k: v for k, v in reg.items() if k != "T_interval_from_pct"}}
    if rescan_truth_json is not None:
        T_true = read_rescan_truth(rescan_truth_json)
        _, box = roi_mask(m_rec_bool, _spacing_zyx(fixed), roi_margin_mm)
        lo = np.array([box[2].start, box[1].start, box[0].start, 1.0])
        hi = np.array([box[2].stop - 1, box[1].stop - 1, box[0].stop - 1, 1.0])
        ends = (fixed.index_to_lps @ np.c_[lo, hi]).T[:, :3]
        ct_registration["residual_vs_truth"] = {
            "roi": transform_residual(T, T_true, roi_sample_points(fixed, roi_lps=np.sort(ends, axis=0))),
            "volume": transform_residual(T, T_true, roi_sample_points(fixed)),
        }
        log.info("CT registration vs truth: %.3f mm RMS over the ROI corners",
                 ct_registration["residual_vs_truth"]["roi"]["rms_mm"])

    viCT = result["viCT"]
    record = {
        "specimen": specimen, "interval": interval, "side": side,
        **{k: viCT[k] for k in _METRIC_KEYS if k in viCT}, "roi_voxels": result["roi_voxels"], "method": "viCT",
        "viCT": viCT, **({"static_pCT": result["static_pCT"]} if "static_pCT" in result else {}),
        **({"resection_region": result["resection_region"]} if "resection_region" in result else {}),
        "roi_voxels_outside_fov": result["roi_voxels_outside_fov"],
        "ct_registration": ct_registration,
        "settings": {"tau_hu": tau_hu, "roi_margin_mm": roi_margin_mm, "distance_spacing": distance_spacing,
                     "register": register, "ctreg_options": dict(ctreg_options)},
        "inputs": {"vict": str(vict_path), "gt": str(gt_path), "pct": None if pct_path is None else str(pct_path),
                   "m_rec": str(mrec_path), "truth": None if truth_dir is None else str(truth_dir)},
        "time_s": time.perf_counter() - t0,
    }
    record = metrics_json(record)
    with atomic_file(out_json) as tmp:
        tmp.write_text(json.dumps(record, indent=2))
    log.info("%s %s %s: viCT DSC %.3f%s", specimen, interval, side, viCT["dsc"],
             f", static pCT DSC {result['static_pCT']['dsc']:.3f}" if "static_pCT" in result else "")
    if "removed_dsc" in viCT:
        log.info("%s %s %s: removed %.2f mL (truly %.2f), precision %.3f, recall %.3f, DSC %.3f; false air "
                 "%.3f mL (%.3f deeper than %.1f mm), missed %.3f mL", specimen, interval, side, viCT["removed_ml"],
                 viCT["truly_removed_ml"], viCT["removed_precision"], viCT["removed_recall"], viCT["removed_dsc"],
                 viCT["false_air_ml"], viCT["false_air_deep_ml"], DEEP_MM, viCT["missed_ml"])
    return record
