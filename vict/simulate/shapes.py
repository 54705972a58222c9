"""Signed distances and analytic partial-volume occupancies for the implicit phantom.

All functions are vectorised over NumPy arrays that broadcast against each other (a regular
grid passes 1-D coordinate arrays shaped for broadcasting; a rotated grid passes full arrays).
Distances are in mm and negative inside. Occupancies are the fraction of a cubic voxel of edge
``h`` that lies inside, using the planar-interface approximation: the voxel is a box filter of
width ``h`` across the interface, which is exact for planes aligned with an axis and a good
approximation for gently curved surfaces. Thin plates get their fractional bone from
:func:`slab`, which stays below 1 when the plate is thinner than a voxel.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ramp",
    "slab",
    "box_sdf",
    "ellipse_sdf",
    "superellipsoid_sdf",
    "extrude",
    "union",
    "intersect",
]

_F = np.float32


def ramp(d: np.ndarray, h: float) -> np.ndarray:
    """Occupancy of the inside (``d < 0``) of a signed distance ``d`` for voxels of edge ``h``.

    ``occ = clip(1/2 - d/h, 0, 1)``: the box filter of a planar interface.
    """
    return np.clip(_F(0.5) - np.asarray(d, dtype=_F) / _F(h), 0.0, 1.0)


def slab(u: np.ndarray, w: float | np.ndarray, h: float) -> np.ndarray:
    """Occupancy of the plate ``|u| < w`` (half-thickness ``w``) for voxels of edge ``h``.

    The overlap of the interval ``[-w, w]`` with the voxel's footprint ``[|u| - h/2, |u| + h/2]``,
    divided by ``h``; a plate of thickness ``2w < h`` peaks at ``2w/h``.
    """
    au = np.abs(np.asarray(u, dtype=_F))
    w = np.asarray(w, dtype=_F)
    hh = _F(h / 2)
    return np.clip((np.minimum(w, au + hh) - np.maximum(-w, au - hh)) / _F(h), 0.0, 1.0)


def box_sdf(x, y, z, lo, hi, radius: float = 0.0) -> np.ndarray:
    """Exact signed distance to the axis-aligned box ``lo..hi`` with edges rounded by ``radius``."""
    c = [(a + b) / 2 for a, b in zip(lo, hi)]
    half = [(b - a) / 2 - radius for a, b in zip(lo, hi)]
    qx = np.abs(x - _F(c[0])) - _F(half[0])
    qy = np.abs(y - _F(c[1])) - _F(half[1])
    qz = np.abs(z - _F(c[2])) - _F(half[2])
    outside = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2 + np.maximum(qz, 0) ** 2)
    inside = np.minimum(np.maximum(np.maximum(qx, qy), qz), 0)
    return outside + inside - _F(radius)


def ellipse_sdf(a, b, ra: float, rb: float) -> np.ndarray:
    """First-order signed distance to the ellipse ``(a/ra)^2 + (b/rb)^2 = 1`` (``f/|grad f|``)."""
    qa, qb = a / _F(ra), b / _F(rb)
    k = np.sqrt(qa * qa + qb * qb) + _F(1e-6)
    g = np.sqrt((qa / _F(ra)) ** 2 + (qb / _F(rb)) ** 2) / k
    return (k - 1) / np.maximum(g, _F(1.0 / max(ra, rb)))


def superellipsoid_sdf(x, y, z, centre, axes, p: float) -> np.ndarray:
    """First-order signed distance to ``sum |(x_i - c_i)/a_i|^p = 1`` (a boxy ellipsoid for p > 2)."""
    q = [np.abs(v - _F(c)) / _F(a) + _F(1e-6) for v, c, a in zip((x, y, z), centre, axes)]
    s = q[0] ** p + q[1] ** p + q[2] ** p
    r = s ** _F(1.0 / p)
    # d r / d x_i = r^(1-p) q_i^(p-1) / a_i
    rp = r ** _F(1 - p)
    g = np.sqrt(sum((rp * qi ** _F(p - 1) / _F(a)) ** 2 for qi, a in zip(q, axes)))
    return (r - 1) / np.maximum(g, _F(1.0 / max(axes)))


def extrude(d2: np.ndarray, dy: np.ndarray, radius: float = 0.0) -> np.ndarray:
    """Signed distance of a 2-D profile ``d2`` extruded over ``dy <= 0``, ends rounded by ``radius``."""
    a = d2 + _F(radius)
    b = dy + _F(radius)
    return np.sqrt(np.maximum(a, 0) ** 2 + np.maximum(b, 0) ** 2) + np.minimum(np.maximum(a, b), 0) - _F(radius)


def union(*ds: np.ndarray) -> np.ndarray:
    """Signed distance of the union (minimum)."""
    out = ds[0]
    for d in ds[1:]:
        out = np.minimum(out, d)
    return out


def intersect(*ds: np.ndarray) -> np.ndarray:
    """Signed distance (bound) of the intersection (maximum)."""
    out = ds[0]
    for d in ds[1:]:
        out = np.maximum(out, d)
    return out
