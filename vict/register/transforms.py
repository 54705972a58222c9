"""The 4x4 transforms of a registration: which way they map, and the files that carry them to 3D Slicer.

Frames and directions (docs/design.md §5)
-----------------------------------------
The reconstruction ("rec") is in COLMAP's arbitrary units and frame; the pCT
world ("ct") is LPS mm. Every matrix here is a 4x4 acting on column vectors of
homogeneous coordinates, ``p_ct = rec_to_ct @ [p_rec, 1]``; a similarity has
the form ``[[s R, t], [0, 1]]`` with ``R`` a proper rotation (det +1), and ``s``
(mm per reconstruction unit) is the cube root of the 3x3 block's determinant.

The ITK file (:func:`write_itk_transform`)
------------------------------------------
``rec_to_ct.tfm`` is an ITK text transform (``AffineTransform_double_3_3``, scale folded into
the matrix, centre 0) whose parameters map **ct -> rec**: the inverse of
the JSON matrix. ITK stores transforms in the resampling convention, from
the fixed space to the moving one, in LPS; 3D Slicer therefore reads a
linear ``.tfm`` as the node's "from parent" transform and applies its
inverse ("to parent") to the models placed under it (Slicer developer
guide, "Transforms > Transform files", slicer.readthedocs.io). So loading
this file in Slicer and placing the raw ``recon.stl`` under it moves the
reconstruction onto the pCT, and
``sitk.ReadTransform("rec_to_ct.tfm").TransformPoint(p_ct)`` returns the
reconstruction point that lands on ``p_ct``.

Camera poses (:func:`cameras_to_ct`)
------------------------------------
A cameras.json (docs/design.md §5) mapped into the pCT frame, ``"units": "mm"``: for ``rec_to_ct``
``x_ct = s R x_rec + t`` and a pose ``x_cam = R_c x_rec + t_c`` (rec units), the metric camera is
``x_cam_mm = R_c R^T (x_ct - t) + s t_c``, so ``cam_from_world`` becomes
``[[R_c R^T, s t_c - R_c R^T t], [0, 1]]``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vict.fsutil import atomic_file

__all__ = ["Mode", "apply_transform", "transform_scale", "write_itk_transform", "cameras_to_ct"]

#: The transforms a fit may return: a similarity (scale, rotation, translation) or a rigid one (scale 1).
Mode = Literal["similarity", "rigid"]


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 3) points with a 4x4 matrix (column-vector convention)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    return pts @ T[:3, :3].T + T[:3, 3]


def transform_scale(T: np.ndarray) -> float:
    """The scale ``s`` of a similarity ``[[s R, t], [0, 1]]``: the cube root of its 3x3 block's determinant."""
    return float(np.cbrt(np.linalg.det(T[:3, :3])))


def write_itk_transform(rec_to_ct: np.ndarray, path: str | os.PathLike) -> Path:
    """Write ``rec_to_ct`` as an ITK text transform file that 3D Slicer loads.

    The file holds the inverse, ct -> rec (ITK's resampling convention, LPS),
    as an ``AffineTransform_double_3_3`` with centre 0; see the module
    docstring for how Slicer and SimpleITK read it. Written atomically.
    """
    ct_to_rec = np.linalg.inv(np.asarray(rec_to_ct, dtype=float))
    params = [*ct_to_rec[:3, :3].ravel(), *ct_to_rec[:3, 3]]
    text = ("#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
            f"Parameters: {' '.join(repr(float(v) + 0.0) for v in params)}\nFixedParameters: 0 0 0\n")
    p = Path(path)
    with atomic_file(p) as tmp:
        tmp.write_text(text, encoding="ascii")
    return p


def cameras_to_ct(cameras: dict[str, Any], rec_to_ct: np.ndarray) -> dict[str, Any]:
    """A cameras.json (docs/design.md §5) with every ``cam_from_world`` mapped into the pCT frame, in mm.

    The camera keeps its rotation relative to the scene and its intrinsics: with ``rec_to_ct``
    ``= [[s R, t], [0, 1]]``, ``cam_from_world_ct = [[R_c R^T, s t_c - R_c R^T t], [0, 1]]``, i.e. the
    camera frame scaled by ``s`` so that camera coordinates are in mm (pixels are unchanged), and
    ``depth_scale`` = ``s``: what turns the reconstruction's depth maps (z in the camera) into mm.
    Other keys of the file and of each frame are kept.
    """
    T = np.asarray(rec_to_ct, dtype=float)
    scale = transform_scale(T)
    R = T[:3, :3] / scale
    t = T[:3, 3]
    out = dict(cameras)
    frames = []
    for frame in cameras.get("frames", []):
        pose = np.asarray(frame["cam_from_world"], dtype=float)
        rot = pose[:3, :3] @ R.T
        mapped = np.eye(4)
        mapped[:3, :3] = rot
        mapped[:3, 3] = scale * pose[:3, 3] - rot @ t
        frames.append({**frame, "cam_from_world": mapped.tolist()})
    out["frames"] = frames
    out["units"] = "mm"
    out["depth_scale"] = float(scale)
    return out
