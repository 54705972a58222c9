"""Refinement of a landmark registration on the pCT's surface: plain ICP, or robust and anchored by the landmarks.

Both start from the landmarks' ``rec_to_ct`` and return ``T_delta``, the map of the reconstruction already
in the pCT frame to its refined position, so the refined registration is ``T_delta @ rec_to_ct``.
:func:`refine_icp` is Open3D's ICP, coarse to fine; :func:`refine_anchored` (settings
:class:`RobustRefine`) weighs surface pairs by a robust kernel, keeps the clicked landmarks in the fit and
refuses a result that moves them (docs/design.md §6 says which the study uses and why).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vict.register.surface import point_cloud, surface_points
from vict.register.transforms import Mode, apply_transform

__all__ = ["refine_icp", "refine_anchored", "RobustRefine", "ICP_MAX_POINTS", "ICP_ITERATIONS"]

log = logging.getLogger(__name__)

#: The ICP uses at most this many points of the moving mesh (a fixed-seed random subset).
ICP_MAX_POINTS = 20000
#: ICP's iteration limit at each correspondence distance (Open3D's default: 30). A cap, not a setting of the
#: method: Open3D ends the fit earlier once fitness and inlier RMSE change by under 1e-6 (relative).
ICP_ITERATIONS = 50


def _subset(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def refine_icp(mesh_rec_ct: Any, ct_surface: Any, *, max_distance_mm: float | Sequence[float] = 2.0,
               mode: Mode = "similarity") -> tuple[np.ndarray, float, float]:
    """Refine a registration by ICP of the registered mesh against the pCT surface.

    Rigid mode runs point-to-plane ICP (target normals from the surface mesh,
    or estimated for a point cloud). Open3D's point-to-plane estimator has no
    scale, so similarity mode first runs point-to-point ICP with scale, then
    the same point-to-plane ICP from there (point-to-point alone slides slowly
    along smooth surfaces). Both are local: the input must already be within
    about ``max_distance_mm`` of the surface.

    Parameters
    ----------
    mesh_rec_ct
        The reconstruction already mapped into the pCT frame (trimesh or (N, 3) points, LPS mm).
    ct_surface
        The pCT's air/tissue surface (trimesh or (M, 3) points, LPS mm), e.g. from
        :func:`~vict.register.surface.ct_surface`.
    max_distance_mm
        Correspondences farther apart than this are ignored. A decreasing sequence (e.g. 2, 1)
        runs the similarity (point-to-point) ICP at each distance in turn, coarse to fine, and the
        point-to-plane ICP at the last one: the fine distance then ignores the resected regions,
        where the reconstruction lies behind the pCT's surface.
    mode
        ``"similarity"`` or ``"rigid"``.

    Returns
    -------
    T_delta, fitness, inlier_rmse
        ``T_delta`` maps the input CT-frame mesh to its refined position
        (the refined ``rec_to_ct`` is ``T_delta @ rec_to_ct``); ``fitness`` is
        the fraction of mesh points with a correspondence within
        ``max_distance_mm`` and ``inlier_rmse`` their RMS distance (mm).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    if mode not in ("similarity", "rigid"):
        raise ValueError(f"mode must be 'similarity' or 'rigid', not {mode!r}")
    src_pts, _ = surface_points(mesh_rec_ct)
    dst_pts, dst_normals = surface_points(ct_surface)
    source = point_cloud(_subset(src_pts, ICP_MAX_POINTS))
    target = point_cloud(dst_pts, dst_normals)
    if dst_normals is None:
        target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * max_distance_mm, max_nn=30))
    distances = [float(d) for d in np.atleast_1d(max_distance_mm)]
    if not distances or min(distances) <= 0:
        raise ValueError(f"max_distance_mm must be positive, got {max_distance_mm!r}")
    criteria = reg.ICPConvergenceCriteria(max_iteration=ICP_ITERATIONS)
    T_init = np.eye(4)
    if mode == "similarity":
        for d in distances:
            T_init = reg.registration_icp(source, target, d, T_init,
                                          reg.TransformationEstimationPointToPoint(with_scaling=True),
                                          criteria).transformation
    result = reg.registration_icp(source, target, distances[-1], T_init,
                                  reg.TransformationEstimationPointToPlane(), criteria)
    log.info("ICP (%s): fitness %.3f, inlier RMSE %.3f mm", mode, result.fitness, result.inlier_rmse)
    return np.asarray(result.transformation, dtype=float), float(result.fitness), float(result.inlier_rmse)


@dataclass(frozen=True)
class RobustRefine:
    """Settings of :func:`refine_anchored`, the refinement after the landmarks that ``register: refine: robust`` asks for
    (the study's default, and `vict register`'s when given the pCT)."""

    sigma_mm: float = 1.0
    """Scale of the Cauchy weight ``1 / (1 + (d / sigma)^2)`` of a surface correspondence at distance d."""
    cut_mm: float = 3.0
    """Correspondences farther apart are dropped (resected walls, the depth's tail)."""
    landmark_share: float = 0.2
    """Share of the total weight carried by the clicked landmarks: they anchor the fit, so a surface that
    the surgery changed or the reconstruction distorted cannot drag it away (plain ICP drifted by several
    mm on the default study's maxillary cases). With four to six anterior clicks, half the weight held the
    landmarks' own rotation error; a fifth lets the surface correct it. True TRE over the study's 24 cases
    (mean / worst landmark, mean over cases / worst of all / cases with every landmark under 2 mm), re-registered
    in a scratch script with nothing else changed: run 11's reconstructions 0.817 / 1.66 / 5.23 mm / 17 at 0.5,
    0.761 / 1.54 / 4.69 / 18 at 0.3, 0.742 / 1.51 / 4.17 / 19 at 0.2, 0.751 / 1.52 / 3.66 / 18 at 0.1; run 12's
    0.905 / 1.79 / 7.17 / 20 at 0.5, 0.849 / 1.67 / 6.86 / 21 at 0.3, 0.821 / 1.62 / 6.71 / 21 at 0.2, 0.816 /
    1.63 / 6.61 / 20 at 0.1, 0.884 / 1.72 / 6.62 / 20 at 0.05."""
    iterations: int = 40
    """Most iterations; the fit stops earlier once a step moves it by under 1e-6."""
    guard_mm: float = 2.0
    """Refuse the refinement (keep the landmarks' transform) when it moves a clicked landmark farther."""
    start_deg: float = 6.0
    """Besides the landmarks' fit, start the refinement from that fit turned by +-``start_deg`` about each axis
    through the clicked landmarks' centroid (7 starts; 0: the landmarks' fit alone), and keep the accepted
    result whose surface fits best (mean Cauchy cost ``ln(1 + (min(d, cut) / sigma)^2)`` of the points). Four to
    six anterior clicks fix the rotation about their centroid poorly, and one start left the fit in the valley
    of the landmarks' own error. With the landmarks at a fifth, re-registering the study's 24 cases: run 12's
    reconstructions true TRE 0.821 -> 0.755 mm mean, worst landmark 1.62 -> 1.42 mm mean and 6.71 -> 2.66 mm at
    most (synth03 complete R 6.71 -> 2.40, synth03 ethmoid R 4.27 -> 2.21; worse: synth02 complete L 1.56 -> 2.66,
    synth01 complete L 1.57 -> 1.96, where the surgery changed most of the surface); run 11's 0.742 -> 0.703,
    worst 4.17 -> 3.20 mm, cases with every landmark under 2 mm 19 -> 21 (README "Results of the default study",
    run 14). About 5 s more a case."""
    solver: Literal["foot-points", "gauss-newton"] = "gauss-newton"
    """How each iteration steps: ``gauss-newton`` (the default since 2026-12-25), a Gauss-Newton step on the
    point-to-plane distances and the clicks' squares, with the Cauchy weights, the cut and the landmarks' share
    above; ``foot-points``, the weighted similarity (closed form) onto each point's foot on its pair's tangent
    plane, which crawls: every fit of run 15's 24 cases stopped at its 40 iterations. True TRE mean / worst
    landmark mean / worst / cases with every landmark under 2 mm, re-registering the study's cases in a scratch
    script with nothing else changed, seven starts: run 15's reconstructions foot points 0.771 / 1.48 / 3.49 / 20,
    Gauss-Newton 0.751 / 1.43 / 3.82 / 21; run 16's 0.782 / 1.54 / 3.64 / 20 and 0.756 / 1.49 / 3.64 / 20 (README,
    "Results of the default study"). From one start: foot points 0.798 / 1.58 / 5.38 / 21 at 40 iterations and
    0.759 / 1.46 / 4.43 / 21 at 400, Gauss-Newton 0.764 / 1.47 / 4.43 / 21 at 40 (run 15)."""
    behind_mm: float = float("inf")
    """Pairs whose reconstruction point lies more than this behind the pCT's surface (inside its tissue,
    along the surface normal) are dropped: surgery only removes tissue, so the wall it leaves may lie
    behind the pCT's surface, never in front of it. inf (the default) treats both sides alike."""

    def __post_init__(self) -> None:
        if self.solver not in ("foot-points", "gauss-newton"):
            raise ValueError(f"RobustRefine.solver must be 'foot-points' or 'gauss-newton', not {self.solver!r}")


def _weighted_similarity(src: np.ndarray, dst: np.ndarray, w: np.ndarray, with_scale: bool) -> np.ndarray:
    """Weighted Umeyama: the 4x4 similarity (or rigid) map minimising sum w |dst - (s R src + t)|^2."""
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    u, sv, vt = np.linalg.svd((xd * w[:, None]).T @ xs)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt))])
    R = u @ D @ vt
    s = float(np.trace(np.diag(sv) @ D) / (w * (xs ** 2).sum(1)).sum()) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = mu_d - s * R @ mu_s
    return T


def _gauss_newton_step(p: np.ndarray, r: np.ndarray, normals: np.ndarray, w: np.ndarray, lm: np.ndarray,
                       fixed: np.ndarray, w_lm: float, with_scale: bool) -> np.ndarray:
    """One Gauss-Newton step (4x4) on sum w r^2 + w_lm sum |x_lm - fixed|^2, ``r`` the points' signed distances to
    their pairs' tangent planes (along ``normals``), over a small similarity about the weighted centroid of ``p``:
    rotation vector, translation and log-scale (fixed at 0 when rigid)."""
    from scipy.spatial.transform import Rotation

    c = (w @ p) / w.sum()
    a = p - c
    J = np.column_stack([np.cross(a, normals), normals, (normals * a).sum(1)])
    H, g = (J * w[:, None]).T @ J, (J * w[:, None]).T @ r
    for x, f in zip(lm - c, lm - fixed, strict=True):  # the clicks: three residuals each
        Jl = np.zeros((3, 7))
        Jl[:, :3] = [[0.0, x[2], -x[1]], [-x[2], 0.0, x[0]], [x[1], -x[0], 0.0]]  # d(w x x)/dw = -[x]_x
        Jl[:, 3:6], Jl[:, 6] = np.eye(3), x
        H += w_lm * Jl.T @ Jl
        g += w_lm * Jl.T @ f
    k = 7 if with_scale else 6
    delta = np.zeros(7)
    delta[:k] = -np.linalg.solve(H[:k, :k] + 1e-12 * np.trace(H) * np.eye(k), g[:k])
    S = np.eye(4)
    S[:3, :3] = np.exp(delta[6]) * Rotation.from_rotvec(delta[:3]).as_matrix()
    S[:3, 3] = c + delta[3:6] - S[:3, :3] @ c
    return S


def _anchored_fit(src: np.ndarray, tree: Any, tgt: np.ndarray, normals: np.ndarray, moving_ct: np.ndarray,
                  fixed: np.ndarray, mode: Mode, settings: RobustRefine) -> tuple[np.ndarray, int]:
    """The iterations of :func:`refine_anchored` from one start: the 4x4 map of ``src`` and its iteration count."""
    T = np.eye(4)
    it = 0
    for it in range(1, settings.iterations + 1):  # noqa: B007 - `it` is the count reported after the loop
        p = apply_transform(T, src)
        d, j = tree.query(p)
        r = ((p - tgt[j]) * normals[j]).sum(1)
        w = np.where((d <= settings.cut_mm) & (r >= -settings.behind_mm),
                     1.0 / (1.0 + (d / settings.sigma_mm) ** 2), 0.0)
        if w.sum() <= 0:
            break
        share = settings.landmark_share
        w_lm = share / (1.0 - share) * w.sum() / len(fixed)  # each click's weight
        if settings.solver == "gauss-newton":
            on = w > 0
            step = _gauss_newton_step(p[on], r[on], normals[j[on]], w[on], apply_transform(T, moving_ct), fixed,
                                      w_lm, mode == "similarity")
        else:
            foot = p - r[:, None] * normals[j]
            step = _weighted_similarity(np.vstack([p, apply_transform(T, moving_ct)]), np.vstack([foot, fixed]),
                                        np.concatenate([w, np.full(len(fixed), w_lm)]), with_scale=mode == "similarity")
        T = step @ T
        if np.abs(step - np.eye(4)).max() < 1e-6:
            break
    return T, it


def _starts(centre: np.ndarray, deg: float) -> list[np.ndarray]:
    """4x4 starts: the identity, then turns of -deg and +deg about x, y and z through ``centre``."""
    out = [np.eye(4)]
    if deg > 0:
        from scipy.spatial.transform import Rotation

        for axis in np.eye(3):
            for sign in (-1.0, 1.0):
                S = np.eye(4)
                S[:3, :3] = Rotation.from_rotvec(np.radians(deg) * sign * axis).as_matrix()
                S[:3, 3] = centre - S[:3, :3] @ centre
                out.append(S)
    return out


def refine_anchored(points_ct: np.ndarray, surface: Any, moving_ct: np.ndarray, fixed: np.ndarray, *,
                    mode: Mode = "similarity", settings: RobustRefine = RobustRefine()
                    ) -> tuple[np.ndarray, dict[str, Any]]:
    """Refine a landmark registration on the pCT's surface, anchored by the landmarks and robust to outliers.

    Each iteration pairs every reconstruction point with its nearest pCT surface vertex, takes the foot of
    the point on that vertex's tangent plane (point-to-plane), weighs the pair by a Cauchy kernel of their
    distance (0 beyond ``cut_mm``), adds the clicked landmark pairs with ``landmark_share`` of the total
    weight, and solves the weighted similarity in closed form. With a finite ``behind_mm``, pairs whose point
    lies that far inside the pCT's tissue (where the surgery may have removed it) carry no weight. The fit
    runs from the landmarks' registration and from it turned by ``start_deg`` about each axis through the
    clicks' centroid; the result that moves no click beyond ``guard_mm`` and fits the surface best is kept.
    Deterministic (no sampling).

    Parameters
    ----------
    points_ct
        Reconstruction points already mapped by the landmarks' transform (N, 3), LPS mm.
    surface
        The pCT's air/tissue surface (trimesh with vertex normals), from
        :func:`~vict.register.surface.ct_surface`.
    moving_ct, fixed
        The clicked landmarks mapped by the landmarks' transform, and their pCT positions (K, 3).

    Returns
    -------
    T_delta, info
        ``T_delta`` maps the input to its refined position (identity when the guard refused every start);
        ``info`` has ``accepted``, ``landmark_moved_max_mm``, ``inliers`` (fraction within ``cut_mm``),
        ``median_distance_mm`` before and after, ``iterations``, ``starts``, ``start`` (the one kept, 0 = the
        landmarks' fit) and ``surface_cost``.
    """
    from scipy.spatial import cKDTree

    tgt = np.asarray(surface.vertices, float)
    normals = np.asarray(surface.vertex_normals, float)
    tree = cKDTree(tgt)
    src = _subset(np.asarray(points_ct, float), ICP_MAX_POINTS)
    moving_ct, fixed = np.asarray(moving_ct, float), np.asarray(fixed, float)
    d0 = tree.query(src)[0]
    starts = _starts(moving_ct.mean(0), settings.start_deg)
    best, moved_first = None, 0.0
    for k, S in enumerate(starts):
        T, it = _anchored_fit(apply_transform(S, src), tree, tgt, normals, apply_transform(S, moving_ct), fixed,
                              mode, settings)
        T = T @ S
        moved = float(np.linalg.norm(apply_transform(T, moving_ct) - moving_ct, axis=1).max())
        moved_first = moved if k == 0 else moved_first
        if moved > settings.guard_mm:
            continue
        d = tree.query(apply_transform(T, src))[0]
        cost = float(np.mean(np.log1p((np.minimum(d, settings.cut_mm) / settings.sigma_mm) ** 2)))
        if best is None or cost < best[0]:
            best = (cost, T, k, it, moved, d)
    cost, T, k, it, moved, d1 = best if best is not None else (None, np.eye(4), 0, 0, moved_first, d0)
    info = {"accepted": best is not None, "landmark_moved_max_mm": moved, "guard_mm": settings.guard_mm,
            "inliers": float(np.mean(d1 <= settings.cut_mm)), "median_distance_mm_before": float(np.median(d0)),
            "median_distance_mm_after": float(np.median(d1)), "iterations": it, "starts": len(starts), "start": k,
            "start_deg": settings.start_deg, "surface_cost": cost, "solver": settings.solver,
            "landmark_share": settings.landmark_share, "sigma_mm": settings.sigma_mm, "cut_mm": settings.cut_mm,
            "behind_mm": settings.behind_mm if np.isfinite(settings.behind_mm) else None}
    if not info["accepted"]:
        log.warning("robust refinement refused: it moved a clicked landmark by %.2f mm (guard %.1f mm); keeping "
                    "the landmarks' registration", moved, settings.guard_mm)
        return np.eye(4), info
    log.info("robust refinement (start %d of %d): landmarks moved at most %.2f mm, median surface distance %.2f -> "
             "%.2f mm", k, len(starts), moved, info["median_distance_mm_before"], info["median_distance_mm_after"])
    return T, info
