"""What the case figures draw with: pyplot (imported on first use, on the Agg backend), the overlays'
colours, the views' LPS axis labels and anatomical letters, the scale bar, mask fills and outlines, the HU
window, and saving a figure atomically (:mod:`vict.report.comparison`, :mod:`vict.report.rays_figure`,
:mod:`vict.report.recon_figure`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from vict.fsutil import atomic_file

__all__ = ["pyplot", "save_figure", "rgba", "decorate", "scale_bar", "contour", "window_limits", "REMOVED_RGBA",
           "FALSE_AIR_RGBA", "MISSED_RGBA", "PROTECTED_AIR_RGBA", "PROTECTED_COLOUR", "MREC_RGBA", "ROI_COLOUR",
           "SIDE_COLOURS"]

# Overlay colours (RGBA); the captions in report/case_*.rst name them.
REMOVED_RGBA = (0.0, 0.85, 1.0, 0.55)    # cyan: set to air by the update
FALSE_AIR_RGBA = (1.0, 0.15, 0.1, 0.85)  # red: viCT air where the interval CT has tissue
MISSED_RGBA = (1.0, 0.85, 0.0, 0.85)     # yellow: tissue left where the interval CT is air
PROTECTED_AIR_RGBA = (0.75, 0.1, 1.0, 0.95)  # violet: false air on protected structures (synthetic truth)
PROTECTED_COLOUR = "#d070ff"             # violet outline of the protected structures
MREC_RGBA = (0.25, 0.45, 1.0, 0.30)      # blue: M_rec, the reconstructed cavity
ROI_COLOUR = "lime"
SIDE_COLOURS = {"L": "magenta", "R": "darkorange"}

_VIEW_LETTERS = {  # (left, right, top, bottom) edge of each view
    "axial": ("R", "L", "A", "P"),
    "coronal": ("R", "L", "S", "I"),
    "sagittal": ("A", "P", "S", "I"),
}


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend, imported here so that importing the figures needs no matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rgba(shape: tuple[int, int], layers: Sequence[tuple[np.ndarray, tuple[float, ...]]]) -> np.ndarray:
    """Masks painted in order (later on top) into one RGBA image."""
    img = np.zeros((*shape, 4))
    for mask, colour in layers:
        img[np.asarray(mask, bool)] = colour
    return img


def decorate(ax, view: str, extent: Sequence[float]) -> None:
    """Axis labels in LPS mm and the anatomical letters at the image edges."""
    names = {"axial": ("x", "y"), "coronal": ("x", "z"), "sagittal": ("y", "z")}[view]
    ax.set_xlabel(f"{names[0]} (mm, LPS)", fontsize=8)
    ax.set_ylabel(f"{names[1]} (mm, LPS)", fontsize=8)
    ax.tick_params(labelsize=7)
    left, right, top, bottom = _VIEW_LETTERS[view]
    from matplotlib import patheffects

    style = dict(transform=ax.transAxes, color="white", fontsize=9, fontweight="bold",
                 path_effects=[patheffects.withStroke(linewidth=1.5, foreground="black")])
    ax.text(0.02, 0.5, left, ha="left", va="center", **style)
    ax.text(0.98, 0.5, right, ha="right", va="center", **style)
    ax.text(0.5, 0.98, top, ha="center", va="top", **style)
    ax.text(0.5, 0.02, bottom, ha="center", va="bottom", **style)


_SCALE_BAR_MM = 10.0
"""Length of a slice's scale bar, a quarter of the view's width where that is under twice this."""


def scale_bar(ax, extent: Sequence[float]) -> None:
    """A white bar of :data:`_SCALE_BAR_MM` (shorter on a narrow view) at the bottom right of a slice."""
    x0, x1 = sorted(extent[:2])
    y_lo, y_hi = sorted(extent[2:])
    length_mm = _SCALE_BAR_MM
    if x1 - x0 < 2 * length_mm:
        length_mm = max(round((x1 - x0) / 4), 1)
    # Bottom right, in data units; an axial view's y axis points down (posterior at the bottom).
    y = y_hi - 0.06 * (y_hi - y_lo) if extent[2] > extent[3] else y_lo + 0.06 * (y_hi - y_lo)
    xe = x1 - 0.05 * (x1 - x0)
    from matplotlib import patheffects

    ax.plot([xe - length_mm, xe], [y, y], color="white", lw=2.5, solid_capstyle="butt",
            path_effects=[patheffects.withStroke(linewidth=4.5, foreground="black")])
    ax.annotate(f"{length_mm:g} mm", (xe - length_mm / 2, y), xytext=(0, 3), textcoords="offset points",
                color="white", fontsize=7, ha="center", va="bottom",
                bbox=dict(boxstyle="square,pad=0.1", fc="black", ec="none", alpha=0.6))


def contour(ax, mask2d: np.ndarray, extent: Sequence[float], **kw) -> None:
    """The outline of a 2-D mask (``kw``: matplotlib's contour style); nothing where it is all in or all out."""
    m = np.asarray(mask2d, float)
    if m.min() < 0.5 < m.max():
        ax.contour(m, levels=[0.5], extent=extent, origin="upper", **kw)


def window_limits(window: Sequence[float]) -> tuple[float, float]:
    """``(vmin, vmax)`` in HU of a ``(level, width)`` window."""
    level, width = (float(v) for v in window)
    return level - width / 2, level + width / 2


def save_figure(plt, fig, out: str | os.PathLike, dpi: int) -> None:
    """Write ``fig`` to ``out`` atomically (no half-written PNG for Snakemake to keep) and close it."""
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)

