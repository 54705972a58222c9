"""Presets for synthetic specimens: sizes of the CT grid and of the endoscopic video."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["Preset", "PRESETS", "get_preset"]

PresetName = Literal["default", "tiny"]


@dataclass(frozen=True)
class Preset:
    """Sizes of one synthetic specimen."""

    name: str
    spacing_mm: float
    """Isotropic CT voxel size in mm."""
    video_width: int
    """Width in pixels of the rendered endoscopic video."""
    video_height: int
    """Height in pixels of the rendered endoscopic video."""
    n_frames: int
    """Frames per video (one video per post-operative interval and side)."""
    fps: float
    """Frame rate written into the mp4."""
    fov_deg: float = 90.0
    """Horizontal field of view of the pinhole endoscope, degrees (wide, as real endoscopes)."""
    scope_diameter_mm: float = 4.0
    """Scope diameter: the camera path keeps half of it clear of tissue."""


PRESETS: dict[str, Preset] = {
    "default": Preset("default", spacing_mm=0.5, video_width=320, video_height=240, n_frames=80, fps=10.0),
    # 240x180 is the smallest size at which SfM still registers most frames of the 1 mm phantom
    # (160x120 registered under half: too few SIFT keypoints).
    "tiny": Preset("tiny", spacing_mm=1.0, video_width=240, video_height=180, n_frames=40, fps=10.0),
}


def get_preset(name: str) -> Preset:
    """Return the preset called ``name``; raise :class:`vict.errors.VictError` if unknown."""
    from vict.errors import VictError

    try:
        return PRESETS[name]
    except KeyError:
        raise VictError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
