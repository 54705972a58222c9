"""Presets for synthetic specimens: sizes of the CT grid and of the endoscopic video."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # the renderer imports SciPy; presets stay light for the workflow
    from vict.simulate.endoscopy import Look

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
    fov_deg: float | None = None
    """Field of view that is seen, degrees: across the round field stop (``realistic``) or the
    frame width (``textured``); None: the look's own (80 and 90 degrees, see
    :data:`vict.simulate.endoscopy.LOOK_FOV_DEG`)."""
    scope_diameter_mm: float = 4.0
    """Scope diameter: the camera path keeps half of it clear of tissue."""
    look: Look = "realistic"
    """Appearance of the video (:func:`vict.simulate.endoscopy.render_video`): ``realistic``
    (field stop, sparse vessels, auto-exposure, motion blur, noise; as hard as real sinus
    endoscopy) or ``textured`` (the earlier full-frame, densely textured look)."""


PRESETS: dict[str, Preset] = {
    # 960x540 (16:9): the size of the real reference sequence (jhu_sinus_seq01, 1080p halved),
    # which the frames stage works at 640x360 as it works a 1080p video. 1280x720 cost 1.8x the
    # render time (about 1.3 s a frame on one core) for detail that downscaling to 640 averages away.
    "default": Preset("default", spacing_mm=0.5, video_width=960, video_height=540, n_frames=80, fps=10.0),
    # Small 16:9 for fast tests, textured: of the realistic 320x180 video of seed 7 (40 frames,
    # 1.8 mm of scope travel a frame), SIFT SfM registered 0 of 40 frames and optical-flow SfM 32
    # of 40 but 7.6% of the path off the truth; the textured one keeps the tests' chain meaningful.
    "tiny": Preset("tiny", spacing_mm=1.0, video_width=320, video_height=180, n_frames=40, fps=10.0,
                   look="textured"),
}


def get_preset(name: str) -> Preset:
    """Return the preset called ``name``; raise :class:`vict.errors.VictError` if unknown."""
    from vict.errors import VictError

    try:
        return PRESETS[name]
    except KeyError:
        raise VictError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
