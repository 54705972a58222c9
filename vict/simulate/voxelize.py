"""Voxelising the implicit anatomy: parts' channels evaluated at a grid's voxel centres.

Shared by the phantom (:mod:`vict.simulate.phantom`: CT, truth fractions, resections) and the
description of its anatomy (:mod:`vict.simulate.describe`), so neither imports the other.
"""

from __future__ import annotations

import numpy as np

from vict.simulate.anatomy import SIGN, Part

__all__ = ["evaluate_parts"]


def evaluate_parts(parts: list[Part], origin: np.ndarray, h: float, shape: tuple[int, int, int],
                   T_scan_from_world: np.ndarray | None, channels: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Max-composite the parts' channels on the grid, each part inside its bounding box only.

    With ``T_scan_from_world`` the value at grid point ``x`` is the anatomy at ``inv(T) @ x``.
    """
    out: dict[str, np.ndarray] = {}
    Tinv = None if T_scan_from_world is None else np.linalg.inv(T_scan_from_world)
    shape_xyz = np.array(shape[::-1])
    for part in parts:
        s = 1.0 if part.side is None else SIGN[part.side]
        xs = sorted((s * part.lo[0], s * part.hi[0]))
        lo_w = np.array([xs[0], part.lo[1], part.lo[2]])
        hi_w = np.array([xs[1], part.hi[1], part.hi[2]])
        if T_scan_from_world is not None:
            corners = np.array([[a, b, c, 1.0] for a in (lo_w[0], hi_w[0]) for b in (lo_w[1], hi_w[1])
                                for c in (lo_w[2], hi_w[2])])
            cs = (T_scan_from_world @ corners.T).T[:, :3]
            lo_w, hi_w = cs.min(0), cs.max(0)
        i0 = np.clip(np.floor((lo_w - origin) / h).astype(int) - 1, 0, shape_xyz)
        i1 = np.clip(np.ceil((hi_w - origin) / h).astype(int) + 2, 0, shape_xyz)
        if np.any(i1 <= i0):
            continue
        ax = [(origin[k] + h * np.arange(i0[k], i1[k])).astype(np.float32) for k in range(3)]
        X, Y, Z = ax[0][None, None, :], ax[1][None, :, None], ax[2][:, None, None]
        if Tinv is not None:
            R, t = Tinv[:3, :3].astype(np.float32), Tinv[:3, 3].astype(np.float32)
            X, Y, Z = (R[k, 0] * X + R[k, 1] * Y + R[k, 2] * Z + t[k] for k in range(3))
        vals = part.fn(np.float32(s) * X, Y, Z, h)
        sl = (slice(i0[2], i1[2]), slice(i0[1], i1[1]), slice(i0[0], i1[0]))
        for ch, v in vals.items():
            if ch not in channels:
                continue
            if ch not in out:
                out[ch] = np.zeros(shape, np.float32)
            view = out[ch][sl]
            np.maximum(view, v, out=view)
    for ch in channels:
        out.setdefault(ch, np.zeros(shape, np.float32))
    return out
