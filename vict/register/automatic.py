"""Landmark-free registration of a reconstruction to the pCT's surface: scale guess, FPFH + RANSAC, then ICP.

A fallback for reconstructions without landmarks (:func:`register_automatic` says how far to trust it);
the landmark registration (:mod:`vict.register.landmarks`) is the method.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from vict.register.refine import refine_icp
from vict.register.surface import point_cloud, surface_points
from vict.register.transforms import Mode, apply_transform

__all__ = ["register_automatic"]

log = logging.getLogger(__name__)


def _pca_radius(points: np.ndarray) -> float:
    return float(np.sqrt(np.linalg.eigvalsh(np.cov(points.T)).clip(min=0).sum()))


def register_automatic(mesh_rec: Any, ct_surface: Any, *, voxel_mm: float = 2.0, scale: float | None = None,
                       mode: Mode = "similarity", seed: int = 0) -> tuple[np.ndarray, float]:
    """Landmark-free registration: scale guess, FPFH + RANSAC, then ICP.

    A fallback for specimens without ``landmarks_rec_*.fcsv`` files, and less
    reliable than landmarks: it needs a distinctive, well-overlapping shape and
    can lock onto a wrong, symmetric pose. Steps:

    1. Scale initialisation: ``scale`` if given, else the ratio of the PCA
       radii ``sqrt(trace(cov))`` of the CT surface and the mesh. That ratio is
       right only when both cover the same anatomy: crop the CT surface to the
       reconstructed region (``ct_surface(..., around_lps=...)``) or pass a
       known ``scale``; a partial reconstruction against a whole head gives a
       scale that is too large. Rigid mode uses scale 1.
    2. Global registration: voxel downsampling at ``voxel_mm``, FPFH features,
       RANSAC on feature matches (``open3d.pipelines.registration``).
    3. Local refinement with :func:`refine_icp` (``max_distance_mm = 1.5 * voxel_mm``).

    Parameters
    ----------
    mesh_rec
        The reconstruction in its own units (trimesh or (N, 3) points).
    ct_surface
        The pCT surface (trimesh or (M, 3) points, LPS mm).
    voxel_mm
        Feature scale in CT millimetres.
    scale
        Known mm per reconstruction unit, overriding the PCA guess.
    mode
        ``"similarity"`` or ``"rigid"``.
    seed
        RANSAC random seed (results are reproducible for a given seed).

    Returns
    -------
    rec_to_ct, fitness
        The 4x4 matrix and the ICP fitness (fraction of mesh points within
        ``1.5 * voxel_mm`` of the surface after refinement).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    src_pts, _ = surface_points(mesh_rec)
    dst_pts, _ = surface_points(ct_surface)
    if mode == "rigid":
        s0 = 1.0
    else:
        s0 = float(scale) if scale is not None else _pca_radius(dst_pts) / _pca_radius(src_pts)
    log.info("automatic registration: initial scale %.4g mm per unit", s0)
    S0 = np.diag([s0, s0, s0, 1.0])

    def features(points: np.ndarray) -> tuple[Any, Any]:
        pcd = point_cloud(points).voxel_down_sample(voxel_mm)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_mm, max_nn=30))
        fpfh = reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_mm,
                                                                                   max_nn=100))
        return pcd, fpfh

    source, source_fpfh = features(src_pts * s0)
    target, target_fpfh = features(dst_pts)
    o3d.utility.random.seed(seed)
    distance = 1.5 * voxel_mm
    ransac = reg.registration_ransac_based_on_feature_matching(
        source, target, source_fpfh, target_fpfh, True, distance,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    T_global = np.asarray(ransac.transformation, dtype=float) @ S0
    log.info("RANSAC fitness %.3f", ransac.fitness)
    moved = apply_transform(T_global, src_pts)
    T_delta, fitness, rmse = refine_icp(moved, ct_surface, max_distance_mm=distance, mode=mode)
    return T_delta @ T_global, fitness
