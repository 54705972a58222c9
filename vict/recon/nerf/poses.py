"""Pose refinement: a learned rigid correction of every training camera (:class:`PoseCorrection`).

The SfM's cameras are a few tenths of a degree to a few degrees off, frame by frame; a field
trained on them must blur what the frames disagree on, and its depth carries each frame's
error. As BARF (Lin et al., ICCV 2021) and nerfstudio's camera optimiser do, every training
frame i gets a correction (omega_i, tau_i) that is optimised with the field by the same
photometric and depth losses. It moves the camera about its own centre, in the field's cube frame:

    o' = o + tau_i,    d' = R(omega_i) d,

with R(omega) the rotation of axis-angle omega (Rodrigues). The gauge (one rigid motion of the
whole scene and every camera together) is fixed by the frame given as ``anchor``, which is never
corrected, and by the sparse SfM depth, which ties the field to the SfM's points. Frames without
training rays (held out) take the correction interpolated between their neighbours in frame
order, as the scope moves smoothly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vict.recon.nerf.base import fill_untrained_frames, module_base

if TYPE_CHECKING:
    import torch

__all__ = ["PoseCorrection", "so3_exp", "corrected_cam_from_world"]


def so3_exp(omega: "torch.Tensor") -> "torch.Tensor":
    """Rotation matrices [..., 3, 3] of axis-angle vectors ``omega`` [..., 3] (radians), smooth at 0."""
    import torch

    theta2 = (omega * omega).sum(-1, keepdim=True)[..., None]  # [..., 1, 1]
    theta = torch.sqrt(theta2.clamp(min=1e-12))
    small = theta2 < 1e-8
    # sin(t)/t and (1 - cos(t))/t^2 with their Taylor series near 0
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp(min=1e-12))
    zero = torch.zeros_like(omega[..., 0])
    wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
    W = torch.stack([zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], -1).reshape(*omega.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(W)
    return eye + a * W + b * (W @ W)


class PoseCorrection(module_base()):
    """Per-frame rotation (axis-angle, radians) and translation (cube units) of the cameras.

    ``trained`` (bool [N]) says which frames have training rays; the others are interpolated
    (:meth:`corrections`). The ``anchor`` frame's correction stays zero.
    """

    def __init__(self, n_frames: int, *, anchor: int, device=None) -> None:
        import torch

        super().__init__()
        self.omega = torch.nn.Parameter(torch.zeros(n_frames, 3, device=device))
        self.tau = torch.nn.Parameter(torch.zeros(n_frames, 3, device=device))
        keep = torch.ones(n_frames, 1, device=device)
        keep[anchor] = 0.0
        self.register_buffer("free", keep)

    def forward(self, frame: "torch.Tensor", origins: "torch.Tensor", dirs: "torch.Tensor"
                ) -> tuple["torch.Tensor", "torch.Tensor"]:
        """Corrected origins and directions [R, 3] of rays from frames ``frame`` [R] (int64)."""
        omega = (self.omega * self.free)[frame]
        tau = (self.tau * self.free)[frame]
        R = so3_exp(omega)
        return origins + tau, (R @ dirs[..., None])[..., 0]

    def corrections(self, trained: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(omega [N, 3], tau [N, 3]) of every frame: learned for ``trained``, interpolated for the others."""
        return tuple(fill_untrained_frames((a * self.free).detach().cpu().numpy(), trained)
                     for a in (self.omega, self.tau))


def corrected_cam_from_world(cam_from_world: np.ndarray, omega: np.ndarray, tau: np.ndarray,
                             scale: float) -> np.ndarray:
    """The cameras [N, 4, 4] that :class:`PoseCorrection`'s (omega, tau) make of ``cam_from_world``.

    ``tau`` is in cube units (``scale`` cube units per world unit): the centre moves by tau / scale
    and the camera turns about it, world_from_cam' rotation = R(omega) R_wc.
    """
    import torch

    R_delta = so3_exp(torch.as_tensor(omega, dtype=torch.float64)).numpy()
    out = np.array(cam_from_world, np.float64, copy=True)
    for i, (P, Rd) in enumerate(zip(np.asarray(cam_from_world, np.float64), R_delta)):
        R_cw = P[:3, :3]
        centre = -R_cw.T @ P[:3, 3] + tau[i] / scale
        R_new = R_cw @ Rd.T
        out[i, :3, :3] = R_new
        out[i, :3, 3] = -R_new @ centre
    return out
