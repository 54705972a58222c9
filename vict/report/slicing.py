"""Axis-aligned slices of a CT: which voxel to cut through, the volume re-indexed along LPS, and the views'
images and extents in LPS mm (the case figures, :mod:`vict.report.comparison` and
:mod:`vict.report.rays_figure`).

Slices are shown in the radiological convention of 3D Slicer: axial and coronal views have the patient's
left on the viewer's right (LPS +x to the right), axial views anterior at the top, coronal and sagittal
views superior at the top, and sagittal views anterior on the left. Axes are LPS millimetres of the pCT
frame (docs/design.md §5), so anisotropic voxels are drawn to scale. Volumes whose direction matrix is not the
identity are first re-indexed (axes permuted and flipped, :func:`axis_aligned`) so that their index axes run
along +x, +y, +z of LPS; an oblique direction is shown along the nearest axes.
"""

from __future__ import annotations

import logging

import numpy as np

from vict.errors import VictError
from vict.io import CT

__all__ = ["slice_index", "axis_aligned", "SliceGrid", "bbox", "union_box"]

log = logging.getLogger(__name__)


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


class SliceGrid:
    """LPS mm of an axis-aligned grid's voxel centres (:func:`axis_aligned`) and the views' images and extents."""

    def __init__(self, ct: CT):
        self.origin = np.asarray(ct.origin, float)  # x, y, z
        self.spacing = np.asarray(ct.spacing, float)
        self.shape = ct.hu.shape  # z, y, x

    def mm(self, axis_xyz: int, index: float) -> float:
        """LPS mm along ``axis_xyz`` (0, 1, 2: x, y, z) of the voxel centre at ``index``."""
        return float(self.origin[axis_xyz] + self.spacing[axis_xyz] * index)

    def index(self, axis_xyz: int, mm: float) -> int:
        """The voxel index along ``axis_xyz`` nearest ``mm``, clipped to the grid."""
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
        """``box`` [z, y, x] widened by ``pad_mm`` on every side, clipped to the grid."""
        out = []
        for a, sl in enumerate(box):  # a: numpy axis z, y, x
            p = int(np.ceil(pad_mm / self.spacing[2 - a]))
            out.append(slice(max(sl.start - p, 0), min(sl.stop + p, self.shape[a])))
        return tuple(out)


def bbox(mask: np.ndarray) -> tuple[slice, slice, slice] | None:
    """The smallest ``(z, y, x)`` slices that hold every voxel of ``mask``; None when it is empty."""
    if not np.any(mask):
        return None
    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0) + 1
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))


def union_box(*boxes) -> tuple[slice, slice, slice] | None:
    """The smallest box that holds every given :func:`bbox` (None ones are skipped; all None gives None)."""
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    return tuple(slice(min(b[a].start for b in boxes), max(b[a].stop for b in boxes)) for a in range(3))

