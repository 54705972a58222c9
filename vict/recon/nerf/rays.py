"""Rays in the field's frame: the world-to-cube similarity, every pixel's ray, batches of them.

Geometry: the scene lives in the unit cube [0, 1]^3 (see :class:`SceneBox`); rays are
``o + t d`` with unit ``d`` in cube units; ``t`` converts to a camera z-depth with the
per-ray factor ``z_per_t`` = cos of the angle between the ray and the optical axis (over the
box's scale, for world units).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vict.errors import VictError

if TYPE_CHECKING:
    import torch

__all__ = ["SceneBox", "RayBatch", "pixel_rays", "camera_rays"]


@dataclass
class SceneBox:
    """Similarity from world (SfM units) to the unit cube: ``x_unit = (x_world - lo) * scale``."""

    lo: np.ndarray
    """(3,) world corner mapped to the origin."""
    scale: float
    """Unit-cube units per world unit."""

    @classmethod
    def from_points(cls, pts_world: np.ndarray, *, margin: float = 0.05) -> "SceneBox":
        """The cube that holds ``pts_world`` (N, 3), centred, with a relative margin."""
        lo, hi = pts_world.min(0), pts_world.max(0)
        side = float((hi - lo).max()) * (1.0 + 2.0 * margin)
        if side <= 0:
            raise VictError("cannot bound the scene: all camera centres and points coincide; check cameras.json")
        centre = 0.5 * (lo + hi)
        return cls(lo=centre - 0.5 * side, scale=1.0 / side)


@dataclass
class RayBatch:
    """Every pixel ray of a set of views, flattened (cube units)."""

    origins: "torch.Tensor"
    """[R, 3]."""
    dirs: "torch.Tensor"
    """[R, 3] unit."""
    near: "torch.Tensor"
    """[R]."""
    far: "torch.Tensor"
    """[R]."""
    z_per_t: "torch.Tensor"
    """[R] camera z-depth per unit of t in world units: cos(angle to the optical axis) / scale."""
    rgb: "torch.Tensor | None" = None
    """[R, 3] target colours in [0, 1]."""
    mask: "torch.Tensor | None" = None
    """[R] bool, pixels that count in the colour loss."""
    depth: "torch.Tensor | None" = None
    """[R] target z-depth (world units), NaN where none."""
    sparse_depth: "torch.Tensor | None" = None
    """[R] z-depth of the SfM's sparse points seen through the pixel (world units), NaN where none."""
    frame: "torch.Tensor | None" = None
    """[R] int64 index of the ray's frame (for a per-frame :class:`Exposure`)."""


def pixel_rays(K: np.ndarray, cam_from_world: np.ndarray, box: SceneBox, width: int, height: int, *,
               near: float) -> dict[str, np.ndarray]:
    """Rays of every pixel of one view (pixel centres at u + 0.5), in cube units, row-major [H * W].

    ``near`` is in world units. ``far`` is where the ray leaves the unit cube.
    """
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    return camera_rays(rays_cam, cam_from_world, box, near=near)


def camera_rays(rays_cam: np.ndarray, cam_from_world: np.ndarray, box: SceneBox, *, near: float
                ) -> dict[str, np.ndarray]:
    """Rays in cube units of camera-frame directions ``rays_cam`` [M, 3] (z = 1), as :func:`pixel_rays` gives them."""
    norm = np.linalg.norm(rays_cam, axis=1)
    rot = cam_from_world[:3, :3]
    centre_w = -rot.T @ cam_from_world[:3, 3]
    dirs = (rays_cam / norm[:, None]) @ rot  # world = R^T cam, as row vectors
    origin = (centre_w - box.lo) * box.scale
    # Slab test against [0, 1]^3 for the exit distance.
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        t0, t1 = (0.0 - origin) * inv, (1.0 - origin) * inv
    near_c = near * box.scale
    far = np.maximum(np.maximum(t0, t1).min(1), near_c + 1e-3)
    return {"origins": np.broadcast_to(origin, dirs.shape).astype(np.float32), "dirs": dirs.astype(np.float32),
            "near": np.full(len(dirs), near_c, np.float32), "far": far.astype(np.float32),
            "z_per_t": (1.0 / norm / box.scale).astype(np.float32)}
