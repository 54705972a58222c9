"""Figures of one case, under the names the scripts and tests import (issue 14: each job now in its module).

- :func:`comparison_figure` (:mod:`vict.report.comparison`): pCT, viCT and the registered interval CT side
  by side through the operated region, the update's removed voxels and the viCT's disagreement with the
  interval CT (:func:`disagreement`) inside the evaluation ROI; on a synthetic specimen also the protected
  structures and any air the viCT made on them. The interval CT goes through rule
  ``register_interval_ct``'s registration.
- :func:`update_rays_figure` (:mod:`vict.report.rays_figure`): one axial slice of the volume the update
  carved with the update's rays (its ``rays.npz``) in that plane, the registered cameras and surface,
  ``M_rec`` and the removed voxels.
- :func:`recon_qc_figure` (:mod:`vict.report.recon_figure`): NeRF rounds, SfM numbers and registration
  residuals of one interval x side.
- :func:`slice_index`, :func:`axis_aligned` (:mod:`vict.report.slicing`): where the slices cut, and a CT
  re-indexed along LPS (docs/design.md §5); the overlays' colours are in :mod:`vict.report.drawing`.
"""

from __future__ import annotations

from vict.report.comparison import comparison_figure, disagreement
from vict.report.drawing import (
    FALSE_AIR_RGBA,
    MISSED_RGBA,
    MREC_RGBA,
    PROTECTED_AIR_RGBA,
    PROTECTED_COLOUR,
    REMOVED_RGBA,
    ROI_COLOUR,
    SIDE_COLOURS,
)
from vict.report.rays_figure import update_rays_figure
from vict.report.recon_figure import recon_qc_figure
from vict.report.slicing import axis_aligned, slice_index

__all__ = ["slice_index", "axis_aligned", "disagreement", "comparison_figure", "update_rays_figure",
           "recon_qc_figure", "REMOVED_RGBA", "FALSE_AIR_RGBA", "MISSED_RGBA", "PROTECTED_AIR_RGBA",
           "PROTECTED_COLOUR", "MREC_RGBA", "ROI_COLOUR", "SIDE_COLOURS"]
