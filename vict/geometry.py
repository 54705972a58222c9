"""Small geometry helpers shared by the stages: point-set alignment and camera centres."""

from __future__ import annotations

import numpy as np

__all__ = ["umeyama", "similarity_align", "pose_similarity", "camera_centres", "backproject", "rotation_angle_deg"]


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (or rigid) transform with ``dst ≈ s R src + t``.

    Parameters
    ----------
    src, dst
        (N, 3) corresponding points, N >= 3 and not all collinear.
    with_scale
        Estimate the scale s; if False, s = 1 (rigid).

    Returns
    -------
    s, R, t
        Scale, 3x3 rotation (det +1), translation (3,), minimising sum |dst - (s R src + t)|^2.

    References
    ----------
    S. Umeyama, "Least-squares estimation of transformation parameters between two point
    patterns", IEEE TPAMI 13(4), 1991.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise ValueError(f"need at least 3 point pairs, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, sv, vt = np.linalg.svd(cov)
    if sv[1] < 1e-12 * max(sv[0], 1e-300):
        raise ValueError("points are collinear (or coincide): the rotation is not determined")
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    rot = u @ sign @ vt
    var_s = (xs ** 2).sum() / len(src)
    scale = float(np.trace(np.diag(sv) @ sign) / var_s) if with_scale else 1.0
    t = mu_d - scale * rot @ mu_s
    return scale, rot, t


def similarity_align(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True
                     ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`umeyama`, plus the residual distance of each aligned point: |s R src_i + t - dst_i|."""
    scale, rot, t = umeyama(src, dst, with_scale=with_scale)
    residuals = np.linalg.norm(scale * np.asarray(src, float) @ rot.T + t - np.asarray(dst, float), axis=1)
    return scale, rot, t, residuals


def pose_similarity(cam_from_world_src: np.ndarray, cam_from_world_dst: np.ndarray
                    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """The similarity ``x_dst = s R x_src + t`` between two sets of the same cameras, from their centres and
    their orientations: ``(s, R, t, residuals)``, residuals = each centre's distance after the fit (dst units).

    Centres alone leave the rotation about a straight trajectory's axis nearly free (an endoscope's path is
    close to a line: its third singular value is 3-10% of the first). On synthetic sinus videos a fit to the
    centres alone turned the cameras 4-9 degrees away from the truth about that axis, and 90 degrees for one
    poor reconstruction, while the centres fitted to 1% of the path either way. So each camera also
    contributes the three points ``c + L a_k`` along its axes ``a_k`` (rows of its rotation), with ``L`` the
    RMS spread of the centres in each frame (``L_src = L_dst / s_0``, ``s_0`` the centres-only scale): the
    orientations then fix the roll that the path cannot.
    """
    P_src = np.asarray(cam_from_world_src, dtype=np.float64)
    P_dst = np.asarray(cam_from_world_dst, dtype=np.float64)
    c_src, c_dst = camera_centres(P_src), camera_centres(P_dst)
    s0 = umeyama(c_src, c_dst)[0]
    L_dst = float(np.sqrt(((c_dst - c_dst.mean(0)) ** 2).sum(1).mean()))
    L_src = L_dst / s0
    src = np.concatenate([c_src] + [c_src + L_src * P_src[:, k, :3] for k in range(3)])
    dst = np.concatenate([c_dst] + [c_dst + L_dst * P_dst[:, k, :3] for k in range(3)])
    scale, rot, t = umeyama(src, dst)
    residuals = np.linalg.norm(scale * c_src @ rot.T + t - c_dst, axis=1)
    return scale, rot, t, residuals


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle (degrees) of rotation matrices [..., 3, 3]: arccos((trace R - 1) / 2), clipped to [-1, 1]."""
    R = np.asarray(R, float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def camera_centres(cam_from_world: np.ndarray) -> np.ndarray:
    """World positions (N, 3) of cameras given as cam_from_world [N, 4, 4] (or [N, 3, 4]): c = -R^T t."""
    T = np.asarray(cam_from_world, dtype=np.float64)
    return -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3])


def backproject(depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, *, step: int = 1,
                mask: np.ndarray | None = None) -> np.ndarray:
    """World points (M, 3) of one z-depth map [H, W]: its finite, positive pixels (and ``mask``),
    every ``step``-th row and column, pixel centres at u + 0.5 as in COLMAP."""
    depth = np.asarray(depth)
    h, w = depth.shape
    v, u = np.mgrid[0:h:step, 0:w:step]
    z = depth[v, u]
    ok = np.isfinite(z) & (z > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)[v, u]
    x_cam = np.stack([(u[ok] + 0.5 - K[0, 2]) / K[0, 0] * z[ok], (v[ok] + 0.5 - K[1, 2]) / K[1, 1] * z[ok], z[ok]], 1)
    R, t = np.asarray(cam_from_world)[:3, :3], np.asarray(cam_from_world)[:3, 3]
    return (x_cam - t) @ R  # world = R^T (x_cam - t)
