"""Overlap and surface-distance metrics between two binary masks, and what an update removed (docs/design.md §7).

:func:`compare_masks` gives the study's numbers for one predicted cavity mask
against its ground truth; :func:`surface_distances` exposes the two directed
distance sets they are built from; :func:`resection_metrics` scores the tissue
an update turned to air against the tissue the surgery removed; :func:`metrics_json`
makes the result safe for ``metrics.json``.

Conventions, so that numbers can be compared with other tools:

- Surface of a mask: ``mask XOR erosion(mask)`` with face connectivity, the
  volume zero-padded first, so a mask that touches the volume's edge has a
  surface there (as MedPy and scipy's default ``border_value=0`` do).
- ``d_AB``: Euclidean distance (mm) from each surface voxel of A to the
  nearest surface voxel of B, by a distance transform with
  ``sampling=spacing``. Voxels on both surfaces get 0.
- HD95 is MONAI's symmetric form ``max(p95(d_AB), p95(d_BA))`` (linear
  interpolation). MedPy's ``hd95`` instead takes the 95th percentile of the
  pooled ``d_AB ∪ d_BA``. MSD is the mean of the pooled set, as MedPy 0.5.2's
  ``assd`` (older MedPy releases averaged the two directed means instead).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from scipy import ndimage

__all__ = ["compare_masks", "surface_distances", "resection_metrics", "RESECTION_KEYS", "metrics_json"]

log = logging.getLogger(__name__)

DistanceSpacing = Literal["exact", "mean"]

_DISTANCE_KEYS = ("hd95_mm", "hd_mm", "msd_mm", "rmsd_mm", "chamfer_mm2")
#: What :func:`resection_metrics` returns, in this order.
RESECTION_KEYS = ("removed_precision", "removed_recall", "removed_dsc", "removed_ml", "truly_removed_ml",
                  "false_air_ml", "false_air_deep_ml", "missed_ml", "false_air_protected_ml")


def _validate(
    pred: np.ndarray, gt: np.ndarray, spacing: Sequence[float], distance_spacing: str
) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
    """Check the inputs; return boolean masks and the sampling for the distance transform."""
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must have the same shape, got {pred.shape} and {gt.shape}; "
                         "resample both masks onto one grid first")
    if pred.ndim == 0:
        raise ValueError("pred and gt must be arrays with at least one axis, got scalars")
    spacing_arr = np.asarray(spacing, dtype=float).ravel()
    if spacing_arr.size != pred.ndim:
        raise ValueError(f"spacing must give one value per numpy axis of the masks ({pred.ndim} for shape "
                         f"{pred.shape}), got {spacing_arr.size}: {tuple(spacing_arr)}")
    if not np.all(np.isfinite(spacing_arr)) or np.any(spacing_arr <= 0):
        raise ValueError(f"spacing must be finite and positive (mm per voxel), got {tuple(spacing_arr)}")
    if distance_spacing == "exact":
        sampling = tuple(float(s) for s in spacing_arr)
    elif distance_spacing == "mean":
        # The paper measured distances in voxels and converted them with one mean spacing.
        sampling = (float(spacing_arr.mean()),) * pred.ndim
    else:
        raise ValueError(f"distance_spacing must be 'exact' or 'mean', got {distance_spacing!r}")
    return pred.astype(bool, copy=False), gt.astype(bool, copy=False), sampling


def _crop_pad(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crop both masks to their joint bounding box, then zero-pad one voxel on every side.

    The pad plays the role of both the 1-voxel margin and the zero padding of
    the volume's border, so surfaces and distances equal those of the full
    volume: every surface voxel lies inside the box.
    """
    union = pred | gt
    if not union.any():
        return pred, gt
    slices = []
    for axis in range(union.ndim):
        hit = np.flatnonzero(union.any(axis=tuple(a for a in range(union.ndim) if a != axis)))
        slices.append(slice(int(hit[0]), int(hit[-1]) + 1))
    box = tuple(slices)
    return np.pad(pred[box], 1), np.pad(gt[box], 1)


def _surface(mask: np.ndarray) -> np.ndarray:
    """Voxels of a zero-bordered mask with at least one face neighbour outside it."""
    structure = ndimage.generate_binary_structure(mask.ndim, 1)
    return mask ^ ndimage.binary_erosion(mask, structure=structure)


def _directed(from_surface: np.ndarray, to_surface: np.ndarray, sampling: tuple[float, ...]) -> np.ndarray:
    """Distances from each voxel of ``from_surface`` to the nearest voxel of ``to_surface``."""
    n_from = int(from_surface.sum())
    if not to_surface.any():
        return np.full(n_from, np.inf)
    if n_from == 0:
        return np.empty(0)
    # The transform finds the nearest zero, hence the complement. Asking for the
    # nearest voxel's index instead of the distance map, and measuring only at
    # the surface voxels, skips scipy's full-volume float64 distance pass
    # (it took longer than the transform itself on a 200^3 box).
    nearest = ndimage.distance_transform_edt(~to_surface, sampling=sampling, return_distances=False,
                                             return_indices=True)
    where = np.nonzero(from_surface)
    offset_mm = np.stack([(nearest[axis][where] - where[axis]) * sampling[axis]
                          for axis in range(from_surface.ndim)])
    return np.sqrt(np.sum(offset_mm**2, axis=0))


def _surfaces_and_distances(
    pred: np.ndarray, gt: np.ndarray, sampling: tuple[float, ...]
) -> tuple[int, int, np.ndarray, np.ndarray]:
    """Surface sizes of pred and gt and their directed distances, computed in the cropped box."""
    pred_c, gt_c = _crop_pad(pred, gt)
    surf_pred = _surface(pred_c)
    surf_gt = _surface(gt_c)
    d_pg = _directed(surf_pred, surf_gt, sampling)
    d_gp = _directed(surf_gt, surf_pred, sampling)
    return int(surf_pred.sum()), int(surf_gt.sum()), d_pg, d_gp


def surface_distances(
    pred: np.ndarray,
    gt: np.ndarray,
    spacing: Sequence[float],
    *,
    distance_spacing: DistanceSpacing = "exact",
) -> tuple[np.ndarray, np.ndarray]:
    """Directed surface distances between two binary masks, in mm.

    Parameters
    ----------
    pred, gt : ndarray
        Masks of the same shape (any number of axes; nonzero = inside).
    spacing : sequence of float
        Voxel size in mm **per numpy axis of the masks**, e.g. ``(sz, sy, sx)``
        for arrays indexed ``[z, y, x]`` (the reverse of SimpleITK's (x, y, z)).
    distance_spacing : {"exact", "mean"}
        ``"exact"`` measures with the anisotropic ``spacing``; ``"mean"`` uses
        the mean of ``spacing`` on every axis, as the paper did.

    Returns
    -------
    d_pred_gt, d_gt_pred : ndarray of float64
        One distance per surface voxel of ``pred`` (resp. ``gt``), in C order
        of the voxels, to the nearest surface voxel of the other mask. If the
        other mask is empty the distances are ``inf``; an empty mask gives an
        empty array.

    Raises
    ------
    ValueError
        Shapes differ, ``spacing`` has the wrong length or a non-positive value,
        or ``distance_spacing`` is unknown.
    """
    pred_b, gt_b, sampling = _validate(pred, gt, spacing, distance_spacing)
    _, _, d_pg, d_gp = _surfaces_and_distances(pred_b, gt_b, sampling)
    return d_pg, d_gp


def compare_masks(
    pred: np.ndarray,
    gt: np.ndarray,
    spacing: Sequence[float],
    *,
    distance_spacing: DistanceSpacing = "exact",
) -> dict[str, float | int]:
    r"""Overlap and surface-distance metrics of ``pred`` against ``gt`` (docs/design.md §7).

    With A = pred, B = gt, and ``d_AB``, ``d_BA`` the directed surface
    distances of :func:`surface_distances`:

    .. math::

        \mathrm{DSC} = \frac{2|A \cap B|}{|A| + |B|}, \quad
        J = \frac{|A \cap B|}{|A \cup B|}, \quad
        \mathrm{HD95} = \max(P_{95}(d_{AB}), P_{95}(d_{BA})), \quad
        \mathrm{HD} = \max(d_{AB} \cup d_{BA}),

        \mathrm{MSD} = \overline{d_{AB} \cup d_{BA}}, \quad
        \mathrm{RMSD} = \sqrt{\overline{(d_{AB} \cup d_{BA})^2}}, \quad
        \mathrm{Chamfer} = \tfrac12\left(\overline{d_{AB}^2} + \overline{d_{BA}^2}\right)

    where :math:`P_{95}` is the 95th percentile with linear interpolation
    (MONAI's symmetric HD95) and the bars are means over the pooled set.

    Parameters
    ----------
    pred, gt : ndarray
        Predicted and ground-truth masks of the same shape (nonzero = inside).
    spacing : sequence of float
        Voxel size in mm **per numpy axis of the masks**, e.g. ``(sz, sy, sx)``
        for arrays indexed ``[z, y, x]``; note that ``CT.spacing`` is (x, y, z)
        and must be reversed.
    distance_spacing : {"exact", "mean"}
        ``"exact"`` (default) measures distances with the anisotropic spacing;
        ``"mean"`` uses the mean spacing on every axis, as the paper did.

    Returns
    -------
    dict
        ``dsc``, ``jaccard``, ``hd95_mm``, ``hd_mm``, ``msd_mm``, ``rmsd_mm``,
        ``chamfer_mm2`` (floats) and ``n_pred``, ``n_gt``, ``n_surface_pred``,
        ``n_surface_gt`` (voxel counts). Both masks empty: DSC = Jaccard = 1
        and distances 0. One empty: DSC = Jaccard = 0, distances ``inf``
        (see :func:`metrics_json`) and a logged warning.

    Raises
    ------
    ValueError
        Shapes differ, ``spacing`` has the wrong length or a non-positive value,
        or ``distance_spacing`` is unknown.

    Notes
    -----
    Both masks are cropped to their joint bounding box plus one voxel before
    the distance transforms; the results are those of the full volume.
    """
    pred_b, gt_b, sampling = _validate(pred, gt, spacing, distance_spacing)
    n_pred = int(np.count_nonzero(pred_b))
    n_gt = int(np.count_nonzero(gt_b))
    n_inter = int(np.count_nonzero(pred_b & gt_b))
    n_surf_pred, n_surf_gt, d_pg, d_gp = _surfaces_and_distances(pred_b, gt_b, sampling)
    counts = {"n_pred": n_pred, "n_gt": n_gt, "n_surface_pred": n_surf_pred, "n_surface_gt": n_surf_gt}

    if n_pred == 0 and n_gt == 0:
        return {"dsc": 1.0, "jaccard": 1.0, **dict.fromkeys(_DISTANCE_KEYS, 0.0), **counts}
    if n_pred == 0 or n_gt == 0:
        log.warning("compare_masks: the %s mask is empty (the other has %d voxels); DSC = Jaccard = 0 "
                    "and surface distances are infinite", "predicted" if n_pred == 0 else "ground-truth",
                    max(n_pred, n_gt))
        return {"dsc": 0.0, "jaccard": 0.0, **dict.fromkeys(_DISTANCE_KEYS, math.inf), **counts}

    pooled = np.concatenate([d_pg, d_gp])
    return {
        "dsc": 2.0 * n_inter / (n_pred + n_gt),
        "jaccard": n_inter / (n_pred + n_gt - n_inter),
        "hd95_mm": float(max(np.percentile(d_pg, 95), np.percentile(d_gp, 95))),
        "hd_mm": float(pooled.max()),
        "msd_mm": float(pooled.mean()),
        "rmsd_mm": float(np.sqrt(np.mean(pooled**2))),
        "chamfer_mm2": float((np.mean(d_pg**2) + np.mean(d_gp**2)) / 2.0),
        **counts,
    }


def resection_metrics(
    pct_tissue: np.ndarray,
    pred_tissue: np.ndarray,
    gt_tissue: np.ndarray,
    spacing: Sequence[float],
    *,
    region: np.ndarray | None = None,
    gt_known: np.ndarray | None = None,
    protected: np.ndarray | None = None,
    deep_mm: float = 0.5,
) -> dict[str, float]:
    r"""What an update removed against what the surgery removed, from three tissue masks on one grid.

    With :math:`P` the tissue of the pCT, :math:`V` that of the prediction (the viCT) and :math:`G` that
    of the ground truth (the interval CT), all restricted to ``region``:

    .. math::

        \mathcal{R}_{true} = P \setminus G, \quad \mathcal{R}_{pred} = P \setminus V, \quad
        \mathrm{precision} = \frac{|\mathcal{R}_{true} \cap \mathcal{R}_{pred}|}{|\mathcal{R}_{pred}|}, \quad
        \mathrm{recall} = \frac{|\mathcal{R}_{true} \cap \mathcal{R}_{pred}|}{|\mathcal{R}_{true}|}, \quad
        \mathrm{DSC} = \frac{2|\mathcal{R}_{true} \cap \mathcal{R}_{pred}|}{|\mathcal{R}_{true}| + |\mathcal{R}_{pred}|}

    false air :math:`= \mathcal{R}_{pred} \cap G` (air the prediction made where tissue remains),
    missed :math:`= \mathcal{R}_{true} \cap V` (removed tissue the prediction kept), deep false air the
    false air whose Euclidean distance (``sampling=spacing``) from its voxel centre to the nearest
    centre of a voxel that ``gt_tissue`` marks air exceeds ``deep_mm``, and protected false air
    :math:`P \setminus V \cap` ``protected`` (tissue the surgery keeps by definition: neither ``gt`` nor
    ``gt_known`` is consulted).

    Parameters
    ----------
    pct_tissue, pred_tissue, gt_tissue : ndarray
        Masks of one shape (nonzero = tissue, i.e. ``HU > tau``).
    spacing : sequence of float
        Voxel size in mm per numpy axis (``(sz, sy, sx)`` for ``[z, y, x]`` arrays); volumes in mL are
        voxel counts times its product / 1000.
    region : ndarray, optional
        Where the metrics count (nonzero = counted); None counts everywhere. The distances of the deep
        false air are measured on the whole grid, so a region's edge does not shorten them.
    gt_known : ndarray, optional
        Where ``gt_tissue`` was measured; elsewhere (outside the interval CT's field of view) nothing is
        counted and no voxel is taken as air for the distances.
    protected : ndarray, optional
        Structures that must stay tissue; None gives ``false_air_protected_ml = nan`` (not measured).
    deep_mm : float
        Depth into the true tissue beyond which false air is deep, mm.

    Returns
    -------
    dict
        :data:`RESECTION_KEYS`: ``removed_precision``, ``removed_recall``, ``removed_dsc`` (fractions),
        ``removed_ml`` (:math:`|\mathcal{R}_{pred}|`), ``truly_removed_ml``, ``false_air_ml``,
        ``false_air_deep_ml``, ``missed_ml``, ``false_air_protected_ml`` (mL). Precision is ``nan``
        when nothing was removed by the prediction (a static pCT), recall when nothing was truly
        removed; DSC is 1 when neither removed anything (as :func:`compare_masks` for two empty masks).

    Raises
    ------
    ValueError
        Shapes differ, ``spacing`` has the wrong length or a non-positive value, or ``deep_mm < 0``.
    """
    masks = {"pct_tissue": pct_tissue, "pred_tissue": pred_tissue, "gt_tissue": gt_tissue, "region": region,
             "gt_known": gt_known, "protected": protected}
    masks = {k: None if v is None else np.asarray(v).astype(bool, copy=False) for k, v in masks.items()}
    shape = masks["pct_tissue"].shape
    for name, m in masks.items():
        if m is not None and m.shape != shape:
            raise ValueError(f"{name} has shape {m.shape}, pct_tissue {shape}; put every mask on one grid first")
    _, _, sampling = _validate(masks["pct_tissue"], masks["pct_tissue"], spacing, "exact")
    if not deep_mm >= 0:
        raise ValueError(f"deep_mm must be a non-negative depth in mm, got {deep_mm}")
    known = masks["gt_known"]
    counted = masks["region"] if masks["region"] is not None else np.ones(shape, bool)
    if known is not None:
        counted = counted & known
    pct, pred, gt = masks["pct_tissue"], masks["pred_tissue"], masks["gt_tissue"]
    removed_pred = pct & ~pred & counted
    removed_true = pct & ~gt & counted
    false_air = removed_pred & gt
    voxel_ml = float(np.prod(sampling)) / 1000.0
    n_pred, n_true = int(removed_pred.sum()), int(removed_true.sum())
    n_both = int(np.count_nonzero(removed_pred & removed_true))

    deep = 0
    if false_air.any():
        # Only whether a true-air voxel lies within deep_mm matters, so the distance transform runs in
        # the false air's bounding box grown by deep_mm (plus a voxel): any air that near lies inside it.
        box = []
        for axis, s in enumerate(sampling):
            hit = np.flatnonzero(false_air.any(axis=tuple(a for a in range(false_air.ndim) if a != axis)))
            grow = int(math.ceil(deep_mm / s)) + 1
            box.append(slice(max(int(hit[0]) - grow, 0), min(int(hit[-1]) + grow + 1, shape[axis])))
        box_t = tuple(box)
        gt_air = ~gt[box_t] if known is None else ~gt[box_t] & known[box_t]
        if gt_air.any():
            depth = ndimage.distance_transform_edt(~gt_air, sampling=sampling)
            deep = int(np.count_nonzero(false_air[box_t] & (depth > deep_mm)))
        else:
            deep = int(false_air.sum())
    prot = masks["protected"]
    if prot is not None:
        # The surgery keeps these by definition, so no interval CT (nor its field of view) is consulted.
        prot = prot & pct & ~pred & (masks["region"] if masks["region"] is not None else True)
    return {
        "removed_precision": n_both / n_pred if n_pred else math.nan,
        "removed_recall": n_both / n_true if n_true else math.nan,
        "removed_dsc": 2.0 * n_both / (n_pred + n_true) if n_pred + n_true else 1.0,
        "removed_ml": n_pred * voxel_ml,
        "truly_removed_ml": n_true * voxel_ml,
        "false_air_ml": int(false_air.sum()) * voxel_ml,
        "false_air_deep_ml": deep * voxel_ml,
        "missed_ml": int(np.count_nonzero(removed_true & pred)) * voxel_ml,
        "false_air_protected_ml": int(prot.sum()) * voxel_ml if prot is not None else math.nan,
    }


def _json_value(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_json_value(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def metrics_json(metrics: Mapping[str, Any], **identity: Any) -> dict[str, Any]:
    """A JSON-ready record: ``identity`` (specimen, interval, side, ...) then ``metrics``.

    ``inf`` and ``nan`` become ``None`` (JSON ``null``, since JSON has no
    infinity) and NumPy scalars become Python numbers, recursively.

    Raises
    ------
    ValueError
        An identity key repeats a metric key.
    """
    clash = sorted(set(identity) & set(metrics))
    if clash:
        raise ValueError(f"identity keys {clash} would overwrite metrics of the same name; rename them")
    return _json_value({**identity, **metrics})
