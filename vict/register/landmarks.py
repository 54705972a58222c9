"""Landmark registration: pair the pCT's and the reconstruction's landmarks, fit the similarity, report it.

Landmarks are paired by label: exact match after stripping surrounding
whitespace, case-sensitive (``"Ostium"`` and ``"ostium"`` are different
landmarks), as Slicer itself treats labels. The fit is Umeyama's closed form
(:func:`estimate_transform`); its accuracy is the fiducial registration error
and the leave-one-out target registration error (:func:`registration_report`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.geometry import umeyama
from vict.io import Markups
from vict.register.transforms import Mode, apply_transform, transform_scale

__all__ = ["pair_landmarks", "estimate_transform", "registration_report", "COLLINEAR_TOL", "DUPLICATE_TOL"]

log = logging.getLogger(__name__)

#: Landmarks are collinear when the second singular value of the centred points
#: is below this fraction of the first.
COLLINEAR_TOL = 1e-3
#: Two landmarks closer than this fraction of the landmark cloud's extent are duplicates.
DUPLICATE_TOL = 1e-9


def _join(labels: list[str] | set[str]) -> str:
    return ", ".join(sorted(labels)) if labels else "none"


def _check_cloud(labels: list[str], pts: np.ndarray, name: str) -> None:
    """Refuse NaN, duplicated or collinear landmark sets, naming the labels."""
    bad = [lab for lab, p in zip(labels, pts) if not np.all(np.isfinite(p))]
    if bad:
        raise VictError(f"{name}: landmarks {', '.join(bad)} have non-finite (NaN) coordinates; "
                        "place or delete them in Slicer")
    extent = float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    i, j = np.nonzero(np.triu(dist <= DUPLICATE_TOL * max(extent, 1.0), k=1))
    if len(i):
        pairs = "; ".join(f"{labels[a]} = {labels[b]}" for a, b in zip(i, j))
        raise VictError(f"{name}: landmarks at the same position ({pairs}); each landmark must be placed "
                        "at its own anatomical point")
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if sv[1] <= COLLINEAR_TOL * sv[0]:
        raise VictError(f"{name}: landmarks {', '.join(labels)} are collinear (singular values "
                        f"{sv[0]:.4g}, {sv[1]:.4g}), so rotation about their line is undetermined; "
                        "place at least one landmark off that line")


def _stripped(markups: Markups, name: str) -> dict[str, int]:
    index: dict[str, int] = {}
    for k, raw in enumerate(markups.labels):
        label = raw.strip()
        if label in index:
            raise VictError(f"{name}: label {label!r} is used twice; labels pair landmarks across "
                            "files, so make them unique")
        index[label] = k
    return index


def pair_landmarks(fixed: Markups, moving: Markups, *, fixed_name: str = "fixed landmarks",
                   moving_name: str = "moving landmarks") -> tuple[list[str], np.ndarray, np.ndarray]:
    """Pair the landmarks of two point lists by label.

    Labels match exactly after stripping surrounding whitespace; matching is
    case-sensitive. Pairs keep the order of ``fixed``.

    Parameters
    ----------
    fixed, moving
        The pCT landmarks (LPS mm) and the reconstruction landmarks (rec units).
    fixed_name, moving_name
        How error messages name the two lists (their file names).

    Returns
    -------
    labels, fixed_pts, moving_pts
        The shared labels and the (K, 3) points of each list, row k for labels[k].

    Raises
    ------
    VictError
        Fewer than 3 shared labels, a label used twice, NaN coordinates,
        coincident points or collinear points; the message names the labels.
    """
    fixed_index = _stripped(fixed, fixed_name)
    moving_index = _stripped(moving, moving_name)
    labels = [lab for lab in fixed_index if lab in moving_index]
    if len(labels) < 3:
        raise VictError(
            f"only {len(labels)} labels shared between {fixed_name} and {moving_name}: {_join(set(labels))} "
            f"(unmatched in fixed: {_join(fixed_index.keys() - moving_index.keys())}, in moving: "
            f"{_join(moving_index.keys() - fixed_index.keys())}); place at least 3 of the same labels "
            "(labels match case-sensitively)")
    fixed_pts = np.array([fixed.points_lps[fixed_index[lab]] for lab in labels], dtype=float)
    moving_pts = np.array([moving.points_lps[moving_index[lab]] for lab in labels], dtype=float)
    _check_cloud(labels, fixed_pts, fixed_name)
    _check_cloud(labels, moving_pts, moving_name)
    return labels, fixed_pts, moving_pts


def estimate_transform(moving_pts: np.ndarray, fixed_pts: np.ndarray, *,
                       mode: Mode = "similarity") -> tuple[np.ndarray, float]:
    """Least-squares similarity or rigid transform from moving to fixed points (Umeyama).

    Minimises ``sum_k |fixed_k - (s R moving_k + t)|^2`` in closed form with
    :func:`vict.geometry.umeyama` (Umeyama 1991, IEEE TPAMI 13(4)): from the
    cross-covariance ``S = U D V^T``, ``R = U diag(1, 1, d) V^T`` where
    ``d = sign(det U det V)`` keeps R a rotation (no reflection),
    ``s = tr(D diag(1, 1, d)) / var(moving)`` (``s = 1`` in rigid mode) and
    ``t = mean(fixed) - s R mean(moving)``.

    Parameters
    ----------
    moving_pts, fixed_pts
        (K, 3) corresponding points, K >= 3, not collinear.
    mode
        ``"similarity"`` (default: COLMAP reconstructions have no scale) or
        ``"rigid"`` (metric reconstructions).

    Returns
    -------
    rec_to_ct, scale
        The 4x4 matrix mapping moving to fixed, and s.
    """
    if mode not in ("similarity", "rigid"):
        raise ValueError(f"mode must be 'similarity' or 'rigid', not {mode!r}")
    scale, R, t = umeyama(np.asarray(moving_pts, dtype=float).reshape(-1, 3),
                          np.asarray(fixed_pts, dtype=float).reshape(-1, 3), with_scale=mode == "similarity")
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = t
    return T, scale


def registration_report(labels: list[str], fixed_pts: np.ndarray, moving_pts: np.ndarray,
                        rec_to_ct: np.ndarray, *, mode: Mode = "similarity") -> dict[str, Any]:
    """Accuracy of a landmark registration, in pCT millimetres.

    Keys
    ----
    ``mode``, ``n_landmarks``, ``labels``
        The fit's mode and the paired labels.
    ``scale``
        mm per reconstruction unit of ``rec_to_ct`` (cube root of its determinant).
    ``fre_mm``
        Fiducial registration error: RMS over landmarks of ``|rec_to_ct(moving_k) - fixed_k|``.
    ``residuals_mm``
        {label: that distance}.
    ``loo_tre_mm``
        {label: leave-one-out target registration error}: refit with ``mode``
        on the other landmarks, then the distance at the left-out one; None
        where the others are fewer than 3 or collinear.
    ``loo_tre_mean_mm``, ``loo_tre_max_mm``
        Mean and maximum of the defined LOO TREs (None when none is defined).
    """
    fixed_pts = np.asarray(fixed_pts, dtype=float)
    moving_pts = np.asarray(moving_pts, dtype=float)
    residuals = np.linalg.norm(apply_transform(rec_to_ct, moving_pts) - fixed_pts, axis=1)
    loo: dict[str, float | None] = {}
    for i, label in enumerate(labels):
        keep = np.arange(len(labels)) != i
        rest = moving_pts[keep]
        if len(rest) < 3:
            loo[label] = None
            continue
        sv = np.linalg.svd(rest - rest.mean(axis=0), compute_uv=False)
        if sv[1] <= COLLINEAR_TOL * sv[0]:
            loo[label] = None
            continue
        T_i, _ = estimate_transform(rest, fixed_pts[keep], mode=mode)
        loo[label] = float(np.linalg.norm(apply_transform(T_i, moving_pts[i]) - fixed_pts[i]))
    defined = [v for v in loo.values() if v is not None]
    if len(defined) < len(labels):
        log.warning("leave-one-out TRE undefined for %d of %d landmarks (fewer than 3 non-collinear "
                    "landmarks remain); place more landmarks", len(labels) - len(defined), len(labels))
    return {
        "mode": mode,
        "n_landmarks": len(labels),
        "labels": list(labels),
        "scale": transform_scale(rec_to_ct),
        "fre_mm": float(np.sqrt(np.mean(residuals ** 2))),
        "residuals_mm": {lab: float(r) for lab, r in zip(labels, residuals)},
        "loo_tre_mm": loo,
        "loo_tre_mean_mm": float(np.mean(defined)) if defined else None,
        "loo_tre_max_mm": float(np.max(defined)) if defined else None,
    }
