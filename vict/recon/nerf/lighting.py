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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vict.recon.nerf.base import fill_untrained_frames, module_base

if TYPE_CHECKING:
    import torch

__all__ = ["TipLight", "Exposure"]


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
