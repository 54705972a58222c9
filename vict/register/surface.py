"""The pCT's air/tissue surface, and the points and point clouds that the surface fits take.

:func:`ct_surface` meshes the pCT at the air/tissue threshold (marching cubes, docs/design.md §6 tau) in
LPS mm, with normals from tissue into air; the refinements (:mod:`vict.register.refine`) and the
automatic registration (:mod:`vict.register.automatic`) fit a reconstruction to it, and take a surface
either as a mesh or as bare points (:func:`surface_points`, :func:`point_cloud`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vict.ct_constants import TAU_HU
from vict.errors import VictError
from vict.register.transforms import apply_transform

__all__ = ["ct_surface", "surface_points", "point_cloud", "SURFACE_HU"]

#: Threshold of the pCT's air/tissue surface (docs/design.md §6, tau).
SURFACE_HU = TAU_HU


def ct_surface(hu: np.ndarray, origin: Any, spacing: Any, direction: Any, *, level_hu: float = SURFACE_HU,
               around_lps: np.ndarray | None = None, margin_mm: float = 20.0) -> Any:
    """The pCT's air/tissue iso-surface (marching cubes at ``level_hu``) in LPS mm.

    Parameters
    ----------
    hu
        CT values indexed [z, y, x].
    origin, spacing
        (x, y, z) in mm, LPS; ``x(i) = origin + direction @ diag(spacing) @ i``.
    direction
        3x3, columns the LPS directions of the x, y, z index axes.
    level_hu
        Iso-value (docs/design.md §6 tau, -300 HU).
    around_lps
        Optional (N, 3) LPS points (landmarks): only the box around them,
        grown by ``margin_mm``, is meshed (much faster on a whole head).
    margin_mm
        Margin of that box.

    Returns
    -------
    trimesh.Trimesh
        Vertices in LPS mm; faces wound so that the normals point from tissue (HU above
        ``level_hu``) into air.

    Raises
    ------
    VictError
        The box lies outside the CT, or no surface crosses it.
    """
    import trimesh
    from skimage.measure import marching_cubes

    hu = np.asarray(hu)
    index_to_lps = np.eye(4)
    index_to_lps[:3, :3] = np.asarray(direction, dtype=float) @ np.diag(np.asarray(spacing, dtype=float))
    index_to_lps[:3, 3] = np.asarray(origin, dtype=float)
    lo = np.zeros(3, dtype=int)
    hi = np.array(hu.shape[::-1])  # (x, y, z) sizes
    if around_lps is not None:
        pts = np.asarray(around_lps, dtype=float).reshape(-1, 3)
        box = np.array([[x, y, z] for x in (pts[:, 0].min() - margin_mm, pts[:, 0].max() + margin_mm)
                        for y in (pts[:, 1].min() - margin_mm, pts[:, 1].max() + margin_mm)
                        for z in (pts[:, 2].min() - margin_mm, pts[:, 2].max() + margin_mm)])
        ijk = apply_transform(np.linalg.inv(index_to_lps), box)
        lo = np.maximum(np.floor(ijk.min(axis=0)).astype(int), 0)
        hi = np.minimum(np.ceil(ijk.max(axis=0)).astype(int) + 1, hi)
        if np.any(hi - lo < 2):
            raise VictError(f"the box {margin_mm} mm around the landmarks lies outside the CT; check that "
                            "the landmarks are on this pCT")
    sub = hu[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]].astype(np.float32)
    if not (sub.min() < level_hu < sub.max()):
        raise VictError(f"no {level_hu:g} HU surface in the CT region meshed (values {sub.min():g} to "
                        f"{sub.max():g} HU); check the pCT and the landmarks")
    verts_zyx, faces, _, _ = marching_cubes(sub, level=level_hu)
    verts_lps = apply_transform(index_to_lps, verts_zyx[:, ::-1] + lo)
    # skimage's faces (right-hand rule, in [z, y, x] index space) face towards higher HU, as a ball of
    # tissue in air shows. Reversing the axis order is a reflection, which turns them towards air; a
    # direction matrix with det < 0 reflects them back, so flip the winding then.
    if np.linalg.det(index_to_lps[:3, :3]) < 0:
        faces = faces[:, ::-1]
    return trimesh.Trimesh(vertices=verts_lps, faces=faces, process=False)


def surface_points(surface: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (and vertex normals, when a mesh) of a trimesh or an (N, 3) array."""
    if hasattr(surface, "vertices") and hasattr(surface, "faces"):
        return np.asarray(surface.vertices, dtype=float), np.asarray(surface.vertex_normals, dtype=float)
    return np.asarray(surface, dtype=float).reshape(-1, 3), None


def point_cloud(points: np.ndarray, normals: np.ndarray | None = None) -> Any:
    """An Open3D point cloud of (N, 3) points, with their normals when given (Open3D is imported here)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=float)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.array(normals, dtype=float))
    return pcd
