"""The viCT update rule written plainly on the whole volume: the reference the ROI-box update is checked against.

:func:`vict.update.update_volume` carves inside each side's bounding box with a margin, for speed; this
module states the same rule (the paper's mode: rays from one origin to every vertex) without any of that,
so tests (tests/test_update.py) and the benchmark (bench/bench_update.py, its whole-volume baseline) can
require identical output. Not used by the pipeline.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from vict.update import UpdateConfig, structuring_element

__all__ = ["reference_update_volume"]

_STUDY = UpdateConfig()


def reference_update_volume(hu, *, origin_xyz, spacing_xyz, direction, meshes_vertices_lps, origins_lps,
                            tau_hu=_STUDY.tau_hu, air_hu=_STUDY.air_hu, step_fraction=_STUDY.step_fraction,
                            dilation_mm=_STUDY.dilation_mm, closing_mm=_STUDY.closing_mm,
                            fill_holes=_STUDY.fill_holes, surface_offset_mm=_STUDY.surface_offset_mm):
    """The paper's rule, written plainly on the whole volume: the baseline and the tests' reference.
    Defaults: the study's (:class:`vict.update.UpdateConfig`).

    Rays end ``surface_offset_mm`` short of each vertex (None: half the smallest spacing).
    Samples ``o + t d_m`` at ``t = k l_m / (n_m - 1)``, ``n_m = max(ceil(l_m / step) + 1, 2)``, in LPS,
    maps them to voxels by solving ``x = o_CT + D diag(s) i`` and rounding half up, then dilation,
    closing and hole filling on the full grid for each side; ``M_rec`` is the sides' union.

    Returns
    -------
    (hu_out, m_rec)
        The viCT and ``M_rec``, full grid.
    """
    spacing = np.asarray(spacing_xyz, float)
    A = np.asarray(direction, float) @ np.diag(spacing)
    step = step_fraction * spacing.min()
    offset = 0.5 * spacing.min() if surface_offset_mm is None else surface_offset_mm
    shape_xyz = np.array(hu.shape[::-1])
    m_rec = np.zeros(hu.shape, bool)
    for vertices, o in zip(meshes_vertices_lps, origins_lps):
        o = np.asarray(o, float).reshape(3)
        d = np.asarray(vertices, float) - o
        lengths = np.linalg.norm(d, axis=1)
        shorten = np.maximum(lengths - offset, 0) / np.maximum(lengths, 1e-12)
        d, lengths = d * shorten[:, None], lengths * shorten
        n = np.maximum(np.ceil(lengths / step).astype(np.int64) + 1, 2)
        ray = np.repeat(np.arange(len(n)), n)
        k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        points = o + (k / (n - 1)[ray])[:, None] * d[ray]
        idx = np.floor(np.linalg.solve(A, (points - np.asarray(origin_xyz, float)).T).T + 0.5).astype(np.int64)
        idx = idx[np.all((idx >= 0) & (idx < shape_xyz), axis=1)]
        rec = np.zeros(hu.shape, bool)
        rec[idx[:, 2], idx[:, 1], idx[:, 0]] = True
        rec = ndimage.binary_dilation(rec, structure=structuring_element(dilation_mm, spacing[::-1]))
        rec = ndimage.binary_closing(rec, structure=structuring_element(closing_mm, spacing[::-1]))
        if fill_holes:
            rec = ndimage.binary_fill_holes(rec)
        m_rec |= rec
    out = hu.copy()
    out[m_rec & (hu > tau_hu)] = air_hu
    return out, m_rec
