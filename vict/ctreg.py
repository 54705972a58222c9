"""Rigid registration of an interval CT to the pCT (intensity-based, SimpleITK), before evaluation.

Direction
---------
Every matrix here is a 4x4 acting on homogeneous LPS mm column vectors. The
estimated ``T_interval_from_pct`` maps a point ``p`` of the pCT's physical
frame to the physical point ``T @ p`` of the interval CT where the same
anatomy appears. It is the registration's transform as ITK defines it (from
the fixed image, the pCT, to the moving image, the interval CT: the
resampling direction) and has the meaning of a synthetic specimen's
``truth/rescan_<interval>.json`` ``T_scan_from_world``, so the two compare
directly (:func:`transform_residual`). :func:`resample_to` uses it to put the
interval CT into the pCT grid: the value at pCT point ``p`` is the interval
CT's value at ``T @ p``.

Method: Mattes mutual information, Euler3D transform initialised at the
images' geometric centres (or their intensity moments), regular-step gradient
descent with physical-shift scales, a 3-level pyramid (shrink 4, 2, 1 with
Gaussian smoothing), and seeded random sampling, so a rerun with the same
inputs and options gives the same transform (up to the threads' floating-point
summation order: differences of about 1e-7 mm).
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vict.errors import VictError
from vict.geometry import rotation_angle_deg
from vict.io import CT
from vict.io.ct import to_sitk

__all__ = ["register_ct", "register_ct_files", "read_ct_registration", "resample_to", "transform_residual",
           "read_rescan_truth", "roi_sample_points"]

log = logging.getLogger(__name__)

Init = Literal["geometry", "moments"]

# The method's settings (module docstring). No caller varied them: the evaluation registers every interval
# CT alike, and tests/test_ctreg.py checks the result against the phantom's known rescan offset.
_SHRINK_FACTORS = (4, 2, 1)
"""The pyramid's downsampling per level, coarse first."""
_SMOOTHING_SIGMAS_MM = (2.0, 1.0, 0.0)
"""Gaussian sigma (mm) per level: half the coarse levels' voxel on a 1 mm grid, none at full resolution."""
_MAX_SAMPLES = 100_000
"""Most metric sample points a level: the cost of an iteration grows with the samples, and about 1e5 already
pin a 3-6 degree-of-freedom fit to hundredths of a millimetre."""
_HISTOGRAM_BINS = 50
"""Mattes mutual-information joint histogram bins (ITK's examples' choice)."""
_ITERATIONS = 200
"""Maximum optimiser iterations per level (a cap: the step shrinking below ``_MIN_STEP_MM`` ends a level)."""
_LEARNING_RATE_MM = 2.0
_MIN_STEP_MM = 1e-3
"""Regular-step gradient descent: the first and the smallest step, as a physical shift in mm (the
optimiser's scales make one unit of every parameter move the image by about 1 mm): the last, a thousandth of
the first, lies far below any CT voxel."""
_CLAMP_HU = (-1000.0, 2000.0)
"""HU window applied to both images first, so metal or air outliers do not dominate the histogram."""


def _euler_matrix(tx: Any) -> np.ndarray:
    """4x4 of a SimpleITK Euler3D / affine-like transform: y = R (x - c) + c + t."""
    R = np.array(tx.GetMatrix(), float).reshape(3, 3)
    c = np.array(tx.GetCenter(), float)
    t = np.array(tx.GetTranslation(), float)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c + t - R @ c
    return T


def _affine(T: np.ndarray) -> Any:
    import SimpleITK as sitk

    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f"T must be a 4x4 matrix, got shape {T.shape}")
    tx = sitk.AffineTransform(3)
    tx.SetMatrix([float(v) for v in T[:3, :3].ravel()])
    tx.SetTranslation([float(v) for v in T[:3, 3]])
    return tx


def _float_image(ct: CT) -> Any:
    import SimpleITK as sitk

    return sitk.Cast(to_sitk(ct), sitk.sitkFloat32)


def roi_sample_points(ct: CT, *, roi_lps: np.ndarray | None = None) -> np.ndarray:
    """(8, 3) LPS corners of ``roi_lps`` ((2, 3) min/max corners, mm) or, without it, of the CT's voxel grid."""
    if roi_lps is not None:
        box = np.asarray(roi_lps, float)
        if box.shape != (2, 3):
            raise ValueError(f"roi_lps must be (2, 3) min/max LPS corners, got shape {box.shape}")
        return np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    nz, ny, nx = ct.hu.shape
    idx = np.array([[i, j, k, 1.0] for i in (0, nx - 1) for j in (0, ny - 1) for k in (0, nz - 1)])
    return (ct.index_to_lps @ idx.T).T[:, :3]


def transform_residual(T_est: np.ndarray, T_true: np.ndarray, points_lps: np.ndarray) -> dict[str, float]:
    """Disagreement of two rigid transforms: distances |T_est p - T_true p| (mm) over ``points_lps`` (N, 3).

    Returns ``rms_mm``, ``max_mm`` and ``rotation_deg``, the angle of ``R_est R_true^T``.
    """
    P = np.c_[np.asarray(points_lps, float), np.ones(len(points_lps))]
    d = np.linalg.norm((P @ np.asarray(T_est, float).T - P @ np.asarray(T_true, float).T)[:, :3], axis=1)
    dR = np.asarray(T_est, float)[:3, :3] @ np.asarray(T_true, float)[:3, :3].T
    return {"rms_mm": float(np.sqrt(np.mean(d ** 2))), "max_mm": float(d.max()),
            "rotation_deg": float(rotation_angle_deg(dR))}


def read_rescan_truth(path: str | os.PathLike) -> np.ndarray:
    """``T_scan_from_world`` (4x4) of a synthetic specimen's ``truth/rescan_<interval>.json``."""
    p = Path(path)
    try:
        T = np.array(json.loads(p.read_text())["T_scan_from_world"], float)
    except (OSError, ValueError, KeyError) as exc:
        raise VictError(f"{p}: cannot read T_scan_from_world ({exc}); pass the truth/rescan_<interval>.json "
                        "that `vict simulate` wrote, or no truth file") from exc
    if T.shape != (4, 4):
        raise VictError(f"{p}: T_scan_from_world must be 4x4, got shape {T.shape}")
    return T


def register_ct(
    fixed_pct: CT,
    moving_ct: CT,
    *,
    sampling_percentage: float = 0.1,
    init: Init = "geometry",
    roi_lps: np.ndarray | None = None,
    seed: int = 1,
    threads: int = 2,
) -> dict[str, Any]:
    """Estimate the rigid ``T_interval_from_pct`` that maps pCT points onto the interval CT (module docstring).

    Parameters
    ----------
    fixed_pct
        The pCT (fixed image).
    moving_ct
        The interval CT (moving image), any grid and FOV overlapping the pCT.
    sampling_percentage
        Fraction (0, 1] of the fixed voxels drawn at random (seeded) for the metric at each level,
        at most ``_MAX_SAMPLES`` points a level. The pyramid, histogram, optimiser and HU window are
        the module's constants.
    init
        ``"geometry"`` aligns the grids' centres (right when both scans cover the head alike);
        ``"moments"`` aligns the intensity centres of mass (different FOVs).
    roi_lps
        Optional (2, 3) LPS min/max corners: the metric samples only the pCT inside this box
        (faster; the registration then fits that region best).
    seed
        Seed of the metric's random sampling, >= 1 (SimpleITK reads 0 as "seed from the wall clock",
        which would make reruns differ).
    threads
        ITK worker threads.

    Returns
    -------
    dict
        ``T_interval_from_pct`` (4x4 ndarray), ``direction`` (``"pct -> interval"``), ``metric`` (final
        Mattes MI, lower is better), ``iterations`` (of the last level), ``stop`` (optimiser's reason),
        ``time_s``.
    """
    import SimpleITK as sitk

    if not 0 < sampling_percentage <= 1:
        raise ValueError(f"sampling_percentage must be in (0, 1], got {sampling_percentage}")
    if int(seed) < 1:
        raise ValueError(f"seed must be a positive integer (0 means a wall-clock seed in SimpleITK), got {seed}")
    t0 = time.perf_counter()
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(int(threads))
    lo, hi = _CLAMP_HU
    fixed = sitk.Clamp(_float_image(fixed_pct), sitk.sitkFloat32, lo, hi)
    moving = sitk.Clamp(_float_image(moving_ct), sitk.sitkFloat32, lo, hi)

    if init not in ("geometry", "moments"):
        raise ValueError(f"init must be 'geometry' or 'moments', got {init!r}")
    filt = (sitk.CenteredTransformInitializerFilter.GEOMETRY if init == "geometry"
            else sitk.CenteredTransformInitializerFilter.MOMENTS)
    initial = sitk.CenteredTransformInitializer(fixed, moving, sitk.Euler3DTransform(), filt)

    reg = sitk.ImageRegistrationMethod()
    reg.SetMetricAsMattesMutualInformation(numberOfHistogramBins=_HISTOGRAM_BINS)
    reg.SetMetricSamplingStrategy(reg.RANDOM)
    n_voxels = [float(np.prod(np.ceil(np.array(fixed.GetSize()) / int(f)))) for f in _SHRINK_FACTORS]
    reg.SetMetricSamplingPercentagePerLevel([min(float(sampling_percentage), _MAX_SAMPLES / n) for n in n_voxels],
                                            int(seed))
    reg.SetInterpolator(sitk.sitkLinear)
    # Gradients at the sample points only: a full-volume gradient image per level cost more than the
    # whole optimisation at 0.5 mm.
    reg.MetricUseMovingImageGradientFilterOff()
    reg.MetricUseFixedImageGradientFilterOff()
    if roi_lps is not None:
        reg.SetMetricFixedMask(_box_mask(fixed, np.asarray(roi_lps, float)))
    reg.SetOptimizerAsRegularStepGradientDescent(learningRate=_LEARNING_RATE_MM, minStep=_MIN_STEP_MM,
                                                 numberOfIterations=_ITERATIONS, relaxationFactor=0.5,
                                                 gradientMagnitudeTolerance=1e-8)
    reg.SetOptimizerScalesFromPhysicalShift()
    reg.SetShrinkFactorsPerLevel(list(_SHRINK_FACTORS))
    reg.SetSmoothingSigmasPerLevel(list(_SMOOTHING_SIGMAS_MM))
    reg.SmoothingSigmasAreSpecifiedInPhysicalUnitsOn()
    reg.SetInitialTransform(initial, inPlace=False)
    try:
        final = reg.Execute(fixed, moving)
    except RuntimeError as exc:
        raise VictError(f"CT registration failed ({str(exc).strip().splitlines()[-1]}): check that the interval "
                        f"CT {moving_ct.source or ''} overlaps the pCT {fixed_pct.source or ''}; try init='moments' "
                        "when their fields of view differ") from exc
    # Execute returns a composite holding the optimised Euler3D transform.
    tx = final.GetNthTransform(0) if final.GetName() == "CompositeTransform" else final
    tx = sitk.Euler3DTransform(tx) if tx.GetName() == "Euler3DTransform" else tx
    T = _euler_matrix(tx)
    out = {"T_interval_from_pct": T, "direction": "pct -> interval", "metric": float(reg.GetMetricValue()),
           "iterations": int(reg.GetOptimizerIteration()), "stop": reg.GetOptimizerStopConditionDescription(),
           "time_s": time.perf_counter() - t0}
    log.info("CT registration: metric %.4f after %d iterations (last level), %.1f s", out["metric"],
             out["iterations"], out["time_s"])
    return out


def register_ct_files(pct_path: str | os.PathLike, interval_path: str | os.PathLike, out_json: str | os.PathLike, *,
                      pct_series_uid: str | None = None, interval_series_uid: str | None = None,
                      rescan_truth_json: str | os.PathLike | None = None, **options: Any) -> dict[str, Any]:
    """Register an interval CT to the pCT (:func:`register_ct`) and write the transform as JSON.

    One registration per specimen and interval (rule ``register_interval_ct``), read by the evaluation of
    both sides. The JSON holds ``T_interval_from_pct`` (4x4, LPS mm), ``direction``, ``metric``,
    ``iterations``, ``time_s``, the inputs and options, and for a synthetic specimen
    (``rescan_truth_json``) ``residual_vs_truth`` over the whole pCT volume.
    """
    from vict.fsutil import atomic_file
    from vict.io import read_ct

    pct = read_ct(pct_path, series_uid=pct_series_uid)
    interval = read_ct(interval_path, series_uid=interval_series_uid)
    reg = register_ct(pct, interval, **options)
    out = {**reg, "T_interval_from_pct": np.asarray(reg["T_interval_from_pct"]).tolist(),
           "inputs": {"pct": str(pct_path), "interval_ct": str(interval_path), "pct_series_uid": pct_series_uid,
                      "interval_series_uid": interval_series_uid},
           "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()}}
    if rescan_truth_json is not None:
        out["residual_vs_truth"] = {"volume": transform_residual(reg["T_interval_from_pct"],
                                                                 read_rescan_truth(rescan_truth_json),
                                                                 roi_sample_points(pct))}
    with atomic_file(out_json) as tmp:
        Path(tmp).write_text(json.dumps(out, indent=2, default=float) + "\n", encoding="utf-8")
    return out


def read_ct_registration(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON :func:`register_ct_files` wrote, with ``T_interval_from_pct`` as a 4x4 array."""
    try:
        reg = json.loads(Path(path).read_text(encoding="utf-8"))
        T = np.asarray(reg["T_interval_from_pct"], float)
        if T.shape != (4, 4):
            raise ValueError(f"T_interval_from_pct is {T.shape}, not 4x4")
    except (OSError, ValueError, KeyError) as exc:
        raise VictError(f"{path}: not an interval-CT registration ({exc}); rerun rule register_interval_ct") from exc
    return {**reg, "T_interval_from_pct": T}


def _box_mask(like: Any, roi_lps: np.ndarray) -> Any:
    """uint8 mask on ``like``'s grid: 1 at voxels whose centre lies inside the LPS box ``roi_lps`` (2, 3)."""
    import SimpleITK as sitk

    if roi_lps.shape != (2, 3):
        raise ValueError(f"roi_lps must be (2, 3) min/max LPS corners, got shape {roi_lps.shape}")
    size = np.array(like.GetSize())
    M = np.array(like.GetDirection(), float).reshape(3, 3) @ np.diag(like.GetSpacing())
    corners = np.array([[roi_lps[i, 0], roi_lps[j, 1], roi_lps[k, 2]] for i in (0, 1) for j in (0, 1)
                        for k in (0, 1)])
    idx = np.linalg.solve(M, (corners - np.array(like.GetOrigin())).T).T
    i0 = np.clip(np.floor(idx.min(0)).astype(int), 0, size)
    i1 = np.clip(np.ceil(idx.max(0)).astype(int) + 1, 0, size)
    if np.any(i1 <= i0):
        raise VictError(f"the registration ROI {roi_lps.tolist()} (LPS mm) does not overlap the pCT; "
                        "give a box inside the scan")
    arr = np.zeros(size[::-1], np.uint8)
    arr[i0[2]:i1[2], i0[1]:i1[1], i0[0]:i1[0]] = 1
    mask = sitk.GetImageFromArray(arr)
    mask.CopyInformation(like)
    return mask


def resample_to(moving_ct: CT, fixed_ct: CT, T: np.ndarray, *, default_hu: float = -1000.0,
                interpolation: Literal["linear", "nearest"] = "linear") -> CT:
    """The moving CT on the fixed CT's grid: value at fixed point p = moving value at ``T @ p``.

    ``T`` is ``T_interval_from_pct`` of :func:`register_ct` (fixed -> moving points). Voxels that map
    outside the moving CT get ``default_hu``. The result is float32 (linear) or the moving dtype
    (nearest), with the fixed CT's geometry and the moving CT's meta.
    """
    import SimpleITK as sitk

    interp = {"linear": sitk.sitkLinear, "nearest": sitk.sitkNearestNeighbor}[interpolation]
    moving = _float_image(moving_ct) if interpolation == "linear" else to_sitk(moving_ct)
    reference = sitk.Image([int(n) for n in fixed_ct.hu.shape[::-1]], sitk.sitkUInt8)
    reference.SetSpacing([float(v) for v in fixed_ct.spacing])
    reference.SetOrigin([float(v) for v in fixed_ct.origin])
    reference.SetDirection([float(v) for v in np.asarray(fixed_ct.direction, float).ravel()])
    out = sitk.Resample(moving, reference, _affine(T), interp, float(default_hu), moving.GetPixelID())
    return CT(hu=sitk.GetArrayFromImage(out), spacing=tuple(fixed_ct.spacing), origin=tuple(fixed_ct.origin),
              direction=np.asarray(fixed_ct.direction, float).copy(), meta=dict(moving_ct.meta),
              source=moving_ct.source)
