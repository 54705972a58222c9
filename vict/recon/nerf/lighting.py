"""Lighting: the endoscope's tip light and each frame's exposure (:class:`TipLight`, :class:`Exposure`).

An endoscope's light sits at the camera, so a wall's brightness falls with its distance and
changes as the scope moves, and the camera's auto-exposure rescales whole frames. A
static-radiance field can only explain a wall that brightens as the scope nears it with fog in
front of the camera. With the light modelled, each sample's colour is lit at its own distance
and each frame has a learned gain g_i:

    C = g_i sum_k w_k (t_ref / max(t_k, t_min))^p c_k,

with p = 2 / gamma for the inverse-square falloff seen through the video's display gamma
(power laws pass through it: (a b)^(1/gamma) = a^(1/gamma) b^(1/gamma)), as LightNeuS
(Batlle et al., MICCAI 2023) and endoscopic NeRFs model the tip light. Both are optional: the
renderer (:func:`vict.recon.nerf.renderer.composite`) applies them where given.

The light and the optics also dim the image away from its centre: the light's angular spread and the
lens's vignetting are the same function of a pixel's angle theta to the optical axis in every frame
(the light sits on the camera's axis). :class:`Vignetting` learns it as a smooth radial gain,

    v(theta) = exp(a_1 s + a_2 s^2 + a_3 s^3),   s = sin^2(theta) / sin^2(theta_max),

that multiplies the ray's colour with the frame's gain. Without it a wall at the image's rim, dimmed
by the light and the optics, could only be explained as farther away: the real sinus scope's frames are
about half as bright at 40 degrees off-axis as on the axis (the gain this module learns on them, which the
simulator now reproduces; cos^2 vignetting alone, as the simulator had before, made that 21% darker), which the
falloff of the tip light would read as twice as far.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vict.recon.nerf.base import fill_untrained_frames, module_base

if TYPE_CHECKING:
    import torch

__all__ = ["TipLight", "Exposure", "Vignetting"]


@dataclass(frozen=True)
class TipLight:
    """Light at the camera: a sample at distance t is lit by ``(t_ref / max(t, t_min))^power``.

    ``power`` is the falloff exponent in the frames' (display-encoded) values: 2 / gamma for an
    inverse-square light seen through a display gamma. Distances are in the units of ``t``
    (cube units when rendering); ``t_ref`` only sets the scale of the radiance the field learns.
    """

    power: float
    """Exponent of the falloff in the frames' values (0: no falloff)."""
    t_ref: float
    """Reference distance where the factor is 1."""
    t_min: float
    """Distances below this count as this (keeps the factor finite at the camera)."""

    def factor(self, t: "torch.Tensor") -> "torch.Tensor":
        """Illumination factor [...] of samples at distances ``t`` [...]."""
        return (self.t_ref / t.clamp(min=self.t_min)) ** self.power


class Exposure(module_base()):
    """A learned exposure gain per frame, ``g_i = exp(s_i)`` (s_i = 0 at the start).

    Frames that no training ray comes from (held out) take the gain interpolated in log over their
    neighbours in frame order (:meth:`gains`), as an auto-exposure changes smoothly.
    """

    def __init__(self, n_frames: int, *, device=None) -> None:
        import torch

        super().__init__()
        self.log_gain = torch.nn.Parameter(torch.zeros(n_frames, device=device))

    def forward(self, frame: "torch.Tensor") -> "torch.Tensor":
        """Gain [R] of rays from frames ``frame`` [R] (int64)."""
        import torch

        return torch.exp(self.log_gain[frame])

    def gains(self, trained: np.ndarray) -> np.ndarray:
        """Gain [N] of every frame: learned for ``trained`` (bool [N]), interpolated for the others."""
        return np.exp(fill_untrained_frames(self.log_gain.detach().cpu().numpy(), trained))


class Vignetting(module_base()):
    """A learned radial gain of the image, v = exp(a_1 s + a_2 s^2 + a_3 s^3) (module docstring), 1 at the start.

    Rays give their off-axis angle through their ``z_per_t`` (:class:`~vict.recon.nerf.rays.RayBatch`):
    cos(theta) = z_per_t * ``scale``; ``sin2_max`` is sin^2 of the widest ray's angle, so that s is in [0, 1].
    """

    def __init__(self, scale: float, sin2_max: float, *, device=None) -> None:
        import torch

        super().__init__()
        if not sin2_max > 0:
            raise ValueError(f"sin2_max must be > 0, got {sin2_max}")
        self.scale, self.sin2_max = float(scale), float(sin2_max)
        self.coef = torch.nn.Parameter(torch.zeros(3, device=device))

    def _s(self, z_per_t):
        cos = (z_per_t * self.scale).clamp(max=1.0)
        return (1.0 - cos * cos) / self.sin2_max

    def forward(self, z_per_t: "torch.Tensor") -> "torch.Tensor":
        """Gain [R] of rays with ``z_per_t`` [R]."""
        import torch

        s = self._s(z_per_t)
        return torch.exp(s * (self.coef[0] + s * (self.coef[1] + s * self.coef[2])))

    def gain(self, z_per_t: np.ndarray) -> np.ndarray:
        """:meth:`forward` on a numpy array (no gradient), float32."""
        import torch

        with torch.no_grad():
            t = torch.as_tensor(np.asarray(z_per_t, np.float32), device=self.coef.device)
            return self.forward(t).cpu().numpy().astype(np.float32)

    def profile(self, sin2: np.ndarray) -> np.ndarray:
        """The gain at sin^2(theta) values ``sin2`` (for the report)."""
        c = self.coef.detach().cpu().numpy().astype(np.float64)
        s = np.asarray(sin2, float) / self.sin2_max
        return np.exp(s * (c[0] + s * (c[1] + s * c[2])))
