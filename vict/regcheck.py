"""Sanity checks of a registration against the pCT: are the landmarks and cameras where anatomy says?

A registration can be numerically fine (small FRE) and still wrong: landmarks typed in RAS numbers under an
LPS header all lie outside the head, and a landmark-free fit can slide 20 mm along the septum. Two facts of
endoscopic sinus surgery catch these:

- landmarks are clicked on the mucosa or bone of the airway, so each lies inside the pCT's volume and near
  its air/tissue surface (``HU = tau``);
- the endoscope's camera travels in the airway, so the registered camera centres lie in the pCT's air or
  close to it (the tissue the surgery removed was tissue in the pCT, hence the tolerance).

Measured on the default study's 18 registered cases (realistic video): camera centres' median distance to pCT
air 0 mm in 17 cases, 1.8 mm in the worst (synth01 complete R, whose update carved false air into the
orbit); the 90th percentile at most 3.1 mm. The thresholds below refuse what no correct registration does
(median over 3 mm, or most cameras outside the volume) and warn below 0.8 of the cameras in air. They
catch gross errors (RAS/LPS, a reconstruction placed outside the head or inside bone), not a slide within
the airway: the same 18 cases' cameras shifted by 20 mm along each axis passed 96 of 108 times, because the
nasal cavity, the maxillary sinus and the other side are connected air
(``python bench/bench_regcheck.py``). That is why landmark-free registration runs only when the
configuration asks for it.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from vict.ct_constants import TAU_HU
from vict.errors import VictError
from vict.io.ct import CT

__all__ = ["ct_index", "check_landmarks_in_ct", "camera_check", "TAU_SURFACE_HU", "surface_distance",
           "LANDMARK_SURFACE_MM", "CAMERA_MEDIAN_AIR_MM", "CAMERA_WARN_IN_AIR"]

log = logging.getLogger(__name__)

TAU_SURFACE_HU = TAU_HU
"""The air/tissue boundary of the checks (the update's and evaluation's cavity threshold)."""

# The checks' thresholds (the module docstring gives the measurements behind them). They refuse what no
# correct registration does, so they are not the study's to tune.
LANDMARK_SURFACE_MM = 3.0
"""A CT landmark farther than this (mm) from the air/tissue surface is reported; most of them refuse the file."""
CAMERA_MEDIAN_AIR_MM = 3.0
"""Refuse when the registered cameras' median distance to pCT air exceeds this (mm): correct registrations
gave 0-1.8 mm."""
CAMERA_WARN_IN_AIR = 0.8
"""Warn (:mod:`vict.register`) when fewer cameras than this fraction lie in pCT air."""
_SURFACE_MAX_POINTS = 20000
"""Surface points :func:`surface_distance` measures, drawn at random (seeded) beyond that, as the ICP's
(:data:`vict.register.ICP_MAX_POINTS`): 20,000 give the share within 1 mm to 0.35% (binomial error) at most."""


def ct_index(ct: CT, points_lps: np.ndarray) -> np.ndarray:
    """Continuous voxel indices ``(x, y, z)`` of LPS points (mm) in ``ct``'s grid."""
    points = np.atleast_2d(np.asarray(points_lps, float))
    A = ct.index_to_lps
    return np.linalg.solve(A[:3, :3], (points - A[:3, 3]).T).T


def _inside(ct: CT, idx_xyz: np.ndarray) -> np.ndarray:
    size = np.array(ct.hu.shape[::-1], float)
    return np.all((idx_xyz >= -0.5) & (idx_xyz <= size - 0.5), axis=1)


def _distance_at(ct: CT, idx_xyz: np.ndarray, pad_mm: float, tau_hu: float, *, to: str) -> np.ndarray:
    """Per point (voxel indices inside the volume), the distance (mm) from its nearest voxel to the pCT's air
    (``to="air"``: 0 in air) or to the air/tissue boundary (``to="boundary"``), by a distance transform of
    the points' bounding box grown by ``pad_mm``."""
    from scipy import ndimage

    spacing = np.asarray(ct.spacing, float)
    lo = np.maximum(np.floor(idx_xyz.min(0) - pad_mm / spacing).astype(int), 0)
    hi = np.minimum(np.ceil(idx_xyz.max(0) + pad_mm / spacing).astype(int) + 1, np.array(ct.hu.shape[::-1]))
    air = ct.hu[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] <= tau_hu
    if not air.any():
        dist = np.full(air.shape, np.inf)
    else:
        dist = ndimage.distance_transform_edt(~air, sampling=spacing[::-1])
        if to == "boundary":
            dist = dist + ndimage.distance_transform_edt(air, sampling=spacing[::-1])
    ii = np.clip(np.round(idx_xyz).astype(int) - lo, 0, hi - lo - 1)
    return dist[ii[:, 2], ii[:, 1], ii[:, 0]]


def _distance_to_other_class(ct: CT, idx_xyz: np.ndarray, radius_mm: float, tau_hu: float) -> np.ndarray:
    """Per point, the distance (mm) to the nearest voxel centre on the other side of ``tau`` (inf: none)."""
    spacing = np.asarray(ct.spacing, float)
    r = np.ceil(radius_mm / spacing).astype(int)
    shape = np.array(ct.hu.shape[::-1])
    out = np.full(len(idx_xyz), np.inf)
    for k, p in enumerate(idx_xyz):
        c = np.round(p).astype(int)
        lo, hi = np.maximum(c - r, 0), np.minimum(c + r + 1, shape)
        if np.any(hi <= lo):
            continue
        block = ct.hu[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] <= tau_hu
        own = ct.hu[tuple(np.clip(c, 0, shape - 1)[::-1])] <= tau_hu
        zz, yy, xx = np.nonzero(block != own)
        if len(xx):
            offsets = (np.stack([xx, yy, zz], 1) + lo - p) * spacing
            out[k] = float(np.sqrt((offsets ** 2).sum(1)).min())
    return out


def check_landmarks_in_ct(labels: list[str], points_lps: np.ndarray, ct: CT, name: str) -> dict[str, Any]:
    """Refuse CT landmarks that lie outside the pCT or far from its air/tissue surface.

    Raises :class:`VictError` when any landmark lies outside the volume (the message says when negating x
    and y, the RAS/LPS difference, would bring them inside) or when most lie farther than
    :data:`LANDMARK_SURFACE_MM` from the surface (at :data:`TAU_SURFACE_HU`); warns for single ones. Returns the
    per-landmark distances for the report.
    """
    points = np.atleast_2d(np.asarray(points_lps, float))
    idx = ct_index(ct, points)
    inside = _inside(ct, idx)
    if not inside.all():
        outside = [lab for lab, ok in zip(labels, inside) if not ok]
        flipped = _inside(ct, ct_index(ct, points * np.array([-1.0, -1.0, 1.0])))
        hint = (" With x and y negated they would lie inside: the numbers look like RAS under an LPS header "
                "(or the reverse); fix the file's `# CoordinateSystem` line to match how it was saved"
                if flipped.mean() > inside.mean() else
                " Check that the file belongs to this specimen's pCT and that its `# CoordinateSystem` line "
                "(LPS or RAS) matches its numbers")
        raise VictError(f"{name}: {len(outside)} of {len(labels)} landmarks lie outside the pCT volume "
                        f"({', '.join(outside[:6])}{', ...' if len(outside) > 6 else ''}).{hint}")
    dist = _distance_to_other_class(ct, idx, 2 * LANDMARK_SURFACE_MM, TAU_SURFACE_HU)
    far = dist > LANDMARK_SURFACE_MM
    if far.mean() > 0.5:
        raise VictError(f"{name}: {int(far.sum())} of {len(labels)} landmarks lie more than "
                        f"{LANDMARK_SURFACE_MM:g} mm from the pCT's air/tissue surface (HU {TAU_SURFACE_HU:g}); "
                        "landmarks are clicked on the airway's walls: check the file belongs to this pCT and "
                        "its `# CoordinateSystem` line")
    for lab, d in zip(labels, dist):
        if d > LANDMARK_SURFACE_MM:
            log.warning("%s: landmark %s lies %s from the pCT's air/tissue surface", name, lab,
                        "over %.0f mm" % (2 * LANDMARK_SURFACE_MM) if np.isinf(d) else f"{d:.1f} mm")
    return {lab: (None if np.isinf(d) else round(float(d), 3)) for lab, d in zip(labels, dist)}


def camera_check(centres_lps: np.ndarray, ct: CT) -> dict[str, Any]:
    """Where the registered camera centres lie in the pCT: inside the volume, in air, how far from air.

    Returns ``{"n", "outside_volume", "in_air_fraction", "air_distance_mm": {median, p90, max}, "passed",
    "problem"}``; ``passed`` is False (with ``problem`` saying why) when a camera lies outside the volume or
    their median distance to air exceeds :data:`CAMERA_MEDIAN_AIR_MM`. A few cameras outside the
    volume are allowed: the pCT's field of view may end before the nostril where the video starts.
    """
    centres = np.atleast_2d(np.asarray(centres_lps, float))
    idx = ct_index(ct, centres)
    inside = _inside(ct, idx)
    report: dict[str, Any] = {"n": int(len(centres)), "outside_volume": int((~inside).sum())}
    if not inside.any():
        return {**report, "in_air_fraction": 0.0, "air_distance_mm": None, "passed": False,
                "problem": "every registered camera lies outside the pCT volume"}
    d = _distance_at(ct, idx[inside], 4 * CAMERA_MEDIAN_AIR_MM, TAU_SURFACE_HU, to="air")
    report.update({"in_air_fraction": round(float(np.mean(d == 0)), 4),
                   "air_distance_mm": {"median": round(float(np.median(d)), 3),
                                       "p90": round(float(np.percentile(d, 90)), 3),
                                       "max": round(float(d.max()), 3)}})
    problem = None
    if report["outside_volume"] > len(centres) / 2:
        problem = f"{report['outside_volume']} of {len(centres)} registered cameras lie outside the pCT volume"
    elif float(np.median(d)) > CAMERA_MEDIAN_AIR_MM:
        problem = (f"the registered cameras lie inside tissue (median {np.median(d):.1f} mm from the pCT's "
                   f"air, over {CAMERA_MEDIAN_AIR_MM:g} mm), where no endoscope travels")
    return {**report, "passed": problem is None, "problem": problem}


def surface_distance(points_lps: np.ndarray, ct: CT) -> dict[str, float]:
    """Distance (mm) of registered surface points to the pCT's air/tissue boundary: median, and within 1 mm.

    Reported, not a criterion on its own: correct registrations of the default study's realistic
    reconstructions gave medians of 1.0-2.8 mm, and the same shifted by 20 mm 1.0-6.2 mm.
    """
    points = np.atleast_2d(np.asarray(points_lps, float))
    if len(points) > _SURFACE_MAX_POINTS:
        points = points[np.random.default_rng(0).choice(len(points), _SURFACE_MAX_POINTS, replace=False)]
    idx = ct_index(ct, points)
    idx = idx[_inside(ct, idx)]
    if not len(idx):
        return {"median_mm": float("inf"), "within_1mm": 0.0}
    dv = _distance_at(ct, idx, 12.0, TAU_SURFACE_HU, to="boundary")
    return {"median_mm": round(float(np.median(dv)), 3), "within_1mm": round(float(np.mean(dv <= 1.0)), 4)}
